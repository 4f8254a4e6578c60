"""Drawing fibril networks: VTK line cells for ParaView and PNG pictures (matplotlib).

:func:`write_vtk` writes the format itself with numpy (legacy ASCII ``.vtk`` or XML ``.vtu``,
one ``VTK_LINE`` cell per segment); :func:`plot_network` imports matplotlib inside the function
(Agg canvas, no pyplot, no global backend change), so importing this module costs nothing.

Pure numpy at import; never imports dolfinx, petsc4py or mpi4py.
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from ..errors import InputError

log = logging.getLogger(__name__)

__all__ = ["write_vtk", "plot_network", "VTK_LINE"]

#: VTK cell type id of a two-node line
VTK_LINE = 3


def _as_points3(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] not in (2, 3):
        raise InputError(f"write_vtk: x expected shape (n_nodes, 2) or (n_nodes, 3), got {x.shape}")
    if x.shape[1] == 2:
        x = np.column_stack([x, np.zeros(len(x))])
    return x


def _fields(data, n, what):
    out = []
    for name, arr in (data or {}).items():
        a = np.asarray(arr)
        if a.dtype == bool:
            a = a.astype(np.int8)
        if a.shape[0] != n or a.ndim > 2:
            raise InputError(f"write_vtk: {what} '{name}' expected shape ({n},) or ({n}, k), "
                             f"got {a.shape}")
        if " " in str(name):
            raise InputError(f"write_vtk: {what} name expected without spaces, got {name!r}")
        if a.ndim == 2 and a.shape[1] == 2:  # 2-D vectors become 3-D for ParaView
            a = np.column_stack([a, np.zeros(n, dtype=a.dtype)])
        out.append((str(name), a))
    return out


def _vtk_type(a):
    if np.issubdtype(a.dtype, np.integer):
        return "int", "Int32" if a.dtype.itemsize <= 4 else "Int64"
    return "double", "Float64"


def _fmt(a):
    if np.issubdtype(a.dtype, np.integer):
        return "\n".join(" ".join(str(int(v)) for v in np.atleast_1d(r)) for r in a)
    return "\n".join(" ".join(repr(float(v)) for v in np.atleast_1d(r)) for r in a)


def write_vtk(path, x: np.ndarray, segments: np.ndarray, cell_data: dict | None = None,
              point_data: dict | None = None, *, title: str = "fe2-dolfinx fibril network") -> Path:
    """Write a network as VTK line cells (one ``VTK_LINE`` per segment).

    The suffix chooses the flavour: ``.vtk`` legacy ASCII unstructured grid, ``.vtu`` XML
    ASCII unstructured grid. Coordinates are written with full double precision (``repr``).

    Args:
        path: output file (``.vtk`` or ``.vtu``); parent folders are created.
        x: (n_nodes, 2) or (n_nodes, 3) node positions (z = 0 added for 2-D).
        segments: (m, 2) int node pairs.
        cell_data: name -> (m,) or (m, k) array per segment (e.g. stretch, fibril id); (m, 2)
            vectors are padded to 3-D.
        point_data: name -> (n_nodes,) or (n_nodes, k) array per node (e.g. a boundary flag,
            displacement).
        title: the legacy header line.

    Returns:
        The path written.
    """
    path = Path(path)
    pts = _as_points3(x)
    segs = np.asarray(segments, dtype=np.int64)
    if segs.ndim != 2 or segs.shape[1] != 2:
        raise InputError(f"write_vtk: segments expected shape (m, 2), got {segs.shape}")
    if len(segs) and (segs.min() < 0 or segs.max() >= len(pts)):
        raise InputError(f"write_vtk: segments expected node ids in [0, {len(pts) - 1}]")
    cd = _fields(cell_data, len(segs), "cell_data")
    pd = _fields(point_data, len(pts), "point_data")
    n, m = len(pts), len(segs)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix == ".vtk":
        lines = ["# vtk DataFile Version 3.0", title.replace("\n", " ")[:255], "ASCII",
                 "DATASET UNSTRUCTURED_GRID", f"POINTS {n} double", _fmt(pts),
                 f"CELLS {m} {3 * m}", _fmt(np.column_stack([np.full(m, 2), segs])),
                 f"CELL_TYPES {m}", _fmt(np.full((m, 1), VTK_LINE))]
        for section, fields, count in (("CELL_DATA", cd, m), ("POINT_DATA", pd, n)):
            if not fields:
                continue
            lines.append(f"{section} {count}")
            for name, a in fields:
                t, _ = _vtk_type(a)
                if a.ndim == 1:
                    lines += [f"SCALARS {name} {t} 1", "LOOKUP_TABLE default", _fmt(a[:, None])]
                elif a.shape[1] == 3:
                    lines += [f"VECTORS {name} {t}", _fmt(a)]
                else:
                    lines += [f"SCALARS {name} {t} {a.shape[1]}", "LOOKUP_TABLE default", _fmt(a)]
        path.write_text("\n".join(lines) + "\n")
    elif path.suffix == ".vtu":
        def arr(name, a, extra=""):
            _, t = _vtk_type(a)
            nc = 1 if a.ndim == 1 else a.shape[1]
            return (f'<DataArray type="{t}" Name="{name}" NumberOfComponents="{nc}" '
                    f'format="ascii"{extra}>\n{_fmt(a if a.ndim == 2 else a[:, None])}\n</DataArray>')
        parts = ['<?xml version="1.0"?>',
                 '<VTKFile type="UnstructuredGrid" version="0.1" byte_order="LittleEndian">',
                 "<UnstructuredGrid>", f'<Piece NumberOfPoints="{n}" NumberOfCells="{m}">',
                 "<Points>", arr("Points", pts), "</Points>", "<Cells>",
                 arr("connectivity", segs.ravel()), arr("offsets", 2 * np.arange(1, m + 1)),
                 arr("types", np.full(m, VTK_LINE, dtype=np.int32)), "</Cells>"]
        for tag, fields in (("PointData", pd), ("CellData", cd)):
            parts.append(f"<{tag}>")
            parts += [arr(name, a) for name, a in fields]
            parts.append(f"</{tag}>")
        parts += ["</Piece>", "</UnstructuredGrid>", "</VTKFile>"]
        path.write_text("\n".join(parts) + "\n")
    else:
        raise InputError(f"write_vtk: expected a .vtk or .vtu file name, got {path.name!r}")
    log.debug("wrote %s (%d points, %d line cells)", path, n, m)
    return path


def plot_network(net_or_x, segments=None, ax=None, path=None, color_by=None, *,
                 boundary=None, lengths0=None, cmap=None, linewidth=0.8, title=None,
                 show_rve=True, dpi=150, figsize=(6, 6)):
    """Draw a network (reference or deformed) with matplotlib; optionally save a PNG.

    Args:
        net_or_x: a :class:`~fe2_dolfinx.micro.network.Network` (its reference nodes,
            segments, boundary, lengths) or an (n_nodes, 2) array of (current) positions.
        segments: (m, 2) node pairs; required with an array, taken from the network otherwise.
        ax: a matplotlib Axes to draw into; by default a new Figure on an Agg canvas (no
            pyplot, so no global state is touched).
        path: if given, save the figure there (PNG by suffix) and log it.
        color_by: None (one colour); ``"stretch"`` (λ = l / l0 with ``lengths0``, the
            network's own by default, so pass deformed positions as an array together with
            ``lengths0``); ``"fibril"`` (network only); ``"angle"`` (axial angle in
            [0°, 180°)); or an (m,) array of values per segment.
        boundary: node ids to mark (default: the network's boundary nodes).
        lengths0: (m,) reference lengths for ``color_by="stretch"`` (default: the network's).
        cmap: matplotlib colormap name (default ``"coolwarm"`` for stretch, else
            ``"viridis"``/``"twilight"``).
        linewidth, title, show_rve, dpi, figsize: drawing options (``show_rve`` draws the
            unit square).

    Returns:
        The matplotlib Axes drawn into.
    """
    from matplotlib.collections import LineCollection

    if hasattr(net_or_x, "nodes") and hasattr(net_or_x, "segments"):
        net = net_or_x
        x = np.asarray(net.nodes)
        segments = net.segments if segments is None else segments
        boundary = net.boundary if boundary is None else boundary
        lengths0 = net.lengths0 if lengths0 is None else lengths0
        fibril = net.fibril
    else:
        net = None
        x = np.asarray(net_or_x, dtype=np.float64)
        fibril = None
        if segments is None:
            raise InputError("plot_network: segments expected with a position array, got None")
    segs = np.asarray(segments, dtype=np.int64)
    if x.ndim != 2 or x.shape[1] != 2:
        raise InputError(f"plot_network: positions expected shape (n_nodes, 2), got {x.shape}")
    lines = np.stack([x[segs[:, 0]], x[segs[:, 1]]], axis=1)

    values, label = None, None
    if isinstance(color_by, str):
        if color_by == "stretch":
            if lengths0 is None:
                raise InputError("plot_network: color_by='stretch' expects lengths0 (or a Network)")
            d = lines[:, 1] - lines[:, 0]
            values, label = np.hypot(d[:, 0], d[:, 1]) / np.asarray(lengths0), "segment stretch λ"
            cmap = cmap or "coolwarm"
        elif color_by == "fibril":
            if fibril is None:
                raise InputError("plot_network: color_by='fibril' expects a Network")
            values, label = fibril.astype(float), "fibril id"
            cmap = cmap or "tab20"
        elif color_by == "angle":
            d = lines[:, 1] - lines[:, 0]
            values = np.degrees(np.mod(np.arctan2(d[:, 1], d[:, 0]), np.pi))
            label, cmap = "angle (deg)", cmap or "twilight"
        else:
            raise InputError(f"plot_network: color_by expected None, 'stretch', 'fibril', 'angle' "
                             f"or an array, got {color_by!r}")
    elif color_by is not None:
        values = np.asarray(color_by, dtype=np.float64)
        if values.shape != (len(segs),):
            raise InputError(f"plot_network: color_by array expected shape ({len(segs)},), "
                             f"got {values.shape}")
        label = "value"

    fig = None
    if ax is None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        fig = Figure(figsize=figsize, dpi=dpi)
        FigureCanvasAgg(fig)
        ax = fig.add_subplot(1, 1, 1)
    else:
        fig = ax.figure

    lc = LineCollection(lines, linewidths=linewidth, cmap=cmap if values is not None else None,
                        colors=None if values is not None else "k")
    if values is not None:
        lc.set_array(values)
        if color_by == "stretch":
            half = max(float(np.max(np.abs(values - 1.0))), 1e-12)
            lc.set_clim(1.0 - half, 1.0 + half)
        fig.colorbar(lc, ax=ax, label=label, shrink=0.8)
    ax.add_collection(lc)
    if boundary is not None and len(boundary):
        b = np.asarray(boundary)
        ax.plot(x[b, 0], x[b, 1], "o", ms=3, mfc="tab:red", mec="none", label="boundary nodes")
    if show_rve:
        ax.plot([0, 1, 1, 0, 0], [0, 0, 1, 1, 0], "-", color="0.6", lw=0.6)
    lo = np.minimum(x.min(axis=0), 0.0)
    hi = np.maximum(x.max(axis=0), 1.0)
    pad = 0.03 * float(np.max(hi - lo))
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x (RVE units)")
    ax.set_ylabel("y (RVE units)")
    if title is None and net is not None:
        title = net.summary()
    if title:
        ax.set_title(title, fontsize=8)
    if path is not None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=dpi, bbox_inches="tight")
        log.debug("wrote %s", path)
    return ax

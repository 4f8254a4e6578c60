"""The only module that knows dolfinx-0.5.2-specific calls.

Everything version-dependent in the macro package goes through here, so a move to dolfinx 0.9
(Debian 13) is a change in this file only. The 0.9 spelling of each call is noted beside it
(from ``shared/notes/dolfinx-0.5.2.md`` §8).
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import ufl
from dolfinx import fem, mesh as dmesh
from dolfinx.fem import petsc as fpetsc
from dolfinx.io import XDMFFile
from petsc4py import PETSc

from ..errors import InputError

log = logging.getLogger(__name__)

__all__ = ["quadrature_element", "quadrature_space", "vector_space", "dg0_space", "form",
           "expression", "eval_expression", "petsc_vec", "set_bc", "fix_coordinate_element",
           "read_gmsh", "XDMFFile", "create_rectangle", "make_quadrature", "apply_lifting", "quiet_jit_logging", "PETSc", "fpetsc"]


def quadrature_element(cell, degree: int, dim: int):
    """A ufl quadrature element with ``dim`` components (dim = 1: scalar).

    0.9: ``basix.ufl.quadrature_element(cell_name, value_shape=(dim,), scheme="default",
    degree=degree)``. Rank > 2 tensor quadrature elements fail in 0.5.2 (notes §1), hence the
    flat vectors.
    """
    if dim == 1:
        return ufl.FiniteElement("Quadrature", cell, degree, quad_scheme="default")
    return ufl.VectorElement("Quadrature", cell, degree, dim=dim, quad_scheme="default")


def quadrature_space(msh, degree: int, dim: int):
    """Quadrature function space of value size ``dim``. Collective (JIT)."""
    return fem.FunctionSpace(msh, quadrature_element(msh.ufl_cell(), degree, dim))


def vector_space(msh, degree: int = 1):
    """Continuous Lagrange vector space (the displacement space). Collective.

    0.9: ``fem.functionspace(msh, ("Lagrange", degree, (2,)))``.
    """
    return fem.VectorFunctionSpace(msh, ("Lagrange", degree))


def dg0_space(msh, shape: tuple = ()):
    """Cell-wise constant space of value ``shape`` ((): scalar, (d,): vector, (2, 2): tensor).
    Collective.

    0.9: ``fem.functionspace(msh, ("DG", 0, shape))``.
    """
    shape = tuple(shape)
    if shape in ((), (1,)):
        return fem.FunctionSpace(msh, ("DG", 0))
    if len(shape) == 1:
        return fem.VectorFunctionSpace(msh, ("DG", 0), dim=shape[0])
    if shape == (2, 2):
        return fem.TensorFunctionSpace(msh, ("DG", 0), shape=shape)
    return fem.VectorFunctionSpace(msh, ("DG", 0), dim=int(np.prod(shape)))


def cell_dofs(V) -> np.ndarray:
    """The flat cell-to-dof (block) map of ``V``: (num cells * dofs per cell,).

    0.9: ``V.dofmap.list`` is already a 2-D array (``.reshape(-1)``).
    """
    return V.dofmap.list.array


def max_cells_per_dof(V, comm) -> int:
    """The largest number of cells that share one owned dof of ``V`` (over all ranks; ghost
    cells count, so a dof on a partition border sees all its cells). Collective.

    0.9: ``V.dofmap.list`` is a 2-D array and ``index_map.size_local`` is unchanged.
    """
    from mpi4py import MPI
    dofs = V.dofmap.list.array
    n_own = V.dofmap.index_map.size_local
    counts = np.bincount(dofs, minlength=n_own)[:n_own]
    return int(comm.allreduce(int(counts.max(initial=0)), op=MPI.MAX))


def residual_support_factor(V, nq: int, comm) -> float:
    """n_v · m of the residual bound (docs/theory.md §11): dofs per cell of ``V`` (block) times
    the most Gauss points in one dof's support (``nq`` per cell). Collective."""
    n_v = V.dofmap.dof_layout.num_dofs
    return float(n_v * nq * max_cells_per_dof(V, comm))


def form(expr):
    """Compile a UFL form (default JIT options). Collective (rank 0 compiles, the others wait).

    0.9: ``fem.form(expr)`` (options there: ``jit_options=...``).
    """
    return fem.form(expr)


def expression(expr, points: np.ndarray):
    """A compiled expression evaluated at reference ``points`` (default JIT options).
    Collective (JIT).

    0.9: ``fem.Expression(expr, X)`` (options there: ``jit_options=...``).
    """
    return fem.Expression(expr, points)


def eval_expression(expr, msh, cells: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Evaluate a compiled expression on ``cells``: (len(cells), nq * value_size). Not collective.

    0.9: ``expr.eval(msh, cells, values)``.
    """
    cells = np.ascontiguousarray(cells, dtype=np.int32)
    if out is None:
        return expr.eval(cells)
    expr.eval(cells, out)
    return out


def petsc_vec(u) -> PETSc.Vec:
    """The PETSc vector wrapping a Function's dofs. 0.9: ``u.x.petsc_vec``."""
    return u.vector


def set_bc(b, bcs, x0=None, scale: float = 1.0) -> None:
    """``b[bc dofs] = scale (g - x0)``. 0.9: keyword ``alpha=`` instead of ``scale=``."""
    fpetsc.set_bc(b, bcs, x0, scale)


def make_quadrature(msh, degree: int):
    """Reference points (nq, 2) and weights (nq,) of the default rule FFCx uses on this cell.

    0.9: ``basix.make_quadrature(cell, degree)`` keeps this order of arguments but takes the
    cell type as ``basix.CellType`` (unchanged) and returns the same (points, weights).
    """
    import basix
    name = msh.topology.cell_name()
    X, W = basix.make_quadrature(getattr(basix.CellType, name), degree)
    return np.asarray(X, dtype=float), np.asarray(W, dtype=float)


def apply_lifting(b, forms, bcs, x0, scale: float = 1.0) -> None:
    """``b -= scale A_j (g_j - x0_j)`` (the Dirichlet lifting). 0.9: ``alpha=`` for ``scale=``."""
    fpetsc.apply_lifting(b, forms, bcs=bcs, x0=x0, scale=scale)


def create_rectangle(comm, corners, divisions):
    """A quadrilateral rectangle mesh. Collective."""
    return dmesh.create_rectangle(comm, [np.asarray(corners[0], float), np.asarray(corners[1], float)],
                                  list(divisions), cell_type=dmesh.CellType.quadrilateral)


def fix_coordinate_element(msh) -> None:
    """Give the mesh an ``equispaced`` coordinate element (FFCx 0.5 JIT-cache fix, notes §7).

    FFCx 0.5 swaps the coordinate element for an equispaced copy in place on the first real
    compile, which changes every later form signature and causes cache misses on every run.
    Doing the swap up front makes the signatures stable. Not needed in 0.9.
    """
    dom = msh.ufl_domain()
    el = dom.ufl_coordinate_element()
    if el.sub_elements()[0].variant() is None:
        dom._ufl_coordinate_element = ufl.VectorElement(ufl.FiniteElement(
            el.family(), el.cell(), el.degree(), el.quadrature_scheme(), variant="equispaced"))


class _DropRootInfo(logging.Filter):
    """Drop sub-WARNING records of the root logger (setuptools' ``running build_ext`` lines)."""

    def filter(self, record):
        return record.name != "root" or record.levelno >= logging.WARNING


def quiet_jit_logging() -> None:
    """Silence the ``INFO:root:running build_ext`` noise of each JIT compile (notes §7).

    FFCx calls ``logging.basicConfig()`` and setuptools logs through the root logger; this adds
    a filter to every root handler that drops the root logger's own sub-WARNING records.
    """
    for h in logging.getLogger().handlers:
        if not any(isinstance(f, _DropRootInfo) for f in h.filters):
            h.addFilter(_DropRootInfo())


#: gmsh element types this reader accepts: 3 = 4-node quadrangle (cells), 1 = 2-node line
#: (boundary curves), 15 = 1-node point (physical points are ignored)
_GMSH_QUAD, _GMSH_LINE, _GMSH_POINT = 3, 1, 15
#: the first bytes of a file gmsh reads as mesh data (MSH 2 and 4). gmsh's ``merge`` chooses
#: the reader from these bytes, not from the name: a ``.msh`` file that does not start so is
#: run through the ``.geo`` script interpreter (shell commands included, ``SystemCall``)
MSH_HEADER = b"$MeshFormat"


#: read in a child process first: gmsh's MSH reader is not hardened against malformed files
#: (an element count smaller than the elements listed ends in "double free or corruption"
#: and an abort, measured with gmsh 4.8.4); a crash there is a clear error here
_MSH_PROBE = """
import sys, gmsh
gmsh.initialize(readConfigFiles=False)
gmsh.option.setNumber("General.Terminal", 0)
try:
    gmsh.merge(sys.argv[1])
    gmsh.model.mesh.getNodes()
    for dim, tag in gmsh.model.getPhysicalGroups():
        for ent in gmsh.model.getEntitiesForPhysicalGroup(dim, tag):
            gmsh.model.mesh.getElements(dim, ent)
except Exception as exc:
    print(exc, file=sys.stderr)
    sys.exit(3)
gmsh.finalize()
"""
#: seconds the probe may take (the packaged 3 x 5 mesh: 0.5 s CPU, most of it gmsh's import)
MSH_PROBE_TIMEOUT = 120


def _probe_msh(copy: Path, path: Path) -> None:
    """Read ``copy`` with gmsh in a child process; InputError if it crashes or fails."""
    import os
    import signal
    import subprocess
    import sys
    # a plain child: not an MPI process (no launcher variables), no user start-up files
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("OMPI_", "PMIX_", "PMI_", "HYDRA_", "MPI_"))}
    try:
        res = subprocess.run([sys.executable, "-I", "-c", _MSH_PROBE, str(copy)], env=env,
                             capture_output=True, text=True, timeout=MSH_PROBE_TIMEOUT)
    except subprocess.TimeoutExpired:
        raise InputError(f"scene.mesh.file: {str(path)!r}: gmsh did not finish reading it in "
                         f"{MSH_PROBE_TIMEOUT} s") from None
    if res.returncode == 0:
        return
    if res.returncode < 0:
        try:
            sig = signal.Signals(-res.returncode).name
        except ValueError:
            sig = str(-res.returncode)
        last = res.stderr.strip().splitlines()[-1] if res.stderr.strip() else ""
        raise InputError(f"scene.mesh.file: {str(path)!r} is malformed: gmsh's reader crashed "
                         f"on it ({sig}{': ' + last if last else ''})")
    msg = res.stderr.strip().splitlines()[-1] if res.stderr.strip() else f"exit {res.returncode}"
    raise InputError(f"scene.mesh.file: {str(path)!r}: gmsh could not read it ({msg})")


def _merge_msh_as_data(gmsh, path: Path) -> None:
    """Merge an MSH file into the current gmsh model as data only (rank-local).

    gmsh's ``merge`` also reads a sibling ``<file>.opt`` (an options *script*, which may run
    shell commands) and sends any file whose first line is not an MSH header to the script
    interpreter. So the bytes are checked for the MSH header and merged from a private copy in
    a fresh temporary folder (no sibling there), which is removed afterwards. The copy is read
    in a child process first (:data:`_MSH_PROBE`): a file that crashes gmsh's reader is an
    :class:`~fe2_dolfinx.errors.InputError`, not an abort of the run.
    """
    import shutil
    import tempfile
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(f"scene.mesh.file: cannot read {str(path)!r} ({exc.strerror or exc})") from None
    if not data.startswith(MSH_HEADER):
        head = data[:40].decode("utf-8", "replace").splitlines()[:1]
        raise InputError(f"scene.mesh.file: {str(path)!r} is not a gmsh MSH file: expected it to "
                         f"begin with {MSH_HEADER.decode()!r}, got {head[0] if head else ''!r} "
                         f"(a gmsh script must be named .geo and needs --allow-geo)")
    tmp = tempfile.mkdtemp(prefix="fe2-msh-")
    try:
        copy = Path(tmp) / "mesh.msh"
        copy.write_bytes(data)
        _probe_msh(copy, path)
        try:
            gmsh.merge(str(copy))
        except Exception as exc:                # noqa: BLE001 -- gmsh raises plain Exception
            raise InputError(f"scene.mesh.file: {str(path)!r}: gmsh could not read it "
                             f"({exc})") from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _check_gmsh_model(gmsh, gmshio, path: Path) -> dict:
    """Check that ``model_to_mesh`` can build a 2-D quadrilateral mesh from the current model
    without failing on this rank alone; returns the physical names ``{name: (dim, tag)}``.

    ``model_to_mesh`` extracts the cells on the reading rank and only then broadcasts: a model
    it cannot convert (no physical surface, mixed cell types, a broken node numbering) raises
    there while the other ranks wait in the broadcast. Everything it relies on is checked
    here first, on the reading rank, inside :func:`~fe2_dolfinx.macro.collective.together`.
    Also refused: cells in two physical surfaces (counted twice), degenerate cells, a
    non-planar mesh, physical curves that are not cell edges.
    """
    where = f"scene.mesh.file {str(path)!r}"
    try:
        x = gmshio.extract_geometry(gmsh.model)
        topo = gmshio.extract_topology_and_markers(gmsh.model)
    except Exception as exc:                   # noqa: BLE001 -- assertions, gmsh errors
        raise InputError(f"{where}: not a mesh dolfinx can read ({type(exc).__name__}: "
                         f"{str(exc) or 'inconsistent node or element numbering'})") from None
    groups = gmsh.model.getPhysicalGroups()
    if not any(d == 2 for d, _ in groups):
        raise InputError(f"{where}: no physical surface; expected the cells in at least one "
                         f"'Physical Surface' (dolfinx reads only the elements of physical "
                         f"groups), got physical groups {sorted(groups)}")
    kinds = {}
    for etype in topo:
        name, dim = gmsh.model.mesh.getElementProperties(etype)[:2]
        kinds[int(etype)] = (str(name), int(dim))
    other = {k: v for k, v in kinds.items() if k not in (_GMSH_QUAD, _GMSH_LINE, _GMSH_POINT)}
    if other or _GMSH_QUAD not in kinds:
        raise InputError(f"{where}: expected first-order quadrilaterals ('Quadrangle 4') in the "
                         f"physical surfaces and 2-node lines in the physical curves (recombine "
                         f"in gmsh: Mesh.RecombineAll = 1), got "
                         f"{sorted(v[0] for v in kinds.values())}")
    cells = np.asarray(topo[_GMSH_QUAD]["topology"], dtype=np.int64)
    n_x = len(x)
    if cells.size == 0 or cells.min() < 0 or cells.max() >= n_x:
        raise InputError(f"{where}: the cells refer to nodes that do not exist ({n_x} nodes)")
    if len(np.unique(np.sort(cells, axis=1), axis=0)) != len(cells):
        raise InputError(f"{where}: some cells belong to more than one physical surface; "
                         f"expected each cell in exactly one (it would be counted twice)")
    lo, hi = x.min(axis=0), x.max(axis=0)
    scale = float(np.max(hi[:2] - lo[:2]))
    if not (np.all(np.isfinite(x)) and scale > 0):
        raise InputError(f"{where}: expected finite node coordinates spanning an area")
    if np.max(np.abs(x[:, 2])) > 1e-12 * scale:
        raise InputError(f"{where}: expected a planar mesh in z = 0, got z up to "
                         f"{float(np.max(np.abs(x[:, 2]))):.3g}")
    p = x[cells][:, :, :2]                               # (n, 4, 2), gmsh order is cyclic
    area = 0.5 * np.abs(np.sum(p[:, :, 0] * np.roll(p[:, :, 1], -1, axis=1)
                               - np.roll(p[:, :, 0], -1, axis=1) * p[:, :, 1], axis=1))
    # degenerate cells: area below 1e-10 of the squared size (round-off is ~1e-16 of it)
    if np.any(area <= 1e-10 * scale ** 2):
        k = int(np.argmin(area))
        raise InputError(f"{where}: cell {k} is degenerate (area {float(area[k]):.3g})")
    if _GMSH_LINE in topo:
        lines = np.sort(np.asarray(topo[_GMSH_LINE]["topology"], dtype=np.int64), axis=1)
        edges = np.sort(np.stack([cells, np.roll(cells, -1, axis=1)], axis=2).reshape(-1, 2),
                        axis=1)
        key = lambda a: a[:, 0] * n_x + a[:, 1]          # noqa: E731
        missing = ~np.isin(key(lines), key(edges))
        if lines.size and (lines.min() < 0 or lines.max() >= n_x or np.any(missing)):
            raise InputError(f"{where}: {int(np.count_nonzero(missing))} lines of the physical "
                             f"curves are not edges of the cells")
    names = {}
    for dim, tag in groups:
        nm = gmsh.model.getPhysicalName(dim, tag)
        if nm:
            names[nm] = (int(dim), int(tag))
    return names


def read_gmsh(path: str, comm, rank: int = 0, gdim: int = 2, *, allow_script: bool = False):
    """Read a gmsh ``.msh`` file as data (or mesh a trusted ``.geo`` script) on ``rank`` and
    distribute it. Collective.

    Debian's ``gmshio.read_from_msh`` is broken (notes §6), so this merges the file into a gmsh
    model and calls ``model_to_mesh``. A ``.msh`` is read as data only (see
    :func:`_merge_msh_as_data`: gmsh itself would run a file with a wrong header, or a sibling
    ``.opt`` file, as a script). A ``.geo`` file is a gmsh *script* (it can run shell commands):
    it is meshed in 2-D only with ``allow_script=True`` (``fe2 run --allow-geo``, or a packaged
    mesh; ``docs/security.md``). The user's gmsh configuration files are not read.

    Every failure of the reading rank (unreadable or malformed file, no physical surface,
    cells other than first-order quadrilaterals, ...) is raised on every rank as the same
    :class:`~fe2_dolfinx.errors.InputError` (no rank is left waiting in a broadcast).

    Returns:
        (mesh, cell_tags, facet_tags, names) where ``names`` maps physical-group names to
        ``(dim, tag)`` (identical on all ranks).
    """
    import gmsh
    from dolfinx.io import gmshio          # explicit import needed in 0.5.2

    from .collective import together
    path = Path(path)
    if path.suffix not in (".msh", ".geo"):
        raise InputError(f"scene.mesh.file: expected a gmsh .msh file (or a .geo script), got "
                         f"{str(path)!r}")
    if path.suffix == ".geo" and not allow_script:
        raise InputError(f"scene.mesh.file: {str(path)!r} is a gmsh script, which can run any "
                         f"command; expected a .msh file, or --allow-geo to run the script")
    # gmsh 4.8 has no isInitialized(); finalize() below pairs with it. No ~/.gmshrc: a run
    # must not depend on (or run) the user's gmsh start-up scripts.
    gmsh.initialize(readConfigFiles=False)
    gmsh.option.setNumber("General.Terminal", 0)
    names = {}
    try:
        with together(comm, f"reading the mesh {str(path)!r}"):
            if comm.rank == rank:
                gmsh.model.add("fe2_mesh")
                if path.suffix == ".geo":
                    try:
                        gmsh.open(str(path))
                        gmsh.model.mesh.generate(2)
                    except Exception as exc:        # noqa: BLE001 -- gmsh raises Exception
                        raise InputError(f"scene.mesh.file: {str(path)!r}: gmsh could not mesh "
                                         f"it ({exc})") from None
                else:
                    _merge_msh_as_data(gmsh, path)
                names = _check_gmsh_model(gmsh, gmshio, path)
        names = comm.bcast(names, root=rank)
        msh, ct, ft = gmshio.model_to_mesh(gmsh.model, comm, rank, gdim=gdim)
    finally:
        gmsh.finalize()
    return msh, ct, ft, names

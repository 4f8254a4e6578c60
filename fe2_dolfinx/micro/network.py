"""The micromesh: a fibril network in the unit-square RVE, its validation and its file format.

File format (``.npz``, read by :func:`load_network`, written by :func:`save_network`):

=============  ==============  ==========================================================
key            shape / dtype   meaning
=============  ==============  ==========================================================
``nodes``      (n, 2) float64  reference node coordinates in [0, 1]^2 (RVE units)
``segments``   (m, 2) int64    node pairs; each segment is a straight fibril piece
``boundary``   (k,) int64      ids of nodes on the square's edge (a coordinate 0 or 1)
``fibril``     (m,) int64      optional: fibril id of each segment (-1: unknown)
``meta``       0-d str         optional: JSON object (generator parameters, seed, ...)
``source``,    0-d str         optional provenance strings (as in shared/data/networks)
``license``,
``notes``
=============  ==============  ==========================================================

Pure numpy; never imports dolfinx, petsc4py or mpi4py.
"""
from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import NetworkFormatError

log = logging.getLogger(__name__)

__all__ = ["Network", "SampleNetwork", "load_network", "save_network", "BOUNDARY_TOL"]

#: distance from the edge (RVE units) within which a listed boundary node must lie
BOUNDARY_TOL = 1e-9


@dataclass(frozen=True, eq=False)
class Network:
    """A fibril network in the unit square (reference configuration).

    Attributes:
        nodes: (n, 2) float64 reference coordinates.
        segments: (m, 2) int64 node pairs.
        boundary: (k,) int64 sorted ids of boundary nodes (their positions are prescribed).
        fibril: (m,) int64 fibril id per segment, -1 where unknown.
        meta: free-form JSON-serialisable metadata (generator parameters, seed, provenance).
    """

    nodes: np.ndarray
    segments: np.ndarray
    boundary: np.ndarray
    fibril: np.ndarray | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        nodes = np.ascontiguousarray(self.nodes, dtype=np.float64)
        segs = np.ascontiguousarray(self.segments, dtype=np.int64)
        bnd = np.unique(np.asarray(self.boundary, dtype=np.int64))
        fib = (np.full(len(segs), -1, dtype=np.int64) if self.fibril is None
               else np.ascontiguousarray(self.fibril, dtype=np.int64))
        for name, arr in (("nodes", nodes), ("segments", segs), ("boundary", bnd), ("fibril", fib)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "meta", dict(self.meta))
        self.validate()

    # ------------------------------------------------------------------ checks
    def validate(self) -> None:
        """Raise :class:`NetworkFormatError` naming the first problem found."""
        n = self.nodes.shape[0] if self.nodes.ndim == 2 else -1
        if self.nodes.ndim != 2 or self.nodes.shape[1] != 2:
            raise NetworkFormatError(f"nodes: expected shape (n, 2), got {self.nodes.shape}")
        if not np.all(np.isfinite(self.nodes)):
            raise NetworkFormatError("nodes: expected finite coordinates, got NaN/inf")
        a, b = self.extent
        xlo, ylo = self.nodes.min(axis=0, initial=0.0) if n > 0 else (0.0, 0.0)
        xhi, yhi = self.nodes.max(axis=0, initial=0.0) if n > 0 else (0.0, 0.0)
        if min(xlo, ylo) < -BOUNDARY_TOL or xhi > a + BOUNDARY_TOL or yhi > b + BOUNDARY_TOL:
            lo, hi = min(xlo, ylo), max(xhi, yhi)
            where = ("[0, 1] (unit-square RVE)" if (a, b) == (1.0, 1.0)
                     else f"[0, {a}] x [0, {b}] (the sample)")
            raise NetworkFormatError(
                f"nodes: expected coordinates in {where}, got range [{lo}, {hi}]")
        if self.segments.ndim != 2 or self.segments.shape[1] != 2:
            raise NetworkFormatError(f"segments: expected shape (m, 2), got {self.segments.shape}")
        if len(self.segments) == 0:
            raise NetworkFormatError("segments: expected at least one segment, got none")
        if self.segments.min() < 0 or self.segments.max() >= n:
            raise NetworkFormatError(
                f"segments: expected node ids in [0, {n - 1}], got range "
                f"[{self.segments.min()}, {self.segments.max()}]")
        if np.any(self.segments[:, 0] == self.segments[:, 1]):
            k = int(np.flatnonzero(self.segments[:, 0] == self.segments[:, 1])[0])
            raise NetworkFormatError(f"segments[{k}]: expected two distinct nodes, got {self.segments[k]}")
        L = self.lengths0
        if np.any(L <= 0):
            k = int(np.flatnonzero(L <= 0)[0])
            raise NetworkFormatError(f"segments[{k}]: expected positive length, got {L[k]}")
        if len(self.boundary) == 0:
            raise NetworkFormatError("boundary: expected at least one boundary node, got none")
        if self.boundary.min() < 0 or self.boundary.max() >= n:
            raise NetworkFormatError(f"boundary: expected node ids in [0, {n - 1}]")
        xb = self.nodes[self.boundary]
        dist = np.min(np.stack([xb[:, 0], a - xb[:, 0], xb[:, 1], b - xb[:, 1]]), axis=0)
        if np.any(dist > 1e-6):
            k = int(np.argmax(dist))
            raise NetworkFormatError(
                f"boundary: node {self.boundary[k]} at {xb[k]} is not on the RVE edge "
                f"(distance {dist[k]:.3g}); expected a coordinate equal to 0 or "
                f"{'1' if (a, b) == (1.0, 1.0) else f'the side ({a}, {b})'}")
        if self.fibril.shape != (len(self.segments),):
            raise NetworkFormatError(
                f"fibril: expected shape ({len(self.segments)},), got {self.fibril.shape}")

    # ------------------------------------------------------------- properties
    @property
    def extent(self) -> tuple:
        """(a, b): the network fills [0, a] × [0, b]; (1, 1), the unit-square RVE."""
        return (1.0, 1.0)

    @property
    def n_nodes(self) -> int:
        return int(self.nodes.shape[0])

    @property
    def n_segments(self) -> int:
        return int(self.segments.shape[0])

    @property
    def interior(self) -> np.ndarray:
        """(n - k,) int64 ids of the free (interior) nodes, sorted."""
        mask = np.ones(self.n_nodes, dtype=bool)
        mask[self.boundary] = False
        return np.flatnonzero(mask)

    @property
    def lengths0(self) -> np.ndarray:
        """(m,) reference segment lengths (RVE units)."""
        d = self.nodes[self.segments[:, 1]] - self.nodes[self.segments[:, 0]]
        return np.hypot(d[:, 0], d[:, 1])

    @property
    def total_length(self) -> float:
        """Total reference segment length (RVE units; the fibril length per unit RVE area)."""
        return float(self.lengths0.sum())

    @property
    def degree(self) -> np.ndarray:
        """(n,) number of segments at each node."""
        return np.bincount(self.segments.ravel(), minlength=self.n_nodes)

    def boundary_normals(self) -> np.ndarray:
        """(k, 2) outward unit normal of the RVE face each boundary node lies on.

        A node within 1e-6 of two faces (a corner) gets the normalised sum of both normals.
        """
        xb = self.nodes[self.boundary]
        tol = 1e-6
        N = np.zeros_like(xb)
        N[xb[:, 0] <= tol, 0] -= 1.0
        N[xb[:, 0] >= 1 - tol, 0] += 1.0
        N[xb[:, 1] <= tol, 1] -= 1.0
        N[xb[:, 1] >= 1 - tol, 1] += 1.0
        return N / np.linalg.norm(N, axis=1, keepdims=True)

    def segment_angles(self) -> np.ndarray:
        """(m,) reference segment angles from the x axis in radians, in [0, π) (axial)."""
        d = self.nodes[self.segments[:, 1]] - self.nodes[self.segments[:, 0]]
        return np.mod(np.arctan2(d[:, 1], d[:, 0]), np.pi)

    def with_meta(self, **updates) -> "Network":
        """A copy (sharing the read-only arrays) whose meta is this meta updated with ``updates``."""
        meta = dict(self.meta)
        meta.update(updates)
        return Network(self.nodes, self.segments, self.boundary, self.fibril, meta)

    def summary(self) -> str:
        return (f"{self.n_nodes} nodes, {self.n_segments} segments, {len(self.boundary)} boundary "
                f"nodes, total length {self.total_length:.4g}")


@dataclass(frozen=True, eq=False)
class SampleNetwork(Network):
    """A fibril network filling a rectangular sample ``[0, a] × [0, b]`` (the whole-network
    reference, :mod:`~fe2_dolfinx.micro.dns`), in the RVE length unit (one averaging length).

    As :class:`Network`, but the box is ``size`` instead of the unit square, and ``boundary``
    holds the prescribed (gripped) nodes only, each on an edge of the box.

    Attributes:
        size: (a, b), the sample's sides in averaging lengths.
    """

    size: tuple = (1.0, 1.0)

    def __post_init__(self):
        a, b = (float(v) for v in self.size)
        if not (math.isfinite(a) and math.isfinite(b) and a > 0 and b > 0):
            raise NetworkFormatError(f"size: expected two positive lengths, got {self.size!r}")
        object.__setattr__(self, "size", (a, b))
        super().__post_init__()

    @property
    def extent(self) -> tuple:
        return self.size

    def with_meta(self, **updates) -> "SampleNetwork":
        meta = dict(self.meta)
        meta.update(updates)
        return SampleNetwork(self.nodes, self.segments, self.boundary, self.fibril, meta,
                             self.size)


def _str_entry(z, key):
    return str(z[key]) if key in z.files else None


def load_network(path) -> Network:
    """Read a network ``.npz`` (see the module docstring for the format).

    Raises:
        NetworkFormatError: unreadable file, missing key, or malformed arrays (the message
            names the file and the offending key/value).
    """
    path = Path(path)
    if path.exists() and not path.is_file():
        raise NetworkFormatError(f"{path}: expected a network file, got a folder or a special file")
    try:
        z = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise NetworkFormatError(f"{path}: no such network file") from None
    except Exception as e:  # noqa: BLE001 -- any reader failure means "not a network file"
        raise NetworkFormatError(f"{path}: expected a numpy .npz network file, could not read it ({e})") from None
    if not hasattr(z, "files"):                  # a bare .npy array, not an archive
        raise NetworkFormatError(f"{path}: expected a numpy .npz archive of arrays (nodes, "
                                 f"segments, boundary), got a single .npy array")
    try:
        return _network_from_npz(z, path)
    except NetworkFormatError:
        raise
    except ValueError as e:
        # np.load(allow_pickle=False) refuses object arrays when they are read: a network
        # file holds plain numbers and strings, never pickled Python objects (which would run
        # code when unpickled)
        if "allow_pickle" in str(e) or "Object arrays" in str(e):
            raise NetworkFormatError(f"{path}: holds pickled Python objects (an object array); "
                                     f"expected plain numeric arrays and strings: network files "
                                     f"are never unpickled (docs/security.md)") from None
        raise NetworkFormatError(f"{path}: damaged or malformed network file ({e})") from None
    except Exception as e:  # noqa: BLE001 -- zip/CRC/zlib errors of a damaged archive
        raise NetworkFormatError(f"{path}: damaged network file ({type(e).__name__}: {e})") from None


def _network_from_npz(z, path: Path) -> Network:
    """The Network of an open archive (closed on return)."""
    with z:
        missing = [k for k in ("nodes", "segments", "boundary") if k not in z.files]
        if missing:
            raise NetworkFormatError(f"{path}: missing key(s) {missing}; expected nodes, segments, boundary")
        meta = {}
        if "meta" in z.files:
            try:
                meta = json.loads(str(z["meta"]))
            except json.JSONDecodeError as e:
                raise NetworkFormatError(f"{path}: key 'meta' is not valid JSON ({e})") from None
            if not isinstance(meta, dict):
                raise NetworkFormatError(f"{path}: key 'meta': expected a JSON object, got "
                                         f"{type(meta).__name__}")
        for key in ("source", "license", "notes"):
            s = _str_entry(z, key)
            if s is not None:
                meta.setdefault(key, s)
        meta.setdefault("file", str(path))
        try:
            return Network(z["nodes"], z["segments"], z["boundary"],
                           z["fibril"] if "fibril" in z.files else None, meta)
        except NetworkFormatError as e:
            raise NetworkFormatError(f"{path}: {e}") from None


def save_network(net: Network, path) -> Path:
    """Write ``net`` in the ``.npz`` format of this module; returns the path written."""
    path = Path(path)
    if path.suffix != ".npz":
        path = path.with_suffix(".npz")
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, nodes=net.nodes, segments=net.segments, boundary=net.boundary,
             fibril=net.fibril, meta=np.array(json.dumps(net.meta, default=str)))
    return path

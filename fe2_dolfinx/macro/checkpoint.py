"""Checkpoints of a running load path, and resuming a run from one.

A paper-resolution scene runs for hours; a run stopped by a time limit, an OOM kill or a
power cut should go on from its last converged step, not start again. After every accepted
step (or every ``every``-th), :class:`Checkpointer` writes one file, ``checkpoint.npz`` in the
run folder, holding everything the load path needs to continue exactly as if it had not
stopped:

* the macro displacement at the last three converged loads (the extrapolation predictor uses
  two, the quadratic one three) with the coordinates of their dofs;
* every region's committed micro state and solve records, as the coupler gives them
  (:meth:`~fe2_dolfinx.macro.coupling.Coupler.state_dict`: the
  :class:`~fe2_dolfinx.micro.protocol.ArrayState` arrays of any model, and the records of
  :mod:`~fe2_dolfinx.macro.reuse`, so reuse and balancing go on as they would have) with the
  Gauss point coordinates;
* the load parameter, the next increment, the cut-back count and the step records written so
  far (``run.json``'s ``steps``), and the scene record the caller gives (the scene layer uses
  it to refuse resuming a different scene: :mod:`fe2_dolfinx.scenes.resume`).

Values are stored by coordinates, not by rank-local numbering, so a run can resume on another
number of ranks (matching is to 1e-9 of the mesh size). The file is written to a temporary
name and renamed, so a kill during the write leaves the previous checkpoint intact. Size:
about (micro state per point) × (Gauss points), e.g. 31 MB for scene 2 at full resolution.

A checkpoint is data: it is read with ``allow_pickle=False`` (never unpickled), every member's
CRC is checked before use, and its metadata are type- and range-checked (a damaged, truncated
or hand-edited file gives an :class:`~fe2_dolfinx.errors.InputError`, not a zip error or a run
that "completes" at once from ``lam = NaN``). It also stores :func:`mesh_signature`, a hash of
the mesh (geometry and cells, independent of the rank count): a mesh file edited under the
same name is refused at once, on every rank. Every verdict of :func:`load_checkpoint` is
collective: a point of one rank's part without a counterpart makes every rank raise the same
error (before, only the rank owning it raised and the others waited).

Collective: :class:`Checkpointer` (as an ``on_step`` hook), :func:`mesh_signature` and
:func:`load_checkpoint`.
"""
from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import zipfile
import zlib
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from ..errors import InputError
from .collective import together

log = logging.getLogger(__name__)

__all__ = ["Checkpointer", "load_checkpoint", "checkpoint_path", "read_meta", "mesh_signature",
           "CHECKPOINT_FORMAT", "CHECKPOINT_NAME"]

CHECKPOINT_FORMAT = "fe2-checkpoint-1"
CHECKPOINT_NAME = "checkpoint.npz"
#: coordinate matching tolerance, relative to the mesh's bounding-box size
MATCH_TOL = 1e-9


def mesh_signature(msh) -> str:
    """SHA-256 (hex) of the mesh: every cell as its vertices' coordinates. Collective.

    Independent of the rank count and of the numbering: each owned cell's nodes are taken
    with their coordinates (rounded to 1e-12 of the bounding box, far below the 1e-9 matching
    tolerance and far above the bits that communication keeps exactly), sorted within the cell,
    the cells sorted, on rank 0; the digest is broadcast.
    """
    from .build import bounding_box
    comm = msh.comm
    lo, hi = bounding_box(msh)
    scale = float(np.max(hi - lo)) or 1.0
    n_own = msh.topology.index_map(msh.topology.dim).size_local
    X = msh.geometry.x[:, :2]
    gdm = msh.geometry.dofmap.array.reshape(msh.geometry.dofmap.num_nodes, -1)[:n_own]
    q = np.rint((X[gdm] - lo) / scale * 1e12).astype(np.int64)          # (n, nv, 2)
    n, nv = gdm.shape
    order = np.lexsort((q[:, :, 1].ravel(), q[:, :, 0].ravel(), np.repeat(np.arange(n), nv)))
    rows = q.reshape(-1, 2)[order].reshape(n, 2 * nv)
    parts = comm.gather(rows, root=0)
    digest = None
    if comm.rank == 0:
        allrows = np.concatenate(parts, axis=0)
        allrows = allrows[np.lexsort(allrows.T[::-1])]
        h = hashlib.sha256(np.array(allrows.shape, dtype=np.int64).tobytes())
        h.update(np.ascontiguousarray(allrows).tobytes())
        digest = h.hexdigest()
    return comm.bcast(digest, root=0)


def _owned_dofs(u):
    """Coordinates (n_owned_nodes, 2) and values (n_owned_nodes, bs) of u's owned dofs."""
    V = u.function_space
    imap = V.dofmap.index_map
    bs = V.dofmap.index_map_bs
    n = imap.size_local
    X = V.tabulate_dof_coordinates()[:n, :2]
    return X, u.x.array[: n * bs].reshape(n, bs)


def _gather(comm, a):
    """The ranks' point-major parts of ``a`` on rank 0 (None elsewhere); see :func:`_join`."""
    return comm.gather(np.ascontiguousarray(a), root=0)


def _join(parts):
    """Concatenate gathered parts. A rank without points of a region holds that region's
    initial state, whose trailing shape may differ (e.g. the 4-column sensitivities before the
    first H drive): its empty part is dropped."""
    full = [p for p in parts if len(p)]
    return np.concatenate(full or parts[:1], axis=0)


class Checkpointer:
    """``on_step`` hook writing ``checkpoint.npz`` into ``outdir`` after accepted steps.

    Args:
        S: the wired run (:class:`~fe2_dolfinx.macro.build.FE2Setup`).
        outdir: the run folder.
        scene: the scene input (JSON-serialisable) stored for the consistency check.
        steps: a callable returning the step records written so far (list of dicts), e.g.
            the run writer's ``record["steps"]``.
        every: write after every ``every``-th accepted step (and always after the last one a
            caller asks for with :meth:`write`).

    Collective.
    """

    def __init__(self, S, outdir, scene: dict | None, steps, every: int = 1):
        self.S, self.comm = S, S.msh.comm
        self.path = Path(outdir) / CHECKPOINT_NAME
        self.scene = scene or {}
        self.steps = steps
        self.every = max(1, int(every))
        self.mesh_sha256 = mesh_signature(S.msh)

    def __call__(self, solver, rec) -> None:
        if rec.step % self.every == 0:
            self.write(solver)

    def write(self, solver) -> None:
        """Write the checkpoint of the solver's last converged state. Collective."""
        S, comm = self.S, self.comm
        X, u = _owned_dofs(S.u)
        hist = solver.history()
        u_older = hist["u_older"]
        n = len(X)
        bs = u.shape[1]
        def owned(a):
            return np.full((n, bs), np.nan) if a is None else a[: n * bs].reshape(n, bs)
        u_oldest = hist["u_oldest"]
        arrays = {"dof_x": _gather(comm, X), "u": _gather(comm, u),
                  "u_older": _gather(comm, owned(u_older)),
                  "u_oldest": _gather(comm, owned(u_oldest))}
        coords = S.rule.coordinates()
        parts = S.coupler.state_dict()                     # committed states, solve records
        for k, (r, part) in enumerate(zip(S.coupler.regions, parts)):
            arrays[f"r{k}.x"] = _gather(comm, coords[r.points])
            for name in comm.bcast(sorted(part["state"]), root=0):   # the same on every rank
                arrays[f"r{k}.s.{name}"] = _gather(comm, part["state"][name])
            mem = part["records"]                          # (reuse.py)
            for name in comm.bcast(sorted(mem), root=0):
                arrays[f"r{k}.m.{name}"] = _gather(comm, mem[name])
        with together(comm, f"writing the checkpoint {str(self.path)!r}"):
            if comm.rank == 0:
                arrays = {k: _join(v) for k, v in arrays.items()}
                meta = dict(format=CHECKPOINT_FORMAT, lam=solver.lam,
                            lam_older=hist["lam_older"], dlam=hist["dlam"],
                            has_older=u_older is not None, lam_oldest=hist["lam_oldest"],
                            has_oldest=u_oldest is not None, total_cutbacks=solver.total_cutbacks,
                            mpi_size=comm.size, regions=[r.name for r in S.coupler.regions],
                            steps=self.steps(), scene=self.scene,
                            mesh_sha256=self.mesh_sha256)
                arrays["meta"] = np.array(json.dumps(meta, default=_jsonable))
                tmp = self.path.with_name(self.path.name + ".tmp.npz")
                np.savez(tmp, **arrays)
                os.replace(tmp, self.path)
                log.debug("checkpoint at lam %.6g written to %s", solver.lam, self.path)


def _jsonable(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def checkpoint_path(path) -> Path:
    """The checkpoint file of ``path``: the file itself, or ``checkpoint.npz`` in a run folder."""
    path = Path(path)
    return path / CHECKPOINT_NAME if path.is_dir() else path


def read_meta(path) -> dict:
    """The checkpoint's metadata, checked (not collective; any rank may call it).

    Every member's CRC is checked first (a truncated or damaged file is refused here, not by a
    zip error in the middle of a resume), nothing is unpickled, and the load-path values are
    type- and range-checked.

    Raises:
        InputError: no such file, not a checkpoint, damaged, or values out of range.
    """
    path = checkpoint_path(path)
    if not path.is_file():
        raise InputError(f"resume: no checkpoint at {str(path)!r} (expected a run folder "
                         f"holding {CHECKPOINT_NAME}, or the file itself)")
    try:
        with zipfile.ZipFile(path) as zf:
            bad = zf.testzip()
        if bad is not None:
            raise InputError(f"resume: {str(path)!r} is damaged (member {bad!r} fails its CRC "
                             f"check); resume from an earlier copy or start again")
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
    except InputError:
        raise
    except (zipfile.BadZipFile, zlib.error, EOFError) as exc:
        with open(path, "rb") as f:
            zip_start = f.read(4) == b"PK\x03\x04"
        if not zip_start:
            raise InputError(f"resume: {str(path)!r} is not a readable checkpoint (not an .npz "
                             f"archive)") from None
        raise InputError(f"resume: {str(path)!r} is not a complete checkpoint (truncated or "
                         f"damaged: {exc}); resume from an earlier copy or start again") from None
    except ValueError as exc:
        if "allow_pickle" in str(exc) or "Object arrays" in str(exc):
            raise InputError(f"resume: {str(path)!r} holds pickled Python objects; a "
                             f"checkpoint holds plain arrays and is never unpickled") from None
        raise InputError(f"resume: {str(path)!r} is not a readable checkpoint ({exc})") from None
    except (OSError, KeyError) as exc:
        raise InputError(f"resume: {str(path)!r} is not a readable checkpoint ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != CHECKPOINT_FORMAT:
        fmt = meta.get("format") if isinstance(meta, dict) else None
        raise InputError(f"resume: {str(path)!r} has format {fmt!r}, expected "
                         f"{CHECKPOINT_FORMAT!r}")
    _check_meta(meta, path)
    return meta


def _check_meta(meta: dict, path: Path) -> None:
    """Type and range checks of the load-path metadata (a hand-edited or damaged value must not
    end a resumed run at once with status "completed")."""
    def bad(key, expected):
        raise InputError(f"resume: {str(path)!r}: checkpoint value {key} = {meta.get(key)!r}; "
                         f"expected {expected} (a damaged or hand-edited checkpoint)")

    def num(key):
        v = meta.get(key)
        return (not isinstance(v, bool) and isinstance(v, (int, float))
                and math.isfinite(v))

    if not (num("lam") and 0.0 <= meta["lam"] <= 1.0):
        bad("lam", "a load in [0, 1]")
    if not (num("lam_older") and 0.0 <= meta["lam_older"] <= meta["lam"]):
        bad("lam_older", f"a load in [0, lam = {meta['lam']}]")
    if meta.get("dlam") is not None and not (num("dlam") and 0.0 < meta["dlam"] <= 1.0):
        bad("dlam", "an increment in (0, 1] or null")
    v = meta.get("total_cutbacks")
    if isinstance(v, bool) or not isinstance(v, int) or v < 0:
        bad("total_cutbacks", "an integer >= 0")
    if not isinstance(meta.get("has_older"), bool):
        bad("has_older", "true or false")
    if not isinstance(meta.get("has_oldest", False), bool):
        bad("has_oldest", "true or false")
    if meta.get("has_oldest") and not (num("lam_oldest")
                                       and 0.0 <= meta["lam_oldest"] <= meta["lam_older"]):
        bad("lam_oldest", f"a load in [0, lam_older = {meta['lam_older']}]")
    if not (isinstance(meta.get("steps"), list) and all(isinstance(d, dict) for d in meta["steps"])):
        bad("steps", "a list of step records")
    if not (isinstance(meta.get("regions"), list) and all(isinstance(r, str) for r in meta["regions"])):
        bad("regions", "a list of region names")
    v = meta.get("mpi_size")
    if isinstance(v, bool) or not isinstance(v, int) or v < 1:
        bad("mpi_size", "an integer >= 1")
    if "mesh_sha256" in meta and not isinstance(meta["mesh_sha256"], str):
        bad("mesh_sha256", "a hex digest")


def _match(saved_x, x, scale, what):
    """Index into ``saved_x`` of every row of ``x`` (coordinates), or InputError."""
    if len(x) == 0:
        return np.zeros(0, dtype=int)
    d, j = cKDTree(saved_x).query(x)
    bad = d > MATCH_TOL * scale
    if np.any(bad):
        raise InputError(f"resume: {int(bad.sum())} {what} of this run have no counterpart in "
                         f"the checkpoint (first at {x[bad][0].tolist()}, nearest saved at "
                         f"distance {d[bad][0]:.3g}): not the same mesh")
    return j


def load_checkpoint(S, path) -> dict:
    """Restore the run ``S`` to the checkpoint's converged state. Collective.

    Sets the displacement, every region's committed (and warm-start) micro state (through
    :meth:`~fe2_dolfinx.macro.coupling.Coupler.load_state_dict`), the solver's load, predictor
    history, next increment and cut-back count. Whether the checkpoint is of the same scene is
    the scene layer's question (:func:`fe2_dolfinx.scenes.resume.check_resumed_scene`, on the
    metadata's ``scene``), asked before the run is built.

    Returns:
        The metadata (``lam``, ``steps`` — the step records written before, ...).

    Raises:
        InputError: missing or unreadable file, another mesh or regions.
    """
    from .build import bounding_box
    comm = S.msh.comm
    path = checkpoint_path(path)
    with together(comm, f"reading the checkpoint {str(path)!r}"):
        meta = read_meta(path)      # every rank reads (small); one verdict for all ranks
    names = [r.name for r in S.coupler.regions]
    if meta["regions"] != names:
        raise InputError(f"resume: checkpoint regions {meta['regions']} differ from this run's "
                         f"{names}")
    sig = mesh_signature(S.msh)                 # the same digest on every rank
    if "mesh_sha256" in meta and meta["mesh_sha256"] != sig:
        raise InputError(f"resume: the checkpoint {str(path)!r} is of another mesh (its mesh "
                         f"hash {meta['mesh_sha256'][:12]}..., this run's {sig[:12]}...): the "
                         f"mesh file changed since it was written?")
    lo, hi = bounding_box(S.msh)
    scale = float(np.max(hi - lo))
    coords = S.rule.coordinates()               # collective (JIT on first use): not inside
    with together(comm, f"restoring the checkpoint {str(path)!r}"):
        u_older, u_oldest = _restore(S, path, meta, scale, coords)
    S.coupler.invalidate()
    S.solver.restore(lam=meta["lam"], u_older=u_older, lam_older=meta["lam_older"],
                     dlam=meta["dlam"], total_cutbacks=meta["total_cutbacks"],
                     n_steps=len(meta["steps"]), u_oldest=u_oldest,
                     lam_oldest=meta.get("lam_oldest", 0.0))
    if comm.rank == 0:
        log.info("resumed from %s: lam %.6g after %d steps (written on %d ranks)", path,
                 meta["lam"], len(meta["steps"]), meta["mpi_size"])
    return meta


def _restore(S, path: Path, meta: dict, scale: float, coords: np.ndarray):
    """Set u and the regions' states from the file. Local (no collective call may happen in
    here: a rank that raises skips the rest); the caller makes the verdict collective.

    Args:
        coords: the owned Gauss points' coordinates (``S.rule.coordinates()``).

    Returns:
        (u_older, u_oldest): local arrays, each None where the checkpoint has none.
    """
    try:
        with np.load(path, allow_pickle=False) as z:
            V = S.u.function_space
            Xall = V.tabulate_dof_coordinates()[:, :2]     # owned and ghost dofs
            j = _match(z["dof_x"], Xall, scale, "displacement nodes")
            u = z["u"][j].reshape(-1)
            if u.shape != S.u.x.array.shape or not np.all(np.isfinite(u)):
                raise InputError(f"resume: {str(path)!r}: the displacement is not finite or has "
                                 f"the wrong size (a damaged or hand-edited checkpoint)")
            u_older = z["u_older"][j].reshape(-1) if meta["has_older"] else None
            u_oldest = (z["u_oldest"][j].reshape(-1) if meta.get("has_oldest")
                        and "u_oldest" in z.files else None)
            parts = []
            for k, r in enumerate(S.coupler.regions):
                jr = _match(z[f"r{k}.x"], coords[r.points], scale,
                            f"Gauss points of region {r.name!r}")
                pre, pm = f"r{k}.s.", f"r{k}.m."  # state arrays; solve records (reuse.py)
                parts.append({"state": {key[len(pre):]: z[key][jr] for key in z.files
                                        if key.startswith(pre)},
                              "records": {key[len(pm):]: z[key][jr] for key in z.files
                                          if key.startswith(pm)}})
    except InputError:
        raise
    except Exception as exc:         # noqa: BLE001 -- inconsistent arrays of a damaged file
        if isinstance(exc, ValueError) and "allow_pickle" in str(exc):
            raise InputError(f"resume: {str(path)!r} holds pickled Python objects; a "
                             f"checkpoint holds plain arrays and is never unpickled") from None
        raise InputError(f"resume: {str(path)!r} is damaged or inconsistent "
                         f"({type(exc).__name__}: {exc})") from None
    try:
        S.coupler.load_state_dict(parts)       # checks every region before it sets any
    except ValueError as exc:
        raise InputError(f"resume: {str(path)!r}: {exc}") from None
    S.u.x.array[:] = u
    return u_older, u_oldest

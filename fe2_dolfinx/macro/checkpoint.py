"""Checkpoints of a running load path, and resuming a run from one.

A paper-resolution scene runs for hours; a run stopped by a time limit, an OOM kill or a
power cut should go on from its last converged step, not start again. After every accepted
step (or every ``every``-th), :class:`Checkpointer` writes one file, ``checkpoint.npz`` in the
run folder, holding everything the load path needs to continue exactly as if it had not
stopped:

* the macro displacement at the last two converged loads (the extrapolation predictor uses
  both) with the coordinates of their dofs;
* every region's committed micro state (the generic :class:`~fe2_dolfinx.micro.protocol.
  ArrayState` arrays: node positions, drive, sensitivities) with the Gauss point coordinates;
* every region's committed micro solve records (:mod:`~fe2_dolfinx.macro.reuse`: kinematics,
  response and tangent of each point's last solve, curvature estimates, recorded costs), so
  reuse and balancing go on as they would have;
* the load parameter, the next increment, the cut-back count and the step records written so
  far (``run.json``'s ``steps``), and the scene input, to refuse resuming a different scene.

Values are stored by coordinates, not by rank-local numbering, so a run can resume on another
number of ranks (matching is to 1e-9 of the mesh size). The file is written to a temporary
name and renamed, so a kill during the write leaves the previous checkpoint intact. Size:
about (micro state per point) × (Gauss points), e.g. 31 MB for scene 2 at full resolution.

Collective: :class:`Checkpointer` (as an ``on_step`` hook) and :func:`load_checkpoint`.
"""
from __future__ import annotations

import json
import logging
import os
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from ..errors import InputError
from ..micro.protocol import ArrayState
from .collective import together

log = logging.getLogger(__name__)

__all__ = ["Checkpointer", "load_checkpoint", "checkpoint_path", "read_meta",
           "CHECKPOINT_FORMAT", "CHECKPOINT_NAME", "METHOD_PARAMS"]

#: region parameters that choose how an equilibrium is found, not which one the scene asks
#: for; a resumed run may change them (said in the log, recorded in its run.json). ``solver``:
#: the first micro solve (newton | minimize). Replayed at the paper's size (scene 2, 9 x 15,
#: 20 points of the first sweep at 27.25 %) both solvers give P equal to 5e-11.
METHOD_PARAMS = ("solver",)

CHECKPOINT_FORMAT = "fe2-checkpoint-1"
CHECKPOINT_NAME = "checkpoint.npz"
#: coordinate matching tolerance, relative to the mesh's bounding-box size
MATCH_TOL = 1e-9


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
        uo = (np.full((n, bs), np.nan) if u_older is None
              else u_older[: n * bs].reshape(n, bs))
        arrays = {"dof_x": _gather(comm, X), "u": _gather(comm, u), "u_older": _gather(comm, uo)}
        coords = S.rule.coordinates()
        for k, r in enumerate(S.coupler.regions):
            arrays[f"r{k}.x"] = _gather(comm, coords[r.points])
            names = sorted(r.committed.arrays)
            names = comm.bcast(names, root=0)
            for name in names:
                arrays[f"r{k}.s.{name}"] = _gather(comm, r.committed.arrays[name])
            mem = S.coupler.memory_arrays(k)               # solve records (reuse.py)
            for name in comm.bcast(sorted(mem), root=0):   # the same names on every rank
                arrays[f"r{k}.m.{name}"] = _gather(comm, mem[name])
        with together(comm, f"writing the checkpoint {str(self.path)!r}"):
            if comm.rank == 0:
                arrays = {k: _join(v) for k, v in arrays.items()}
                meta = dict(format=CHECKPOINT_FORMAT, lam=solver.lam,
                            lam_older=hist["lam_older"], dlam=hist["dlam"],
                            has_older=u_older is not None, total_cutbacks=solver.total_cutbacks,
                            mpi_size=comm.size, regions=[r.name for r in S.coupler.regions],
                            steps=self.steps(), scene=self.scene)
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
    """The checkpoint's metadata (not collective; any rank may call it)."""
    path = checkpoint_path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
    except FileNotFoundError:
        raise InputError(f"resume: no checkpoint at {str(path)!r} (expected a run folder "
                         f"holding {CHECKPOINT_NAME}, or the file itself)") from None
    except (OSError, ValueError, KeyError) as exc:
        raise InputError(f"resume: {str(path)!r} is not a readable checkpoint ({exc})") from None
    if meta.get("format") != CHECKPOINT_FORMAT:
        raise InputError(f"resume: {str(path)!r} has format {meta.get('format')!r}, expected "
                         f"{CHECKPOINT_FORMAT!r}")
    return meta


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


def load_checkpoint(S, path, scene: dict | None = None) -> dict:
    """Restore the run ``S`` to the checkpoint's converged state. Collective.

    Sets the displacement, every region's committed (and warm-start) micro state, the solver's
    load, predictor history, next increment and cut-back count. ``scene`` (the current scene
    record) must have the stored input apart from the ``output`` table, the load target and the
    method options :data:`METHOD_PARAMS` (a change of those is logged); models built
    differently from the same input (the code changed) are only warned about.

    Returns:
        The metadata (``lam``, ``steps`` — the step records written before, ...).

    Raises:
        InputError: missing or unreadable file, another scene, another mesh or regions.
    """
    from .build import bounding_box
    comm = S.msh.comm
    path = checkpoint_path(path)
    meta = read_meta(path)      # every rank reads (small); errors are raised on every rank
    if scene is not None:
        saved = meta.get("scene") or {}
        diff = _scene_difference({"input": saved.get("input", {})}, {"input": scene.get("input", {})})
        if diff:
            raise InputError(f"resume: the checkpoint {str(path)!r} is of another scene: {diff}")
        for what in _method_changes(saved.get("input", {}), scene.get("input", {})):
            if comm.rank == 0:
                log.warning("resume: %s (a method option: the run goes on with it)", what)
        w_old = (saved.get("input", {}) or {}).get("work", {}) or {}
        w_new = (scene.get("input", {}) or {}).get("work", {}) or {}
        if w_old != w_new and comm.rank == 0:
            log.warning("resume: work = %s here, %s in the checkpoint (how the micro work is "
                        "spent: the run goes on with it)", w_new, w_old)
        # the same input can build other models when the code changed (a new default): allowed,
        # but said (run.json's provenance records both commits)
        for k, (a, b) in enumerate(zip(saved.get("models", []), scene.get("models", []))):
            ra, rb = str(a.get("repr", "")), str(b.get("repr", ""))
            if ra != rb and comm.rank == 0:
                i = next((j for j, (x, y) in enumerate(zip(ra, rb)) if x != y), min(len(ra), len(rb)))
                log.warning("resume: region %d's micro model differs from the checkpoint's (code "
                            "changed since?): ...%s... here, ...%s... there", k,
                            rb[max(0, i - 30):i + 40], ra[max(0, i - 30):i + 40])
    names = [r.name for r in S.coupler.regions]
    if meta["regions"] != names:
        raise InputError(f"resume: checkpoint regions {meta['regions']} differ from this run's "
                         f"{names}")
    lo, hi = bounding_box(S.msh)
    scale = float(np.max(hi - lo))
    with np.load(path, allow_pickle=False) as z:
        V = S.u.function_space
        Xall = V.tabulate_dof_coordinates()[:, :2]     # owned and ghost dofs
        j = _match(z["dof_x"], Xall, scale, "displacement nodes")
        S.u.x.array[:] = z["u"][j].reshape(-1)
        u_older = z["u_older"][j].reshape(-1) if meta["has_older"] else None
        coords = S.rule.coordinates()
        for k, r in enumerate(S.coupler.regions):
            jr = _match(z[f"r{k}.x"], coords[r.points], scale, f"Gauss points of region {r.name!r}")
            pre = f"r{k}.s."
            arr = {key[len(pre):]: z[key][jr] for key in z.files if key.startswith(pre)}
            have = set(r.committed.arrays)
            if set(arr) != have:
                raise InputError(f"resume: region {r.name!r}: checkpoint state arrays "
                                 f"{sorted(arr)} differ from the model's {sorted(have)}")
            # per point, the first axis is the micromesh's size (nodes, pairs): another
            # network shows there; later axes may grow with the drive (e.g. H columns)
            for key, a in arr.items():
                want = r.committed.arrays[key]
                if a.ndim != want.ndim or a.shape[1:2] != want.shape[1:2]:
                    raise InputError(f"resume: region {r.name!r}: state array {key!r} has shape "
                                     f"{a.shape[1:]} per point, the model's {want.shape[1:]}")
            st = ArrayState(len(r.points), arr)
            r.committed = st
            r.start = st
            pre = f"r{k}.m."
            mem = {key[len(pre):]: z[key][jr] for key in z.files if key.startswith(pre)}
            if mem:               # checkpoints written before the records existed hold none
                try:
                    S.coupler.load_memory(k, mem)
                except ValueError as exc:
                    raise InputError(f"resume: region {r.name!r}: {exc}") from None
    S.coupler.invalidate()
    S.solver.restore(lam=meta["lam"], u_older=u_older, lam_older=meta["lam_older"],
                     dlam=meta["dlam"], total_cutbacks=meta["total_cutbacks"],
                     n_steps=len(meta["steps"]))
    if comm.rank == 0:
        log.info("resumed from %s: lam %.6g after %d steps (written on %d ranks)", path,
                 meta["lam"], len(meta["steps"]), meta["mpi_size"])
    return meta


def _method_changes(saved: dict, now: dict) -> list[str]:
    """'regions[k].params.NAME = new here, old in the checkpoint' for every changed
    :data:`METHOD_PARAMS` entry (an absent entry reads as the model's default, shown None)."""
    out = []
    for k, (a, b) in enumerate(zip(saved.get("regions", []), now.get("regions", []))):
        pa, pb = a.get("params", {}) or {}, b.get("params", {}) or {}
        for name in METHOD_PARAMS:
            if pa.get(name) != pb.get(name):
                out.append(f"regions[{k}].params.{name} = {pb.get(name)!r} here, "
                           f"{pa.get(name)!r} in the checkpoint")
    return out


def _scene_difference(saved: dict, now: dict) -> str:
    """'' if the scene inputs agree apart from output, work, load target and stops and
    :data:`METHOD_PARAMS`,
    else the first key."""
    def strip(d):
        d = json.loads(json.dumps(d, default=_jsonable))
        d.get("input", {}).pop("output", None)
        d.get("input", {}).pop("work", None)    # how the micro work is spent, not the physics
        for name in ("target", "stops"):    # where the path ends or lands, not how it steps
            d.get("input", {}).get("load", {}).pop(name, None)
        for r in d.get("input", {}).get("regions", []) or []:
            for name in METHOD_PARAMS:
                (r.get("params") or {}).pop(name, None)
        return d

    a, b = strip(saved), strip(now)

    def first(x, y, where):
        if isinstance(x, dict) and isinstance(y, dict):
            for k in sorted(set(x) | set(y)):
                if k not in x or k not in y:
                    return f"{where}{k} present in only one"
                r = first(x[k], y[k], f"{where}{k}.")
                if r:
                    return r
            return ""
        if isinstance(x, list) and isinstance(y, list) and len(x) == len(y):
            for i, (xi, yi) in enumerate(zip(x, y)):
                r = first(xi, yi, f"{where.rstrip('.')}[{i}].")
                if r:
                    return r
            return ""
        return "" if x == y else f"{where.rstrip('.')} = {y!r} here, {x!r} in the checkpoint"

    return first(a, b, "")

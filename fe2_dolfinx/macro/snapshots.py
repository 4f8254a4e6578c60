"""Micro snapshots during a run: deformed micromeshes per element, and a probe element's extras.

A small, separate output feature for the scene figures (the paper's Fig. 5 and Figs. 7-9, and
the birefringence curves of the central element). It is an ``on_step`` hook of
:class:`~fe2_dolfinx.macro.solver.MacroSolver` (``f(solver, record)``) and reads only what the
coupler already holds after a converged step: the committed micro states of each region, and
the macro displacement ``u``, through the coupler's :meth:`~fe2_dolfinx.macro.coupling.Coupler.
evaluate_extras` and :meth:`~fe2_dolfinx.macro.coupling.Coupler.node_positions` (the models'
:class:`~fe2_dolfinx.micro.protocol.MicroGeometry`). Nothing in the solver or coupler changes;
a model without geometry gets no micromesh files, a model without extras no probe columns.

Written into ``outdir/snapshots/`` (rank 0):

* ``topology_<region>.npz`` (regions whose model has a geometry): the micromesh, ``nodes``
  (reference, unit square) and ``segments``.
* ``step_<NNNN>.npz`` (steps chosen by ``every`` or ``at_loads``, and always the last one
  written): ``load``; per cell (all ranks gathered, sorted by reference midpoint, y then x):
  ``mid`` (reference midpoint), ``vertices`` (4, 2) reference vertex coordinates and
  ``u_vertices`` (4, 2) their displacements (dolfinx Q1 order: (0,0), (1,0), (0,1), (1,1)),
  ``region`` (index into ``regions``), and ``rve_<region>`` the deformed RVE node positions
  (float32, unit RVE, centre (½, ½)) of the cell's first Gauss point for cells of that region
  (NaN rows for the others; only regions with a geometry); ``regions`` the region names.
* ``probe.csv``: per accepted step the Gauss-point average over the probe cell (the cell whose
  reference midpoint is nearest to ``probe``, default the domain centre) of the models'
  scalar extras (``gamma``, ``gamma_xx``, ``gamma_yy``, ``phi``, ``cos_phi``, ``sin_phi``,
  ``Omega_xx``, ``Omega_xy``, ``Omega_yy``, ...); φ, an axial angle, and what depends on it
  are those of the cell's mean Ω (:func:`cell_mean_extras`). One micro evaluation of the
  probe's points from their converged states (0 Newton iterations for a network RVE).

Collective: :meth:`MicroSnapshots.__call__` (gathers to rank 0).
"""
from __future__ import annotations

import csv
import logging
from pathlib import Path

import numpy as np

from .collective import together

log = logging.getLogger(__name__)

__all__ = ["MicroSnapshots", "cell_mean_extras"]

#: the extras that are functions of the axial angle φ (mod π): a cell's value is not the mean of
#: its points' (178° and 2° average to 90°)
_AXIAL = ("phi", "phi_deg", "cos_phi", "sin_phi", "Omega1", "Omega2")


def cell_mean_extras(vals: dict) -> dict:
    """One cell's extras from its Gauss points' (``{name: (nq,) array}``, NaN ignored): the
    mean of each, except φ and what depends on it. φ is an axial angle (mod π, radians), so
    where ``Omega_xx``, ``Omega_xy``, ``Omega_yy`` are given, φ (with ``phi_deg``,
    ``cos_phi``, ``sin_phi``, ``Omega1``, ``Omega2``) is that of the cell's mean Ω, as the
    whole network's box gives it (``micro.dns.probe_box``); else the doubled-angle mean
    ``½ atan2(Σ sin 2φ, Σ cos 2φ)``. Returns floats; local (no communication)."""
    from ..micro.stats import birefringence
    out = {k: float(np.nanmean(v)) for k, v in sorted(vals.items())}
    if "phi" not in vals:
        return out
    om = [out.get(f"Omega_{a}") for a in ("xx", "xy", "yy")]
    if all(o is not None and np.isfinite(o) for o in om):
        b = birefringence(np.array([[om[0], om[1]], [om[1], om[2]]]), 1.0, 1.0)
        for k in _AXIAL:
            if k in out:
                out[k] = float(b[k])
        return out
    phi = np.asarray(vals["phi"], dtype=np.float64)
    phi = phi[np.isfinite(phi)]
    if len(phi):
        m = float(np.mod(0.5 * np.arctan2(np.sin(2 * phi).sum(), np.cos(2 * phi).sum()), np.pi))
        for k, v in (("phi", m), ("phi_deg", np.degrees(m)), ("cos_phi", np.cos(m)),
                     ("sin_phi", np.sin(m))):
            if k in out:
                out[k] = float(v)
    return out


class MicroSnapshots:
    """``on_step`` hook saving deformed micromeshes and a probe element's extras.

    Args:
        outdir: the run folder (``snapshots/`` is made inside it).
        every: save micromeshes every ``every`` accepted steps (0: only at ``at_loads`` and at
            the end, see :meth:`final`).
        at_loads: also save at the first accepted step whose load reaches each of these values.
        probe: reference point of the probe cell (None: the centre of the domain).
        previous: the folder of the run this one resumes (:mod:`.checkpoint`): its
            snapshots and probe rows are copied first, and the ``at_loads`` it already passed
            are not saved again.
    """

    def __init__(self, outdir, every: int = 0, at_loads=(), probe=None, previous=None):
        self.outdir = Path(outdir) / "snapshots"
        self.previous = None if previous is None else Path(previous) / "snapshots"
        self.every = int(every)
        self.at_loads = sorted(float(a) for a in at_loads)
        self.probe = probe
        self._done_loads: set = set()
        self._setup = False
        self._csv = None
        self._last_step = None
        self.saved: list = []

    # ------------------------------------------------------------------ set-up
    def _init(self, solver, lam_before=0.0):
        prob = solver.problem
        c = prob.coupler
        self.coupler, self.rule, self.comm = c, c.rule, c.comm
        self.msh, self.u = self.rule.msh, prob.u
        rule = self.rule
        comm = self.comm
        mids = rule.cell_midpoints()
        # region of each owned cell, and (region, index in region) of its first Gauss point
        self.cell_region = np.full(rule.n_own_cells, -1, dtype=int)
        self.cell_pos = np.zeros(rule.n_own_cells, dtype=int)
        for k, r in enumerate(c.regions):
            cells = r.points // rule.nq
            first = (r.points % rule.nq) == 0
            self.cell_region[cells[first]] = k
            self.cell_pos[cells[first]] = np.flatnonzero(first)
        # probe cell: nearest reference midpoint to the probe point (ties: smallest y, then x)
        from .build import bounding_box
        lo, hi = bounding_box(self.msh)
        p = 0.5 * (lo + hi) if self.probe is None else np.asarray(self.probe, dtype=float)
        if len(mids):
            d = np.linalg.norm(mids - p, axis=1)
            j = int(np.lexsort((mids[:, 0], mids[:, 1], np.round(d, 10)))[0])
            mine = (round(float(d[j]), 10), float(mids[j, 1]), float(mids[j, 0]), comm.rank)
        else:
            j, mine = -1, (np.inf, np.inf, np.inf, comm.rank)
        best = min(comm.allgather(mine))
        self.probe_rank = best[3]
        self.probe_cell = j if comm.rank == self.probe_rank else None
        self.probe_mid = [best[2], best[1]]
        # geometry of owned cells (reference vertices) and the displacement dofs
        gdm = self.msh.geometry.dofmap
        V = self.u.function_space
        self.vert_idx = np.array([gdm.links(ci) for ci in range(rule.n_own_cells)],
                                 dtype=int).reshape(-1, 4)
        self.u_dofs = np.array([V.dofmap.cell_dofs(ci) for ci in range(rule.n_own_cells)],
                               dtype=int).reshape(-1, 4)
        self.mids = mids
        done = None
        if comm.rank == 0:
            self.outdir.mkdir(parents=True, exist_ok=True)
            if self.previous is not None and self.previous.is_dir():
                done = self._copy_previous(lam_before)
            for k, r in enumerate(c.regions):
                geo = c.micro_geometry(k)
                if geo is not None:        # a model without a drawable micromesh: none
                    np.savez(self.outdir / f"topology_{r.name}.npz",
                             nodes=np.asarray(geo.reference_nodes),
                             segments=np.asarray(geo.segments))
        done = comm.bcast(done, root=0)
        if done:
            self._done_loads.update(done)
        self._setup = True

    def _copy_previous(self, lam):
        """Copy the resumed run's snapshots and probe rows up to ``lam`` (rank 0)."""
        import shutil
        for f in sorted(self.previous.glob("step_*.npz")):
            shutil.copy2(f, self.outdir / f.name)
        src = self.previous / "probe.csv"
        if src.is_file():
            rows = list(csv.reader(open(src, newline="")))
            if rows:
                self._keys = rows[0][4:]
                self._csv = open(self.outdir / "probe.csv", "w", newline="")
                w = csv.writer(self._csv)
                w.writerow(rows[0])
                w.writerows(r for r in rows[1:] if float(r[1]) <= lam + 1e-12)
                self._csv.flush()
        return [a for a in self.at_loads if a <= lam + 1e-9]

    # ------------------------------------------------------------------ hook
    def __call__(self, solver, rec) -> None:
        if not self._setup:
            self._init(solver, rec.load - rec.dlam)     # the load before this step
        self._write_probe(rec)
        save = (self.every > 0 and rec.step % self.every == 0)
        for a in self.at_loads:
            if a not in self._done_loads and rec.load >= a - 1e-9:
                self._done_loads.add(a)
                save = True
        if save:
            self._write_meshes(rec.step, rec.load)
        self._last = (rec.step, rec.load)

    def final(self, solver=None, comm=None) -> None:
        """Save the micromeshes of the last accepted step if not yet saved. Collective.

        A resumed run that took no step (it was resumed at its end) still copies the resumed
        run's snapshots and probe rows (on rank 0 of ``comm``, default ``MPI.COMM_WORLD``), so
        that a chain of resumes keeps them, as it keeps the checkpoint.
        """
        if not self._setup:
            if self.previous is not None:
                if comm is None:
                    from mpi4py import MPI
                    comm = MPI.COMM_WORLD
                if comm.rank == 0 and self.previous.is_dir():
                    self.outdir.mkdir(parents=True, exist_ok=True)
                    import shutil
                    for f in sorted(self.previous.glob("topology_*.npz")):
                        shutil.copy2(f, self.outdir / f.name)
                    self._copy_previous(np.inf)
                comm.barrier()
            return
        if not hasattr(self, "_last"):
            return
        step, load = self._last
        if step not in self.saved:
            self._write_meshes(step, load)

    # ------------------------------------------------------------------ internals
    def _write_meshes(self, step, load):
        comm, rule, c = self.comm, self.rule, self.coupler
        X = self.msh.geometry.x[:, :2]
        U = self.u.x.array.reshape(-1, 2)
        loc = {"mid": self.mids, "vertices": X[self.vert_idx],
               "u_vertices": U[self.u_dofs], "region": self.cell_region}
        for k, r in enumerate(c.regions):
            geo = c.micro_geometry(k)
            if geo is None:
                continue
            nn = len(geo.reference_nodes)
            arr = np.full((rule.n_own_cells, nn, 2), np.nan, dtype=np.float32)
            mine = np.flatnonzero(self.cell_region == k)
            if len(mine):
                arr[mine] = c.node_positions(k, self.cell_pos[mine]).astype(np.float32)
            loc[f"rve_{r.name}"] = arr
        parts = comm.gather(loc, root=0)
        with together(comm, "writing a micromesh snapshot"):
            if comm.rank == 0:
                out = {key: np.concatenate([p[key] for p in parts]) for key in loc}
                order = np.lexsort((out["mid"][:, 0], out["mid"][:, 1]))
                out = {key: v[order] for key, v in out.items()}
                np.savez_compressed(self.outdir / f"step_{step:04d}.npz", load=load, step=step,
                                    regions=np.array([r.name for r in c.regions]), **out)
        self.saved.append(step)

    def _write_probe(self, rec):
        comm, row = self.comm, None
        with together(comm, "micro model evaluation (probe)"):
            row = self._probe_row()
        row = comm.bcast(row, root=self.probe_rank)
        with together(comm, "writing probe.csv"):
            if comm.rank == 0:
                self._append_probe(rec, row)

    def _probe_row(self):
        """The probe cell's Gauss-point mean of the models' scalar extras and of ``Omega``'s
        components (None off its rank)."""
        if self.probe_cell is None:
            return None
        nq = self.rule.nq
        vals = {}
        for key, v in self.coupler.evaluate_extras(self.probe_cell * nq + np.arange(nq)).items():
            if v.ndim == 1:
                vals[key] = v
            elif v.shape[1:] == (2, 2) and key == "Omega":
                for a, (i, j) in zip(("xx", "xy", "yy"), ((0, 0), (0, 1), (1, 1))):
                    vals[f"Omega_{a}"] = v[:, i, j]
        return cell_mean_extras(vals)

    def _append_probe(self, rec, row) -> None:
        if self._csv is None:
            self.outdir.mkdir(parents=True, exist_ok=True)
            self._keys = list(row)
            self._csv = open(self.outdir / "probe.csv", "w", newline="")
            w = csv.writer(self._csv)
            w.writerow(["step", "load", "probe_x", "probe_y"] + self._keys)
        w = csv.writer(self._csv)
        w.writerow([rec.step, rec.load] + self.probe_mid + [row.get(k, "") for k in self._keys])
        self._csv.flush()

    def close(self) -> None:
        if self._csv is not None:
            self._csv.close()
            self._csv = None

"""Output as the run goes: XDMF fields, a CSV of grip force vs displacement, a JSON run record.

* ``fields.xdmf`` (+ ``.h5``): displacement ``u`` (P1) and DG0 cell averages (area-weighted
  over the Gauss points, i.e. the L2 projection onto DG0) of ``P``, ``cauchy``, ``Q`` and, when
  the models provide extras, each extras array (e.g. ``Omega``, ``gamma``, ``gamma_xx``).
* ``forces.csv``: one row per accepted step (rank 0 writes, flushed each step), with the
  step's micro points solved, reused and shared.
* ``run.json``: scene, versions, git commit, per-step records (SNES and micro iterations,
  failures, cut-backs, per-rank timings), rewritten after every step (rank 0).

The writer's hooks are called by :class:`~fe2_dolfinx.macro.solver.MacroSolver` on every rank
(collective: XDMF writes and reductions).
"""
from __future__ import annotations

import csv
import datetime as _dt
import functools
import json
import logging
import os
import platform
import time
from pathlib import Path

import numpy as np
from dolfinx import fem

from ..errors import InputError
from . import _compat
from .build import FE2Setup, bounding_box
from .collective import together

log = logging.getLogger(__name__)

__all__ = ["RunWriter", "provenance", "q_ratio", "stability_verdict"]


def provenance() -> dict:
    """Versions of the stack and the git commit of the package checkout (if any).

    Read once per process (a copy is returned): the code a process runs is the code it
    imported, so a demo that runs several scenes one after another records the same commit for
    each, even when the checkout moves on meanwhile."""
    return dict(_provenance_once())


@functools.lru_cache(maxsize=1)
def _provenance_once() -> dict:
    import dolfinx
    import ffcx
    import petsc4py
    import ufl

    from .. import __version__
    info = {"fe2_dolfinx": __version__, "python": platform.python_version(),
            "dolfinx": dolfinx.__version__, "ufl": ufl.__version__, "ffcx": ffcx.__version__,
            "petsc4py": petsc4py.__version__, "numpy": np.__version__,
            "host": platform.node()}
    try:
        import basix
        info["basix"] = basix.__version__
    except ImportError:                                   # pragma: no cover
        pass
    from ..provenance import git_commit, git_dirty
    commit = git_commit()
    if commit is not None:
        info["git_commit"] = commit
        info["git_dirty"] = git_dirty()
    return info


def q_ratio(S: FE2Setup, data: dict) -> float | None:
    """‖Q‖ L / ‖P‖ (L2 norms over the domain, L the larger side of the bounding box).

    The size of the averaging body-force term relative to the stress divergence it competes
    with (Div P ~ ‖P‖ / L). None if Q is off. Collective.
    """
    if "Q" not in data:
        return None
    w = S.rule.areas()
    loc = np.array([np.sum(w * np.sum(data["Q"] ** 2, axis=1)),
                    np.sum(w * np.sum(data["P"] ** 2, axis=(1, 2)))])
    tot = S.msh.comm.allreduce(loc)
    lo, hi = bounding_box(S.msh)
    L = float(np.max(hi - lo))
    return float(np.sqrt(tot[0]) * L / np.sqrt(tot[1])) if tot[1] > 0 else float("nan")


class RunWriter:
    """Writes the run's outputs into ``outdir`` as it goes.

    Args:
        S: the wired run.
        outdir: output folder (created).
        scene: the scene as a JSON-serialisable dict (stored in run.json).
        xdmf: write fields.xdmf.
        extras: ask the models for extras (orientation, birefringence) at each written step.
        every: write fields every ``every`` accepted steps (CSV/JSON every step).
        previous_steps: step records (``run.json`` dicts) of the run this one resumes
            (:mod:`~fe2_dolfinx.macro.checkpoint`): written first to ``forces.csv`` and
            ``run.json``, so both hold the whole load path (fields only from the resumed steps).
        resumed_from: where the resumed run's checkpoint was (recorded in ``run.json``).

    Collective: construction, :meth:`on_step`, :meth:`on_failure`, :meth:`close`.
    """

    def __init__(self, S: FE2Setup, outdir, scene: dict | None = None, *, xdmf: bool = True,
                 extras: bool = False, every: int = 1, previous_steps=(), resumed_from=None):
        self.S, self.comm = S, S.msh.comm
        self.outdir = Path(outdir)
        self.rank0 = self.comm.rank == 0
        with together(self.comm, f"creating the output folder {str(self.outdir)!r}"):
            if self.rank0:
                try:
                    self.outdir.mkdir(parents=True, exist_ok=True)
                except OSError as exc:
                    raise InputError(f"output folder {str(self.outdir)!r} cannot be made "
                                     f"({exc.strerror or exc})") from None
        self.extras, self.every = bool(extras), max(1, int(every))
        self.t0 = time.perf_counter()
        self.record = {"scene": scene or {}, "provenance": provenance() if self.rank0 else {},
                       "started": _dt.datetime.now().astimezone().isoformat(timespec="seconds"),
                       "mpi_size": self.comm.size, "status": "running",
                       "steps": [dict(d) for d in previous_steps]}
        if resumed_from is not None:
            self.record["resumed_from"] = {"checkpoint": str(resumed_from),
                                           "after_step": len(previous_steps)}
        self._dg0: dict = {}
        self._last_t = None
        self._xf = None
        if xdmf:
            self._xf = _compat.XDMFFile(self.comm, str(self.outdir / "fields.xdmf"), "w")
            self._xf.write_mesh(S.msh)
        self._csv = None
        self._csv_writer = None
        self._grips = [g.name for g in S.problem.grips]
        with together(self.comm, "opening forces.csv"):
            if self.rank0:
                self._open_csv(previous_steps)

    def _open_csv(self, previous_steps) -> None:
        """Open forces.csv and write its header and the carried-over rows (rank 0)."""
        self._csv = open(self.outdir / "forces.csv", "w", newline="")
        self._csv_writer = csv.writer(self._csv)
        head = ["step", "load"]
        for g in self._grips:
            head += [f"{g}_ux", f"{g}_uy", f"{g}_Rx", f"{g}_Ry"]
        head += ["snes_iterations", "micro_iterations", "micro_failures", "micro_unstable",
                 "cutbacks", "q_ratio", "points_solved", "points_reused", "points_shared"]
        self._csv_writer.writerow(head)
        for d in previous_steps:
            self._csv_writer.writerow(self._csv_row(d))
        self._csv.flush()

    # ------------------------------------------------------------------ hooks
    def on_step(self, solver, rec) -> None:
        """After an accepted step: fields (every ``every``), CSV row, JSON. Collective."""
        write_fields = self._xf is not None and rec.step % self.every == 0
        data = self.S.coupler.point_data(extras=self.extras and write_fields)
        qr = q_ratio(self.S, data)
        if write_fields:
            self._write_fields(data, rec.load)
        d = rec.to_dict()
        d["q_ratio"] = qr
        self.record["steps"].append(d)
        with together(self.comm, "writing forces.csv"):
            if self.rank0:
                self._csv_writer.writerow(self._csv_row(d))
                self._csv.flush()
        self._write_json()

    def _csv_row(self, d: dict) -> list:
        row = [d["step"], d["load"]]
        for g in self._grips:
            row += [float("nan") if x is None else x for x in d["grip_displacement"][g]]
            row += list(d["reactions"][g])
        qr = d.get("q_ratio")
        row += [d["snes_iterations"], d["micro_iterations"], d["micro_failures"],
                d.get("micro_unstable", ""), d["cutbacks"], "" if qr is None else qr,
                d.get("micro_point_evaluations", ""), d.get("micro_points_reused", ""),
                d.get("micro_points_shared", "")]
        return row

    def on_failure(self, solver, message: str) -> None:
        """The load path failed: write the last converged state and the record. Collective."""
        if self._xf is not None and self._last_t != solver.lam:   # not yet written (every > 1)
            data = self.S.coupler.point_data(extras=self.extras)
            self._write_fields(data, solver.lam)
        self.record["status"] = "failed"
        self.record["error"] = message
        self.record["verdict"], summary = stability_verdict(self.record["steps"])
        if summary:
            self.record["unstable"] = summary
        self._write_json()
        self.close()

    def finish(self) -> None:
        """Mark the run completed, write the record and close the files. Collective.

        ``run.json`` then holds the final ``verdict``: "stable" when no committed micro
        equilibrium was unstable, else "unstable" with ``unstable`` = {steps, max_points,
        first_step, last_step} (:func:`stability_verdict`; also logged as a warning).
        """
        self.record["status"] = "completed"
        verdict, summary = stability_verdict(self.record["steps"])
        self.record["verdict"] = verdict
        if summary:
            self.record["unstable"] = summary
            if self.rank0:
                log.warning("run completed with UNSTABLE committed micro equilibria: %d of %d "
                            "steps, up to %d points (steps %d-%d; run.json 'unstable'): the "
                            "answer is not unique", summary["steps"], len(self.record["steps"]),
                            summary["max_points"], summary["first_step"], summary["last_step"])
        self._write_json()
        self.close()

    def close(self) -> None:
        """Close the XDMF and CSV files (idempotent). Collective."""
        if self._xf is not None:
            self._xf.close()
            self._xf = None
        if self._csv is not None:
            self._csv.close()
            self._csv = None

    # ------------------------------------------------------------------ internals
    def _write_json(self) -> None:
        self.record["wall_s"] = time.perf_counter() - self.t0
        tm = self.S.coupler.timings.snapshot()
        self.record["timings_per_rank"] = self.comm.allgather(tm)
        with together(self.comm, "writing run.json"):
            if self.rank0:
                tmp = self.outdir / "run.json.tmp"
                with open(tmp, "w") as f:
                    json.dump(self.record, f, indent=1, default=_jsonable)
                os.replace(tmp, self.outdir / "run.json")

    def _dg0_function(self, name: str, shape: tuple):
        if name not in self._dg0:
            V0 = _compat.dg0_space(self.S.msh, shape)
            self._dg0[name] = fem.Function(V0, name=name)
        return self._dg0[name]

    def _write_fields(self, data: dict, t: float) -> None:
        rule = self.S.rule
        # the set of fields must agree on all ranks (a rank may hold no point of some region)
        keys = sorted({k: None for ks in self.comm.allgather(
            sorted((k, np.shape(v)[1:]) for k, v in data.items() if k != "F"))
            for k in ks})
        self._xf.write_function(self.S.u, t)
        self._last_t = t
        for name, shape in keys:
            f = self._dg0_function(name, tuple(shape))
            bs = f.function_space.dofmap.index_map_bs
            val = data.get(name)
            if val is None:
                cell = np.full((rule.n_own_cells, bs), np.nan)
            else:
                cell = rule.cell_average(np.asarray(val, dtype=float)).reshape(-1, bs)
            dofs = _compat.cell_dofs(f.function_space).reshape(-1)[: rule.n_own_cells]
            arr = f.x.array.reshape(-1, bs)
            arr[dofs] = cell
            f.x.scatter_forward()
            self._xf.write_function(f, t)


def stability_verdict(steps) -> tuple[str, dict | None]:
    """("stable", None) or ("unstable", summary) from step records (``micro_unstable``).

    The summary: ``steps`` (steps with unstable committed points), ``max_points`` (the most in
    one step), ``first_step``, ``last_step``.
    """
    bad = [(d.get("step"), int(d.get("micro_unstable") or 0)) for d in steps]
    bad = [(s, n) for s, n in bad if n > 0]
    if not bad:
        return "stable", None
    return "unstable", {"steps": len(bad), "max_points": max(n for _, n in bad),
                        "first_step": bad[0][0], "last_step": bad[-1][0]}


def _jsonable(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    return str(o)

"""Profile: where one load step of a whole-network run spends its Newton iterations.

Usage::

    python benchmarks/profile_dns_step.py RUN_DIR [--dlam 0.03] [--max-iter 500]
                                          [--newton '{"kink_landing": 0.0}'] [--tag TAG]
                                          [--no-write]

``RUN_DIR`` is a stopped or finished whole-network run (``fe2 dns``, or a study's
``runs/dns/sK``) with ``run.json`` and ``state_last.npz``. The sample is rebuilt as the run built
it (scene, seed, density matching), and one load step of ``--dlam`` is taken from the saved
equilibrium with the run's own load-path code (tangent predictor, else the affine move; the
Newton options of the scene, changed by ``--newton``; a failed step is not cut back). One
process, one core.

Recorded per Newton iteration (from the energy descent's debug log): the scaled residual, the
shift μ of the step (relative to the law's stiffness) and the trust-limit scale of the step
(1: the whole Newton step; the limits are per point, so in a whole network one pair anywhere
scales every node's move). Printed: iterations, factorisations, seconds, the histogram of the
step scales and of the shifts. Written: ``benchmarks/results/profile_dns_step-<date>[-TAG].json`` with
the machine and commit. ``docs/performance.md`` (the whole-network reference) reads it.
"""
from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import logging  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from fe2_dolfinx.errors import InputError  # noqa: E402
from fe2_dolfinx.micro.dns import solve_load_path  # noqa: E402
from fe2_dolfinx.micro.equilibrium import NewtonOptions  # noqa: E402
from fe2_dolfinx.provenance import git_commit, git_dirty, machine_info  # noqa: E402
from fe2_dolfinx.scenes.dns import dns_from_scene  # noqa: E402
from fe2_dolfinx.scenes.schema import parse_scene  # noqa: E402


class _Iterations(logging.Handler):
    """The descent's per-iteration debug records: (seconds since start, residual, shift,
    step scale) of a one-point solve."""

    def __init__(self):
        super().__init__(logging.DEBUG)
        self.rows, self.t0 = [], time.perf_counter()

    def emit(self, record):
        a = record.args
        if isinstance(a, tuple) and len(a) == 5 and "step scale" in str(record.msg):
            num = [float(str(v).strip("[] ").split()[0]) for v in a[2:]]
            self.rows.append([time.perf_counter() - self.t0, int(a[1])] + num)


def profile(run_dir: Path, dlam: float, max_iter: int, newton: dict) -> dict:
    rec = json.loads((run_dir / "run.json").read_text())
    state = run_dir / "state_last.npz"
    if not state.is_file():
        raise InputError(f"{run_dir}: no state_last.npz (expected a whole-network run folder)")
    f = rec["scene"].get("file")
    scene = parse_scene(rec["scene"]["input"], Path(f) if f else None, create_models=False)
    sample = rec["sample"]
    model, path, _ = dns_from_scene(scene, seed=sample["seed"],
                                    density=sample.get("density_mode", "length"))
    if newton:
        model.newton = NewtonOptions(**{**model.newton.__dict__, **newton})
    with np.load(state, allow_pickle=False) as z:
        x, theta, lam = z["x"], z["theta"], float(z["load"])
    # one step, not cut back on failure (the record is of that step)
    one = replace(path, target=lam + dlam, initial_step=dlam, max_step=dlam, min_step=dlam,
                  stops=(), max_iter=max_iter)
    h = _Iterations()
    lg = logging.getLogger("fe2_dolfinx.micro.equilibrium")
    level = lg.level
    lg.setLevel(logging.DEBUG)
    lg.addHandler(h)
    out = {}

    def keep(model_, step, x_, eq):
        out.update(iterations=int(eq.iterations[0]), factorizations=int(eq.factorizations),
                   residual=float(eq.residual[0]), predictor=step.predictor,
                   reactions=step.reactions)
    c0, t0 = time.process_time(), time.perf_counter()
    try:
        steps = solve_load_path(model, one, on_step=[keep], x_start=x, lam_start=lam,
                                theta_start=theta, dlam_start=dlam)
    finally:
        lg.removeHandler(h)
        lg.setLevel(level)
    rows = np.array(h.rows) if h.rows else np.zeros((0, 5))
    sc, mu = rows[:, 4], rows[:, 3]
    edges = [0, 1e-4, 1e-3, 1e-2, 1e-1, 0.5, 0.999, 1.0001]
    return {"run": str(run_dir), "load": lam, "dlam": dlam, "newton": newton,
            "free_dofs": int(model.topo.nf), "angular_pairs": int(len(model.topo.triples)),
            "converged": bool(steps) and not model.failed, "failed": model.failed,
            "wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0, **out,
            "step_scale_histogram": {"edges": edges,
                                     "counts": np.histogram(sc, edges)[0].tolist()},
            "median_step_scale": float(np.median(sc)) if len(sc) else None,
            "shift_histogram": {str(v): int(n) for v, n in
                                zip(*np.unique(np.round(mu, 12), return_counts=True))},
            "per_iteration": {"columns": ["t_s", "it", "residual", "shift", "step_scale"],
                              "rows": rows.tolist()}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--dlam", type=float, default=0.03, help="load increment of the step")
    ap.add_argument("--max-iter", type=int, default=500)
    ap.add_argument("--newton", default="{}", help="JSON: Newton options to change")
    ap.add_argument("--tag", default="", help="suffix of the record's name")
    ap.add_argument("--no-write", action="store_true")
    a = ap.parse_args(argv)
    res = profile(a.run_dir, a.dlam, a.max_iter, json.loads(a.newton))
    h = res["step_scale_histogram"]
    print(f"whole network, {res['free_dofs']} free dofs, {res['angular_pairs']} angular pairs: "
          f"load {res['load']:.4g} + {res['dlam']:.4g}, newton {res['newton'] or 'as the run'}")
    print(f"  converged {res['converged']}, {res.get('iterations')} iterations, "
          f"{res.get('factorizations')} factorisations, {res['wall_s']:.1f} s wall, "
          f"{res['cpu_s']:.1f} s CPU, predictor {res.get('predictor')}")
    print("  step scale of the iterations: " + ", ".join(
        f"[{lo:g}, {hi:g}): {n}" for lo, hi, n in zip(h["edges"], h["edges"][1:], h["counts"]))
        + f"; median {res['median_step_scale']}")
    print(f"  shifts: {res['shift_histogram']}")
    if not a.no_write:
        today = datetime.date.today().isoformat()
        res.update(date=today, machine=machine_info(), git_commit=git_commit(),
                   git_dirty=git_dirty())
        tag = f"-{a.tag}" if a.tag else ""
        out = ROOT / "benchmarks" / "results" / f"profile_dns_step-{today}{tag}.json"
        out.write_text(json.dumps(res, indent=1))
        print(f"wrote {out.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

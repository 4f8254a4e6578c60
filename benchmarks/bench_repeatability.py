"""Benchmark: is a parallel run bitwise repeatable? The same small FE² scene, run again and
again, with each direct solver of the macro Newton.

Usage (under MPI; one rank is always repeatable)::

    mpirun -n 2 /usr/bin/python3 benchmarks/bench_repeatability.py [--runs 40] [--busy 2]
                [--solvers mumps superlu_dist] [--tag TAG] [--no-write]

The scene is the MPI tests' ensemble scene: 2 × 3 quads, three 40-fibril micromeshes, Q and the
higher-order mode on, two load steps. Each run is counted by its path: the micro iteration
counts of its steps and the grip force to the last bit. A solver whose runs give one path is
repeatable on this machine; more than one path means round-off that depends on the run (the
paths then agree to about 1e-13 in force, and a micro Newton near its tolerance can take one
iteration more). Checkpoint tests that compare a resumed path with the uninterrupted one bit
for bit (``tests/macro/test_checkpoint*.py``, ``test_ensemble.py``) need a repeatable solver.

The machine's load matters: MUMPS schedules its work between the ranks dynamically, and on a
quiet machine its runs may all take one path. ``--busy K`` starts K busy processes (pure Python
loops, one core each) beside the ranks for the whole benchmark, as a loaded CI machine has; the
solvers alternate run by run, so each sees the same background.

Prints the paths per solver and writes ``benchmarks/results/bench_repeatability-<date>[-TAG].json``
with the machine and commit (rank 0). ``docs/performance.md`` ("Reproducibility") reads it.
"""
from __future__ import annotations

import argparse
import copy
import csv
import datetime
import json
import logging
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mpi4py import MPI  # noqa: E402

from fe2_dolfinx.provenance import git_commit, git_dirty, machine_info  # noqa: E402
from fe2_dolfinx.scenes import parse_scene  # noqa: E402
from fe2_dolfinx.scenes.runner import run_scene  # noqa: E402

#: the scene of tests/macro/test_ensemble.py (without its solver choice)
SCENE = {
    "scene": {"name": "repeat"},
    "mesh": {"size": [3.0, 5.0], "divisions": [2, 3]},
    "regions": [{"name": "tissue", "model": "network", "select": "all", "ensemble": 3,
                 "params": {"generate": {"fibrils": 40, "kappa": 0.3, "mean_angle": 88.0,
                                         "seed": 1},
                            "alpha": 40.0, "beta": 6.0, "K": 0.005, "rotation": "energy",
                            "averaging_length": 0.1}}],
    "bcs": [{"boundary": "left", "type": "clamped"},
            {"boundary": "right", "type": "displacement", "displacement": [0.15, 0.0]}],
    "load": {"initial_step": 0.5, "max_step": 0.5},
    "physics": {"use_Q": True, "higher_order": True},
    "solver": {"snes_rtol": 1e-10, "snes_atol": 1e-10},
    "output": {"xdmf": False},
}


def one_run(solver: str, out: Path) -> tuple:
    """(micro iterations per step, grip force per step as exact reprs). Collective."""
    raw = copy.deepcopy(SCENE)
    raw["solver"]["pc_factor_mat_solver_type"] = solver
    run_scene(parse_scene(raw), MPI.COMM_WORLD, out)
    MPI.COMM_WORLD.barrier()
    rows = list(csv.DictReader(open(out / "forces.csv")))
    return (tuple(int(r["micro_iterations"]) for r in rows),
            tuple(r["right_Rx"] for r in rows))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=40, help="runs per solver")
    ap.add_argument("--solvers", nargs="+", default=["mumps", "superlu_dist"])
    ap.add_argument("--busy", type=int, default=0,
                    help="busy processes beside the ranks (background load)")
    ap.add_argument("--tag", default="", help="suffix of the record's name")
    ap.add_argument("--no-write", action="store_true")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    comm = MPI.COMM_WORLD
    base = Path(comm.bcast(tempfile.mkdtemp(prefix="fe2-repeat-") if comm.rank == 0 else None))
    busy = ([subprocess.Popen([sys.executable, "-c", "while True: pass"])
             for _ in range(a.busy)] if comm.rank == 0 else [])
    paths = {s: {} for s in a.solvers}
    try:
        for k in range(a.runs):
            for s in a.solvers:                 # alternating: the same background for each
                p = one_run(s, base / f"{s}-{k}")
                paths[s][p] = paths[s].get(p, 0) + 1
            if comm.rank == 0 and (k + 1) % 10 == 0:
                print(f"  {k + 1} runs per solver: " + ", ".join(
                    f"{s} {len(paths[s])} path(s)" for s in a.solvers), flush=True)
    finally:
        for b in busy:
            b.kill()
    if comm.rank != 0:
        return 0
    res = {"benchmark": "bench_repeatability", "ranks": comm.size, "runs": a.runs,
           "busy_processes": a.busy,
           "scene": SCENE, "solvers": {}}
    for s in a.solvers:
        ps = sorted(paths[s].items(), key=lambda kv: -kv[1])
        forces = [float(f[-1]) for (_, f), _ in ps]
        spread = (max(forces) - min(forces)) / abs(forces[0]) if forces else 0.0
        res["solvers"][s] = {
            "paths": [{"runs": n, "micro_iterations": list(its), "right_Rx": list(f)}
                      for (its, f), n in ps],
            "distinct_paths": len(ps), "final_force_relative_spread": spread}
        print(f"{s}: {len(ps)} distinct path(s) in {a.runs} runs on {comm.size} ranks "
              f"({a.busy} busy processes beside), final grip force spread {spread:.1e} "
              f"(relative)")
        for (its, f), n in ps:
            print(f"    {n:3d} runs: micro iterations {list(its)}, grip force {list(f)}")
    if not a.no_write:
        today = datetime.date.today().isoformat()
        res.update(date=today, machine=machine_info(), git_commit=git_commit(),
                   git_dirty=git_dirty())
        tag = f"-{a.tag}" if a.tag else ""
        out = ROOT / "benchmarks" / "results" / f"bench_repeatability-{today}{tag}.json"
        out.write_text(json.dumps(res, indent=1))
        print(f"wrote {out.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

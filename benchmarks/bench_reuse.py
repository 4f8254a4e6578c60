"""Benchmark: micro work that does not change the answer (scene table ``[work]``).

Usage::

    /usr/bin/python3 benchmarks/bench_reuse.py [--fibrils 500] [--mesh 3 5] [--steps 10]
        [--extension 1.5] [--rotation energy] [--K 0.005] [--ranks 2]
        [--predictor extrapolate|quadratic|tangent] [--parts reuse,balance,regions]
        [--repeats 1] [--tag TAG] [--no-write]

Scene 2 (``case2.toml``) at ``--mesh`` with one ``--fibrils`` micromesh, ``--steps`` equal
load steps to ``--extension`` mm (growth off, so that every variant takes the same path), each
variant a fresh process (``mpirun -n RANKS`` where more than one rank):

* **reuse** (``--ranks``, balancing on): reuse off and on. Micro solves (points given to the
  models), micro iterations, wall time of the load path and the largest grip-force difference;
  prints ``micro solves saved: N.N x`` (target >= 2 x with the grip force within 0.2 %), and
  beside it the ceiling of reuse that linearises only each step's last sweep
  (``docs/theory.md`` §11).
* **balance** (reuse off): balancing off and on on ``--ranks``, and one rank. Busy time (seconds
  inside the micro models) max / mean over ranks (target <= 1.1) and the 1 -> ``--ranks``
  speed-up of the load path's wall time with balancing on (target >= 1.8); with ``--repeats N``
  the three run N times in turn and the speed-ups are the medians' ratios.
* **regions**: ``case2_regions.toml`` (the middle third of the strip on the affine model, the
  rest on the network) against the all-network run: grip-force error per step and micro time.

Prints the figures and writes ``benchmarks/results/bench_reuse-<date>[-TAG].json`` with the
machine, the load average and every run's step records.
"""
from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
PY = sys.executable if "venv" in sys.executable else "/usr/bin/python3"


def overrides(args, scene: str, work: dict) -> list:
    gen = (f"{{ fibrils = {args.fibrils}, kappa = 0.3, mean_angle = 88.0, seed = 1 }}")
    net = 1 if scene == "case2_regions" else 0        # the network region's index
    ov = [f"mesh.divisions=[{args.mesh[0]},{args.mesh[1]}]",
          f"regions[0].params.generate={gen}",
          f'regions[{net}].params.rotation="{args.rotation}"',
          f"regions[{net}].params.K={args.K}",
          f"bcs[1].displacement=[{args.extension},0.0]",
          f"load.initial_step={1.0 / args.steps!r}", f"load.max_step={1.0 / args.steps!r}",
          "load.growth=1.0", "output.xdmf=false", "output.extras=false", "output.checkpoint=0"]
    if args.predictor:
        ov.append(f'load.predictor="{args.predictor}"')
    if scene == "case2_regions":
        ov.append(f"regions[1].params.generate={gen}")
    ov += [f"work.{k}={str(v).lower() if isinstance(v, bool) else repr(v)}"
           for k, v in work.items()]
    return ov


# ---------------------------------------------------------------------- child (under MPI)
def child(args) -> dict:
    from mpi4py import MPI

    from fe2_dolfinx.scenes import load_scene
    from fe2_dolfinx.scenes.runner import run_scene
    comm = MPI.COMM_WORLD
    work = json.loads(args.work)
    t0 = time.perf_counter()
    scene = load_scene(args.scene, overrides(args, args.scene, work))
    with tempfile.TemporaryDirectory() as td:
        out = comm.bcast(td if comm.rank == 0 else None, root=0)
        run = run_scene(scene, comm, Path(out) / "run")
        comm.barrier()
    recs = run.records
    busy = [sum(r.timings["micro"][q] for r in recs) for q in range(comm.size)]
    return {"scene": args.scene, "ranks": comm.size, "work": work,
            "gauss_points": int(run.setup.msh.topology.index_map(2).size_global
                                * run.setup.rule.nq),
            "total_s": time.perf_counter() - t0,
            "path_wall_s": sum(r.wall for r in recs),
            "micro_busy_s_per_rank": busy,
            "solved": sum(r.micro_point_evaluations for r in recs),
            "reused": sum(r.micro_points_reused for r in recs),
            "shared": sum(r.micro_points_shared for r in recs),
            "moved": sum(r.micro_points_moved for r in recs),
            "verified": sum(r.micro_points_verified for r in recs),
            "micro_iterations": sum(r.micro_iterations for r in recs),
            "snes_iterations": [r.snes_iterations for r in recs],
            "loads": [r.load for r in recs],
            "grip_force": [float(r.reactions["right"][0]) for r in recs],
            "steps": [r.to_dict() for r in recs]}


# ---------------------------------------------------------------------- parent
def launch(args, scene: str, ranks: int, work: dict) -> dict:
    with tempfile.TemporaryDirectory() as td:
        res = Path(td) / "res.json"
        cmd = [PY, str(Path(__file__).resolve()), "--child", "--result", str(res),
               "--scene", scene, "--work", json.dumps(work), "--fibrils", str(args.fibrils),
               "--mesh", *map(str, args.mesh), "--steps", str(args.steps), "--extension",
               str(args.extension), "--rotation", args.rotation, "--K", str(args.K)]
        if args.predictor:
            cmd += ["--predictor", args.predictor]
        if ranks > 1:
            cmd = ["mpirun", "-n", str(ranks)] + cmd
        env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
                   PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        t = time.perf_counter()
        subprocess.run(cmd, check=True, env=env, stdin=subprocess.DEVNULL)
        d = json.loads(res.read_text())
        d["launch_wall_s"] = time.perf_counter() - t
        d["loadavg_after"] = os.getloadavg()   # the machine may be shared: say how busy it was
        print(f"  ran {scene} on {ranks} rank(s), work {work}: {d['path_wall_s']:.1f} s "
              f"(load path), {d['solved']} points solved", flush=True)
        return d


def _rel(a, b):
    return max(abs(x - y) / max(abs(y), 1e-300) for x, y in zip(a, b))


def _imbalance(d):
    b = d["micro_busy_s_per_rank"]
    return max(b) / (sum(b) / len(b)) if sum(b) > 0 else float("nan")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--fibrils", type=int, default=500)
    ap.add_argument("--mesh", type=int, nargs=2, default=[3, 5])
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--extension", type=float, default=1.5, help="grip displacement (mm)")
    ap.add_argument("--rotation", choices=("energy", "chord"), default="energy")
    ap.add_argument("--K", type=float, default=0.005)
    ap.add_argument("--ranks", type=int, default=2)
    ap.add_argument("--predictor", default=None, choices=("tangent", "extrapolate", "quadratic"),
                    help="the load steps' predictor (default: the scene's)")
    ap.add_argument("--parts", default="reuse,balance,regions")
    ap.add_argument("--repeats", type=int, default=1,
                    help="runs of each balance variant (the speed-ups from the medians)")
    ap.add_argument("--tag", default="")
    ap.add_argument("--no-write", action="store_true")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--result", help=argparse.SUPPRESS)
    ap.add_argument("--scene", default="case2", help=argparse.SUPPRESS)
    ap.add_argument("--work", default="{}", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)

    if args.child:
        import logging
        logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(name)s: %(message)s")
        logging.getLogger("fe2_dolfinx.macro.solver").setLevel(logging.INFO)   # step progress
        d = child(args)
        from mpi4py import MPI
        if MPI.COMM_WORLD.rank == 0:
            Path(args.result).write_text(json.dumps(d))
        return 0

    from fe2_dolfinx.provenance import git_commit, git_dirty, machine_info
    parts = set(args.parts.split(","))
    R = args.ranks
    result = {"benchmark": "bench_reuse", "date": datetime.date.today().isoformat(),
              "machine": machine_info(), "git_commit": git_commit(), "git_dirty": git_dirty(),
              "loadavg_before": os.getloadavg(), "args": vars(args), "runs": {}, "figures": {}}
    runs, fig = result["runs"], result["figures"]
    base = {"reuse": False, "balance": "cost"}
    if parts & {"reuse", "balance", "regions"}:
        runs["off"] = launch(args, "case2", R, base)
        _write(result, args)
    if "reuse" in parts:
        runs["reuse"] = launch(args, "case2", R, dict(base, reuse=True))
        a, b = runs["off"], runs["reuse"]
        fig["micro_solves_saved"] = a["solved"] / b["solved"]
        # the ceiling of reuse that linearises only each step's last sweep (the one that
        # confirms convergence): every earlier sweep's linearisation error is of the order of
        # the residual Newton leaves after it (docs/theory.md §11)
        last = sum(st["micro_point_evaluations"] / st["micro_evaluations"] for st in a["steps"])
        fig["micro_solves_saved_last_sweep_ceiling"] = a["solved"] / (a["solved"] - last)
        fig["micro_iterations_saved"] = a["micro_iterations"] / max(b["micro_iterations"], 1)
        fig["reuse_wall_ratio"] = a["path_wall_s"] / b["path_wall_s"]
        fig["reuse_grip_force_max_rel_diff"] = _rel(b["grip_force"], a["grip_force"])
        print(f"reuse ({R} ranks): micro solves {a['solved']} -> {b['solved']} "
              f"({b['reused']} reused, {b['verified']} re-solved), micro iterations "
              f"{a['micro_iterations']} -> {b['micro_iterations']} "
              f"({fig['micro_iterations_saved']:.2f} x), load-path wall {a['path_wall_s']:.1f} -> "
              f"{b['path_wall_s']:.1f} s ({fig['reuse_wall_ratio']:.2f} x), grip force within "
              f"{100 * fig['reuse_grip_force_max_rel_diff']:.2g} %")
        print(f"every step's last sweep linearised and nothing else would save "
              f"{fig['micro_solves_saved_last_sweep_ceiling']:.2f} x; measured "
              f"{fig['micro_solves_saved']:.3f} x")
        print(f"micro solves saved: {fig['micro_solves_saved']:.1f} x")
        _write(result, args)
    if "balance" in parts:
        runs["balance_off"] = launch(args, "case2", R, dict(base, balance="off"))
        runs["one_rank"] = launch(args, "case2", 1, base)
        walls = {k: [runs[k]["path_wall_s"]] for k in ("off", "balance_off", "one_rank")}
        for i in range(1, args.repeats):       # again, in the same order: medians below
            for key, ranks, work in (("off", R, base),
                                     ("balance_off", R, dict(base, balance="off")),
                                     ("one_rank", 1, base)):
                d = launch(args, "case2", ranks, work)
                runs[f"{key}_repeat{i}"] = d
                walls[key].append(d["path_wall_s"])
            _write(result, args)
        med = {k: float(statistics.median(v)) for k, v in walls.items()}
        fig["path_wall_s"] = walls
        a, b, c = runs["balance_off"], runs["off"], runs["one_rank"]
        fig["busy_max_over_mean_balance_off"] = _imbalance(a)
        fig["busy_max_over_mean_balance_on"] = _imbalance(b)
        fig["speedup_1_to_ranks"] = med["one_rank"] / med["off"]
        fig["speedup_1_to_ranks_balance_off"] = med["one_rank"] / med["balance_off"]
        fig["balance_grip_force_max_rel_diff"] = _rel(b["grip_force"], c["grip_force"])
        if args.repeats > 1:
            each = {k: " ".join(f"{x:.1f}" for x in v) for k, v in walls.items()}
            print(f"load-path wall, median of {args.repeats}: " + ", ".join(
                f"{k} {med[k]:.1f} s ({each[k]})" for k in walls))
        print(f"balance ({R} ranks): busy time max/mean {fig['busy_max_over_mean_balance_off']:.3f}"
              f" (off) -> {fig['busy_max_over_mean_balance_on']:.3f} (on, {b['moved']} solves "
              f"moved); speed-up 1 -> {R} ranks {fig['speedup_1_to_ranks']:.2f} x (balance on), "
              f"{fig['speedup_1_to_ranks_balance_off']:.2f} x (off); grip force 1 vs {R} ranks "
              f"within {fig['balance_grip_force_max_rel_diff']:.1e} (relative)")
        _write(result, args)
    if "regions" in parts:
        runs["regions"] = launch(args, "case2_regions", R, base)
        a, b = runs["off"], runs["regions"]
        err = [(x - y) / y for x, y in zip(b["grip_force"], a["grip_force"])]
        fig["regions_grip_force_rel_error"] = err
        fig["regions_micro_busy_ratio"] = sum(a["micro_busy_s_per_rank"]) / max(
            sum(b["micro_busy_s_per_rank"]), 1e-300)
        fig["regions_wall_ratio"] = a["path_wall_s"] / b["path_wall_s"]
        print("regions (middle third affine): grip force error vs all-network per step: "
              + " ".join(f"{100 * e:+.1f}%" for e in err)
              + f"; micro time {fig['regions_micro_busy_ratio']:.2f} x less, load-path wall "
                f"{fig['regions_wall_ratio']:.2f} x less")
        _write(result, args)
    out = _write(result, args)
    if out:
        print(f"wrote {out}")
    return 0


def _write(result: dict, args):
    """(Re)write the results file (after every part, so a long run keeps what it measured)."""
    if args.no_write:
        return None
    tag = f"-{args.tag}" if args.tag else ""
    out = ROOT / "benchmarks" / "results" / f"bench_reuse-{result['date']}{tag}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1))
    return out


if __name__ == "__main__":
    sys.exit(main())

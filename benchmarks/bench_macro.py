"""Benchmark: the FE² macro loop.

Usage::

    /usr/bin/python3 benchmarks/bench_macro.py [--fibrils 500] [--mesh 9 15] [--strain 0.02]
        [--K 0.5] [--ranks 1 2] [--skip-network] [--skip-analytic] [--no-write]

Two parts, each run serially and under ``mpirun -n 2`` (the script launches itself):

1. **network**: Case-2 geometry (3 x 5 mm) on a ``--mesh`` quad mesh with one seeded
   ``--fibrils`` RVE (κ = 0.3 about 88°) at every Gauss point, Q and the higher-order mode on.
   Two load steps of ``--strain``/2 each; the second (warm) step is the one reported. Time per
   macro Newton iteration split into micro / assembly / solve / communication / other (per rank,
   from the solver's stage timers), plus micro point evaluations and iterations.
2. **analytic**: FE² with the closed-form neo-Hooke point model against the plain UFL solve of
   the same problem (same mesh, rule, grips, SNES, load path), on 9 x 15 and 64 x 64 meshes:
   wall time of the whole load path (best of 3, JIT warm) and the overhead ratio (target < 2).

Prints a table and writes ``benchmarks/results/bench_macro-<date>.json`` with the machine.
"""
from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
PY = "/usr/bin/python3"


def machine_info() -> dict:
    """The shared machine record (fe2_dolfinx.provenance), with ``host`` as before."""
    from fe2_dolfinx.provenance import machine_info as _mi
    info = _mi()
    info["host"] = info["node"]
    return info


# ---------------------------------------------------------------------- children (under MPI)
def _grips(msh, ux):
    from fe2_dolfinx.macro.build import side_facets
    from fe2_dolfinx.macro.problem import Grip
    return [Grip("left", side_facets(msh, "left"), (0.0, 0.0)),
            Grip("right", side_facets(msh, "right"), (ux, 0.0))]


def child_network(args) -> dict:
    from mpi4py import MPI

    from fe2_dolfinx.macro.build import build_fe2, rectangle
    from fe2_dolfinx.macro.solver import LoadPath
    from fe2_dolfinx.micro.registry import create_model
    comm = MPI.COMM_WORLD
    t0 = time.perf_counter()
    model = create_model("network", generate={"fibrils": args.fibrils, "kappa": 0.3,
                                              "mean_angle": 88.0, "seed": 1},
                         K=args.K, averaging_length=0.1)
    t_model = time.perf_counter() - t0
    msh = rectangle(comm, (3.0, 5.0), tuple(args.mesh))
    S = build_fe2(msh, [("tissue", model, None)], _grips(msh, args.strain * 3.0), use_Q=True,
                  use_H=True, snes_options={"snes_rtol": 1e-8, "snes_atol": 1e-8,
                                            "snes_max_it": 12},
                  load_path=LoadPath(initial_step=0.5, max_step=0.5, growth=1.0),
                  prefix="bench_")
    t_build = time.perf_counter() - t0 - t_model
    recs = S.solver.solve()
    steps = []
    for r in recs:
        its = max(r.snes_iterations, 1)
        steps.append({
            "step": r.step, "load": r.load, "snes_iterations": r.snes_iterations,
            "residual_history": r.residual_history, "cutbacks": r.cutbacks,
            "micro_point_evaluations": r.micro_point_evaluations,
            "micro_iterations": r.micro_iterations, "micro_failures": r.micro_failures,
            "wall_s": r.wall,
            "per_iteration_s": {k: [t / its for t in v] for k, v in r.timings.items()},
            "step_s": r.timings})
    return {"ranks": comm.size, "mesh": list(args.mesh), "fibrils": args.fibrils,
            "free_nodes": int(model.topo.nf), "K": args.K, "strain": args.strain,
            "gauss_points": int(msh.topology.index_map(2).size_global * S.rule.nq),
            "model_build_s": t_model, "fe_build_s": t_build, "steps": steps}


def child_analytic(args) -> dict:
    from dolfinx import fem
    from mpi4py import MPI

    from fe2_dolfinx.macro.build import build_fe2, rectangle
    from fe2_dolfinx.macro.reference import NeoHookeanUFLProblem
    from fe2_dolfinx.macro.solver import LoadPath, MacroSolver
    from fe2_dolfinx.micro.analytic import NeoHookean
    comm = MPI.COMM_WORLD
    out = []
    opts = {"snes_rtol": 1e-10, "snes_atol": 1e-11}
    for div in ((9, 15), (64, 64)):
        best = {"fe2": float("inf"), "ufl": float("inf")}
        its = {}
        for rep in range(3):
            msh = rectangle(comm, (3.0, 5.0), div)
            grips = _grips(msh, 1.5)
            path = LoadPath(initial_step=0.1, max_step=0.1, growth=1.0)
            S = build_fe2(msh, [("all", NeoHookean(1.0, 2.0), None)], grips,
                          snes_options=opts, load_path=path, prefix=f"a{rep}_")
            u = fem.Function(S.V)
            ref = MacroSolver(NeoHookeanUFLProblem(S.V, u, grips, S.rule, 1.0, 2.0), path,
                              opts, prefix=f"r{rep}_")
            for tag, solver in (("fe2", S.solver), ("ufl", ref)):
                comm.barrier()
                t = time.perf_counter()
                recs = solver.solve()
                dt = comm.allreduce(time.perf_counter() - t, op=MPI.MAX)
                best[tag] = min(best[tag], dt)
                its[tag] = sum(r.snes_iterations for r in recs)
                if tag == "fe2":
                    stage = {k: sum(sum(r.timings[k]) for r in recs) / comm.size
                             for k in recs[0].timings}
        out.append({"mesh": list(div), "dofs": int(S.V.dofmap.index_map.size_global * 2),
                    "fe2_s": best["fe2"], "ufl_s": best["ufl"],
                    "ratio": best["fe2"] / best["ufl"], "newton_iterations": its,
                    "fe2_stage_s_mean_rank": stage})
    return {"ranks": comm.size, "cases": out}


# ---------------------------------------------------------------------- parent
def launch(part: str, ranks: int, args) -> dict:
    with tempfile.TemporaryDirectory() as td:
        res = Path(td) / "res.json"
        cmd = [PY, str(Path(__file__).resolve()), "--child", part, "--result", str(res),
               "--fibrils", str(args.fibrils), "--mesh", *map(str, args.mesh),
               "--strain", str(args.strain), "--K", str(args.K)]
        if ranks > 1:
            cmd = ["mpirun", "-n", str(ranks)] + cmd
        env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
                   PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        t = time.perf_counter()
        subprocess.run(cmd, check=True, env=env, stdin=subprocess.DEVNULL)
        d = json.loads(res.read_text())
        d["launch_wall_s"] = time.perf_counter() - t
        d["loadavg_after"] = os.getloadavg()   # the machine may be shared: say how busy it was
        return d


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--fibrils", type=int, default=500)
    ap.add_argument("--mesh", type=int, nargs=2, default=[9, 15])
    ap.add_argument("--strain", type=float, default=0.02)
    ap.add_argument("--K", type=float, default=0.5)
    ap.add_argument("--ranks", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--skip-network", action="store_true")
    ap.add_argument("--skip-analytic", action="store_true")
    ap.add_argument("--no-write", action="store_true")
    ap.add_argument("--child", choices=["network", "analytic"], help=argparse.SUPPRESS)
    ap.add_argument("--result", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)

    if args.child:
        import logging
        logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(name)s: %(message)s")
        logging.getLogger("fe2_dolfinx.macro.solver").setLevel(logging.INFO)   # step progress
        d = child_network(args) if args.child == "network" else child_analytic(args)
        from mpi4py import MPI
        if MPI.COMM_WORLD.rank == 0:
            Path(args.result).write_text(json.dumps(d))
        return 0

    result = {"benchmark": "bench_macro", "date": datetime.date.today().isoformat(),
              "machine": machine_info(), "loadavg_before": os.getloadavg(), "args": vars(args),
              "network": [], "analytic": []}
    for n in args.ranks:
        if not args.skip_network:
            d = launch("network", n, args)
            result["network"].append(d)
            last = d["steps"][-1]
            pi = {k: max(v) for k, v in last["per_iteration_s"].items()}
            print(f"network  ranks {n}: {d['gauss_points']} Gauss points x {d['fibrils']} fibrils "
                  f"({d['free_nodes']} free nodes); warm step: {last['snes_iterations']} Newton "
                  f"its, per iteration (max over ranks) " +
                  ", ".join(f"{k} {v:.3f} s" for k, v in pi.items()) +
                  f"; micro its {last['micro_iterations']}; |R| " +
                  " ".join(f"{h:.1e}" for h in last["residual_history"]), flush=True)
            _write(result, args)
        if not args.skip_analytic:
            d = launch("analytic", n, args)
            result["analytic"].append(d)
            for c in d["cases"]:
                print(f"analytic ranks {n}: mesh {c['mesh']} ({c['dofs']} dofs): FE2 "
                      f"{c['fe2_s']:.3f} s, UFL {c['ufl_s']:.3f} s, ratio {c['ratio']:.2f} "
                      f"(Newton its {c['newton_iterations']})", flush=True)
            _write(result, args)
    out = _write(result, args)
    if out:
        print(f"wrote {out}")
    return 0


def _write(result: dict, args):
    """(Re)write the results file (after every part, so a long run keeps what it measured)."""
    if args.no_write:
        return None
    out = ROOT / "benchmarks" / "results" / f"bench_macro-{result['date']}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1))
    return out


if __name__ == "__main__":
    sys.exit(main())

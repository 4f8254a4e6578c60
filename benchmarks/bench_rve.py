"""Benchmark: the network RVE's two backends side by side — compiled (numba) against the numpy
reference — on scene 2's drive, in one run.

Usage::

    python benchmarks/bench_rve.py [--sizes 130 270 500 850 1130] [--points 64] [--repeats 3]
                                   [--rotation energy|chord] [--K 0.005] [--out FILE] [--no-write]

For each size (nucleated fibrils; scene 2's law: von Mises κ = 0.3 about 88°, seed 1, cleaned
with merge_tol = 1e-3; exponential law α = 40, β = 6, cap at macro stretch + 0.05, K = 0.005,
energy rotation, averaging length 0.1):

* generation: ``generate_network`` + ``clean_network`` CPU time;
* cold solve, per backend: one point from the undeformed state to
  ``F0 = diag(1.05, 0.99)`` with the bilinear mode ``H0`` (H_011 = H_010 = 0.05), stress only;
* warm step with tangent, per backend: the converged state (with its sensitivities) copied to
  ``--points`` points (one batch), each driven to ``F0 + δ`` with a random ``|δ_ij| ≤ 1e-3``
  (the size of a macro Newton correction; the same draw for both backends), P, Q and the
  12-column tangents (dP/dF, dP/dH, dQ/dF, dQ/dH): CPU ms per Gauss point, the median of
  ``--repeats`` repetitions, the two backends interleaved (A, B, A, B, ...) so that the ratio
  survives a noisy machine;
* ms per micro iteration of the warm step, and how it splits into assembly (forces and
  stiffness), factorisation and triangular solves (timed by wrapping those calls);
* the iteration counts of both backends (the same numbers: the same Newton paths) and the
  largest relative difference of P and dP/dF between them;
* persistent state in bytes per point.

Times are CPU seconds of this process (``time.process_time``, one BLAS thread): on a shared
machine that is the one-core time. Prints a table, and as its last line
``speedup compiled/reference, warm step with tangent, 500 fibrils: N.N x``; writes
``benchmarks/results/bench_rve-<date>.json`` with the machine information and git commit.

Targets (issue 15, one core, 500 fibrils): speed-up ≥ 8×; ≤ 2 ms per micro iteration; state
< 100 kB per point.
"""
from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

import numpy as np  # noqa: E402

from fe2_dolfinx.micro.backend import backend_report  # noqa: E402
from fe2_dolfinx.micro.clean import clean_network  # noqa: E402
from fe2_dolfinx.micro.generate import GENERATOR_VERSION, generate_network  # noqa: E402
from fe2_dolfinx.micro.laws import AngularSpring, ExponentialLaw  # noqa: E402
from fe2_dolfinx.micro.protocol import Kinematics, Want  # noqa: E402
from fe2_dolfinx.micro.rve import NetworkRVE  # noqa: E402
from fe2_dolfinx.provenance import git_commit, git_dirty, machine_info  # noqa: E402

TARGETS = {"speedup_500": 8.0, "ms_per_iteration_500": 2.0, "state_bytes_per_point": 100_000}
BACKENDS = ("numpy", "numba")
F0 = np.array([[1.05, 0.0], [0.0, 0.99]])
H0 = np.zeros((1, 2, 2, 2))
H0[0, 0, 0, 1] = H0[0, 0, 1, 0] = 0.05
WANT = Want(tangent=True, Q=True)


class Stopwatch:
    """CPU time spent in the wrapped calls of one mechanics object (assembly, factorisation,
    solves), per category."""

    def __init__(self, mech):
        self.t = {"assembly": 0.0, "factorisation": 0.0, "solve": 0.0}
        self.mech = mech
        ev, fz = mech.evaluate, mech.factorize
        watch = self

        def evaluate(*a, **k):
            c0 = time.process_time()
            try:
                return ev(*a, **k)
            finally:
                watch.t["assembly"] += time.process_time() - c0

        def factorize(*a, **k):
            c0 = time.process_time()
            lu = fz(*a, **k)
            watch.t["factorisation"] += time.process_time() - c0
            solve = lu.solve

            def timed_solve(*a, **k):
                c1 = time.process_time()
                try:
                    return solve(*a, **k)
                finally:
                    watch.t["solve"] += time.process_time() - c1
            lu.solve = timed_solve
            return lu
        object.__setattr__(mech, "evaluate", evaluate)
        object.__setattr__(mech, "factorize", factorize)

    def reset(self):
        for k in self.t:
            self.t[k] = 0.0


def bench_size(nf: int, args) -> dict:
    row = {"n_fibrils": nf}
    c0 = time.process_time()
    net, _ = clean_network(generate_network(nf, 0.3, 88.0, 1), merge_tol=1e-3)
    row["generate_clean_s"] = time.process_time() - c0
    models = {b: NetworkRVE(net, law=ExponentialLaw(alpha=40.0, beta=6.0),
                            angular=AngularSpring(K=args.K), rotation=args.rotation, cap="macro",
                            averaging_length=0.1, backend=b) for b in BACKENDS}
    assert [models[b].backend for b in BACKENDS] == list(BACKENDS), "numba is not available"
    topo = models["numba"].topo
    row.update(n_nodes=net.n_nodes, n_segments=net.n_segments, n_free_dofs=int(topo.nf),
               n_angular_pairs=int(len(topo.triples)),
               nnz_Kii=int(len(topo.blocks["ii"]["indices"])))
    c0 = time.process_time()
    row["nnz_L"] = topo.ldl_symbolic.nnz_L
    row["symbolic_s"] = time.process_time() - c0
    n = args.points
    rng = np.random.default_rng(1)
    F = F0[None] + rng.uniform(-1e-3, 1e-3, (n, 2, 2))
    H = np.repeat(H0, n, axis=0)
    states, res, watch = {}, {b: {"cpu": [], "wall": []} for b in BACKENDS}, {}
    for b, m in models.items():
        c0 = time.process_time()
        r = m.evaluate(Kinematics(F0[None], H0), m.initial_state(1), Want(tangent=False))
        rt = m.evaluate(Kinematics(F0[None], H0), r.state, WANT)
        res[b].update(cold_s=time.process_time() - c0, cold_iterations=int(r.iterations[0]),
                      cold_converged=bool(r.converged[0] and rt.converged[0]))
        states[b] = rt.state.take(np.zeros(n, int))
        watch[b] = Stopwatch(m.mech)
    resp = {}
    for _ in range(args.repeats):
        for b, m in models.items():
            watch[b].reset()
            t0, c0 = time.perf_counter(), time.process_time()
            resp[b] = m.evaluate(Kinematics(F, H), states[b], WANT)
            res[b]["cpu"].append(time.process_time() - c0)
            res[b]["wall"].append(time.perf_counter() - t0)
            res[b].setdefault("split", []).append(dict(watch[b].t))
    for b in BACKENDS:
        r = res[b]
        its = int(resp[b].iterations.sum())
        cpu = statistics.median(r["cpu"])
        k = r["cpu"].index(sorted(r["cpu"])[len(r["cpu"]) // 2])
        split = r.pop("split")[k]
        r.update(ms_per_point=1e3 * cpu / n, wall_ms_per_point=1e3 * statistics.median(r["wall"]) / n,
                 iterations=its, mean_iterations=its / n,
                 iteration_histogram=np.bincount(resp[b].iterations).tolist(),
                 converged=int(resp[b].converged.sum()), stable=int(resp[b].stable.sum()),
                 ms_per_iteration=1e3 * cpu / max(its, 1),
                 ms_per_iteration_split={k2: 1e3 * v / max(its, 1) for k2, v in split.items()},
                 state_bytes_per_point=resp[b].state.nbytes / n)
        row[b] = r
    a, c = resp["numpy"], resp["numba"]
    row["same_iterations"] = bool(np.array_equal(a.iterations, c.iterations))
    row["P_rel_diff"] = float(np.max(np.abs(a.P - c.P)) / np.max(np.abs(a.P)))
    row["dPdF_rel_diff"] = float(np.max(np.abs(a.dPdF - c.dPdF)) / np.max(np.abs(a.dPdF)))
    row["speedup"] = row["numpy"]["ms_per_point"] / row["numba"]["ms_per_point"]
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[130, 270, 500, 850, 1130])
    ap.add_argument("--points", type=int, default=64, help="Gauss points in the warm batch")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--K", type=float, default=0.005, help="rotational stiffness (scene 2)")
    ap.add_argument("--rotation", choices=("energy", "chord"), default="energy")
    ap.add_argument("--out", default=None, help="JSON path (default benchmarks/results/bench_rve-<date>.json)")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args(argv)
    t_all, c_all = time.perf_counter(), time.process_time()
    rows = []
    for nf in args.sizes:
        row = bench_size(nf, args)
        rows.append(row)
        print(f"{nf:5d} fibrils: reference {row['numpy']['ms_per_point']:.2f} ms/pt, compiled "
              f"{row['numba']['ms_per_point']:.2f} ms/pt ({row['speedup']:.1f} x), same "
              f"iterations {row['same_iterations']}, P diff {row['P_rel_diff']:.1e}", flush=True)
    print()
    print("warm step with tangent (P, Q, 12-column tangents), CPU ms per Gauss point, batch of "
          f"{args.points}, {args.rotation} rotation, K = {args.K:g}")
    print(f"{'fibrils':>7} {'free dofs':>9} {'nnz L':>7} {'ref ms/pt':>9} {'cmp ms/pt':>9} "
          f"{'speedup':>7} {'its/pt':>6} {'ref ms/it':>9} {'cmp ms/it':>9} {'asm':>5} {'fact':>5} "
          f"{'solve':>5} {'state kB':>8} {'dP rel':>8}")
    for r in rows:
        sp_ = r["numba"]["ms_per_iteration_split"]
        print(f"{r['n_fibrils']:7d} {r['n_free_dofs']:9d} {r['nnz_L']:7d} "
              f"{r['numpy']['ms_per_point']:9.2f} {r['numba']['ms_per_point']:9.2f} "
              f"{r['speedup']:6.1f}x {r['numba']['mean_iterations']:6.2f} "
              f"{r['numpy']['ms_per_iteration']:9.2f} {r['numba']['ms_per_iteration']:9.2f} "
              f"{sp_['assembly']:5.2f} {sp_['factorisation']:5.2f} {sp_['solve']:5.2f} "
              f"{r['numba']['state_bytes_per_point'] / 1e3:8.1f} {r['dPdF_rel_diff']:8.1e}")
    print("(ms/it: CPU ms per micro iteration; asm / fact / solve: the compiled backend's "
          "assembly, factorisation and solves per iteration)")
    verdict = {}
    r500 = [r for r in rows if r["n_fibrils"] == 500]
    if r500:
        r = r500[0]
        verdict = {"speedup_500": [r["speedup"], r["speedup"] >= TARGETS["speedup_500"]],
                   "ms_per_iteration_500": [r["numba"]["ms_per_iteration"],
                                            r["numba"]["ms_per_iteration"] <= TARGETS["ms_per_iteration_500"]],
                   "state_bytes_per_point": [r["numba"]["state_bytes_per_point"],
                                             r["numba"]["state_bytes_per_point"] < TARGETS["state_bytes_per_point"]]}
    record = {"benchmark": "bench_rve", "date": datetime.datetime.now(datetime.timezone.utc).isoformat(),
              "command": " ".join([Path(sys.argv[0]).name] + list(sys.argv[1:] if argv is None else argv)),
              "git_commit": git_commit(), "git_dirty": git_dirty(), "machine": {**machine_info(), "generator": GENERATOR_VERSION},
              "backend": backend_report(),
              "model": {"law": "exponential alpha=40 beta=6", "cap": "macro + 0.05",
                        "rotation": args.rotation, "K": args.K, "averaging_length": 0.1,
                        "network": "kappa 0.3 about 88 deg, seed 1, merge_tol 1e-3",
                        "F0": F0.tolist(), "H0": H0[0].tolist(),
                        "warm_perturbation": "uniform |dF_ij| <= 1e-3", "points": args.points},
              "targets": TARGETS, "verdict": verdict, "results": rows,
              "seconds": time.perf_counter() - t_all, "cpu_seconds": time.process_time() - c_all,
              "load_average": list(os.getloadavg())}
    if not args.no_write:
        d = ROOT / "benchmarks" / "results"
        d.mkdir(parents=True, exist_ok=True)
        path = Path(args.out) if args.out else d / f"bench_rve-{datetime.date.today().isoformat()}.json"
        path.write_text(json.dumps(record, indent=1) + "\n")
        print(f"wrote {path}")
    if verdict:
        print("targets (one core):", json.dumps(verdict))
        print(f"speedup compiled/reference, warm step with tangent, 500 fibrils: "
              f"{r500[0]['speedup']:.1f} x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

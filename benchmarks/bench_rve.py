"""Benchmark: the network RVE on one core — generation, cold solve, warm batched step with
tangent, state size, and a plain scipy.optimize solution of the same equilibrium.

Usage::

    python benchmarks/bench_rve.py [--sizes 130 270 500] [--points 100] [--K 0.01]
                                   [--scipy-sizes 130 270] [--scipy-timeout 60] [--no-write]

For each size (number of nucleated fibrils; isotropic, seed 0, cleaned with merge_tol = 1e-3):

* generation: median wall time of ``generate_network`` + ``clean_network`` over 3 seeds;
* cold solve: one point from the undeformed state to ``F = diag(1.02, 1)`` (2 % extension,
  lateral side held), stress only: time, Newton iterations, ms per iteration;
* warm step with tangent, batched: the converged state of that point (with its
  sensitivities) copied to ``--points`` points, each driven to ``F0 + δ`` with a random
  ``|δ_ij| ≤ 1e-3`` (the size of a macro Newton correction), stress + dP/dF: ms per Gauss
  point (median of 3 repetitions), iterations, converged count;
* persistent state: ``resp.state.nbytes / n`` bytes per point;
* scipy (K = ``--K`` and ``--scipy-K``): ``scipy.optimize.root`` on the free-node residual ``mech.evaluate(x)["g"][free]`` of
  the same network, law and cap, from the same (affine) initial guess, with method ``hybr``
  (MINPACK, finite-difference dense Jacobian) and ``krylov`` (Newton-Krylov, matrix-free):
  time, residual reached (max |g_free| / α), and max |P − P_engine| / max |P_engine| against
  the engine's cold solve of the same problem (timed alongside). Only
  for ``--scipy-sizes`` (dense FD Jacobians grow as n³), each with a time limit.

The model is the paper's: exponential law α = 40, β = 6, cap at macro stretch + 0.05, chord
rotation model (``--rotation chord``, the default; ``energy`` the conservative alternative) with
K = ``--K`` (0.01 default: the hard, nearly floppy case). Prints a table and
writes ``benchmarks/results/bench_rve-<date>.json`` with the machine information. BLAS threads
are set to 1 before numpy is imported (one-core figures). Times are **CPU seconds of this
process** (``time.process_time``), which for a one-thread run is the one-core time even on a
shared, loaded machine; wall times of the cold and warm solves are recorded alongside.

Targets (issue 3, one core): 500-fibril generation < 1 s; warm step with tangent < 5 ms per
Gauss point (batched); state < 100 kB per point.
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
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import scipy  # noqa: E402
from scipy import optimize  # noqa: E402

from fe2_dolfinx.micro.clean import clean_network  # noqa: E402
from fe2_dolfinx.micro.generate import GENERATOR_VERSION, generate_network  # noqa: E402
from fe2_dolfinx.micro.laws import AngularSpring, ExponentialLaw  # noqa: E402
from fe2_dolfinx.micro.protocol import Kinematics, Want  # noqa: E402
from fe2_dolfinx.micro.rve import NetworkRVE  # noqa: E402

TARGETS = {"generate_500_s": 1.0, "warm_ms_per_point": 5.0, "state_bytes_per_point": 100_000}
F0 = np.array([[1.02, 0.0], [0.0, 1.0]])


def machine_info() -> dict:
    """Machine record (fe2_dolfinx.provenance) plus what this benchmark depends on."""
    from fe2_dolfinx.provenance import machine_info as _mi
    return {**_mi(), "generator": GENERATOR_VERSION}


class _Timeout(Exception):
    pass


def scipy_solve(rve, F, method, timeout):
    """scipy.optimize.root on the free-node residual; returns a result dict."""
    mech, topo = rve.mech, rve.topo
    X = rve.network.nodes
    x0 = 0.5 + (X - 0.5) @ F.T                   # the engine's cold initial guess (affine)
    cap = rve._caps(F[None])[0]
    fd = topo.fdofs
    base = x0.reshape(1, -1).copy()
    scale = mech.force_scale
    t0, c0 = time.perf_counter(), time.process_time()
    nfev = [0]

    def fun(xf):
        if time.process_time() - c0 > timeout:
            raise _Timeout
        nfev[0] += 1
        x = base.copy()
        x[0, fd] = xf
        g = mech.evaluate(x.reshape(1, -1, 2), cap, need_K=False)["g"][0, fd]
        return g / scale if np.all(np.isfinite(g)) else np.full(len(fd), 1e6)

    out = {"method": method, "n_free_dofs": int(len(fd))}
    try:
        if method == "hybr":
            sol = optimize.root(fun, base[0, fd], method="hybr",
                                options={"xtol": 1e-12, "maxfev": 1_000_000})
        else:
            sol = optimize.root(fun, base[0, fd], method="krylov",
                                options={"fatol": 1e-9, "maxiter": 2000})
        xf = sol.x
        out["success"] = bool(sol.success)
        out["message"] = str(sol.message)[:200]
    except _Timeout:
        out["success"] = False
        out["message"] = f"stopped at the time limit of {timeout:g} s"
        return dict(out, seconds=time.process_time() - c0, nfev=nfev[0], residual=None,
                    P=None, P_rel_diff=None)
    seconds = time.process_time() - c0
    x = base.copy()
    x[0, fd] = xf
    g = mech.evaluate(x.reshape(1, -1, 2), cap, need_K=False)["g"][0]
    res = float(np.max(np.abs(g[fd])) / scale)
    fb = g[topo.bdofs].reshape(-1, 2)
    P = np.einsum("bi,bJ->iJ", fb, rve.Y_b) / rve.averaging_length
    return dict(out, seconds=seconds, nfev=nfev[0], residual=res, P=P.tolist())


def bench_size(nf, args):
    row = {"n_fibrils": nf}
    # generation (+ clean-up), 3 seeds
    tg = []
    for seed in range(3):
        c0 = time.process_time()
        raw = generate_network(nf, 0.0, 0.0, seed)
        c1 = time.process_time()
        net, _ = clean_network(raw, merge_tol=1e-3)
        tg.append((c1 - c0, time.process_time() - c1))
        if seed == 0:
            net0 = net
    row["generate_median_s"] = statistics.median(t for t, _ in tg)   # CPU seconds
    row["clean_median_s"] = statistics.median(c for _, c in tg)
    net = net0
    rve = NetworkRVE(net, law=ExponentialLaw(alpha=40.0, beta=6.0),
                     angular=AngularSpring(K=args.K), rotation=args.rotation, cap="macro")
    row.update(n_nodes=net.n_nodes, n_segments=net.n_segments, n_free_dofs=int(rve.topo.nf),
               n_angular_pairs=int(len(rve.topo.triples)))
    # cold solve, stress only
    st0 = rve.initial_state(1)
    t0, c0 = time.perf_counter(), time.process_time()
    r = rve.evaluate(Kinematics(F0[None]), st0, Want(tangent=False))
    tc, cc = time.process_time() - c0, time.perf_counter() - t0
    its = int(r.iterations[0])
    row.update(cold_s=tc, cold_wall_s=cc, cold_iterations=its, cold_converged=bool(r.converged[0]),
               cold_ms_per_iteration=1e3 * tc / max(its, 1), cold_residual=float(r.residual[0]),
               P_engine=r.P[0].tolist())
    # converged state with sensitivities, then a warm batched step with tangent
    rt = rve.evaluate(Kinematics(F0[None]), r.state, Want(tangent=True))
    n = args.points
    state = rt.state.take(np.zeros(n, int))
    rng = np.random.default_rng(1)
    times, walls, resp = [], [], None
    for rep in range(3):
        F = F0[None] + rng.uniform(-1e-3, 1e-3, (n, 2, 2))
        t0, c0 = time.perf_counter(), time.process_time()
        resp = rve.evaluate(Kinematics(F), state, Want(tangent=True))
        times.append(time.process_time() - c0)
        walls.append(time.perf_counter() - t0)
    tw = statistics.median(times)
    row.update(warm_points=n, warm_s=tw, warm_ms_per_point=1e3 * tw / n,
               warm_wall_ms_per_point=1e3 * statistics.median(walls) / n,
               warm_factorizations=int(resp.info.get("factorizations", -1)),
               warm_converged=int(resp.converged.sum()),
               warm_mean_iterations=float(resp.iterations.mean()),
               warm_max_iterations=int(resp.iterations.max()),
               state_bytes_per_point=resp.state.nbytes / n,
               state_arrays={k: [list(a.shape[1:]), str(a.dtype)] for k, a in resp.state.arrays.items()})
    # scipy.optimize on the same equilibrium (the chosen K and a stiff K = 10)
    row["scipy"] = []
    if nf in args.scipy_sizes:
        for K in dict.fromkeys([args.K] + list(args.scipy_K)):
            rk = rve if K == args.K else NetworkRVE(
                net, law=ExponentialLaw(alpha=40.0, beta=6.0), angular=AngularSpring(K=K),
                rotation=args.rotation, cap="macro")
            c0 = time.process_time()
            re = rk.evaluate(Kinematics(F0[None]), rk.initial_state(1), Want(tangent=False))
            engine = {"method": "engine (damped Newton, sparse LU)", "K": K,
                      "seconds": time.process_time() - c0, "nfev": int(re.iterations[0]),
                      "success": bool(re.converged[0]), "residual": float(re.residual[0]),
                      "P": re.P[0].tolist(), "P_rel_diff": 0.0}
            row["scipy"].append(engine)
            Pe = re.P[0]
            for method in ("hybr", "krylov"):
                s = scipy_solve(rk, F0, method, args.scipy_timeout)
                s["K"] = K
                if s["P"] is not None:
                    s["P_rel_diff"] = float(np.max(np.abs(np.array(s["P"]) - Pe)) / np.max(np.abs(Pe)))
                row["scipy"].append(s)
    return row


def _fmt(v, f):
    return "-" if v is None else format(v, f)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[130, 270, 500],
                    help="fibril counts (default 130 270 500; the paper's range is 130-1130)")
    ap.add_argument("--points", type=int, default=100, help="Gauss points in the warm batch")
    ap.add_argument("--K", type=float, default=0.01, help="rotational stiffness (default 0.01)")
    ap.add_argument("--rotation", choices=("chord", "energy"), default="chord",
                    help="rotation model (default chord, the paper's eq. 16)")
    ap.add_argument("--scipy-sizes", type=int, nargs="*", default=[130, 270],
                    help="sizes that also get the scipy.optimize comparison (default 130 270)")
    ap.add_argument("--scipy-K", type=float, nargs="*", default=[10.0],
                    help="further K values for the scipy comparison (default 10)")
    ap.add_argument("--scipy-timeout", type=float, default=30.0,
                    help="time limit per scipy solve in seconds (default 30)")
    ap.add_argument("--out", default=None, help="JSON path (default benchmarks/results/bench_rve-<date>.json)")
    ap.add_argument("--no-write", action="store_true", help="do not write the JSON record")
    args = ap.parse_args(argv)

    rows = []
    t_all, c_all = time.perf_counter(), time.process_time()
    for nf in args.sizes:
        row = bench_size(nf, args)
        rows.append(row)
        print(f"{nf:5d} fibrils: gen {row['generate_median_s']:.3f} s, cold {row['cold_s']:.3f} s "
              f"({row['cold_iterations']} its), warm {row['warm_ms_per_point']:.2f} ms/pt, "
              f"state {row['state_bytes_per_point'] / 1e3:.1f} kB/pt", flush=True)
        for s in row["scipy"]:
            print(f"       K {s['K']:g} {s['method']}: {s['seconds']:.2f} s, success {s['success']}, "
                  f"residual {_fmt(s['residual'], '.2e')}, P rel. diff "
                  f"{_fmt(s.get('P_rel_diff'), '.2e')}", flush=True)

    print()
    print("(CPU seconds of this process; one thread)")
    print(f"{'fibrils':>7} {'nodes':>6} {'free dofs':>9} {'gen s':>7} {'cold s':>7} {'cold its':>8} "
          f"{'ms/it':>6} {'warm ms/pt':>10} {'warm its':>8} {'conv':>7} {'state kB/pt':>11}")
    for r in rows:
        print(f"{r['n_fibrils']:7d} {r['n_nodes']:6d} {r['n_free_dofs']:9d} {r['generate_median_s']:7.3f} "
              f"{r['cold_s']:7.3f} {r['cold_iterations']:8d} {r['cold_ms_per_iteration']:6.1f} "
              f"{r['warm_ms_per_point']:10.2f} {r['warm_mean_iterations']:8.2f} "
              f"{r['warm_converged']:3d}/{r['warm_points']:<3d} {r['state_bytes_per_point'] / 1e3:11.1f}")
    sc = [(r["n_fibrils"], s) for r in rows for s in r["scipy"]]
    if sc:
        print()
        print(f"{'fibrils':>7} {'K':>5} {'method':>34} {'seconds':>8} {'nfev/its':>8} {'success':>7} "
              f"{'residual':>9} {'P rel diff':>10}")
        for nf, s in sc:
            print(f"{nf:7d} {s['K']:5g} {s['method']:>34} {s['seconds']:8.2f} {s['nfev']:8d} "
                  f"{str(s['success']):>7} {_fmt(s['residual'], '9.2e')} {_fmt(s.get('P_rel_diff'), '10.2e')}")
    verdict = {}
    r500 = [r for r in rows if r["n_fibrils"] == 500]
    if r500:
        verdict["generate_500_s"] = [r500[0]["generate_median_s"], r500[0]["generate_median_s"] < TARGETS["generate_500_s"]]
    verdict["warm_ms_per_point"] = {r["n_fibrils"]: [r["warm_ms_per_point"], r["warm_ms_per_point"] < TARGETS["warm_ms_per_point"]] for r in rows}
    verdict["state_bytes_per_point"] = {r["n_fibrils"]: [r["state_bytes_per_point"], r["state_bytes_per_point"] < TARGETS["state_bytes_per_point"]] for r in rows}
    print()
    print("targets (one core):", json.dumps(verdict))
    record = {"benchmark": "bench_rve", "date": datetime.datetime.now(datetime.timezone.utc).isoformat(),
              "command": " ".join([Path(sys.argv[0]).name] + list(sys.argv[1:] if argv is None else argv)),
              "machine": machine_info(),
              "model": {"law": "exponential alpha=40 beta=6", "cap": "macro + 0.05",
                        "rotation": args.rotation, "K": args.K, "F0": F0.tolist(),
                        "warm_perturbation": "uniform |dF_ij| <= 1e-3", "network": "isotropic, seed 0, merge_tol 1e-3"},
              "targets": TARGETS, "verdict": verdict, "results": rows,
              "seconds": time.perf_counter() - t_all, "cpu_seconds": time.process_time() - c_all,
              "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None}
    if not args.no_write:
        d = ROOT / "benchmarks" / "results"
        d.mkdir(parents=True, exist_ok=True)
        path = Path(args.out) if args.out else d / f"bench_rve-{datetime.date.today().isoformat()}.json"
        path.write_text(json.dumps(record, indent=1) + "\n")
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Benchmark: the whole-network reference's set-up and per-iteration cost vs sample size.

Usage::

    python benchmarks/bench_dns.py [--areas 1x1 2x2 3x3 6x10] [--fibrils 500] [--no-write]

For each sample (A x B averaging areas of the case2_dns law: κ = 0.3 about 88°, the given
fibrils per area, energy rotation, K = 0.005, left edge clamped, right edge gripped) it times,
on one core: growing and cleaning the network (``build_sample``), the engine set-up
(``WholeNetwork``: topology, mechanics), the fill-reducing order and the symbolic LDLᵀ (once per
topology), one assembly with stiffness, one numeric factorisation of K_ii and one solve, and
reports the free dofs and the factor's non-zeros. A Newton iteration of the energy descent
costs about one assembly, 1-2 factorisations (the shift search) and a solve, so iterations ×
this gives a run's cost (iterations per load step: ``docs/results.md``). Prints a table and
writes ``benchmarks/results/bench_dns-<date>.json`` with the machine information.
"""
from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from fe2_dolfinx.micro.dns import SampleGrip, WholeNetwork, build_sample  # noqa: E402
from fe2_dolfinx.micro.laws import AngularSpring, ExponentialLaw  # noqa: E402
from fe2_dolfinx.provenance import git_commit, git_dirty, machine_info  # noqa: E402


def _t(fn):
    c0, t0 = time.process_time(), time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0, time.process_time() - c0


def bench(a: float, b: float, fibrils: float, seed: int = 5) -> dict:
    grips = [SampleGrip("left", "left", (0.0, 0.0)), SampleGrip("right", "right", (0.1 * a, 0.0))]
    (net, which, _), w_build, c_build = _t(lambda: build_sample((a, b), fibrils, 0.3, 88.0, seed,
                                                                grips))
    m, w_model, c_model = _t(lambda: WholeNetwork(net, which, grips, ExponentialLaw(40.0, 6.0),
                                                  AngularSpring(K=0.005), rotation="energy"))
    topo = m.topo
    _, w_order, c_order = _t(lambda: topo.ii_order)
    sym, w_sym, c_sym = _t(lambda: topo.ldl_symbolic)
    m.mech.evaluate(m.X[None], m.caps(0.0), need_K=True)          # compiled kernels warm
    ev, w_asm, c_asm = _t(lambda: m.mech.evaluate(m.X[None], m.caps(0.0), need_K=True))
    vals = np.ascontiguousarray(ev["K"][:, topo.kslice("ii")])
    lu, w_fac, c_fac = _t(lambda: m.mech.factorize(vals))
    _, w_sol, c_sol = _t(lambda: lu.solve(np.ones((1, topo.nf))))
    return {"areas": [a, b], "fibrils_per_area": fibrils, "nodes": net.n_nodes,
            "segments": net.n_segments, "free_dofs": int(topo.nf), "nnz_L": int(sym.nnz_L),
            "wall_s": {"build": w_build, "model": w_model, "order": w_order, "symbolic": w_sym,
                       "assembly": w_asm, "factorisation": w_fac, "solve": w_sol},
            "cpu_s": {"build": c_build, "model": c_model, "order": c_order, "symbolic": c_sym,
                      "assembly": c_asm, "factorisation": c_fac, "solve": c_sol}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--areas", nargs="+", default=["1x1", "2x2", "3x3"])
    ap.add_argument("--fibrils", type=float, default=500.0)
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args(argv)
    rows = []
    print(f"{'areas':>7} {'nodes':>7} {'free dofs':>9} {'nnz(L)':>9} {'build':>7} {'set-up':>7} "
          f"{'order+sym':>9} {'assemble':>8} {'factor':>7} {'solve':>6}   (CPU s)")
    for spec in args.areas:
        a, b = (float(v) for v in spec.lower().split("x"))
        r = bench(a, b, args.fibrils)
        rows.append(r)
        c = r["cpu_s"]
        print(f"{spec:>7} {r['nodes']:7d} {r['free_dofs']:9d} {r['nnz_L']:9d} {c['build']:7.2f} "
              f"{c['model']:7.2f} {c['order'] + c['symbolic']:9.2f} {c['assembly']:8.3f} "
              f"{c['factorisation']:7.3f} {c['solve']:6.3f}", flush=True)
    rec = {"benchmark": "bench_dns", "date": datetime.date.today().isoformat(),
           "machine": machine_info(), "git_commit": git_commit(), "git_dirty": git_dirty(), "rows": rows}
    if not args.no_write:
        out = ROOT / "benchmarks" / "results" / f"bench_dns-{rec['date']}.json"
        out.write_text(json.dumps(rec, indent=1))
        print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

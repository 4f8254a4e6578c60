"""Benchmark: micromesh generation (and clean-up) time vs number of fibrils, on one core.

Usage::

    python benchmarks/bench_generate.py [--repeats 7] [--sizes 130 270 500 850 1130] [--no-write]

For each size the median (and min/max) wall time of ``generate_network`` over ``--repeats``
seeds is measured for an isotropic network (κ = 0) and for the paper's cross-loaded gel
(κ = 0.3 about 88°), plus ``clean_network`` on the generated network. Prints a table and writes
``benchmarks/results/bench_generate-<date>.json`` with the machine information. Set
``OMP_NUM_THREADS=1`` (done here before numpy is imported) so BLAS threads do not blur the
one-core figure; the generator does not use BLAS for its O(n²) work anyway.
"""
from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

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

from fe2_dolfinx.micro.clean import clean_network  # noqa: E402
from fe2_dolfinx.micro.generate import GENERATOR_VERSION, generate_network  # noqa: E402

TARGET_500_S = 1.0  # issue 3: a 500-fibril micromesh generated in under 1 s on one core


def machine_info() -> dict:
    """Machine record (fe2_dolfinx.provenance) plus what this benchmark depends on."""
    from fe2_dolfinx.provenance import machine_info as _mi
    return {**_mi(), "generator": GENERATOR_VERSION}


def time_it(fn, repeats):
    out = []
    for r in range(repeats):
        t0 = time.perf_counter()
        res = fn(r)
        out.append(time.perf_counter() - t0)
    return out, res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[130, 270, 500, 850, 1130])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--no-write", action="store_true", help="do not write the JSON record")
    args = ap.parse_args(argv)

    generate_network(50, 0.5, 0.0, 0)  # warm-up: imports, scipy.special
    cases = [("isotropic", 0.0, 0.0), ("gel k=0.3@88", 0.3, 88.0)]
    rows = []
    for n in args.sizes:
        for label, kappa, mu in cases:
            tg, net = time_it(lambda s: generate_network(n, kappa, mu, seed=s), args.repeats)
            tc, (cnet, _) = time_it(lambda s: clean_network(net), args.repeats)
            rows.append({
                "n_fibrils": n, "case": label, "kappa": kappa, "mean_angle_deg": mu,
                "generate_median_s": statistics.median(tg), "generate_min_s": min(tg),
                "generate_max_s": max(tg), "clean_median_s": statistics.median(tc),
                "n_nodes": net.n_nodes, "n_segments": net.n_segments,
                "n_nodes_clean": cnet.n_nodes, "n_segments_clean": cnet.n_segments,
                "repeats": args.repeats,
            })

    info = machine_info()
    print(f"# generate_network on {info['cpu']} (python {info['python']}, numpy {info['numpy']}); "
          f"median of {args.repeats} seeds")
    print(f"{'fibrils':>7} {'case':<14} {'nodes':>6} {'segs':>6} {'gen median':>11} "
          f"{'gen min':>9} {'gen max':>9} {'clean':>9}")
    for r in rows:
        print(f"{r['n_fibrils']:>7} {r['case']:<14} {r['n_nodes']:>6} {r['n_segments']:>6} "
              f"{r['generate_median_s'] * 1e3:>9.1f}ms {r['generate_min_s'] * 1e3:>7.1f}ms "
              f"{r['generate_max_s'] * 1e3:>7.1f}ms {r['clean_median_s'] * 1e3:>7.1f}ms")
    t500 = [r["generate_median_s"] for r in rows if r["n_fibrils"] == 500]
    if t500:
        ok = max(t500) < TARGET_500_S
        print(f"target: 500 fibrils < {TARGET_500_S:g} s: {'met' if ok else 'NOT met'} "
              f"({max(t500) * 1e3:.1f} ms)")

    if not args.no_write:
        now = datetime.datetime.now(datetime.timezone.utc)
        out = ROOT / "benchmarks" / "results" / f"bench_generate-{now:%Y-%m-%d}.json"
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps({"benchmark": "bench_generate", "date": now.isoformat(),
                                   "machine": info, "results": rows}, indent=1) + "\n")
        print(f"wrote {out.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

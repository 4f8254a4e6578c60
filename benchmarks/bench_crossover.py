"""Benchmark: the whole network against FE² by sample size, to 50 % (the cost crossover).

Usage::

    python benchmarks/bench_crossover.py [--areas 1x1 2x2 3x3] [--tag TAG] [--no-write]

For each sample of A x B averaging areas of scene 2 at the paper's density (``case2_dns``:
0.1 mm areas, 500 fibrils per area, κ = 0.3 about 88°, K = 0.005, energy rotation; left edge
clamped, right edge pulled by half the width: 50 %), it runs, one after the other, each as its
own process on one core: the whole network (``fe2 dns``) and FE² with one element per averaging
area and the scene's one micromesh (``fe2 run``). Recorded per sample: CPU and wall seconds of
each (the child processes' rusage), the whole network's free dofs and Newton iterations, FE²'s
micro iterations, and both grip forces at 50 % with FE²'s relative difference (one sample and
one micromesh draw: that difference is not FE²'s error, whose spread over draws and samples
``fe2 study speed-error case2_speed_error_small`` measures). Prints a table and writes
``benchmarks/results/bench_crossover-<date>[-TAG].json`` with the machine and commit.
``docs/results.md`` (the crossover) reads it.
"""
from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import csv  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import resource  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fe2_dolfinx.errors import InputError  # noqa: E402
from fe2_dolfinx.provenance import git_commit, git_dirty, machine_info  # noqa: E402

#: the averaging length of case2_dns (mm)
AREA = 0.1


def _sets(a: int, b: int) -> list:
    w, h = a * AREA, b * AREA
    return ["--set", f"mesh.size=[{w:.6g},{h:.6g}]", "--set", f"mesh.divisions=[{a},{b}]",
            "--set", f"bcs[1].displacement=[{w / 2:.6g},0.0]"]


def _child(cmd: list, log: Path) -> dict:
    """Run ``cmd``; its wall and CPU seconds (user + system of the child)."""
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    with open(log, "w") as f:
        p = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, cwd=ROOT)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if p.returncode not in (0, 3):
        raise RuntimeError(f"{' '.join(cmd)} exited {p.returncode} (log {log})")
    return {"wall_s": wall, "cpu_s": (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)}


def _last_force(forces_csv: Path) -> tuple[float, float, list]:
    rows = list(csv.DictReader(open(forces_csv, newline="")))
    return float(rows[-1]["load"]), float(rows[-1]["right_Rx"]), rows


def bench(a: int, b: int, work: Path) -> dict:
    fe2 = [sys.executable, "-m", "fe2_dolfinx.cli"]
    dns_out, run_out = work / f"dns_{a}x{b}", work / f"fe2_{a}x{b}"
    t_dns = _child(fe2 + ["dns", "case2_dns", *_sets(a, b), "--out", str(dns_out)],
                   work / f"dns_{a}x{b}.log")
    t_fe2 = _child(fe2 + ["run", "case2_dns", *_sets(a, b), "--out", str(run_out)],
                   work / f"fe2_{a}x{b}.log")
    lam_d, F_d, rows_d = _last_force(dns_out / "forces.csv")
    lam_f, F_f, rows_f = _last_force(run_out / "forces.csv")
    if abs(lam_d - 1.0) > 1e-9 or abs(lam_f - 1.0) > 1e-9:
        raise RuntimeError(f"{a}x{b}: a run stopped short of 50 % (whole network at load "
                           f"{lam_d}, FE² at {lam_f})")
    sample = json.loads((dns_out / "run.json").read_text()).get("sample", {})
    return {"areas": [a, b], "whole_network": {**t_dns, "free_dofs": sample.get("free_dofs"),
                                               "fibrils": sample.get("fibrils"),
                                               "newton_iterations": sum(int(r["newton_iterations"])
                                                                        for r in rows_d),
                                               "F_50": F_d},
            "fe2": {**t_fe2, "elements": a * b,
                    "micro_iterations": sum(int(r["micro_iterations"]) for r in rows_f),
                    "F_50": F_f},
            "F_50_fe2_vs_whole_network": F_f / F_d - 1.0,
            "cpu_ratio_whole_network_over_fe2": t_dns["cpu_s"] / t_fe2["cpu_s"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--areas", nargs="+", default=["1x1", "2x2", "3x3"])
    ap.add_argument("--tag", default="")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args(argv)
    sizes = []
    for spec in args.areas:
        try:
            a, b = (int(v) for v in spec.lower().split("x"))
        except ValueError:
            raise InputError(f"--areas: {spec!r}: expected AxB with whole numbers, e.g. 2x3")
        if a < 1 or b < 1:
            raise InputError(f"--areas: {spec!r}: expected at least one area each way")
        sizes.append((a, b))
    rec = {"benchmark": "bench_crossover", "date": datetime.date.today().isoformat(),
           "machine": machine_info(), "git_commit": git_commit(), "git_dirty": git_dirty(),
           "scene": "case2_dns", "rows": []}
    print(f"{'areas':>6} {'free dofs':>9} {'whole net CPU s':>15} {'FE² CPU s':>9} "
          f"{'ratio':>6} {'F50 FE²/net - 1':>15}")
    with tempfile.TemporaryDirectory(prefix="bench_crossover_") as tmp:
        for a, b in sizes:
            r = bench(a, b, Path(tmp))
            rec["rows"].append(r)
            w, f = r["whole_network"], r["fe2"]
            print(f"{a}x{b:<4} {w['free_dofs']:9d} {w['cpu_s']:15.1f} {f['cpu_s']:9.1f} "
                  f"{r['cpu_ratio_whole_network_over_fe2']:6.2f} "
                  f"{100 * r['F_50_fe2_vs_whole_network']:+14.1f} %", flush=True)
    if not args.no_write:
        tag = f"-{args.tag}" if args.tag else ""
        out = ROOT / "benchmarks" / "results" / f"bench_crossover-{rec['date']}{tag}.json"
        out.write_text(json.dumps(rec, indent=1))
        print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

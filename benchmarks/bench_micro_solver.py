"""Benchmark: the micro solver's first solve, residual Newton against energy minimisation
(``NetworkRVE.solver = "newton" | "minimize"``), on whole FE² scenes, side by side in one run.

Usage::

    python benchmarks/bench_micro_solver.py [--scenes case3 case2] [--repeats 1] [--out FILE]

Scenes (each a demo run in a fresh one-thread subprocess, serial):

* ``case3``: the reduced scene 3 (``demos/demo_case3.py``: 3 × 3 quads, 80 fibrils, the
  three samples normal / wound / mixed, energy rotation, K = 0.005, to 30 %);
* ``case2``: the main job's scene 2 (``demos/demo_case2.py``, its default size);
* ``case2_3x5``: scene 2 on 3 × 5 quads with the paper's 500-fibril micromesh to 17.5 %
  (``--full --mesh 3 5 --rotation energy --set load.target=0.35``; ≈ 5 min per side).

Runs alternate newton, minimize, newton, ... For every sample the record holds the load steps,
SNES iterations, micro iterations, cut-backs, the largest number of committed saddle points
(``micro_unstable``), the final grip force and the CPU seconds of the subprocess; printed with
the ratios newton / minimize (CPU, micro iterations) and the relative force difference.

Writes ``benchmarks/results/bench_micro_solver-<date>.json`` with the machine information.
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import resource
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SCENES = {
    "case3": (["demos/demo_case3.py"], ("normal", "wound", "mixed")),
    "case2": (["demos/demo_case2.py"], ("",)),
    "case2_3x5": (["demos/demo_case2.py", "--full", "--mesh", "3", "5", "--rotation", "energy",
                   "--set", "load.target=0.35"], ("",)),
}


def _run(scene: str, solver: str, out: Path) -> tuple[float, list[dict]]:
    """Run one scene with one solver; CPU seconds of the child and one row per sample."""
    args, samples = SCENES[scene]
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1",
               PYTHONPATH=str(ROOT))
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    subprocess.run([sys.executable, *args, "--micro-solver", solver, "--no-plots",
                    "--out", str(out)], cwd=ROOT, env=env, check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    from fe2_dolfinx.scenes.postprocess import run_summary
    rows = []
    for s in samples:
        r = run_summary(out / s)
        rows.append(dict(sample=s or scene, status=r["status"], steps=r["steps"],
                         snes=r["snes_iterations"], micro_iterations=r["micro_iterations"],
                         cutbacks=r["cutbacks"], unstable_max=r["micro_unstable_max"],
                         force=r["final_force"], wall_s=r["wall_s"]))
    return cpu, rows


def main(argv=None) -> dict:
    from fe2_dolfinx.provenance import git_commit, git_dirty, machine_info
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenes", nargs="+", default=["case3", "case2"], choices=list(SCENES))
    p.add_argument("--repeats", type=int, default=1)
    p.add_argument("--out", default=None)
    a = p.parse_args(argv)
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for scene in a.scenes:
            for r in range(a.repeats):
                for solver in ("newton", "minimize"):
                    cpu, rows = _run(scene, solver, Path(tmp) / f"{scene}_{solver}_{r}")
                    results.append(dict(scene=scene, repeat=r, solver=solver, cpu_s=cpu,
                                        samples=rows))
                    print(f"{scene} {solver:8s} CPU {cpu:7.1f} s  " + "  ".join(
                        f"[{x['sample']}: {x['steps']} steps, SNES {x['snes']}, micro its "
                        f"{x['micro_iterations']}, cut {x['cutbacks']}, saddles<= "
                        f"{x['unstable_max']}, F {x['force']:.6g}]" for x in rows), flush=True)
    summary = []
    for scene in a.scenes:
        for r in range(a.repeats):
            n, m = (next(x for x in results if x["scene"] == scene and x["repeat"] == r
                         and x["solver"] == s) for s in ("newton", "minimize"))
            row = dict(scene=scene, repeat=r, cpu_ratio=n["cpu_s"] / m["cpu_s"],
                       micro_its_ratio=sum(x["micro_iterations"] for x in n["samples"]) /
                       max(1, sum(x["micro_iterations"] for x in m["samples"])),
                       force_rel_diff={x["sample"]: (y["force"] - x["force"]) / abs(x["force"])
                                       for x, y in zip(n["samples"], m["samples"])})
            summary.append(row)
            print(f"{scene}: CPU newton/minimize {row['cpu_ratio']:.2f}, micro iterations "
                  f"{row['micro_its_ratio']:.2f}, force (minimize - newton)/newton " +
                  ", ".join(f"{k} {v:+.1e}" for k, v in row["force_rel_diff"].items()))
    rec = dict(benchmark="bench_micro_solver", date=datetime.datetime.now().isoformat(),
               command=" ".join(sys.argv), machine=machine_info(), commit=git_commit(), git_dirty=git_dirty(),
               results=results, summary=summary)
    path = Path(a.out) if a.out else (ROOT / "benchmarks" / "results" /
                                      f"bench_micro_solver-{datetime.date.today()}.json")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(rec, indent=1))
    print(f"written {path}")
    return rec


if __name__ == "__main__":
    main()

# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: light
# ---

# # Scene 1 (the paper's Case 1): which micromesh size is a representative volume element?
#
# Chandran & Barocas call a micromesh an RVE when all micromeshes of a parameter set behave
# alike, and they hypothesise that two parameters characterise a network: its fibril
# **orientation**, measured by the initial orientation tensor component Ω⁰_xx (eq. 32), and its
# fibril **density**, measured here by the initial total segment length L0 = Σ l⁰ of the unit
# RVE. Single micromeshes of five sizes (about 130, 270, 555, 850 and 1130 nucleated fibrils)
# and many realisations spanning a range of Ω⁰_xx are stretched in **strip-biaxial extension**
# (``F = diag(1 + e, 1)``: stretched along x, the transverse dimension held) to e = 30 %, and at
# 30 % the paper plots
#
# * Ω_xx against Ω⁰_xx (fitted linearly),
# * the stress S_xx against Ω⁰_xx, raw and scaled by the density (the caption names a
#   2nd-order polynomial fit, the text a power law: both are fitted here),
#
# with r² per size; a size is representative when the fits are tight.
#
# What is chosen here (the paper leaves it open), all in ``scenes/studies/case1_rve.toml``:
#
# * **K = 0.005**, the paper's Case 2 value (small rotational resistance);
# * **rotation model**: the paper's chord model (eq. 16) is run, but with this small K it is
#   floppy and often does not converge, so the energy-based angular spring (robust) is run on
#   every RVE as the primary set; both failure counts are reported;
# * **stress**: ``P_xx``, the first Piola stress (force per reference length), is the plotted
#   "S_xx"; the Cauchy stress σ_xx = P_xx / (1 + e) (F_yy = 1 here) is fitted too;
# * **averaging_length = 1**: stresses are in α per RVE length (P ∝ 1/l);
# * orientation distributions: axial von Mises with κ ∈ {0, 0.5, 1, 2} about 0° and 90°
#   (κ = 0 once), 2 realisations each (14 RVEs per size), distinct seeds ``seed_base + 10 i + j``; networks
#   cleaned with ``merge_tol = 1e-3``; up to 300 Newton iterations per micro solve (the default
#   100 is too few for x-aligned networks, see the study file);
# * "tight" means r² ≥ 0.95 for the three deciding fits (Ω_xx linear, P/L0 polynomial and power
#   law), fixed before the runs; the representative size is the smallest from which on every
#   size is tight.
#
# Run: ``python demos/demo_case1_rve.py [--small] [--out DIR]`` or
# ``mpirun -n 2 python demos/demo_case1_rve.py ...`` (the RVEs are split over the ranks, longest
# first, and gathered on rank 0, which writes the merged results, tables and figures). Every rank
# appends its per-RVE results to ``DIR/parts/rank<r>.jsonl`` as it goes.

# +
from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from fe2_dolfinx.scenes import case1  # noqa: E402

parser = argparse.ArgumentParser(description="Scene 1 (paper Case 1): RVE characterisation")
parser.add_argument("--small", action="store_true",
                    help="tiny study (2 sizes, 3 distributions, 3 steps; for tests)")
parser.add_argument("--out", default="out_demo_case1", help="output folder (default out_demo_case1)")
parser.add_argument("--study", default=None, help="study TOML (default: the packaged case1_rve.toml)")
parser.add_argument("--reanalyse", action="store_true",
                    help="skip the runs: analyse DIR/rve_results.jsonl again (tables, figures, checks)")
args = parser.parse_args()
# -

# ## Ranks
#
# mpi4py is imported only when the launcher says there are several ranks (the library never
# imports it).

# +
world = int(os.environ.get("OMPI_COMM_WORLD_SIZE", os.environ.get("PMI_SIZE", "1")) or 1)
comm, rank, size = None, 0, 1
if world > 1:
    from mpi4py import MPI
    comm = MPI.COMM_WORLD
    rank, size = comm.rank, comm.size

logging.basicConfig(level=logging.WARNING,
                    format=f"[rank {rank}/{size}] %(name)s: %(levelname)s %(message)s")
out = Path(args.out)
parts = out / "parts"
if rank == 0:
    parts.mkdir(parents=True, exist_ok=True)
    if not args.reanalyse:
        for p in list(parts.glob("rank*.jsonl")) + [out / "rve_results.jsonl"]:
            p.unlink(missing_ok=True)
if comm is not None:
    comm.barrier()
cfg = case1.load_study(args.study, small=args.small)
tasks = case1.make_tasks(cfg)
mine = case1.assign_tasks(tasks, size)[rank]
t_start = time.perf_counter()
wall_start = time.time()


def say(*a):
    if rank == 0:
        print(*a, flush=True)


def git_info():
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True,
                                text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "fe2_dolfinx", "demos"],
                               cwd=ROOT, capture_output=True, text=True, timeout=10).stdout.strip()
        return commit or None, bool(dirty)
    except (OSError, subprocess.SubprocessError):
        return None, None


def provenance(status, **extra):
    import matplotlib
    import scipy

    import fe2_dolfinx
    from fe2_dolfinx.micro.generate import GENERATOR_VERSION
    commit, dirty = git_info()
    return {
        "scene": 1, "case": "Case 1 (Chandran & Barocas): RVE characterisation", "status": status,
        "command": [sys.executable] + sys.argv, "small": args.small,
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime(wall_start)),
        "wall_seconds": time.perf_counter() - t_start,
        "mpi_ranks": size, "cpu_count": os.cpu_count(),
        "cpu_affinity": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "load_average": os.getloadavg() if hasattr(os, "getloadavg") else None,
        "host": socket.gethostname(), "platform": platform.platform(),
        "threads_env": {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS")},
        "versions": {"python": platform.python_version(), "numpy": np.__version__,
                     "scipy": scipy.__version__, "matplotlib": matplotlib.__version__,
                     "fe2_dolfinx": fe2_dolfinx.__version__, "generator": GENERATOR_VERSION},
        "git": {"commit": commit, "dirty": dirty},
        "study": {k: v for k, v in cfg.items() if k != "source"},
        "study_file": cfg["source"]["path"], "study_text": cfg["source"]["text"],
        "seeds": sorted({t["seed"] for t in tasks}),
        "tasks": [{k: t[k] for k in ("id", "fibrils", "kappa", "mean_angle", "seed", "rotation")}
                  for t in tasks],
        **extra,
    }


if rank == 0 and not args.reanalyse:
    (out / "provenance.json").write_text(json.dumps(provenance("running"), indent=1) + "\n")
say(f"scene 1: {len(tasks)} RVE runs ({', '.join(cfg['model']['rotations'])} rotation; sizes "
    f"{cfg['networks']['fibrils']}; {len(cfg['distributions'])} distributions), strip-biaxial "
    f"to {cfg['study']['strain']:g} in {cfg['study']['steps']} steps, on {size} rank(s)")
# -

# ## The runs
#
# Each task generates its micromesh (``generate_network`` + ``clean_network(merge_tol=1e-3)``),
# drives the network RVE along the path with continuation and step halving
# (``run_load_path``; a path that still fails is recorded with ``completed: false`` and the
# strain where it stopped, never dropped) and the affine model on the same network along the
# same strains. One JSON line per RVE, flushed as soon as it is done.

# +
records = []
if not args.reanalyse:
    with open(parts / f"rank{rank}.jsonl", "a") as fh:
        for k, task in enumerate(mine):
            rec = case1.run_task(task, cfg)
            fh.write(json.dumps(rec) + "\n")
            fh.flush()
            records.append(rec)
            v = case1.final_values(rec)
            print(f"[rank {rank}] {k + 1}/{len(mine)} {task['id']}: Omega0_xx "
                  f"{rec['Omega0_xx']:.3f}, " + (
                      f"Omega_xx {v['Omega_xx']:.3f}, P_xx {v['P_xx']:.4g}, P/L0 "
                      f"{v['P_xx_scaled']:.4g}, affine P_xx {v['affine_P_xx']:.4g}"
                      if v else f"FAILED at strain {rec['failed_at_strain']:.4g}")
                  + f", {sum(rec['iterations'])} its, {rec['seconds']['network']:.1f} s", flush=True)
    if comm is not None:
        gathered = comm.gather(records, root=0)
        records = [r for part in gathered for r in part] if rank == 0 else []
    if rank != 0:
        sys.exit(0)
    records.sort(key=lambda r: r["index"])
    with open(out / "rve_results.jsonl", "w") as fh:
        for rec in records:
            fh.write(json.dumps(rec) + "\n")
else:
    if rank != 0:
        sys.exit(0)
    # the merged file of a finished run, else the per-rank files of a run that was stopped
    srcs = [out / "rve_results.jsonl"] if (out / "rve_results.jsonl").exists() else sorted(
        parts.glob("rank*.jsonl"))
    records = [json.loads(line) for src in srcs for line in src.read_text().splitlines()
               if line.strip()]
    records.sort(key=lambda r: r["index"])
    if srcs and srcs[0].parent == parts:
        with open(out / "rve_results.jsonl", "w") as fh:
            for rec in records:
                fh.write(json.dumps(rec) + "\n")
done_ids = {r["id"] for r in records}
not_run = [t["id"] for t in tasks if t["id"] not in done_ids]
if not_run:
    say(f"{len(not_run)} of {len(tasks)} tasks have no result (run stopped early): {not_run}")
t_runs = time.perf_counter() - t_start
# -

# ## Same seed, same result
#
# The first task is run once more in this process (the energy model, smallest size: cheap) and
# must reproduce its record bit for bit: the network (topology fingerprint) and every stress.

# +
first = min(records, key=lambda r: (r["rotation"] != cfg["model"]["primary_rotation"],
                                    r["fibrils"], r["index"]))
again = case1.run_task({k: first[k] for k in ("id", "rotation", "fibrils", "kappa", "mean_angle",
                                              "seed", "replicate", "index")}, cfg)
same = (again["network"]["topology_sha1"] == first["network"]["topology_sha1"]
        and again["P_xx"] == first["P_xx"] and again["Omega_xx"] == first["Omega_xx"]
        and again["affine"]["P_xx"] == first["affine"]["P_xx"])
say(f"reproducibility: {first['id']} run twice -> identical: {same}")
# -

# ## Fits, r² table, representative size
#
# Per rotation model and size, over the RVEs that completed: Ω_xx(30 %) = a + b Ω⁰_xx; P_xx/L0
# (and σ_xx/L0) as a 2nd-order polynomial and as a power law a (Ω⁰_xx)^b (least squares on the
# stress itself, so both r² are on the same scale); the raw P_xx as a polynomial, to see what
# the density scaling buys. The table also gives the relative RMS residual (r² grows with the
# spread of Ω⁰_xx, the residual does not) and the network/affine stress ratio.

# +
analysis = case1.analyse(records, cfg)
tables = case1.write_tables(analysis, out)
figures = case1.make_figures(records, analysis, cfg, out)
say((out / "r2_table.md").read_text())
for rot, a in analysis["rotations"].items():
    say(f"{rot}: {a['rves']} RVE runs, {a['failed']} did not reach "
        f"{cfg['study']['strain']:g}; representative size: {a['representative_fibrils']}")
# -

# ## Checks
#
# 1. Every RVE either converged at every step or its failure is recorded and counted (the
#    counts in the table are the records that did not complete).
# 2. Ω_xx at 30 % exceeds Ω⁰_xx for every completed RVE (the x-stretch turns fibrils towards x).
# 3. P_xx is monotone in strain over the converged steps (network and affine).
# 4. The same seed gives the same result.
#
# The checks do not require convergence of every chord RVE: the paper's chord model with
# K = 0.005 does fail, and that is a result, reported above.

# +
problems = case1.check_invariants(records, analysis, cfg)
if not same:
    problems.append(f"{first['id']}: a second run with the same seed differs")
summary = {rot: {"rves": a["rves"], "failed": a["failed"],
                 "representative_fibrils": a["representative_fibrils"]}
           for rot, a in analysis["rotations"].items()}
prov = provenance("done" if not problems else "checks failed", run_seconds=t_runs,
                  summary=summary, problems=problems, reproducible=same,
                  figures=figures, tables=tables, reanalysed=args.reanalyse, not_run=not_run)
if args.reanalyse:
    old = json.loads((out / "provenance.json").read_text())
    prov["run_provenance"] = {k: old.get(k) for k in ("wall_seconds", "run_seconds", "mpi_ranks",
                                                     "started", "git", "load_average", "command")}
(out / "provenance.json").write_text(json.dumps(prov, indent=1) + "\n")
say(f"wrote {out}/rve_results.jsonl, {', '.join(tables)}, {len(figures)} PNGs, provenance.json "
    f"in {prov['wall_seconds']:.1f} s")
if problems:
    raise AssertionError("scene 1 checks failed:\n  " + "\n  ".join(problems))
say("checks passed: failures counted, Omega_xx(30%) > Omega0_xx, P_xx monotone, same seed -> "
    "same result")
# -

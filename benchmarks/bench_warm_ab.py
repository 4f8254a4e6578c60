"""Benchmark: the warm batched RVE step with tangent, this tree against a baseline commit,
side by side in one run (A/B interleaved), so that the ratio survives a noisy, shared machine.

Usage::

    python benchmarks/bench_warm_ab.py [--baseline COMMIT] [--sizes 130 270 500]
                                       [--rotations chord energy] [--points 100] [--repeats 3]
                                       [--scene2] [--move 1e-2]

The baseline is checked out with ``git worktree`` into a temporary folder; each measurement is
a fresh one-thread subprocess (``OMP_NUM_THREADS=1``) that imports either the baseline or this
tree and runs the same warm step as ``bench_rve.py``: a 2 %-extended converged state with its
sensitivities, copied to ``--points`` points, each driven to F0 + δ (|δ_ij| ≤ ``--move``,
default 1e-3: a late macro iteration; 1e-2 and 3e-2: the first sweep of a load step, where
starts are indefinite and the shift search matters; the same random draw for A and B), stress + dP/dF, CPU seconds of the step (``time.process_time``).
Measurements alternate A, B, A, B, ...; the figure is the median per side and the ratio
baseline / this tree. The iteration counts of both sides are printed too: the same numbers
mean the same Newton paths (the speed-up changes how, not what, is solved).
``--scene2``: scene 2's micromesh (κ = 0.3 about 88°, seed 1, averaging length 0.1) driven as
in the FE² run, by F0 = diag(1.05, 0.99) and a bilinear mode H, with Q and 12-column tangents.

Writes ``benchmarks/results/bench_warm_ab-<date>.json`` with the machine information.
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

CHILD = r"""
import json, sys, time
import numpy as np
from fe2_dolfinx.micro.clean import clean_network
from fe2_dolfinx.micro.generate import generate_network
from fe2_dolfinx.micro.laws import AngularSpring, ExponentialLaw
from fe2_dolfinx.micro.protocol import Kinematics, Want
from fe2_dolfinx.micro.rve import NetworkRVE
nf, rotation, n, K = int(sys.argv[1]), sys.argv[2], int(sys.argv[3]), float(sys.argv[4])
scene2 = sys.argv[5] == "scene2"
move = float(sys.argv[6])
if scene2:   # scene 2's micromesh and drive: gel network, H (bilinear mode) and Q
    net, _ = clean_network(generate_network(nf, 0.3, 88.0, 1), merge_tol=1e-3)
    rve = NetworkRVE(net, law=ExponentialLaw(alpha=40.0, beta=6.0), angular=AngularSpring(K=K),
                     rotation=rotation, cap="macro", averaging_length=0.1)
    F0 = np.array([[1.05, 0.0], [0.0, 0.99]])
    H0 = np.zeros((1, 2, 2, 2)); H0[0, 0, 0, 1] = H0[0, 0, 1, 0] = 0.05
else:
    net, _ = clean_network(generate_network(nf, 0.0, 0.0, 0), merge_tol=1e-3)
    rve = NetworkRVE(net, law=ExponentialLaw(alpha=40.0, beta=6.0), angular=AngularSpring(K=K),
                     rotation=rotation, cap="macro")
    F0 = np.array([[1.02, 0.0], [0.0, 1.0]])
    H0 = None
want = Want(tangent=True, Q=scene2)
r = rve.evaluate(Kinematics(F0[None], H0), rve.initial_state(1), Want(tangent=False))
rt = rve.evaluate(Kinematics(F0[None], H0), r.state, want)
state = rt.state.take(np.zeros(n, int))
F = F0[None] + np.random.default_rng(1).uniform(-move, move, (n, 2, 2))
H = None if H0 is None else np.repeat(H0, n, axis=0)
c0 = time.process_time()
resp = rve.evaluate(Kinematics(F, H), state, want)
cpu = time.process_time() - c0
print(json.dumps(dict(cpu_s=cpu, ms_per_point=1e3 * cpu / n, state_bytes_per_point=resp.state.nbytes / n,
                      iterations=np.bincount(resp.iterations).tolist(), converged=int(resp.converged.sum()),
                      P=resp.P.tolist()[:2])))
"""


def run_child(src: Path, args) -> dict:
    env = dict(os.environ, PYTHONPATH=str(src), OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1",
               MKL_NUM_THREADS="1")
    out = subprocess.run([sys.executable, "-c", CHILD, *map(str, args)], env=env, cwd=src,
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", default="2267ee4", help="baseline commit, compared with the working tree (default: 2267ee4)")
    ap.add_argument("--sizes", type=int, nargs="+", default=[130, 270, 500])
    ap.add_argument("--rotations", nargs="+", default=["chord", "energy"])
    ap.add_argument("--points", type=int, default=100)
    ap.add_argument("--K", type=float, default=0.01)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--move", type=float, default=1e-3,
                    help="largest |δF_ij| of the points' drive from the converged state")
    ap.add_argument("--out", default=None)
    ap.add_argument("--scene2", action="store_true",
                    help="scene 2's micromesh (κ = 0.3 about 88°, seed 1) and drive: 5 %% "
                         "extension, H (bilinear mode) and Q, tangent with 12 columns")
    args = ap.parse_args(argv)
    from fe2_dolfinx.provenance import machine_info
    tmp = Path(tempfile.mkdtemp(prefix="fe2_ab_"))
    base = tmp / "baseline"
    subprocess.run(["git", "worktree", "add", "--detach", str(base), args.baseline], cwd=ROOT,
                   check=True, capture_output=True)
    rows = []
    try:
        for rot in args.rotations:
            for nf in args.sizes:
                A, B = [], []
                for _ in range(args.repeats):
                    drive = "scene2" if args.scene2 else "plain"
                    A.append(run_child(base, (nf, rot, args.points, args.K, drive, args.move)))
                    B.append(run_child(ROOT, (nf, rot, args.points, args.K, drive, args.move)))
                ma = statistics.median(a["ms_per_point"] for a in A)
                mb = statistics.median(b["ms_per_point"] for b in B)
                row = dict(rotation=rot, n_fibrils=nf, baseline_ms_per_point=ma, this_ms_per_point=mb,
                           ratio=ma / mb, baseline_state_bytes=A[0]["state_bytes_per_point"],
                           this_state_bytes=B[0]["state_bytes_per_point"],
                           baseline_iterations=A[0]["iterations"], this_iterations=B[0]["iterations"],
                           baseline_runs_ms=[a["ms_per_point"] for a in A],
                           this_runs_ms=[b["ms_per_point"] for b in B],
                           converged=[A[0]["converged"], B[0]["converged"]],
                           same_P=A[0]["P"] == B[0]["P"])
                rows.append(row)
                print(f"{rot:6s} {nf:5d} fibrils: baseline {ma:7.2f} ms/pt  this {mb:7.2f} ms/pt  "
                      f"ratio {ma / mb:4.2f}  state {row['baseline_state_bytes'] / 1e3:.1f} -> "
                      f"{row['this_state_bytes'] / 1e3:.1f} kB/pt  its (histogram) "
                      f"{A[0]['iterations']} vs {B[0]['iterations']}", flush=True)
    finally:
        subprocess.run(["git", "worktree", "remove", "--force", str(base)], cwd=ROOT, capture_output=True)
    rec = dict(benchmark="bench_warm_ab", date=datetime.datetime.now().isoformat(timespec="seconds"),
               command=" ".join(sys.argv), machine=machine_info(), baseline=args.baseline,
               commit=subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True,
                                     text=True).stdout.strip(),
               points=args.points, K=args.K, move=args.move, drive="scene2" if args.scene2 else "plain",
               results=rows,
               load_average=os.getloadavg())
    path = Path(args.out) if args.out else ROOT / "benchmarks" / "results" / f"bench_warm_ab-{datetime.date.today()}.json"
    path.write_text(json.dumps(rec, indent=1) + "\n")
    print("wrote", path)


if __name__ == "__main__":
    main()

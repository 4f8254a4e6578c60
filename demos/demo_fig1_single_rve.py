# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: light
# ---

# # Scene 0 (the paper's Fig. 1): one RVE in 4 % uniaxial extension, K = 0.01 vs K = 10
#
# Chandran & Barocas show how the rotational stiffness K at the crosslinks changes the way a
# fibril network takes up a small macroscopic strain. A single micromesh is stretched by 4 %
# (homogeneous uniaxial extension: the RVE boundary follows ``F = diag(1 + e, λ_y)``, with the
# lateral stretch λ_y free, i.e. solved so that the lateral stress ``P_yy`` vanishes). What the
# paper reports (methods text, Fig. 1b-c):
#
# * with **small K (0.01)** the fibrils take up the strain by *reorienting*, and few of them
#   are stretched (stretch ratio λ > 1);
# * with **large K (10)** more fibrils are recruited into stretching;
# * the **affine** model (every node follows F) is drawn alongside in grey; in the affine model
#   stretch is a function of orientation alone, and the network model's stresses are much
#   lower than the affine ones (introduction, citing their earlier work).
#
# This script reproduces the two panels (segment stretch vs initial orientation for both K,
# with the affine prediction in grey) and the stress-strain curves of both K and of the affine
# model, writes the figures and their data to ``out_demo_fig1/`` (or ``--out``), and ends with
# asserted checks of the qualitative statements. If the model disagreed with the paper, the
# checks would say so; nothing here is tuned to make them pass.
#
# The micromesh: **400 isotropic fibrils (κ = 0), seed 0** of the project's fibrillogenesis
# generator, cleaned with ``merge_tol = 1e-3`` (contracts the ~1e-7-long artefact segments
# where two crossings nearly coincide). Seed 0 was the first one tried; it is not selected
# (seed 2 of the same size stops converging at 3.2 % with K = 0.01, see
# ``docs/performance.md``). Fibril law: the paper's ``f = α [exp(β ε) − 1]`` with α = 40 (the
# force unit), β = 6, the stretch cap at macro stretch + 0.05; the paper's chord model of
# rotational resistance (eq. 16). Units: P in α per unit averaging length (l = 1).
#
# Run: ``python demos/demo_fig1_single_rve.py [--small] [--out DIR]`` (about 40 s on one core;
# ``--small``: 100 fibrils and 2 steps, a second). Under ``mpirun -n 2`` rank 0 does the work
# and the other ranks exit at once (the problem is one RVE).

# +
from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from pathlib import Path

import numpy as np


from fe2_dolfinx.micro.affine import AffineNetwork  # noqa: E402
from fe2_dolfinx.micro.clean import clean_network  # noqa: E402
from fe2_dolfinx.micro.generate import generate_network  # noqa: E402
from fe2_dolfinx.micro.laws import AngularSpring, ExponentialLaw  # noqa: E402
from fe2_dolfinx.micro.loadpath import LoadPathOptions, run_load_path  # noqa: E402
from fe2_dolfinx.micro.rve import NetworkRVE  # noqa: E402

parser = argparse.ArgumentParser(description="Scene 0 (paper Fig. 1): one RVE, K = 0.01 vs 10")
parser.add_argument("--small", action="store_true", help="tiny network and few steps (tests)")
parser.add_argument("--out", default="out_demo_fig1", help="output folder (default out_demo_fig1)")
parser.add_argument("--fibrils", type=int, default=None, help="fibrils (default 400; 100 with --small)")
parser.add_argument("--seed", type=int, default=0, help="generator seed (default 0)")
parser.add_argument("--steps", type=int, default=None, help="load steps (default 8; 2 with --small)")
args = parser.parse_args()
# -

# Under MPI the whole demo is one RVE: rank 0 computes and writes, the other ranks leave. The
# rank is read from mpi4py when it is there and the launcher says there are several ranks
# (the library itself never imports mpi4py).

# +
rank = 0
world = int(os.environ.get("OMPI_COMM_WORLD_SIZE", os.environ.get("PMI_SIZE", "1")) or 1)
if world > 1:
    try:
        from mpi4py import MPI
        rank = MPI.COMM_WORLD.rank
    except ImportError:
        rank = int(os.environ.get("OMPI_COMM_WORLD_RANK", os.environ.get("PMI_RANK", "0")))
if rank != 0:
    sys.exit(0)

logging.basicConfig(level=logging.WARNING, format="%(name)s: %(message)s")
N_FIBRILS = args.fibrils or (100 if args.small else 400)
STEPS = args.steps or (2 if args.small else 8)
STRAIN = 0.04
ALPHA, BETA = 40.0, 6.0
KS = (0.01, 10.0)
STRETCHED = 1e-3      # "stretched" means λ > 1 + 1e-3 (0.1 % of segment strain, well above noise)
out = Path(args.out)
out.mkdir(parents=True, exist_ok=True)
t_start = time.perf_counter()
# -

# ## The micromesh

net0 = generate_network(N_FIBRILS, 0.0, 0.0, args.seed)
net, report = clean_network(net0, merge_tol=1e-3)
theta0 = np.degrees(net.segment_angles())          # initial orientation in [0°, 180°)
print(f"micromesh: {N_FIBRILS} fibrils, kappa 0, seed {args.seed}: {net.summary()}")
print(f"clean-up: {report}")

# ## Load paths
#
# Both network RVEs and the affine model are driven along the same uniaxial path, 0 → 4 % in
# ``STEPS`` continuation steps. Each step solves the lateral stretch (scalar Newton on λ_y with
# the consistent tangent ∂P_yy/∂F_yy); each micro solve is warm-started from the last
# converged one, and a step that fails is halved (up to 6 times) — the records say if that
# happened. The RVE's own internal substep retries are switched off (``max_substeps=1``, where
# the installed RVE has that option), since the load path does this continuation itself.

# +
law = ExponentialLaw(alpha=ALPHA, beta=BETA)
opts = LoadPathOptions(stretches=True, positions=True)


def network_model(K):
    from dataclasses import fields
    extra = {"max_substeps": 1} if "max_substeps" in {f.name for f in fields(NetworkRVE)} else {}
    return NetworkRVE(net, law=law, angular=AngularSpring(K=K), rotation="chord", cap="macro",
                      **extra)


runs = {}
for K in KS:
    t0 = time.perf_counter()
    runs[K] = run_load_path(network_model(K), "uniaxial", STRAIN, STEPS, options=opts)
    r = runs[K].records[-1]
    print(f"K = {K:g}: {len(runs[K].records)} steps, completed {runs[K].completed}, "
          f"{sum(x.iterations for x in runs[K].records)} Newton iterations, "
          f"{sum(x.halvings for x in runs[K].records)} halvings, {time.perf_counter() - t0:.1f} s; "
          f"at e = {r.strain:g}: P_xx = {r.P[0][0]:.4g}, lambda_y = {r.lateral_stretch:.5f}")
affine = run_load_path(AffineNetwork(net, law=law), "uniaxial", STRAIN, STEPS, options=opts)
ra = affine.records[-1]
print(f"affine: P_xx = {ra.P[0][0]:.4g}, lambda_y = {ra.lateral_stretch:.5f}")
# -

# ## Fig. 1b-c: segment stretch ratio vs initial orientation
#
# Grey dots: the affine model (its own uniaxial solution). Dashed grey: affine kinematics with
# the *network's* F, ``λ(θ) = |F (cos θ, sin θ)|``, the stretch each segment would have if
# its ends followed the network's boundary deformation.

# +
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from fe2_dolfinx.micro.draw import plot_network  # noqa: E402

lam_aff = affine.records[-1].stretch
fig = Figure(figsize=(10, 4.2), dpi=130)
FigureCanvasAgg(fig)
tt = np.linspace(0, np.pi, 361)
for i, K in enumerate(KS):
    ax = fig.add_subplot(1, 2, i + 1)
    rec = runs[K].records[-1]
    ax.scatter(theta0, lam_aff, s=4, c="0.7", label="affine model", zorder=1)
    Fk = np.array(rec.F)
    ax.plot(np.degrees(tt), np.hypot(Fk[0, 0] * np.cos(tt), Fk[1, 1] * np.sin(tt)), "--",
            color="0.45", lw=1, label="affine kinematics, network's F")
    ax.scatter(theta0, rec.stretch, s=5, c="tab:blue" if i == 0 else "tab:red",
               label=f"network, K = {K:g}", zorder=2)
    ax.axhline(1.0, color="k", lw=0.5)
    ax.set_xlabel("initial segment orientation (deg from the stretch axis)")
    ax.set_ylabel("segment stretch ratio λ")
    ax.set_title(f"K = {K:g}, uniaxial strain {rec.strain:.3g}", fontsize=9)
    ax.set_xlim(0, 180)
    ax.legend(fontsize=7, loc="upper center")
fig.tight_layout()
fig.savefig(out / "fig1bc_stretch_vs_orientation.png")
# -

# ## Stress-strain curves
#
# First Piola stress P_xx along the path for both K and for the affine model (linear and
# logarithmic axes: the curves differ by orders of magnitude).

# +
fig = Figure(figsize=(10, 4.2), dpi=130)
FigureCanvasAgg(fig)
curves = {f"network K={K:g}": runs[K] for K in KS}
curves["affine"] = affine
for j, scale in enumerate(("linear", "log")):
    ax = fig.add_subplot(1, 2, j + 1)
    for (name, res), col in zip(curves.items(), ("tab:blue", "tab:red", "0.5")):
        e = np.concatenate([[0.0], res.strain])
        P = np.concatenate([[0.0], res.P[:, 0, 0]])
        sel = slice(1, None) if scale == "log" else slice(None)
        ax.plot(e[sel], P[sel], "o-", ms=3, color=col, label=name)
    ax.set_yscale(scale)
    ax.set_xlabel("engineering strain e (uniaxial, P_yy = 0)")
    ax.set_ylabel("P_xx (α per averaging length)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
fig.tight_layout()
fig.savefig(out / "fig1_stress_strain.png")

fig = Figure(figsize=(10, 4.6), dpi=130)
FigureCanvasAgg(fig)
for i, K in enumerate(KS):
    rec = runs[K].records[-1]
    plot_network(rec.positions, net.segments, ax=fig.add_subplot(1, 2, i + 1),
                 boundary=net.boundary, lengths0=net.lengths0, color_by="stretch",
                 title=f"K = {K:g}: deformed network at e = {rec.strain:.3g}")
fig.tight_layout()
fig.savefig(out / "fig1_deformed_networks.png")
# -

# ## Numbers, written next to the figures
#
# Fraction of segments stretched (λ > 1 + 1e-3, and strictly λ > 1), and how strongly stretch
# follows orientation (Pearson r of λ with cos²θ: ±1 for affine kinematics of a uniaxial
# stretch, near 0 when orientation does not predict stretch).

# +
def summary(res):
    rec = res.records[-1]
    lam = rec.stretch
    c2 = np.cos(np.radians(theta0)) ** 2
    return {
        "completed": bool(res.completed),
        "strain": [r.strain for r in res.records],
        "P_xx": [r.P[0][0] for r in res.records],
        "P_yy": [r.P[1][1] for r in res.records],
        "P_xy": [r.P[0][1] for r in res.records],
        "lateral_stretch": [r.lateral_stretch for r in res.records],
        "converged": [r.converged for r in res.records],
        "iterations": [r.iterations for r in res.records],
        "halvings": [r.halvings for r in res.records],
        "seconds": [r.seconds for r in res.records],
        "fraction_stretched": float(np.mean(lam > 1 + STRETCHED)),
        "fraction_stretched_strict": float(np.mean(lam > 1)),
        "stretch_orientation_r": float(np.corrcoef(lam, c2)[0, 1]),
        "stretch_min_max": [float(lam.min()), float(lam.max())],
        "segment_stretch": lam.tolist(),
    }


data = {
    "scene": 0, "figure": "Fig. 1 (Chandran & Barocas)",
    "network": {"fibrils": N_FIBRILS, "kappa": 0.0, "mean_angle_deg": 0.0, "seed": args.seed,
                "merge_tol": 1e-3, "summary": net.summary(), "clean": report.as_dict()},
    "law": {"alpha": ALPHA, "beta": BETA, "cap": "macro + 0.05", "rotation": "chord"},
    "path": {"kind": "uniaxial (P_yy = 0)", "strain": STRAIN, "steps": STEPS},
    "stretched_threshold": 1 + STRETCHED,
    "initial_orientation_deg": theta0.tolist(),
    "runs": {f"network_K{K:g}": summary(runs[K]) for K in KS},
    "figures": ["fig1bc_stretch_vs_orientation.png", "fig1_stress_strain.png",
                "fig1_deformed_networks.png"],
}
data["runs"]["affine"] = summary(affine)
data["seconds"] = time.perf_counter() - t_start
(out / "fig1.json").write_text(json.dumps(data, indent=1) + "\n")
for name, s in data["runs"].items():
    print(f"{name:>18}: P_xx(4%) = {s['P_xx'][-1]:10.4g}   stretched {100 * s['fraction_stretched']:5.1f} % "
          f"(λ > 1: {100 * s['fraction_stretched_strict']:5.1f} %)   r(λ, cos²θ) = "
          f"{s['stretch_orientation_r']:+.3f}   lambda_y = {s['lateral_stretch'][-1]:.5f}")
print(f"wrote {out}/fig1.json and 3 PNGs in {data['seconds']:.1f} s")
# -

# ## Checks
#
# 1. Every step of every run converged (micro equilibrium and the lateral condition).
# 2. The lateral stress vanishes: ``|P_yy| ≤ 1e-6 max|P| + 1e-8 α`` (the load path's tolerance).
# 3. The network is softer than the affine model at every strain, for both K (the paper's
#    introduction: "the network model gave consistently lower stresses than the affine model").
# 4. The paper's Fig. 1 statement: more segments stretched with K = 10 than with K = 0.01.
#
# The correlation of stretch with orientation is printed, not checked: the paper's earlier
# study reports it "weak or absent" in the network model; here it is what the model says.

# +
def check(cond, message):
    if not cond:
        raise AssertionError(message)


for name, res in list(curves.items()):
    check(res.completed and all(r.converged for r in res.records),
          f"{name}: not every step converged: {[r.converged for r in res.records]}")
    for r in res.records:
        check(abs(r.P[1][1]) <= 1e-6 * np.max(np.abs(r.P)) + 1e-8 * ALPHA,
              f"{name}: P_yy = {r.P[1][1]:.3g} at step {r.step} is not ~0")
for K in KS:
    Pn, Pa = runs[K].P[:, 0, 0], affine.P[:, 0, 0]
    check(np.all(Pn <= Pa), f"K = {K:g}: network P_xx {Pn} exceeds affine {Pa}")
f_lo = data["runs"]["network_K0.01"]["fraction_stretched"]
f_hi = data["runs"]["network_K10"]["fraction_stretched"]
check(f_hi > f_lo, f"expected more stretched segments with K = 10 ({f_hi:.3f}) than with "
                   f"K = 0.01 ({f_lo:.3f})")
print(f"checks passed: all steps converged, P_yy = 0, network below affine, stretched "
      f"fraction {100 * f_lo:.1f} % (K = 0.01) < {100 * f_hi:.1f} % (K = 10)")
# -

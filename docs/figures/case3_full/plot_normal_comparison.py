"""Makes normal_mesh_realisation_size.png from the forces.csv files copied beside it and in
../case3_3x3_550 (run from the repository root: python docs/figures/case3_full/plot_normal_comparison.py)."""
import csv

import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def load(f):
    r = list(csv.DictReader(open(f)))
    return np.array([30 * float(x["load"]) for x in r]), np.array([float(x["right_Rx"]) for x in r])


fig, ax = plt.subplots(figsize=(6, 4.2))
for f, lab, st in [("docs/figures/case3_full/forces_normal_11x11.csv", "11 × 11, 550 fibrils (seed 11)", "k-o"),
                   ("docs/figures/case3_3x3_550/forces_normal_s0.csv", "3 × 3, 550 fibrils (seed 11)", "C0--s"),
                   ("docs/figures/case3_3x3_550/forces_normal_s1.csv", "3 × 3, 550 fibrils (seed 12)", "C1--^"),
                   ("docs/figures/case3_3x3_550/forces_normal_270_s0.csv", "3 × 3, 270 fibrils (seed 11)", "C2--v")]:
    e, F = load(f)
    ax.plot(e, F, st, ms=4, label=lab)
ax.set_xlabel("grip strain (%)")
ax.set_ylabel("grip force (α units)")
ax.set_title("Case 3, all-normal sample: mesh, realisation, size")
ax.legend()
ax.grid(alpha=0.3)
fig.tight_layout()
fig.savefig("docs/figures/case3_full/normal_mesh_realisation_size.png", dpi=110)

"""Makes normal_wound_11x11.png from the forces.csv files copied beside it and in
../case3_3x3_550 (run from the repository root: python docs/figures/case3_full/plot_normal_wound.py).
Grip force against strain, log scale: the all-normal and all-wound samples at 11 × 11 (the
paper's mesh) beside the same micromeshes on 3 × 3."""
import csv

import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def load(f):
    r = list(csv.DictReader(open(f)))
    return np.array([30 * float(x["load"]) for x in r]), np.array([float(x["right_Rx"]) for x in r])


fig, ax = plt.subplots(figsize=(6, 4.2))
for f, lab, st in [("docs/figures/case3_full/forces_normal_11x11.csv", "normal, 11 × 11", "k-o"),
                   ("docs/figures/case3_full/forces_wound_11x11.csv", "wound, 11 × 11", "r-o"),
                   ("docs/figures/case3_3x3_550/forces_normal_s0.csv", "normal, 3 × 3", "k--s"),
                   ("docs/figures/case3_3x3_550/forces_wound_s0.csv", "wound, 3 × 3", "r--s")]:
    e, F = load(f)
    ax.semilogy(e[F > 0], F[F > 0], st, ms=4, mfc="none" if "3 × 3" in lab else None, label=lab)
ax.set_xlabel("grip strain (%)")
ax.set_ylabel("grip force (α units)")
ax.set_title("Case 3: all-normal and all-wound samples, 550 fibrils")
ax.legend()
ax.grid(alpha=0.3, which="both")
fig.tight_layout()
fig.savefig("docs/figures/case3_full/normal_wound_11x11.png", dpi=110)

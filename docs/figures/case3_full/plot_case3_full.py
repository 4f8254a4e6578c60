"""Makes the three figures of this folder from the forces.csv files copied beside it and in
../case3_3x3_550 (run from the repository root: python docs/figures/case3_full/plot_case3_full.py):

* normal_mesh_realisation_size.png: the all-normal sample at 11 × 11 beside the 5 × 5 and 3 × 3 runs
  (another realisation, another RVE size);
* normal_wound_11x11.png: grip force against strain, log scale, all-normal and all-wound at
  11 × 11 (the paper's mesh) beside the same micromeshes on 3 × 3;
* three_samples_11x11.png: all-normal, all-wound and normal with the central 5 × 5 elements
  wound (mixed) at 11 × 11, log scale, beside the mixed sample on 3 × 3 (one wound element).

The mixed sample's deformed micromeshes (mixed_deformed_30pct.png, mixed_closeups_30pct.png) are
the run's own drawings (fe2_dolfinx.scenes.postprocess), reduced to 32 colours."""
import csv

import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

HERE, S3 = "docs/figures/case3_full", "docs/figures/case3_3x3_550"


def load(f):
    """Grip strain (%) and grip force of a scene-3 forces.csv (3 mm on 10 mm: 30 % at load 1)."""
    r = list(csv.DictReader(open(f)))
    return np.array([30 * float(x["load"]) for x in r]), np.array([float(x["right_Rx"]) for x in r])


def figure(curves, title, out, log=False):
    fig, ax = plt.subplots(figsize=(6, 4.2))
    for f, lab, st, kw in curves:
        e, F = load(f)
        if log:
            ax.semilogy(e[F > 0], F[F > 0], st, ms=4, label=lab, **kw)
        else:
            ax.plot(e, F, st, ms=4, label=lab, **kw)
    ax.set_xlabel("grip strain (%)")
    ax.set_ylabel("grip force (α units)")
    ax.set_title(title)
    ax.legend()
    ax.grid(alpha=0.3, which="both" if log else "major")
    fig.tight_layout()
    fig.savefig(out, dpi=110)


figure([(f"{HERE}/forces_normal_11x11.csv", "11 × 11, 550 fibrils (seed 11)", "k-o", {}),
        (f"{HERE}/forces_normal_5x5_s8.csv", "5 × 5, 550 fibrils (seed 11)", "C4-.d", {}),
        (f"{S3}/forces_normal_s0.csv", "3 × 3, 550 fibrils (seed 11)", "C0--s", {}),
        (f"{S3}/forces_normal_s1.csv", "3 × 3, 550 fibrils (seed 12)", "C1--^", {}),
        (f"{S3}/forces_normal_270_s0.csv", "3 × 3, 270 fibrils (seed 11)", "C2--v", {})],
       "Case 3, all-normal sample: mesh, realisation, size",
       f"{HERE}/normal_mesh_realisation_size.png")
figure([(f"{HERE}/forces_normal_11x11.csv", "normal, 11 × 11", "k-o", {}),
        (f"{HERE}/forces_wound_11x11.csv", "wound, 11 × 11", "r-o", {}),
        (f"{S3}/forces_normal_s0.csv", "normal, 3 × 3", "k--s", dict(mfc="none")),
        (f"{S3}/forces_wound_s0.csv", "wound, 3 × 3", "r--s", dict(mfc="none"))],
       "Case 3: all-normal and all-wound samples, 550 fibrils",
       f"{HERE}/normal_wound_11x11.png", log=True)
figure([(f"{HERE}/forces_normal_11x11.csv", "normal, 11 × 11", "k-o", {}),
        (f"{HERE}/forces_wound_11x11.csv", "wound, 11 × 11", "r-o", {}),
        (f"{HERE}/forces_mixed_11x11.csv", "mixed (central 5 × 5 wound), 11 × 11", "C2-o", {}),
        (f"{S3}/forces_mixed_s0.csv", "mixed (central element wound), 3 × 3", "C2--s",
         dict(mfc="none"))],
       "Case 3: the three samples at the paper's mesh, 550 fibrils",
       f"{HERE}/three_samples_11x11.png", log=True)

"""Scene 2 mesh check: grip force on 6 x 10 against 9 x 15 (540 / 240 RVEs, 500 fibrils, energy rotation).

Reads two forces.csv records (defaults: the ones kept here) and prints, at every load step of
the coarse run that lies inside the fine run's path, the fine run's force interpolated there
(log-linear in load: the force is close to a power of the strain), the relative change and the
per-step figures; writes mesh_check_6x10_vs_9x15.png and mesh_check_6x10_vs_9x15.csv.
It also prints how good that interpolation is: each inner point of the fine run is predicted
from its two neighbours (leave one out, so over twice the gap the coarse loads sit in) and the
largest miss over the stretch where interpolated rows lie is reported.

    .venv/bin/python docs/figures/case2_full/plot_mesh_check.py [COARSE_CSV [FINE_CSV]]
"""
import csv
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
STRAIN_PER_LOAD = 1.5 / 3.0          # grip displacement 1.5 mm on the 3 mm length


def read(path):
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


def log_interp(x, l, F):
    """F at loads x, interpolated linearly in (log load, log F) between the points (l, F)."""
    return np.exp(np.interp(np.log(x), np.log(l), np.log(F)))


def main(argv):
    coarse = read(argv[0] if argv else HERE / "forces_6x10_energy_s8.csv")
    fine = read(argv[1] if len(argv) > 1 else HERE / "forces_9x15_energy_s6.csv")
    lc, Fc = coarse["load"], coarse["right_Rx"]
    lf, Ff = fine["load"], fine["right_Rx"]
    inside = (lc >= lf[0]) & (lc <= lf[-1])
    Ffi = log_interp(lc[inside], lf, Ff)
    rel = Fc[inside] / Ffi - 1.0
    rows = []
    print(f"{'strain %':>9} {'F 6x10':>10} {'F 9x15':>10} {'change':>8}")
    for l, a, b, r in zip(lc[inside], Fc[inside], Ffi, rel):
        exact = bool(np.any(np.isclose(lf, l, rtol=0, atol=1e-9)))
        print(f"{100 * STRAIN_PER_LOAD * l:9.2f} {a:10.1f} {b:10.1f} {100 * r:+7.2f} %"
              + ("" if exact else "  (9x15 interpolated)"))
        rows.append(dict(strain=STRAIN_PER_LOAD * l, F_6x10=a, F_9x15=b, change=r,
                         fine_interpolated=not exact))
    interp = [l for l, r in zip(lc[inside], rows) if r["fine_interpolated"]]
    if interp:
        miss = []
        for i in range(1, len(lf) - 1):
            if not (min(interp) <= lf[i + 1] and lf[i - 1] <= max(interp)):
                continue
            keep = np.arange(len(lf)) != i
            Fi = log_interp(lf[i], lf[keep], Ff[keep])
            miss.append(abs(Fi / Ff[i] - 1.0))
        if miss:
            print(f"interpolation check on the fine run (leave one out, twice the gap) over "
                  f"{100 * STRAIN_PER_LOAD * min(interp):.2f}-{100 * STRAIN_PER_LOAD * max(interp):.2f} %:"
                  f" largest miss {100 * max(miss):.3f} %")
    with open(HERE / "mesh_check_6x10_vs_9x15.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    a1.plot(100 * STRAIN_PER_LOAD * lf, Ff, "-o", ms=3, label="9 × 15 (540 RVEs)")
    a1.plot(100 * STRAIN_PER_LOAD * lc, Fc, "--s", ms=3, label="6 × 10 (240 RVEs)")
    a1.set_xlabel("grip strain (%)")
    a1.set_ylabel("grip force (α units)")
    a1.legend()
    a1.set_title("scene 2, 500 fibrils, energy rotation")
    a2.plot(100 * STRAIN_PER_LOAD * lc[inside], 100 * rel, "-o", ms=3)
    a2.axhline(0, color="k", lw=0.5)
    a2.set_xlabel("grip strain (%)")
    a2.set_ylabel("F(6 × 10) / F(9 × 15) − 1 (%)")
    a2.set_title("mesh change")
    fig.tight_layout()
    fig.savefig(HERE / "mesh_check_6x10_vs_9x15.png", dpi=120)
    print(HERE / "mesh_check_6x10_vs_9x15.png")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

"""Every figure of docs/ from the run records kept in docs/figures/ (``make figures``).

Reads the CSV / JSON / NPZ records under ``docs/figures/`` and writes each PNG the docs show,
named by what it shows, and the derived tables ``case2/case2_mesh_6x10_vs_9x15.csv`` and
``speed_error/speed_error_500f_partial_rows.md`` (the 500-fibril table of docs/results.md). It
starts no computation: the numbers are the records' own.

Scene 1's figures and r² tables are analysed again from the studies' per-RVE records
(``case1/*_records.jsonl``) by the study's own code. A drawing whose data is not kept here can
be listed in ``FROM_RUNS`` (copied from its run folder when that folder is given, ``--run
NAME=DIR``); none is today: every figure the docs show is made from a record here.

    .venv/bin/python scripts/make_figures.py [--run NAME=DIR ...] [--check]

``--check``: write nothing; exit 1 when a figure the docs name is neither made here nor listed
in ``FROM_RUNS`` (or its file is missing).
"""
from __future__ import annotations

import argparse
import csv
import json
import re
import shutil
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
FIG = REPO / "docs" / "figures"
C1, C2, C3, SE = FIG / "case1", FIG / "case2", FIG / "case3", FIG / "speed_error"
RUN_9X15 = C2 / "run_9x15_500f_energy"

# Drawings copied from a run folder (``--run NAME=DIR``): figure -> (run name, file in the run
# folder, the command that makes that folder). Empty: every figure is made from a record here.
FROM_RUNS: dict = {}


def read_csv(path) -> dict:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    out = {}
    for k in rows[0]:
        col = []
        for r in rows:
            try:
                col.append(float(r[k]))
            except (TypeError, ValueError):
                col.append(np.nan)
        out[k] = np.array(col)
    return out


def forces(path, strain_at_load_1):
    """(strain %, grip force) of a forces.csv, with the unloaded state prepended."""
    d = read_csv(path)
    return (np.concatenate([[0.0], 100 * strain_at_load_1 * d["load"]]),
            np.concatenate([[0.0], d["right_Rx"]]))


def log_interp(x, xp, fp):
    """fp at x, linear in (log x, log f) between the points (xp, fp)."""
    return np.exp(np.interp(np.log(x), np.log(xp), np.log(fp)))


def save(fig, path, dpi=120):
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    print(path.relative_to(REPO))
    return path


def force_axes(title, log=False):
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    ax.set_xlabel("grip strain (%)")
    ax.set_ylabel("grip force (α units)")
    ax.set_title(title, fontsize=10)
    if log:
        ax.set_yscale("log")
    ax.grid(alpha=0.3, which="both" if log else "major")
    return fig, ax


def curves(title, out, items, log=False):
    """Grip force curves ``items = [(csv, strain at load 1, label, style, kwargs)]``."""
    fig, ax = force_axes(title, log)
    for path, e1, label, style, kw in items:
        e, F = forces(path, e1)
        sel = F > 0 if log else slice(None)
        ax.plot(e[sel], F[sel], style, ms=3, label=label, **kw)
    ax.legend(fontsize=8)
    return save(fig, out)


# ---------------------------------------------------------------- scene 1
#: scene 1's studies: per-RVE record file in docs/figures/case1/ -> (study file, figure prefix)
CASE1_STUDIES = {
    "case1_rve_records.jsonl": ("case1_rve.toml", "case1_"),
    "case1_555_chord_energy_records.jsonl": ("case1_chord_energy.toml", "case1_555_chord_energy_"),
}


def case1_figures():
    """Scene 1: each study's tables (r²) and figures, analysed again from its per-RVE records
    (the study's own analysis and drawing, :mod:`fe2_dolfinx.scenes.case1`)."""
    import tempfile

    from fe2_dolfinx.scenes import case1
    made = []
    for rec_file, (study, prefix) in CASE1_STUDIES.items():
        records = [json.loads(line) for line in (C1 / rec_file).read_text().splitlines()
                   if line.strip()]
        records.sort(key=lambda r: r["index"])
        cfg = case1.load_study(case1.STUDY_FILE.parent / study)
        analysis = case1.analyse(records, cfg)
        with tempfile.TemporaryDirectory() as tmp:
            names = case1.write_tables(analysis, tmp) + case1.make_figures(records, analysis,
                                                                            cfg, tmp)
            for name in names:
                if len(cfg["networks"]["fibrils"]) == 1 and name == "case1_r2_vs_size.png":
                    continue            # one size: nothing to plot against size
                dst = C1 / (prefix + name.removeprefix("case1_"))
                shutil.copyfile(Path(tmp) / name, dst)
                if dst.suffix == ".png":
                    made.append(dst)
                print(f"{dst.relative_to(REPO)}  (from {rec_file})")
    return made


# ---------------------------------------------------------------- scene 2
E2 = 0.5          # scene 2: 1.5 mm on 3 mm, strain 50 % at load 1


def case2_probe_figures():
    """Force with the retardation proxies, and the extinction angle, of the central element
    of the 9 × 15 run (probe.csv of the run record)."""
    e, F = forces(RUN_9X15 / "forces.csv", E2)
    pr = read_csv(RUN_9X15 / "snapshots" / "probe.csv")
    ep = 100 * E2 * pr["load"]
    outs = []
    fig, ax = force_axes("scene 2, 9 × 15, 500 fibrils, energy rotation: force and retardation")
    ax.plot(e, F, "k-o", ms=3, label="grip force")
    ax2 = ax.twinx()
    for k, st, lab in (("gamma", "-", "γ"), ("gamma_xx", "--", "γ_xx"), ("gamma_yy", ":", "γ_yy")):
        ax2.plot(ep, pr[k], st, label=lab)
    ax2.set_ylabel("retardation proxy (central element)")
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, loc="upper center", fontsize=8)
    outs.append(save(fig, C2 / "case2_9x15_energy_force_retardation.png"))

    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    ax.plot(ep, pr["cos_phi"], "-o", ms=3, label="cos φ")
    ax.plot(ep, pr["sin_phi"], "-s", ms=3, label="sin φ")
    ax.axhline(0, color="0.5", lw=0.5)
    ax.set_ylim(-1.08, 1.08)            # cos φ runs from 0 to -1 as the fibrils turn
    ax.set_xlabel("grip strain (%)")
    ax.set_ylabel("extinction angle components (central element)")
    ax3 = ax.twinx()
    ax3.plot(e, F, "k:", label="grip force")
    ax3.set_ylabel("grip force (α units)")
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax3.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, loc="center left", fontsize=8)
    ax.set_title("scene 2, 9 × 15, 500 fibrils, energy rotation: extinction angle", fontsize=10)
    outs.append(save(fig, C2 / "case2_9x15_energy_extinction_angle.png"))
    return outs


def case2_drawings():
    """Fig. 5 (deformed mesh with each element's micromesh) and Fig. 9-style close-ups at 50 %
    from the snapshot kept in the 9 × 15 run record."""
    from fe2_dolfinx.scenes import postprocess as pp
    snap = RUN_9X15 / "snapshots" / "step_0028.npz"
    title = "scene 2, 9 × 15, 500 fibrils, energy rotation:\ndeformed micromeshes at 50 %"
    outs = [pp.plot_deformed_micromeshes(RUN_9X15, snap,
                                         out=C2 / "case2_9x15_deformed_micromeshes_50pct.png",
                                         title=title),
            pp.plot_rve_closeups(RUN_9X15, snap, out=C2 / "case2_9x15_rve_closeups_50pct.png",
                                 title="scene 2, 9 × 15: micromeshes at 50 % (grey: reference)")]
    for o in outs:
        print(Path(o).relative_to(REPO))
    return outs


def case2_mesh_check():
    """6 × 10 against 9 × 15: the fine force log-interpolated at the coarse run's loads."""
    c, f = read_csv(C2 / "forces_6x10_500f_energy.csv"), read_csv(RUN_9X15 / "forces.csv")
    lc, Fc, lf, Ff = c["load"], c["right_Rx"], f["load"], f["right_Rx"]
    inside = (lc >= lf[0]) & (lc <= lf[-1])
    Ffi = log_interp(lc[inside], lf, Ff)
    rel = Fc[inside] / Ffi - 1.0
    exact = [bool(np.any(np.isclose(lf, x, rtol=0, atol=1e-9))) for x in lc[inside]]
    with open(C2 / "case2_mesh_6x10_vs_9x15.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["strain", "F_6x10", "F_9x15", "change", "fine_interpolated"])
        for x, a, b, r, ex in zip(lc[inside], Fc[inside], Ffi, rel, exact):
            w.writerow([E2 * x, a, b, r, not ex])
    print((C2 / "case2_mesh_6x10_vs_9x15.csv").relative_to(REPO))
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    a1.plot(100 * E2 * lf, Ff, "-o", ms=3, label="9 × 15 (540 RVEs)")
    a1.plot(100 * E2 * lc, Fc, "--s", ms=3, label="6 × 10 (240 RVEs)")
    a1.set_xlabel("grip strain (%)")
    a1.set_ylabel("grip force (α units)")
    a1.legend()
    a1.set_title("scene 2, 500 fibrils, energy rotation", fontsize=10)
    a2.plot(100 * E2 * lc[inside], 100 * rel, "-o", ms=3)
    a2.axhline(0, color="k", lw=0.5)
    a2.set_xlabel("grip strain (%)")
    a2.set_ylabel("F(6 × 10) / F(9 × 15) − 1 (%)")
    a2.set_title("mesh change", fontsize=10)
    return [save(fig, C2 / "case2_mesh_6x10_vs_9x15.png")]


def case2_models():
    return [
        curves("scene 2, 9 × 15, one 500-fibril micromesh: network against affine",
               C2 / "case2_9x15_network_vs_affine_force.png",
               [(RUN_9X15 / "forces.csv", E2, "network (energy rotation)", "k-o", {}),
                (C2 / "forces_9x15_500f_affine.csv", E2, "affine model", "C3--s", {})],
               log=True),
        curves("scene 2, 3 × 5, K = 0.005: RVE size and rotation model",
               C2 / "case2_3x5_size_rotation_force.png",
               [(C2 / "forces_3x5_500f_energy.csv", E2, "500 fibrils, energy", "k-o", {}),
                (C2 / "forces_3x5_850f_energy.csv", E2, "850 fibrils, energy", "C0-s", {}),
                (C2 / "forces_3x5_500f_chord.csv", E2, "500 fibrils, chord (eq. 16)",
                 "C3--^", {})]),
    ]


def _chord_energy_figure(runs, title, out):
    """Grip force (log) and the central element's extinction angle components of the two
    rotation models; ``runs``: (label, forces.csv, probe.csv, colour, line style)."""
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2))
    for label, fpath, ppath, c, ls in runs:
        e, F = forces(fpath, E2)
        a1.plot(e[1:], F[1:], ls, color=c, marker="o", ms=3, label=label)
        pr = read_csv(ppath)
        ep = 100 * E2 * pr["load"]
        a2.plot(ep, pr["cos_phi"], ls, color=c, marker="o", ms=3, label=f"cos φ, {label}")
        a2.plot(ep, pr["sin_phi"], ls, color=c, marker="s", ms=3, mfc="white",
                label=f"sin φ, {label}")
    a1.set_yscale("log")
    a1.set_xlabel("grip strain (%)")
    a1.set_ylabel("grip force (α units)")
    a1.grid(alpha=0.3, which="both")
    a1.legend(fontsize=8)
    a1.set_title(f"{title}: grip force", fontsize=10)
    a2.axhline(0, color="0.5", lw=0.5)
    a2.set_ylim(-1.08, 1.08)
    a2.set_xlabel("grip strain (%)")
    a2.set_ylabel("extinction angle components (central element)")
    a2.legend(fontsize=7)
    a2.set_title("extinction angle", fontsize=10)
    return save(fig, out)


def case2_chord_energy():
    """The two rotation models to 50 %: on 3 × 5, and at the paper's resolution (9 × 15)."""
    small = [("energy", C2 / "forces_3x5_500f_energy.csv", C2 / "probe_3x5_500f_energy.csv",
              "k", "-"),
             ("chord (eq. 16)", C2 / "forces_3x5_500f_chord.csv",
              C2 / "probe_3x5_500f_chord.csv", "C3", "--")]
    full = [("energy", RUN_9X15 / "forces.csv", RUN_9X15 / "snapshots" / "probe.csv", "k", "-"),
            ("chord (eq. 16)", C2 / "forces_9x15_500f_chord.csv",
             C2 / "probe_9x15_500f_chord.csv", "C3", "--")]
    return [_chord_energy_figure(small, "scene 2, 3 × 5, 500 fibrils, K = 0.005",
                                 C2 / "case2_3x5_chord_energy.png"),
            _chord_energy_figure(full, "scene 2, 9 × 15, 500 fibrils, K = 0.005",
                                 C2 / "case2_9x15_chord_energy.png")]


# ---------------------------------------------------------------- speed against error
def _cost_error_table(csv_name, pcts, keep=lambda r: True):
    """The rows of a study's table.csv in docs/figures/speed_error as plot_cost_error takes them
    (a strain whose φ column the table lacks reads as NaN)."""
    with open(SE / csv_name, newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if keep(r)]

    def num(r, k):
        try:
            return float(r[k])
        except (KeyError, TypeError, ValueError):
            return float("nan")
    return [{"name": r["variant"], "cpu_s": num(r, "cpu_s"),
             "F_err": [num(r, f"F_err@{p}%") for p in pcts],
             "F_spread": [num(r, f"F_spread@{p}%") for p in pcts],
             "phi_err": [num(r, f"phi_err_deg@{p}%") for p in pcts],
             "phi_spread": [num(r, f"phi_spread_deg@{p}%") for p in pcts]} for r in rows]


# the condensed 500-fibril table of docs/results.md: variant -> the words the table uses
SE500_NAMES = {
    "base": "FE² base (3 × 5, one micromesh)", "mesh 6x10": "mesh 6 × 10",
    "mesh 9x15": "mesh 9 × 15", "fibrils 130": "RVE of 130 fibrils (l = 0.0498 mm)",
    "fibrils 270": "RVE of 270 fibrils (l = 0.0728 mm)",
    "fibrils 850": "RVE of 850 fibrils (l = 0.1312 mm)",
    "realisations": "realisations (4 micromesh seeds)",
    "realisations, 16 runs": "realisations (16 micromesh seeds, the first 4 as above)",
    "load step x2": "load step × 2",
    "load step x0.5": "load step × 0.5", "ensemble N=4": "micromesh ensemble N = 4",
    "ensemble N=15": "micromesh ensemble N = 15", "ensemble N=4, 4 runs": "ensemble N = 4, 4 runs",
    "ensemble N=15, 4 runs": "ensemble N = 15, 4 runs",
    "fibrils 130, 4 runs": "RVE of 130 fibrils, 4 runs",
    "fibrils 850, 4 runs": "RVE of 850 fibrils, 4 runs",
    "ensemble N=60, 6x10": "ensemble N = 60 on 6 × 10 (one per element)"}


#: the rows of the small-sample study (case2_speed_error_small: 2 x 3 averaging areas)
SE_SMALL_NAMES = {**SE500_NAMES, "base": "FE² base (2 × 3, one element per averaging area)",
                  "mesh 4x6": "mesh 4 × 6", "ensemble N=3": "micromesh ensemble N = 3",
                  "ensemble N=6, one per element": "ensemble N = 6 (one per element)",
                  "ensemble N=6, 4 runs": "ensemble N = 6, 4 runs",
                  "fibrils 270, 4 runs": "RVE of 270 fibrils, 4 runs"}


def _rows_markdown(csv_name: str, pcts, md_name: str, names=None) -> str:
    """A speed-error table of docs/results.md (markdown) from the study record ``csv_name`` in
    docs/figures/speed_error: the completed FE² rows, their CPU seconds and micro iterations,
    the grip-force error (± the runs' spread) and the central element's φ error (deg, ± spread)
    at the strains ``pcts`` (percent). Written to ``md_name`` beside it; tests/test_figures.py
    checks that the results report shows these very lines."""
    with open(SE / csv_name, newline="") as fh:
        rows = list(csv.DictReader(fh))

    def cell(r, key, sd_key, scale, unit):
        try:
            e = float(r[key])
        except (KeyError, ValueError):
            return ""
        if not np.isfinite(e):
            return ""
        out = f"{scale * e:+.1f}"
        sd = float(r.get(sd_key) or "nan")
        out += f" ± {scale * sd:.1f}" if np.isfinite(sd) else ""
        return (out + unit).replace("-", "−")

    heads = [f"force error at {p} %" if i == 0 else f"at {p} %" for i, p in enumerate(pcts)]
    heads += [f"φ error at {p} % (deg)" if i == 0 else f"at {p} %" for i, p in enumerate(pcts)]
    lines = ["| run | runs | CPU s | micro its | " + " | ".join(heads) + " |",
             "|---|---:|---:|---:|" + "---:|" * (2 * len(pcts))]
    for r in rows:
        if r["variant"] == "dns" or r["status"] != "completed":
            continue
        its = format(int(r["micro_iterations"]), ",").replace(",", " ")
        cells = [cell(r, f"F_err@{p}%", f"F_spread@{p}%", 100, " %") for p in pcts]
        cells += [cell(r, f"phi_err_deg@{p}%", f"phi_spread_deg@{p}%", 1, "") for p in pcts]
        lines.append(f"| {(names or SE500_NAMES).get(r['variant'], r['variant'])} | {r['runs']} | "
                     f"{float(r['cpu_s']):.1f} | {its} | " + " | ".join(cells) + " |")
    text = "\n".join(lines) + "\n"
    (SE / md_name).write_text(text)
    print((SE / md_name).relative_to(REPO))
    return text


def speed_error_500f_rows() -> str:
    """The 500-fibril table of docs/results.md (``speed_error_500f_partial_rows.md``, from
    ``speed_error_500f_partial_table.csv``), at 10 and 20 %."""
    return _rows_markdown("speed_error_500f_partial_table.csv", (10, 20),
                          "speed_error_500f_partial_rows.md")


def speed_error_figures():
    from fe2_dolfinx.scenes import postprocess as pp
    strains = [0.1, 0.2]
    # 500 fibrils per area: the rows completed so far (the reference: both samples to 20 %)
    table = _cost_error_table("speed_error_500f_partial_table.csv", (10, 20),
                              keep=lambda r: r["variant"] == "dns" or r["status"] == "completed")
    out2 = pp.plot_cost_error(table, strains, SE / "speed_error_500f_partial_cost_error.png",
                              "dns", "the whole network (fe2 dns), 500 fibrils per averaging "
                              "area (both samples to 20 %)")
    print(out2.relative_to(REPO))
    outs = [out2]
    # 60 fibrils per area, every row and the whole network to 50 %
    for tag, k in SE60_50:
        name = f"speed_error_60f_{tag}_50pct"
        table = _cost_error_table(f"{name}_table.csv", (10, 20, 30, 50))
        outs.append(pp.plot_cost_error(table, [0.1, 0.2, 0.3, 0.5], SE / f"{name}_cost_error.png",
                                       "dns", f"the whole network (fe2 dns), 60 fibrils per "
                                       f"averaging area, K = {k}"))
        print(outs[-1].relative_to(REPO))
    # 500 fibrils per area on 2 x 3 averaging areas: every row and four samples to 50 %
    table = _cost_error_table("speed_error_500f_small_table.csv", (10, 20, 30, 50))
    outs.append(pp.plot_cost_error(table, [0.1, 0.2, 0.3, 0.5],
                                   SE / "speed_error_500f_small_cost_error.png", "dns",
                                   "the whole network (fe2 dns), 500 fibrils per averaging area, "
                                   "2 × 3 areas (four samples)"))
    print(outs[-1].relative_to(REPO))
    speed_error_rows()
    return outs


def speed_error_rows() -> list:
    """Every speed-error table of docs/results.md (markdown texts), each written beside its
    record: 500 fibrils against the whole network (10, 20 %) and against the finest ensemble
    (one micromesh per element of 6 x 10, where the whole network has not reached 30 and
    50 %), the 60-fibril studies to 50 % and their K table, and 500 fibrils on 2 x 3 areas
    against four whole-network samples to 50 %."""
    texts = [speed_error_500f_rows(),
             _rows_markdown("speed_error_500f_vs_ensemble_table.csv", (10, 20, 30, 50),
                            "speed_error_500f_vs_ensemble_rows.md")]
    texts += [_rows_markdown(f"speed_error_60f_{t}_50pct_table.csv", (10, 20, 30, 50),
                             f"speed_error_60f_{t}_50pct_rows.md") for t, _ in SE60_50]
    texts.append(_rows_markdown("speed_error_500f_small_table.csv", (10, 20, 30, 50),
                                "speed_error_500f_small_rows.md", SE_SMALL_NAMES))
    return texts + [speed_error_60f_k_rows()]


def speed_error_60f_k_rows() -> str:
    """The 60-fibril studies at K = 0.005, 0.5 and 5 side by side (markdown,
    ``speed_error_60f_50pct_K_rows.md``): per K the whole network's CPU seconds and a few
    rows' grip-force errors at 10 / 20 / 30 / 50 % (± the runs' spread at 10 %)."""
    cols = ("base", "mesh 6x10", "affine", "realisations", "ensemble N=15, 4 runs")
    lines = ["| K | whole network CPU s | " + " | ".join(SE500_NAMES.get(c, c) for c in cols)
             + " |", "|---:|---:|" + "---|" * len(cols)]
    for tag, k in (("K0.005", "0.005"), ("K0.5", "0.5"), ("K5", "5")):
        with open(SE / f"speed_error_60f_{tag}_50pct_table.csv", newline="") as fh:
            rows = {r["variant"]: r for r in csv.DictReader(fh)}
        cells = []
        for c in cols:
            r = rows[c]
            e = " / ".join(f"{100 * float(r[f'F_err@{p}%']):+.0f}" for p in (10, 20, 30, 50))
            sd = float(r.get("F_spread@10%") or "nan")
            cells.append((e + " %" + (f" (± {100 * sd:.0f} % at 10 %)" if np.isfinite(sd) else ""))
                         .replace("-", "−"))
        lines.append(f"| {k} | {float(rows['dns']['cpu_s']):.0f} | " + " | ".join(cells) + " |")
    text = "\n".join(lines) + "\n"
    (SE / "speed_error_60f_50pct_K_rows.md").write_text(text)
    print((SE / "speed_error_60f_50pct_K_rows.md").relative_to(REPO))
    return text


#: the 60-fibril studies to 50 % (file tag, K)
SE60_50 = (("K0.005", "0.005"), ("K5", "5"))


# ---------------------------------------------------------------- scene 3
E3 = 0.3          # scene 3: 3 mm on 10 mm, strain 30 % at load 1


def case3_figures():
    outs = [
        curves("scene 3, 550 fibrils: the three samples at the paper's mesh (11 × 11)",
               C3 / "case3_11x11_three_samples_force.png",
               [(C3 / "forces_11x11_550f_normal.csv", E3, "normal", "k-o", {}),
                (C3 / "forces_11x11_550f_wound.csv", E3, "wound", "r-o", {}),
                (C3 / "forces_11x11_550f_mixed.csv", E3, "mixed (central 5 × 5 wound)", "C2-o",
                 {})], log=True),
        curves("scene 3, all-normal sample, 550 fibrils (seed 11): mesh",
               C3 / "case3_normal_mesh_force.png",
               [(C3 / "forces_11x11_550f_normal.csv", E3, "11 × 11", "k-o", {}),
                (C3 / "forces_5x5_550f_normal.csv", E3, "5 × 5", "C4-.d", {}),
                (C3 / "forces_3x3_550f_normal.csv", E3, "3 × 3", "C0--s", {})]),
    ]
    fig, axs = plt.subplots(1, 3, figsize=(13, 4.0), sharey=True)
    for ax, s in zip(axs, ("normal", "wound", "mixed")):
        items = [(f"forces_3x3_550f_{s}.csv", "550 fibrils, draw 1", "k-o"),
                 (f"forces_3x3_550f_{s}_draw2.csv", "550 fibrils, draw 2", "C1--^"),
                 (f"forces_3x3_270f_{s}.csv", "270 fibrils", "C2--v")]
        if s == "mixed":
            items.append(("forces_3x3_850f_mixed.csv", "850 fibrils", "C0-s"))
        for name, lab, st in items:
            e, F = forces(C3 / name, E3)
            ax.semilogy(e[F > 0], F[F > 0], st, ms=3, label=lab)
        ax.set_title(f"{s} sample, 3 × 3", fontsize=10)
        ax.set_xlabel("grip strain (%)")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    axs[0].set_ylabel("grip force (α units)")
    fig.suptitle("scene 3 on 3 × 3: micromesh realisation and size", fontsize=10)
    outs.append(save(fig, C3 / "case3_3x3_realisation_size_force.png"))
    outs += ensemble_figures()
    return outs


def ensemble_figures():
    """Bands (mean ± sd, light: min-max) of the 3-member ensembles of the three samples."""
    with open(C3 / "ensemble_3x3_30f.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    series = {}
    for r in rows:
        series.setdefault((r["scene"], r["quantity"]), []).append(
            [float(r[k]) for k in ("strain", "mean", "sd", "min", "max")])
    outs = []
    for quantity, name, log, ylabel in (("F", "case3_ensemble_3x3_30f_force.png", False,
                                         "grip force (α units)"),
                                        ("F_ratio", "case3_ensemble_3x3_30f_ratios.png", True,
                                         "grip force ratio (member by member)")):
        fig, ax = plt.subplots(figsize=(6.4, 4.4))
        for k, ((scene, q), v) in enumerate(sorted(series.items())):
            if q != quantity:
                continue
            v = np.array(sorted(v))
            x = np.concatenate([[0.0], 100 * v[:, 0]]) if quantity == "F" else 100 * v[:, 0]
            pad = (lambda a: np.concatenate([[0.0], a])) if quantity == "F" else (lambda a: a)
            m, sd, lo, hi = (pad(v[:, j]) for j in (1, 2, 3, 4))
            col = f"C{k % 10}"
            ax.plot(x, m, "-o", ms=3, color=col, label=f"{scene} (mean of 3)")
            ax.fill_between(x, m - sd, m + sd, color=col, alpha=0.25, lw=0)
            ax.fill_between(x, lo, hi, color=col, alpha=0.1, lw=0)
        if log:
            ax.set_yscale("log")
        ax.set_xlabel("grip strain (%)")
        ax.set_ylabel(ylabel)
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3, which="both" if log else "major")
        ax.set_title("scene 3 on 3 × 3, 30-fibril micromeshes, 3 draws "
                     "(band ± 1 sd, light: min-max)", fontsize=9)
        outs.append(save(fig, C3 / name))
    return outs


# ---------------------------------------------------------------- the docs' references
def referenced_figures() -> set:
    """Every docs/figures/**.png that a page of docs/ or the README names."""
    names = set()
    for page in [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]:
        for m in re.finditer(r"(?:docs/)?figures/[\w./-]+?\.png", page.read_text()):
            rel = m.group(0).removeprefix("docs/")
            names.add(REPO / "docs" / rel)
    return names


MADE = [case1_figures, case2_probe_figures, case2_drawings, case2_mesh_check, case2_models,
        case2_chord_energy, speed_error_figures, case3_figures]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", action="append", default=[], metavar="NAME=DIR",
                    help="a run folder for the drawings of FROM_RUNS (names: "
                         + ", ".join(sorted({v[0] for v in FROM_RUNS.values()})) + ")")
    ap.add_argument("--check", action="store_true",
                    help="only check that every figure the docs name is accounted for")
    a = ap.parse_args(argv)
    runs = dict(r.split("=", 1) for r in a.run)
    made = []
    if not a.check:
        for fn in MADE:
            made += [Path(p) for p in fn()]
        for fig, (name, rel, cmd) in FROM_RUNS.items():
            if name in runs:
                shutil.copyfile(Path(runs[name]) / rel, fig)
                print(f"{fig.relative_to(REPO)}  (from {name} run folder)")
            else:
                print(f"{fig.relative_to(REPO)}  kept as committed (needs the {name} run "
                      f"folder: {cmd}; --run {name}=DIR)")
    else:
        made = [FIG / p for p in EXPECTED]
    known = set(made) | set(FROM_RUNS)
    bad = []
    for p in sorted(referenced_figures()):
        if p not in known:
            bad.append(f"{p.relative_to(REPO)}: named in the docs but made by nothing")
        elif not p.is_file():
            bad.append(f"{p.relative_to(REPO)}: missing")
    on_disk = set(FIG.rglob("*.png"))
    for p in sorted(on_disk - known):
        bad.append(f"{p.relative_to(REPO)}: made by nothing here (delete it or add it)")
    for b in bad:
        print("make_figures:", b, file=sys.stderr)
    return 1 if bad else 0


# What MADE writes (for --check without drawing).
EXPECTED = [
    *[f"case1/{p}{n}" for p, ns in (
        ("case1_", ("omega_vs_omega0", "P_raw_vs_omega0", "P_scaled_vs_omega0",
                    "sigma_scaled_vs_omega0", "network_vs_affine", "r2_vs_size")),
        ("case1_555_chord_energy_", ("omega_vs_omega0", "P_raw_vs_omega0", "P_scaled_vs_omega0",
                                     "sigma_scaled_vs_omega0", "network_vs_affine")))
      for n in [f"{x}.png" for x in ns]],
    "case2/case2_9x15_energy_force_retardation.png",
    "case2/case2_9x15_energy_extinction_angle.png",
    "case2/case2_9x15_deformed_micromeshes_50pct.png",
    "case2/case2_9x15_rve_closeups_50pct.png",
    "case2/case2_mesh_6x10_vs_9x15.png",
    "case2/case2_9x15_network_vs_affine_force.png",
    "case2/case2_3x5_size_rotation_force.png",
    "case2/case2_3x5_chord_energy.png",
    "case2/case2_9x15_chord_energy.png",
    "speed_error/speed_error_500f_partial_cost_error.png",
    *[f"speed_error/speed_error_60f_{t}_50pct_cost_error.png" for t, _ in SE60_50],
    "speed_error/speed_error_500f_small_cost_error.png",
    "case3/case3_11x11_three_samples_force.png",
    "case3/case3_normal_mesh_force.png",
    "case3/case3_3x3_realisation_size_force.png",
    "case3/case3_ensemble_3x3_30f_force.png",
    "case3/case3_ensemble_3x3_30f_ratios.png",
]

if __name__ == "__main__":
    sys.exit(main())

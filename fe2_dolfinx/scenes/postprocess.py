"""Figures and summary numbers from a scene's run folder (rank 0 / serial; matplotlib, numpy).

Reads what a run writes: ``forces.csv`` and ``run.json`` (:mod:`fe2_dolfinx.macro.io`) and,
when the run had a :class:`~fe2_dolfinx.macro.snapshots.MicroSnapshots` hook,
``snapshots/probe.csv`` (the probe element's birefringence proxies per step) and
``snapshots/step_NNNN.npz`` (each element's deformed micromesh).

Functions:

* :func:`run_summary`: wall time, ranks, steps, macro/micro iterations, cut-backs, micro
  failures, micro busy seconds summed over the ranks, ‖Q‖·L/‖P‖ (max over steps), final grip
  force.
* :func:`plot_force_birefringence`: grip force vs strain with γ, γ_xx, γ_yy of the probe
  (central) element (paper Fig. 6a).
* :func:`plot_extinction`: cos φ, sin φ of the probe element vs strain (Fig. 6b).
* :func:`plot_deformed_micromeshes`: the deformed mesh with each element's deformed micromesh
  drawn inside it (Fig. 5, Fig. 7), regions other than the first shaded.
* :func:`plot_rve_closeups`: the deformed micromeshes of chosen elements, large (Fig. 9).
* :func:`plot_force_curves`: force vs displacement of several runs (Fig. 8).
* :func:`plot_bands`: ensembles of runs (:func:`~fe2_dolfinx.scenes.study.run_ensemble`):
  mean ± spread (and min-max) of grip force, central γ and φ, force ratios, as bands.
* :func:`plot_cost_error`: a speed-error study's log-log figure of CPU time against error.
* :func:`toe_strain`, :func:`extinction_crossover`, :func:`compare_runs`: the toe region's end,
  the strain at which the probe's fibrils turn past 45° (or 135°), and two runs side by side
  (forces at common strains, both measures, cost).

Command line: ``python -m fe2_dolfinx.scenes.postprocess RUN_DIR [RUN_DIR ...]`` writes the
figures of each run into its folder (and, for several, ``force_curves.png`` into the first).
``python -m fe2_dolfinx.scenes.postprocess --compare RUN_A RUN_B [--strains 0.1,0.2,0.3]
[--out FILE.json]`` prints
:func:`compare_runs` as a markdown table (B against A) and writes it as JSON.
"""
from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import numpy as np

__all__ = ["read_forces", "read_probe", "run_summary", "plot_force_birefringence",
           "plot_extinction", "plot_deformed_micromeshes", "plot_rve_closeups",
           "plot_force_curves", "snapshot_files", "postprocess_run", "plot_bands",
           "plot_cost_error", "toe_strain", "extinction_crossover", "compare_runs"]

_POLY = [0, 1, 3, 2]                 # dolfinx Q1 vertex order -> polygon order


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _read_csv(path) -> dict:
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    head, body = rows[0], rows[1:]
    out = {}
    for j, h in enumerate(head):
        col = []
        for r in body:
            try:
                col.append(float(r[j]))
            except (ValueError, IndexError):
                col.append(np.nan)
        out[h] = np.array(col)
    return out


def read_forces(run_dir, grip: str = "right") -> dict:
    """forces.csv with the zero state prepended: ``load``, ``u`` (grip x displacement), ``F``
    (grip x reaction), ``strain`` (u / domain length along x), and the raw columns."""
    run_dir = Path(run_dir)
    d = _read_csv(run_dir / "forces.csv")
    L = domain_length(run_dir)
    u = np.concatenate([[0.0], d[f"{grip}_ux"]])
    F = np.concatenate([[0.0], d[f"{grip}_Rx"]])
    return {"load": np.concatenate([[0.0], d["load"]]), "u": u, "F": F, "strain": u / L,
            "raw": d}


def domain_length(run_dir) -> float:
    rec = json.loads((Path(run_dir) / "run.json").read_text())
    return float(rec["scene"]["input"]["mesh"]["size"][0])


def read_probe(run_dir) -> dict | None:
    p = Path(run_dir) / "snapshots" / "probe.csv"
    return _read_csv(p) if p.is_file() else None


def run_summary(run_dir) -> dict:
    """The numbers a run is reported with (from run.json)."""
    rec = json.loads((Path(run_dir) / "run.json").read_text())
    steps = rec["steps"]
    qr = [s.get("q_ratio") for s in steps if s.get("q_ratio") is not None]
    f = read_forces(run_dir)
    models = rec["scene"].get("models", [])
    return {
        "status": rec.get("status"), "error": rec.get("error"),
        "wall_s": rec.get("wall_s"), "ranks": rec.get("mpi_size"), "steps": len(steps),
        "load": steps[-1]["load"] if steps else 0.0,
        "snes_iterations": int(sum(s["snes_iterations"] for s in steps)),
        "micro_iterations": int(sum(s["micro_iterations"] for s in steps)),
        "micro_max_iterations": int(max((s["micro_max_iterations"] for s in steps), default=0)),
        "micro_failures": int(sum(s["micro_failures"] for s in steps)),
        "micro_unstable_max": int(max((s.get("micro_unstable", 0) for s in steps), default=0)),
        "cutbacks": int(sum(s["cutbacks"] for s in steps)),
        "q_ratio_max": float(max(qr)) if qr else None,
        "q_ratio_last": float(qr[-1]) if qr else None,
        "final_strain": float(f["strain"][-1]), "final_force": float(f["F"][-1]),
        "step_wall_s": [float(s["wall"]) for s in steps],
        # seconds inside the micro models, summed over the ranks: a cost that does not depend
        # on how many ranks shared the work
        "micro_busy_s": float(sum(s.get("micro_seconds_mean", 0.0) for s in steps)
                              * (rec.get("mpi_size") or 1)),
        "models": [m.get("repr", "")[:200] for m in models],
    }


def _strain_of_probe(run_dir, probe):
    f = read_forces(run_dir)
    return np.interp(probe["load"], f["load"], f["strain"])


def plot_force_birefringence(run_dir, out=None, title=None):
    """Grip force vs strain with γ, γ_xx, γ_yy of the probe element (twin axis)."""
    plt = _plt()
    run_dir = Path(run_dir)
    f, pr = read_forces(run_dir), read_probe(run_dir)
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    ax.plot(100 * f["strain"], f["F"], "k-o", ms=3, label="grip force")
    ax.set_xlabel("grip strain (%)")
    ax.set_ylabel("grip force (α units)")
    if pr is not None and "gamma" in pr:
        ax2 = ax.twinx()
        e = 100 * _strain_of_probe(run_dir, pr)
        for k, st in (("gamma", "-"), ("gamma_xx", "--"), ("gamma_yy", ":")):
            ax2.plot(e, pr[k], st, label={"gamma": "γ", "gamma_xx": "γ_xx",
                                          "gamma_yy": "γ_yy"}[k])
        ax2.set_ylabel("retardation proxy (central element)")
        h1, l1 = ax.get_legend_handles_labels()
        h2, l2 = ax2.get_legend_handles_labels()
        ax.legend(h1 + h2, l1 + l2, loc="upper left", fontsize=8)
    ax.set_title(title or f"{run_dir.name}: force and retardation")
    fig.tight_layout()
    out = Path(out or run_dir / "force_retardation.png")
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def plot_extinction(run_dir, out=None, title=None):
    """cos φ and sin φ (extinction angle components) of the probe element vs strain."""
    plt = _plt()
    run_dir = Path(run_dir)
    f, pr = read_forces(run_dir), read_probe(run_dir)
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    if pr is not None and "cos_phi" in pr:
        e = 100 * _strain_of_probe(run_dir, pr)
        ax.plot(e, pr["cos_phi"], "-o", ms=3, label="cos φ")
        ax.plot(e, pr["sin_phi"], "-s", ms=3, label="sin φ")
    ax.set_xlabel("grip strain (%)")
    ax.set_ylabel("extinction angle components (central element)")
    ax.set_ylim(-1.08, 1.08)       # cos φ runs from 1 to −1 as the fibrils turn past 90°
    ax2 = ax.twinx()
    ax2.plot(100 * f["strain"], f["F"], "k:", label="grip force")
    ax2.set_ylabel("grip force (α units)")
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, loc="center right", fontsize=8)
    ax.set_title(title or f"{run_dir.name}: extinction angle")
    fig.tight_layout()
    out = Path(out or run_dir / "extinction_angle.png")
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def snapshot_files(run_dir) -> list:
    return sorted((Path(run_dir) / "snapshots").glob("step_*.npz"))


def _topologies(run_dir, regions):
    """Region -> its micromesh (``nodes``, ``segments``), for regions whose model has a
    geometry (the others have no topology file)."""
    files = {r: Path(run_dir) / "snapshots" / f"topology_{r}.npz" for r in regions}
    return {r: np.load(f, allow_pickle=False) for r, f in files.items() if f.is_file()}


def _segments_in_cell(x_rve, seg, centre, size, scale):
    """Line segments (k, 2, 2) of a deformed RVE drawn around ``centre`` (deformed element
    centre): RVE coordinates relative to (½, ½), times ``scale`` × the element size."""
    d = (x_rve - 0.5) * (scale * size)
    p = centre + d
    return p[seg]


def plot_deformed_micromeshes(run_dir, snap=None, out=None, scale=0.8, shade=None, title=None):
    """The deformed macro mesh with each element's deformed micromesh inside it (Fig. 5).

    Each element's first-Gauss-point RVE (deformed unit square, already carrying the local F and
    bilinear mode) is scaled by ``scale`` × the element's reference size and drawn about the
    element's deformed centre (mean of its deformed vertices). Elements of regions other than
    the first (or those named in ``shade``; default: a region named
    like "wound" where there is one) are shaded; the draws of a micromesh ensemble
    (``tissue#0``, ``tissue#1``, ...) count as their one region.
    """
    plt = _plt()
    from matplotlib.collections import LineCollection, PolyCollection
    run_dir = Path(run_dir)
    files = snapshot_files(run_dir)
    if not files:
        return None
    snap = Path(snap) if snap is not None else files[-1]
    s = np.load(snap, allow_pickle=False)
    regions = [str(r) for r in s["regions"]]
    topo = _topologies(run_dir, regions)
    V = s["vertices"] + s["u_vertices"]                   # deformed vertices (n, 4, 2)
    size = np.min(np.ptp(s["vertices"], axis=1), axis=1)  # reference element size (short side)
    if shade is None:   # the wound region where there is one, else every region but the first
        base = [_base(r) for r in regions]      # the draws of an ensemble are one region
        shade = ([r for r, b in zip(regions, base) if "wound" in b and len(set(base)) > 1]
                 or [r for r, b in zip(regions, base) if b != base[0]])
    shade = set(shade)
    aspect = np.ptp(V[..., 1]) / max(np.ptp(V[..., 0]), 1e-12)
    fig, ax = plt.subplots(figsize=(6.0, float(np.clip(6.0 * aspect, 3.0, 10.0))))
    faces = ["#f2c9a0" if regions[k] in shade else "white" for k in s["region"]]
    ax.add_collection(PolyCollection(V[:, _POLY], facecolors=faces, edgecolors="0.3",
                                     linewidths=0.8))
    segs = []
    for c in range(len(V)):
        k = int(s["region"][c])
        if k < 0 or regions[k] not in topo:
            continue
        x = s[f"rve_{regions[k]}"][c].astype(float)
        if not np.all(np.isfinite(x)):
            continue
        segs.append(_segments_in_cell(x, topo[regions[k]]["segments"], V[c].mean(axis=0),
                                      size[c], scale))
    if segs:
        ax.add_collection(LineCollection(np.concatenate(segs), colors="tab:blue",
                                         linewidths=0.35))
    ax.set_xlim(V[..., 0].min() - 0.05 * np.ptp(V[..., 0]), V[..., 0].max() + 0.05 * np.ptp(V[..., 0]))
    ax.set_ylim(V[..., 1].min() - 0.05 * np.ptp(V[..., 1]), V[..., 1].max() + 0.05 * np.ptp(V[..., 1]))
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    L = domain_length(run_dir)
    strain = np.mean(s["u_vertices"][..., 0].max()) / L
    ax.set_title(title or f"{run_dir.name}: deformed mesh and micromeshes\n"
                          f"step {int(s['step'])}, grip strain {100 * strain:.1f} %")
    fig.tight_layout()
    out = Path(out or run_dir / f"deformed_micromeshes_step{int(s['step']):04d}.png")
    fig.savefig(out, dpi=130)
    plt.close(fig)
    return out


def _base(region: str) -> str:
    """The scene region of a sub-region name (``tissue#2`` -> ``tissue``)."""
    from .schema import base_region_name
    return base_region_name(region)


def _cell_near(s, p):
    d = np.linalg.norm(s["mid"] - np.asarray(p, dtype=float), axis=1)
    return int(np.argmin(d))


def plot_rve_closeups(run_dir, snap=None, out=None, points=None, title=None):
    """Deformed micromeshes (first Gauss point) of elements nearest to reference ``points``
    (default: the middle, the middle of the top free surface, the top right corner: Fig. 9),
    each with its undeformed micromesh in grey."""
    plt = _plt()
    from matplotlib.collections import LineCollection
    run_dir = Path(run_dir)
    files = snapshot_files(run_dir)
    if not files:
        return None
    s = np.load(Path(snap) if snap is not None else files[-1], allow_pickle=False)
    regions = [str(r) for r in s["regions"]]
    topo = _topologies(run_dir, regions)
    lo, hi = s["vertices"].reshape(-1, 2).min(0), s["vertices"].reshape(-1, 2).max(0)
    if points is None:
        points = {"middle": 0.5 * (lo + hi), "free surface": [0.5 * (lo[0] + hi[0]), hi[1]],
                  "corner": hi}
    fig, axs = plt.subplots(1, len(points), figsize=(4.0 * len(points), 4.2))
    axs = np.atleast_1d(axs)
    for ax, (name, p) in zip(axs, points.items()):
        c = _cell_near(s, p)
        k = int(s["region"][c])
        if regions[k] not in topo:          # a model without a drawable micromesh
            ax.set_axis_off()
            continue
        t = topo[regions[k]]
        seg = t["segments"]
        X = t["nodes"]
        ax.add_collection(LineCollection(X[seg], colors="0.8", linewidths=0.6))
        x = s[f"rve_{regions[k]}"][c].astype(float)
        ax.add_collection(LineCollection(x[seg], colors="tab:blue", linewidths=0.7))
        allx = np.concatenate([X, x])
        ax.set_xlim(allx[:, 0].min() - 0.05, allx[:, 0].max() + 0.05)
        ax.set_ylim(allx[:, 1].min() - 0.05, allx[:, 1].max() + 0.05)
        ax.set_aspect("equal")
        ax.set_title(f"{name} ({regions[k]}), element at "
                     f"({s['mid'][c][0]:.2g}, {s['mid'][c][1]:.2g})", fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(title or f"{run_dir.name}: deformed micromeshes (grey: reference), step "
                          f"{int(s['step'])}", fontsize=10)
    fig.tight_layout()
    out = Path(out or run_dir / f"rve_closeups_step{int(s['step']):04d}.png")
    fig.savefig(out, dpi=130)
    plt.close(fig)
    return out


def plot_force_curves(run_dirs: dict, out, xlabel="grip displacement (mm)", use="u",
                      title="force vs displacement"):
    """Grip force curves of several runs ``{label: run_dir}`` on one axis."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    for label, d in run_dirs.items():
        f = read_forces(d)
        x = f[use] * (100 if use == "strain" else 1)
        ax.plot(x, f["F"], "-o", ms=3, label=label)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("grip force (α units)")
    ax.legend(fontsize=8)
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return Path(out)


def _band(ax, x, data, label, color):
    """Mean line, ± one standard deviation band and a light min-max band of (members, n)."""
    data = np.asarray(data, float)
    ok = np.isfinite(data)
    n = ok.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.nansum(np.where(ok, data, 0), axis=0) / np.maximum(n, 1)
        sd = np.sqrt(np.nansum(np.where(ok, (data - mean) ** 2, 0), axis=0)
                     / np.maximum(n - 1, 1))
    sel = n > 0
    x, mean, sd = np.asarray(x)[sel], mean[sel], sd[sel]
    ax.plot(x, mean, "-o", ms=3, color=color, label=f"{label} (mean of {int(n.max())})")
    if data.shape[0] > 1:
        ax.fill_between(x, mean - sd, mean + sd, color=color, alpha=0.25, lw=0)
        lo = np.nanmin(np.where(ok, data, np.nan)[:, sel], axis=0)
        hi = np.nanmax(np.where(ok, data, np.nan)[:, sel], axis=0)
        ax.fill_between(x, lo, hi, color=color, alpha=0.1, lw=0)


def plot_bands(data: dict, ratios: dict, outdir) -> list:
    """Figures of an ensemble of runs: ``ensemble_force.png`` (grip force per scene),
    ``ensemble_probe.png`` (central γ and φ), ``ensemble_ratios.png`` (force ratios to the
    first scene, member by member). ``data``: scene -> {strain, F, gamma, phi} with
    (members, loads) arrays; band: ± one standard deviation, light: min to max."""
    plt = _plt()
    outdir = Path(outdir)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    outs = []
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    for k, (name, d) in enumerate(data.items()):
        _band(ax, 100 * np.asarray(d["strain"]), d["F"], name, colors[k % len(colors)])
    ax.set_xlabel("grip strain (%)")
    ax.set_ylabel("grip force (α units)")
    ax.legend(fontsize=8)
    ax.set_title("ensemble of runs: grip force (band: ± 1 sd, light: min-max)", fontsize=9)
    fig.tight_layout()
    outs.append(outdir / "ensemble_force.png")
    fig.savefig(outs[-1], dpi=120)
    plt.close(fig)
    fig, axs = plt.subplots(1, 2, figsize=(10.0, 4.0))
    for k, (name, d) in enumerate(data.items()):
        e = 100 * np.asarray(d["strain"])
        _band(axs[0], e, d["gamma"], name, colors[k % len(colors)])
        _band(axs[1], e, d["phi"], name, colors[k % len(colors)])
    axs[0].set_ylabel("γ (central element)")
    axs[1].set_ylabel("φ (deg, central element)")
    for a in axs:
        a.set_xlabel("grip strain (%)")
        a.legend(fontsize=7)
    fig.tight_layout()
    outs.append(outdir / "ensemble_probe.png")
    fig.savefig(outs[-1], dpi=120)
    plt.close(fig)
    if ratios:
        first = next(iter(data))
        fig, ax = plt.subplots(figsize=(6.4, 4.4))
        for k, (name, r) in enumerate(ratios.items()):
            _band(ax, 100 * np.asarray(data[first]["strain"]), r, name,
                  colors[(k + 1) % len(colors)])
        ax.set_xlabel("grip strain (%)")
        ax.set_ylabel("grip force ratio")
        ax.set_yscale("log")
        ax.legend(fontsize=8)
        ax.set_title("force ratios, member by member", fontsize=9)
        fig.tight_layout()
        outs.append(outdir / "ensemble_ratios.png")
        fig.savefig(outs[-1], dpi=120)
        plt.close(fig)
    return outs


def _mark_last(ax, t, errs, spreads, strains, floor: float, fmt: str) -> bool:
    """One marker of :func:`plot_cost_error`: row ``t``'s |error| at the largest strain where
    ``errs`` is finite (at least ``floor``, for the log axis), its spread as the error bar,
    labelled with the row's name and that strain. False (nothing drawn) where none is."""
    err = np.asarray(errs, float)
    j = np.flatnonzero(np.isfinite(err))
    if not len(j):
        return False
    j = j[-1]
    e, s = max(abs(err[j]), floor), spreads[j]
    ax.errorbar([t["cpu_s"]], [e], yerr=None if not np.isfinite(s) else [[min(s, 0.9 * e)], [s]],
                fmt=fmt, ms=4, capsize=2)
    ax.annotate(f"{t['name']} ({100 * strains[j]:g}%)", (t["cpu_s"], e), fontsize=6,
                xytext=(3, 2), textcoords="offset points")
    return True


def plot_cost_error(table: list, strains, out, ref_name: str, ref_desc: str = ""):
    """Log-log CPU seconds against |grip force error| and against |φ error| (central element),
    each at the largest strain where the row and the reference both have it (error bar: the
    row's spread), one marker per row, the reference's cost as a line. ``table``: the rows of
    the study's table (dicts with name, cpu_s and per-strain lists F_err, F_spread, phi_err,
    phi_spread, aligned with ``strains``)."""
    plt = _plt()
    fig, axs = plt.subplots(1, 2, figsize=(11.0, 4.6))
    ref = next((t for t in table if t["name"] == ref_name), None)
    for t in table:
        if t["name"] == ref_name:
            continue
        if not np.isfinite(t["cpu_s"]) or t["cpu_s"] <= 0:
            continue
        if not _mark_last(axs[0], t, t["F_err"], t["F_spread"], strains, 1e-6, "o"):
            continue
        _mark_last(axs[1], t, t["phi_err"], t["phi_spread"], strains, 1e-3, "s")
    for a, lab in zip(axs, ("|grip force error| (relative)", "|φ error| (deg, central element)")):
        a.set_xscale("log")
        a.set_yscale("log")
        a.set_xlabel("CPU seconds (all runs of the row)")
        a.set_ylabel(lab)
        if ref is not None and np.isfinite(ref["cpu_s"]) and ref["cpu_s"] > 0:
            a.axvline(ref["cpu_s"], color="k", ls=":", lw=1)
            a.axvline(0.2 * ref["cpu_s"], color="0.6", ls=":", lw=1)
    axs[0].axhline(0.02, color="0.6", ls=":", lw=1)
    desc = (ref_desc or ref_name).replace("`", "")
    fig.suptitle(f"cost against error; reference: {desc} (dotted: its CPU "
                 f"time and 20 % of it; 2 % error)", fontsize=9)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return Path(out)


def toe_strain(strain, force, window: float = 0.1) -> float:
    """The end of the toe region of a force-strain curve: the strain-axis intercept of the
    straight line fitted (least squares) to the force over the last ``window`` of strain
    (``strain >= strain[-1] - window``), as for the linear region of a tendon's curve.

    Args: ``strain``, ``force``: (n,) arrays, strain increasing (dimensionless, force in any
    unit); ``window``: strain span of the fit (default 0.1). A curve that stiffens to its end
    has no linear region: the intercept then depends on the last strain, so compare curves
    over the same strain range. Raises ``ValueError`` with fewer than 2 points in the window
    or a fitted slope that is not positive.
    """
    e, f = np.asarray(strain, float), np.asarray(force, float)
    sel = e >= e[-1] - window - 1e-12
    if sel.sum() < 2:
        raise ValueError(f"toe_strain: expected at least 2 points in the last {window} of "
                         f"strain, got {int(sel.sum())}")
    k, c = np.polyfit(e[sel], f[sel], 1)
    if not k > 0:
        raise ValueError(f"toe_strain: expected a force that rises over the last {window} of "
                         f"strain, got a slope of {k!r}")
    return float(-c / k)


def extinction_crossover(strain, cos_phi, sin_phi) -> float | None:
    """The first strain at which the extinction angle's components cross, |cos φ| = |sin φ|
    (φ at 45° or 135°: the probe's fibrils turned half way between the two axes),
    interpolated linearly between the two steps that bracket it.

    Args: (n,) arrays over the steps, strain increasing. Returns None where they do not cross
    within the run.
    """
    e = np.asarray(strain, float)
    d = np.abs(np.asarray(sin_phi, float)) - np.abs(np.asarray(cos_phi, float))
    s0 = np.sign(d[0])
    for i in range(1, len(d)):
        if np.sign(d[i]) != s0:
            t = d[i - 1] / (d[i - 1] - d[i])
            return float(e[i - 1] + t * (e[i] - e[i - 1]))
    return None


def _interp_force(f, e):
    """Grip force at strain e: linear in (log strain, log force) between the two steps that
    bracket it (``docs/results.md``'s convention), linear where a neighbour is at zero."""
    strain, F = f["strain"], f["F"]
    if e > strain[-1] + 1e-12:
        return None
    j = int(np.clip(np.searchsorted(strain, e), 1, len(strain) - 1))
    e0, e1, F0, F1 = strain[j - 1], strain[j], F[j - 1], F[j]
    if min(e0, e1, F0, F1) > 0:
        t = (np.log(e) - np.log(e0)) / (np.log(e1) - np.log(e0))
        return float(np.exp((1 - t) * np.log(F0) + t * np.log(F1)))
    t = (e - e0) / (e1 - e0)
    return float((1 - t) * F0 + t * F1)


def compare_runs(run_a, run_b, strains=(0.01, 0.025, 0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5),
                 window: float = 0.1) -> dict:
    """Two runs of one scene side by side (B against A): the grip force at ``strains``
    (log-log interpolation between steps; None past a run's last strain) and B / A, the toe
    strain (:func:`toe_strain`, over the strain range both reached), the probe's extinction
    crossover (:func:`extinction_crossover`) and its γ minimum, and the cost (wall s, ranks,
    steps, cut-backs, micro iterations and failures, and the micro solves' busy seconds summed
    over the ranks, ``micro_busy_s``)."""
    out = {"runs": {}, "strains": list(strains)}
    e_common = None
    data = {}
    for key, d in (("a", run_a), ("b", run_b)):
        f, pr, summ = read_forces(d), read_probe(d), run_summary(d)
        data[key] = (f, pr, summ)
        e_common = f["strain"][-1] if e_common is None else min(e_common, f["strain"][-1])
    for key, d in (("a", run_a), ("b", run_b)):
        f, pr, summ = data[key]
        keep = f["strain"] <= e_common + 1e-12
        rec = {"run": str(d), "final_strain": float(f["strain"][-1]),
               "force": [_interp_force(f, e) for e in strains],
               "toe_strain": toe_strain(f["strain"][keep], f["F"][keep], window),
               "crossover_strain": None, "gamma_min_strain": None}
        if pr is not None and "cos_phi" in pr:
            ep = _strain_of_probe(d, pr)
            rec["crossover_strain"] = extinction_crossover(ep, pr["cos_phi"], pr["sin_phi"])
            rec["gamma_min_strain"] = float(ep[int(np.argmin(pr["gamma"]))])
        rec.update({k: summ[k] for k in ("wall_s", "ranks", "steps", "cutbacks",
                                         "micro_iterations", "micro_failures", "micro_busy_s")})
        out["runs"][key] = rec
    fa, fb = out["runs"]["a"]["force"], out["runs"]["b"]["force"]
    out["force_ratio"] = [None if a is None or b is None or a == 0 else b / a
                          for a, b in zip(fa, fb)]
    out["common_strain"] = float(e_common)
    return out


def compare_table(cmp: dict, labels=("A", "B")) -> str:
    """:func:`compare_runs` as a markdown table."""
    def num(v, fmt="{:.4g}"):
        return "—" if v is None else fmt.format(v)

    def pct(v):
        return "—" if v is None else f"{100 * v:.1f} %"

    ra, rb = cmp["runs"]["a"], cmp["runs"]["b"]
    at = " / ".join(f"{100 * e:g}" for e in cmp["strains"])
    rows = [f"| | {labels[0]} | {labels[1]} | {labels[1]} / {labels[0]} |", "|---|---|---|---|",
            f"| grip force at {at} % | " + " / ".join(num(v) for v in ra["force"]) + " | "
            + " / ".join(num(v) for v in rb["force"]) + " | "
            + " / ".join(num(v, "{:.3f}") for v in cmp["force_ratio"]) + " |"]
    for k, name in (("toe_strain", f"toe strain (linear fit over the last 10 % to "
                                   f"{100 * cmp['common_strain']:g} %)"),
                    ("crossover_strain", "extinction crossover (φ at 45° or 135°)"),
                    ("gamma_min_strain", "γ minimum")):
        a, b = ra[k], rb[k]
        rows.append(f"| {name} | {pct(a)} | {pct(b)} | |")
    for k in ("wall_s", "ranks", "steps", "cutbacks", "micro_iterations", "micro_failures",
              "micro_busy_s"):
        a, b = ra[k], rb[k]
        ratio = (f"{b / a:.2f}" if isinstance(a, (int, float)) and isinstance(b, (int, float))
                 and a and k in ("wall_s", "micro_iterations", "micro_busy_s") else "")
        rows.append(f"| {k.replace('_', ' ')} | {num(a, '{:.6g}')} | {num(b, '{:.6g}')} | {ratio} |")
    return "\n".join(rows) + "\n"


def postprocess_run(run_dir, all_snapshots=False) -> list:
    """All single-run figures of a run folder; returns the PNG paths written."""
    run_dir = Path(run_dir)
    outs = [plot_force_birefringence(run_dir), plot_extinction(run_dir)]
    files = snapshot_files(run_dir)
    for snap in (files if all_snapshots else files[-1:]):
        outs.append(plot_deformed_micromeshes(run_dir, snap))
    if files:
        outs.append(plot_rve_closeups(run_dir, files[-1]))
    return [o for o in outs if o is not None]


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv:
        print(__doc__)
        return 2
    if argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0
    if argv[0] == "--compare":
        rest = argv[1:]
        opt = {}
        for name in ("--out", "--strains"):
            if name in rest:
                i = rest.index(name)
                if i + 1 >= len(rest):
                    print(f"{name}: expected a value after it", file=sys.stderr)
                    return 2
                opt[name] = rest[i + 1]
                rest = rest[:i] + rest[i + 2:]
        out = opt.get("--out")
        strains = {}
        if "--strains" in opt:
            try:
                strains["strains"] = tuple(float(v) for v in opt["--strains"].split(","))
            except ValueError:
                print(f"--strains: expected comma-separated strains (e.g. 0.1,0.2,0.3), got "
                      f"{opt['--strains']!r}", file=sys.stderr)
                return 2
        if len(rest) != 2:
            print(f"--compare: expected two run folders, got {rest!r}", file=sys.stderr)
            return 2
        for d in rest:
            if not (Path(d) / "run.json").is_file():
                print(f"--compare: {d!r} is not a run folder (no run.json)", file=sys.stderr)
                return 2
        cmp = compare_runs(*rest, **strains)
        print(compare_table(cmp, labels=tuple(Path(d).name for d in rest)), end="")
        if out is not None:
            Path(out).write_text(json.dumps(cmp, indent=1))
        return 0
    for d in argv:
        if not (Path(d) / "forces.csv").is_file():
            print(f"{d!r}: not a run folder (no forces.csv); expected run folders, or "
                  f"--compare RUN_A RUN_B [--out FILE] [--strains LIST]", file=sys.stderr)
            return 2
    for d in argv:
        for p in postprocess_run(d, all_snapshots=True):
            print(p)
        print(json.dumps({k: v for k, v in run_summary(d).items() if k != "step_wall_s"}))
    if len(argv) > 1:
        print(plot_force_curves({Path(d).name: d for d in argv},
                                Path(argv[0]) / "force_curves.png"))
    return 0


if __name__ == "__main__":
    sys.exit(main())

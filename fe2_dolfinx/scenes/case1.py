"""Scene 1 (the paper's Case 1): RVE characterisation by strip-biaxial extension of single RVEs.

The study is described by ``scenes/studies/case1_rve.toml`` (sizes, orientation distributions,
realisations, strain, steps, fibril law, K, rotation models). It is micro-only: every task is
one micromesh driven along ``F = diag(1 + e, 1)`` to the final strain with
:func:`~fe2_dolfinx.micro.loadpath.run_load_path`, and the affine model on the same network
along the same strains. This module

* reads and checks the study file (:func:`load_study`, ``small=True`` for the smoke variant),
* lists the tasks (:func:`make_tasks`) and splits them over workers (:func:`assign_tasks`),
* runs one task (:func:`run_task`: a plain JSON-serialisable record),
* analyses the records (:func:`analyse`: the fits per size and rotation model, the r² table,
  the representative size by the study's own criterion), writes the tables
  (:func:`write_tables`) and the figures (:func:`make_figures`),
* lists violated invariants (:func:`check_invariants`; the demo asserts there are none).

Quantities at the final strain: Ω_xx (eq. 32, current lengths), ``P_xx`` (first Piola stress,
the paper's S read as force per reference length) and Cauchy ``σ_xx``, both with averaging
length 1 (α per RVE length), raw and divided by the initial total segment length ``L0 = Σ l⁰``
(RVE units; the paper's fibril density scaling).

Pure numpy/scipy/matplotlib; never imports dolfinx, petsc4py or mpi4py. Logs through
``logging.getLogger(__name__)``; never prints.
"""
from __future__ import annotations

import json
import logging
import math
import time
import tomllib
from pathlib import Path

import numpy as np

from ..errors import InputError

log = logging.getLogger(__name__)

__all__ = ["STUDY_FILE", "load_study", "make_tasks", "assign_tasks", "build_task_network",
           "run_task", "analyse", "fit_linear", "fit_poly2", "fit_power", "write_tables",
           "make_figures", "check_invariants", "final_values"]

#: the packaged study description
STUDY_FILE = Path(__file__).resolve().parent / "studies" / "case1_rve.toml"

_KEYS = {
    "study": {"name", "description", "path", "strain", "steps"},
    "networks": {"fibrils", "kappas", "mean_angles", "replicates", "seed_base", "merge_tol"},
    "model": {"alpha", "beta", "K", "rotations", "primary_rotation", "chord_replicates",
              "chord_fibrils", "newton_max_iter", "cap",
              "cap_offset", "theta_barrier", "averaging_length", "max_halvings"},
    "analysis": {"r2_tight"},
    "small": {"fibrils", "distributions", "replicates", "steps", "chord_replicates",
              "chord_fibrils"},
}


def _check(where, raw, keys):
    if not isinstance(raw, dict):
        raise InputError(f"{where}: expected a table, got {raw!r}")
    bad = sorted(set(raw) - keys)
    if bad:
        raise InputError(f"{where}: unknown key(s) {bad}; expected some of {sorted(keys)}")
    missing = sorted(keys - set(raw))
    if missing and where != "case1.small":
        raise InputError(f"{where}: missing key(s) {missing}")


def load_study(path=None, small: bool = False) -> dict:
    """Read and check the study file; return a plain config dict.

    Args:
        path: the TOML file (default :data:`STUDY_FILE`).
        small: apply the file's ``[small]`` table (tiny sizes, few distributions and steps).

    Returns:
        dict with the file's tables plus ``distributions`` (list of [kappa, mean_angle]),
        ``chord_fibrils`` (sizes run with the chord model), ``small_run`` and
        ``source`` (path and text of the file).
    """
    path = Path(path) if path is not None else STUDY_FILE
    text = path.read_text()
    raw = tomllib.loads(text)
    bad = sorted(set(raw) - set(_KEYS))
    if bad:
        raise InputError(f"case1: unknown table(s) {bad}; expected {sorted(_KEYS)}")
    for t, keys in _KEYS.items():
        _check(f"case1.{t}", raw.get(t, {}), keys)
    cfg = {t: dict(raw.get(t, {})) for t in _KEYS}
    net, model = cfg["networks"], cfg["model"]
    dists = []
    for kappa in net["kappas"]:
        if float(kappa) < 0:
            raise InputError(f"case1.networks.kappas: expected kappa >= 0, got {kappa!r}")
        if float(kappa) == 0.0:
            dists.append([0.0, 0.0])
        else:
            dists.extend([float(kappa), float(a)] for a in net["mean_angles"])
    cfg["distributions"] = dists
    cfg["chord_fibrils"] = list(model["chord_fibrils"])
    if small:
        sm = cfg["small"]
        net["fibrils"] = list(sm.get("fibrils", net["fibrils"]))
        net["replicates"] = int(sm.get("replicates", net["replicates"]))
        cfg["study"]["steps"] = int(sm.get("steps", cfg["study"]["steps"]))
        model["chord_replicates"] = int(sm.get("chord_replicates", model["chord_replicates"]))
        cfg["distributions"] = [[float(k), float(a)] for k, a in
                                sm.get("distributions", cfg["distributions"])]
        cfg["chord_fibrils"] = list(sm.get("chord_fibrils", cfg["chord_fibrils"]))
    for r in model["rotations"]:
        if r not in ("chord", "energy"):
            raise InputError(f"case1.model.rotations: expected 'chord' or 'energy', got {r!r}")
    if model["primary_rotation"] not in model["rotations"]:
        raise InputError(f"case1.model.primary_rotation: {model['primary_rotation']!r} is not "
                         f"in rotations {model['rotations']}")
    if cfg["study"]["path"] != "strip-biaxial":
        raise InputError(f"case1.study.path: expected 'strip-biaxial', got {cfg['study']['path']!r}")
    cfg["small_run"] = bool(small)
    cfg["source"] = {"path": str(path), "text": text}
    return cfg


def make_tasks(cfg: dict) -> list[dict]:
    """All (size, distribution, seed, rotation) tasks of the study, in a fixed order.

    The seed of replicate j of distribution i is ``seed_base + 10 i + j`` (the same for every
    size and rotation model: the chord and energy runs of a seed share the network).
    """
    net, model = cfg["networks"], cfg["model"]
    tasks = []
    for rot in model["rotations"]:
        nrep = net["replicates"] if rot != "chord" else min(net["replicates"],
                                                            model["chord_replicates"])
        sizes = net["fibrils"] if rot != "chord" else [n for n in net["fibrils"]
                                                       if n in cfg["chord_fibrils"]]
        for n in sizes:
            for i, (kappa, angle) in enumerate(cfg["distributions"]):
                for j in range(nrep):
                    seed = int(net["seed_base"]) + 10 * i + j
                    tasks.append({"id": f"{rot}-n{n}-k{kappa:g}-a{angle:g}-s{seed}",
                                  "rotation": rot, "fibrils": int(n), "kappa": float(kappa),
                                  "mean_angle": float(angle), "seed": seed, "replicate": j})
    for k, t in enumerate(tasks):
        t["index"] = k
    return tasks


def _cost(task):
    return task["fibrils"] ** 1.5 * (8.0 if task["rotation"] == "chord" else 1.0)


def assign_tasks(tasks: list[dict], n_workers: int) -> list[list[dict]]:
    """Split tasks over workers, longest first onto the least loaded one (deterministic)."""
    loads = [0.0] * n_workers
    parts = [[] for _ in range(n_workers)]
    for t in sorted(tasks, key=lambda t: (-_cost(t), t["index"])):
        w = min(range(n_workers), key=lambda i: (loads[i], i))
        parts[w].append(t)
        loads[w] += _cost(t)
    # run order on a worker: replicate 0 of every size first (then 1, ...), the primary set
    # before the others: a run stopped early still has every size
    return [sorted(p, key=lambda t: (t["replicate"], t["rotation"] != "energy", t["fibrils"],
                                     t["index"])) for p in parts]


def build_task_network(task: dict, cfg: dict):
    """The cleaned micromesh of a task: (Network, CleanReport)."""
    from ..micro.clean import clean_network
    from ..micro.generate import generate_network

    net0 = generate_network(task["fibrils"], task["kappa"], task["mean_angle"], task["seed"])
    return clean_network(net0, merge_tol=float(cfg["networks"]["merge_tol"]))


def run_task(task: dict, cfg: dict, network=None) -> dict:
    """Run one task: the network RVE and the affine model along the strip-biaxial path.

    Returns:
        A JSON-serialisable record: the task, network facts (Ω⁰, L0 = Σ l⁰, sizes, topology
        fingerprint), per-step strain, P, σ, Ω, convergence, iterations and halvings of the
        network, the affine P and σ at the same strains, and wall times.
    """
    from ..micro.affine import AffineNetwork
    from ..micro.equilibrium import NewtonOptions
    from ..micro.laws import AngularSpring, ExponentialLaw
    from ..micro.loadpath import LoadPathOptions, run_load_path
    from ..micro.rve import NetworkRVE
    from ..micro.stats import orientation_tensor

    t0 = time.perf_counter()
    m, st = cfg["model"], cfg["study"]
    if network is None:
        net, report = build_task_network(task, cfg)
    else:
        net, report = network, None
    t_gen = time.perf_counter() - t0
    Om0, L0 = orientation_tensor(net.nodes, net.segments)
    law = ExponentialLaw(alpha=float(m["alpha"]), beta=float(m["beta"]))
    rve = NetworkRVE(net, law=law,
                     angular=AngularSpring(K=float(m["K"]), theta_barrier=float(m["theta_barrier"])),
                     rotation=task["rotation"], cap=m["cap"], cap_offset=float(m["cap_offset"]),
                     averaging_length=float(m["averaging_length"]), max_substeps=1,
                     newton=NewtonOptions(max_iter=int(m["newton_max_iter"]),
                                          max_iter_stabilized=int(m["newton_max_iter"])))
    halv = m["max_halvings"]
    halv = int(halv.get(task["rotation"], 6)) if isinstance(halv, dict) else int(halv)
    t1 = time.perf_counter()
    res = run_load_path(rve, "strip-biaxial", float(st["strain"]), int(st["steps"]),
                        options=LoadPathOptions(max_halvings=halv))
    t_net = time.perf_counter() - t1
    aff = run_load_path(AffineNetwork(net, law=law, averaging_length=float(m["averaging_length"])),
                        "strip-biaxial", float(st["strain"]), int(st["steps"]))
    recs = res.records

    def comp(rs, key, i, j):
        return [None if getattr(r, key)[i][j] is None else float(getattr(r, key)[i][j]) for r in rs]

    out = dict(task)
    out.update({
        "network": {"nodes": int(net.n_nodes), "segments": int(net.n_segments),
                    "boundary": int(len(net.boundary)),
                    "topology_sha1": net.meta.get("topology_sha1"),
                    "clean": report.as_dict() if report is not None else None},
        "Omega0": np.asarray(Om0).tolist(), "Omega0_xx": float(Om0[0, 0]), "L0": float(L0),
        "strain": [float(r.strain) for r in recs],
        "P_xx": comp(recs, "P", 0, 0), "P_yy": comp(recs, "P", 1, 1), "P_xy": comp(recs, "P", 0, 1),
        "sigma_xx": comp(recs, "cauchy", 0, 0), "sigma_yy": comp(recs, "cauchy", 1, 1),
        "Omega_xx": comp(recs, "Omega", 0, 0), "Omega_xy": comp(recs, "Omega", 0, 1),
        "converged": [bool(r.converged) for r in recs],
        "iterations": [int(r.iterations) for r in recs],
        "halvings": [int(r.halvings) for r in recs],
        "substeps": [int(r.substeps) for r in recs],
        "barrier_segments": [r.barrier_segments for r in recs],
        "step_seconds": [float(r.seconds) for r in recs],
        "completed": bool(res.completed),
        "failed_at_strain": None if res.completed else float(recs[-1].strain),
        "affine": {"strain": [float(r.strain) for r in aff.records],
                   "P_xx": comp(aff.records, "P", 0, 0),
                   "sigma_xx": comp(aff.records, "cauchy", 0, 0),
                   "Omega_xx": comp(aff.records, "Omega", 0, 0)},
        "seconds": {"network": t_net, "generate_clean": t_gen,
                    "total": time.perf_counter() - t0},
    })
    log.info("%s: %s, %d steps, %d Newton iterations, %d halvings, %.1f s%s", task["id"],
             "completed" if res.completed else "NOT completed", len(recs),
             sum(out["iterations"]), sum(out["halvings"]), t_net,
             "" if res.completed else f" (stopped at strain {out['failed_at_strain']:.4g})")
    return out


def final_values(rec: dict) -> dict | None:
    """Ω_xx, P_xx, σ_xx (raw and / L0) of a completed record at the final strain (else None)."""
    if not rec["completed"]:
        return None
    L0 = rec["L0"]
    return {"Omega0_xx": rec["Omega0_xx"], "Omega_xx": rec["Omega_xx"][-1],
            "P_xx": rec["P_xx"][-1], "sigma_xx": rec["sigma_xx"][-1],
            "P_xx_scaled": rec["P_xx"][-1] / L0, "sigma_xx_scaled": rec["sigma_xx"][-1] / L0,
            "affine_P_xx": rec["affine"]["P_xx"][-1], "L0": L0}


# ------------------------------------------------------------------------------ fits
def _r2(y, yhat):
    y = np.asarray(y, float)
    ss_res = float(np.sum((y - yhat) ** 2))
    ss_tot = float(np.sum((y - y.mean()) ** 2))
    return 1.0 - ss_res / ss_tot if ss_tot > 0 else float("nan")


def _rel_rms(y, yhat):
    y = np.asarray(y, float)
    return float(np.sqrt(np.mean((y - yhat) ** 2)) / np.mean(np.abs(y)))


def fit_linear(x, y) -> dict:
    """y = a + b x by least squares: coefficients [b, a] (numpy.polyfit order), r², rel. RMS."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    c = np.polyfit(x, y, 1)
    yhat = np.polyval(c, x)
    return {"kind": "linear", "coef": c.tolist(), "r2": _r2(y, yhat), "rel_rms": _rel_rms(y, yhat),
            "n": int(len(x))}


def fit_poly2(x, y) -> dict:
    """y = c2 x² + c1 x + c0 (the paper's Fig. 4 caption: 2nd-order polynomial)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    c = np.polyfit(x, y, 2)
    yhat = np.polyval(c, x)
    return {"kind": "poly2", "coef": c.tolist(), "r2": _r2(y, yhat), "rel_rms": _rel_rms(y, yhat),
            "n": int(len(x))}


def fit_power(x, y) -> dict:
    """y = a x^b (the paper's text: power law), least squares in y (r² on y, not log y).

    Started from the log-log line; ``r2_log`` is the r² of that line in log space.
    """
    from scipy.optimize import curve_fit

    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = (x > 0) & (y > 0)
    if ok.sum() < 2:
        return {"kind": "power", "coef": [float("nan")] * 2, "r2": float("nan"),
                "r2_log": float("nan"), "rel_rms": float("nan"), "n": int(len(x))}
    b0, lna = np.polyfit(np.log(x[ok]), np.log(y[ok]), 1)
    r2_log = _r2(np.log(y[ok]), lna + b0 * np.log(x[ok]))
    try:
        (a, b), _ = curve_fit(lambda t, a, b: a * t ** b, x[ok], y[ok], p0=[math.exp(lna), b0],
                              maxfev=20000)
    except RuntimeError:
        a, b = math.exp(lna), b0
    yhat = a * np.where(x > 0, x, np.nan) ** b
    return {"kind": "power", "coef": [float(a), float(b)], "r2": _r2(y, yhat), "r2_log": r2_log,
            "rel_rms": _rel_rms(y, yhat), "n": int(len(x))}


# ------------------------------------------------------------------------------ analysis
FITS = (("omega_linear", "Omega_xx", fit_linear),
        ("scaled_P_poly2", "P_xx_scaled", fit_poly2),
        ("scaled_P_power", "P_xx_scaled", fit_power),
        ("raw_P_poly2", "P_xx", fit_poly2),
        ("scaled_sigma_poly2", "sigma_xx_scaled", fit_poly2),
        ("scaled_sigma_power", "sigma_xx_scaled", fit_power))
#: the fits that decide representativeness (the paper's: Ω_xx linear, scaled stress)
DECIDING = ("omega_linear", "scaled_P_poly2", "scaled_P_power")


def analyse(records: list[dict], cfg: dict) -> dict:
    """Fits per (rotation, size), failure counts, the network/affine ratio, the conclusion.

    Representative size (per rotation model): the smallest size N such that at N and every
    larger size each deciding fit (Ω_xx linear, P_xx/L0 2nd-order polynomial and power law)
    has r² ≥ ``analysis.r2_tight``, with at least 4 completed RVEs per size (a 3-parameter fit
    through 3 points is exact); None if there is no such size.
    """
    tight = float(cfg["analysis"]["r2_tight"])
    out = {"r2_tight": tight, "rotations": {}}
    for rot in cfg["model"]["rotations"]:
        rows = {}
        recs_r = [r for r in records if r["rotation"] == rot]
        sizes = sorted({r["fibrils"] for r in recs_r})
        for n in sizes:
            rs = [r for r in recs_r if r["fibrils"] == n]
            fv = [final_values(r) for r in rs]
            done = [v for v in fv if v is not None]
            row = {"fibrils": n, "rves": len(rs), "completed": len(done),
                   "failed": len(rs) - len(done),
                   "failed_ids": [r["id"] for r, v in zip(rs, fv) if v is None],
                   "failed_at_strain": [r["failed_at_strain"] for r, v in zip(rs, fv) if v is None],
                   "seconds": float(sum(r["seconds"]["network"] for r in rs)),
                   "newton_iterations": int(sum(sum(r["iterations"]) for r in rs)),
                   "halvings": int(sum(sum(r["halvings"]) for r in rs)),
                   "mean_segments": float(np.mean([r["network"]["segments"] for r in rs])),
                   "mean_L0": float(np.mean([r["L0"] for r in rs])),
                   "fits": {}}
            if done:
                x = np.array([v["Omega0_xx"] for v in done])
                row["Omega0_xx_range"] = [float(x.min()), float(x.max())]
                ratio = np.array([v["P_xx"] / v["affine_P_xx"] for v in done])
                row["network_over_affine_P_xx"] = {"median": float(np.median(ratio)),
                                                   "min": float(ratio.min()),
                                                   "max": float(ratio.max())}
                if len(done) >= 3:
                    for name, key, fn in FITS:
                        row["fits"][name] = fn(x, [v[key] for v in done])
            rows[str(n)] = row
        rep = None
        ok = {}
        for n in sizes:
            row = rows[str(n)]
            ok[n] = (row["completed"] >= 4 and all(
                name in row["fits"] and row["fits"][name]["r2"] >= tight for name in DECIDING))
        for i, n in enumerate(sizes):
            if all(ok[m] for m in sizes[i:]):
                rep = n
                break
        out["rotations"][rot] = {"sizes": rows, "tight": {str(k): v for k, v in ok.items()},
                                 "representative_fibrils": rep,
                                 "rves": len(recs_r),
                                 "failed": int(sum(r["failed"] for r in rows.values()))}
    return out


def write_tables(analysis: dict, out) -> list[str]:
    """``r2_table.md`` and ``r2_table.json`` in ``out``; returns the file names."""
    out = Path(out)
    (out / "r2_table.json").write_text(json.dumps(analysis, indent=1) + "\n")
    lines = [f"r² of the fits at the final strain per size (tight: r² ≥ {analysis['r2_tight']:g} "
             "for the three deciding fits, marked *).", ""]
    for rot, a in analysis["rotations"].items():
        lines += [f"### rotation model: {rot}", "",
                  "| fibrils | RVEs | failed | Ω⁰_xx range | r² Ω_xx linear* | r² P/L0 poly2* | "
                  "r² P/L0 power* | r² P raw poly2 | r² σ/L0 poly2 | r² σ/L0 power | "
                  "rel. RMS P/L0 poly2 | P_net/P_aff median | tight | wall s |",
                  "|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---|---:|"]
        for n, row in a["sizes"].items():
            f = row["fits"]

            def g(name, key="r2"):
                return f"{f[name][key]:.3f}" if name in f else "—"
            rng = row.get("Omega0_xx_range")
            rng = f"{rng[0]:.2f}-{rng[1]:.2f}" if rng else "—"
            rat = row.get("network_over_affine_P_xx")
            rat = f"{rat['median']:.3g}" if rat else "—"
            lines.append(f"| {n} | {row['rves']} | {row['failed']} | {rng} | {g('omega_linear')} | "
                         f"{g('scaled_P_poly2')} | {g('scaled_P_power')} | {g('raw_P_poly2')} | "
                         f"{g('scaled_sigma_poly2')} | {g('scaled_sigma_power')} | "
                         f"{g('scaled_P_poly2', 'rel_rms')} | {rat} | "
                         f"{'yes' if a['tight'][n] else 'no'} | {row['seconds']:.0f} |")
        rep = a["representative_fibrils"]
        lines += ["", f"Representative size ({rot}): "
                  + (f"{rep} fibrils" if rep is not None else "none of the sizes run") + "", ""]
    (out / "r2_table.md").write_text("\n".join(lines) + "\n")
    return ["r2_table.md", "r2_table.json"]


# ------------------------------------------------------------------------------ figures
_COLORS = {"energy": "tab:blue", "chord": "tab:red"}


def _fig(ncols, nrows=1, w=3.1, h=2.9):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w * ncols, h * nrows), dpi=90)
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False)
    return fig, axes


def _curve(fit, xs):
    if fit["kind"] == "power":
        a, b = fit["coef"]
        return a * xs ** b
    return np.polyval(fit["coef"], xs)


def _scatter_panels(records, analysis, cfg, key, fits, ylabel, title, path):
    rots = cfg["model"]["rotations"]
    sizes = sorted({r["fibrils"] for r in records})
    fig, axes = _fig(len(sizes))
    xs = np.linspace(0.02, 0.98, 200)
    for ax, n in zip(axes[0], sizes):
        for rot in rots:
            vals = [final_values(r) for r in records if r["rotation"] == rot and r["fibrils"] == n]
            vals = [v for v in vals if v is not None]
            if not vals:
                continue
            x = [v["Omega0_xx"] for v in vals]
            y = [v[key] for v in vals]
            prim = rot == cfg["model"]["primary_rotation"]
            ax.scatter(x, y, s=14 if prim else 22, c=_COLORS[rot] if prim else "none",
                       edgecolors=_COLORS[rot], label=f"{rot} ({len(vals)})", zorder=3)
            row = analysis["rotations"][rot]["sizes"][str(n)]
            for name, ls in fits:
                if name in row["fits"]:
                    f = row["fits"][name]
                    lo, hi = min(x), max(x)
                    xx = xs[(xs >= lo - 0.02) & (xs <= hi + 0.02)]
                    ax.plot(xx, _curve(f, xx), ls, color=_COLORS[rot], lw=1,
                            label=f"{f['kind']} r²={f['r2']:.3f}")
        ax.set_title(f"{n} fibrils", fontsize=9)
        ax.set_xlabel("initial Ω⁰_xx", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6, loc="upper left")
    axes[0][0].set_ylabel(ylabel, fontsize=8)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path)


def make_figures(records: list[dict], analysis: dict, cfg: dict, out) -> list[str]:
    """The PNGs of the study in ``out``; returns their file names."""
    out = Path(out)
    e = float(cfg["study"]["strain"])
    pct = f"{100 * e:g} %"
    names = []
    specs = [
        ("case1_omega_vs_omega0.png", "Omega_xx", [("omega_linear", "-")], f"Ω_xx at {pct}",
         f"Orientation at {pct} strip-biaxial strain vs initial orientation (eq. 32)"),
        ("case1_P_raw_vs_omega0.png", "P_xx", [("raw_P_poly2", "-")],
         f"P_xx at {pct} (α / RVE length)",
         f"First Piola stress P_xx at {pct}, raw (averaging length 1)"),
        ("case1_P_scaled_vs_omega0.png", "P_xx_scaled", [("scaled_P_poly2", "-"),
                                                         ("scaled_P_power", "--")],
         f"P_xx / L0 at {pct} (α / length²)",
         "P_xx scaled by the initial total segment length L0 (solid: 2nd-order polynomial, "
         "dashed: power law)"),
        ("case1_sigma_scaled_vs_omega0.png", "sigma_xx_scaled", [("scaled_sigma_poly2", "-"),
                                                                 ("scaled_sigma_power", "--")],
         f"σ_xx / L0 at {pct}", "Cauchy σ_xx scaled by L0 (σ_xx = P_xx / (1 + e) here: F_yy = 1)"),
    ]
    for name, key, fits, ylabel, title in specs:
        _scatter_panels(records, analysis, cfg, key, fits, ylabel, title, out / name)
        names.append(name)

    # network vs affine: curves of one isotropic RVE per size, and the ratio at the final strain
    prim = cfg["model"]["primary_rotation"]
    sizes = sorted({r["fibrils"] for r in records})
    fig, axes = _fig(2, 1, w=4.6, h=3.4)
    ax, ax2 = axes[0]
    cmap = __import__("matplotlib").colormaps["viridis"]
    for k, n in enumerate(sizes):
        col = cmap(k / max(1, len(sizes) - 1))
        cand = [r for r in records if r["rotation"] == prim and r["fibrils"] == n
                and r["completed"]]
        if not cand:
            continue
        r = min(cand, key=lambda r: (r["kappa"], r["index"]))
        ax.plot([0] + r["strain"], [0] + [p / r["L0"] for p in r["P_xx"]], "o-", ms=2, lw=1,
                color=col, label=f"network {n}")
        ax.plot([0] + r["affine"]["strain"], [0] + [p / r["L0"] for p in r["affine"]["P_xx"]],
                "--", lw=1, color=col)
        for rot, mk in (("energy", "o"), ("chord", "s")):
            v = [final_values(x) for x in records if x["rotation"] == rot and x["fibrils"] == n]
            v = [q for q in v if q is not None]
            if v:
                ax2.scatter([q["Omega0_xx"] for q in v], [q["P_xx"] / q["affine_P_xx"] for q in v],
                            s=12, marker=mk, color=col,
                            facecolors=col if rot == prim else "none",
                            label=f"{rot} {n}")
    ax.set_yscale("symlog", linthresh=1.0)
    ax.set_xlabel("strip-biaxial strain e", fontsize=8)
    ax.set_ylabel("P_xx / L0 (solid network, dashed affine)", fontsize=8)
    ax.set_title(f"{prim} rotation, the most isotropic RVE of each size", fontsize=8)
    ax.legend(fontsize=6)
    ax.grid(alpha=0.3)
    ax2.set_yscale("log")
    ax2.set_xlabel("initial Ω⁰_xx", fontsize=8)
    ax2.set_ylabel(f"P_xx network / P_xx affine at {pct}", fontsize=8)
    ax2.set_title("network vs affine (filled: primary model)", fontsize=8)
    ax2.legend(fontsize=5, ncol=2)
    ax2.grid(alpha=0.3, which="both")
    for a in (ax, ax2):
        a.tick_params(labelsize=7)
    fig.tight_layout()
    fig.savefig(out / "case1_network_vs_affine.png")
    names.append("case1_network_vs_affine.png")

    # r² against size
    fig, axes = _fig(len(analysis["rotations"]), 1, w=4.2, h=3.2)
    for ax, (rot, a) in zip(axes[0], analysis["rotations"].items()):
        ns = [int(n) for n in a["sizes"]]
        for name, _, _ in FITS[:4]:
            r2 = [a["sizes"][str(n)]["fits"].get(name, {}).get("r2", np.nan) for n in ns]
            ax.plot(ns, r2, "o-", ms=3, lw=1, label=name)
        ax.axhline(analysis["r2_tight"], color="k", lw=0.6, ls=":")
        ax.set_xlabel("fibrils", fontsize=8)
        ax.set_ylabel("r²", fontsize=8)
        ax.set_title(f"{rot}: representative = {a['representative_fibrils']}", fontsize=8)
        ax.legend(fontsize=6)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=7)
    fig.tight_layout()
    fig.savefig(out / "case1_r2_vs_size.png")
    names.append("case1_r2_vs_size.png")
    return names


# ------------------------------------------------------------------------------ invariants
def check_invariants(records: list[dict], analysis: dict, cfg: dict) -> list[str]:
    """Violated invariants of the study (an empty list when all hold).

    1. Failures are counted: the analysis' failure counts equal the records that did not
       complete, and every record either completed all steps or ends in its one unconverged
       step (the load path stops there).
    2. Ω_xx at the final strain > Ω⁰_xx (the x-stretch turns segments towards x), for every
       completed RVE, network and affine.
    3. P_xx is monotone (non-decreasing) in strain over the converged steps of every RVE (and
       of the affine model).
    """
    bad = []
    alpha = float(cfg["model"]["alpha"])
    n_fail = sum(not r["completed"] for r in records)
    n_fail_a = sum(a["failed"] for a in analysis["rotations"].values())
    if n_fail != n_fail_a:
        bad.append(f"failure count mismatch: {n_fail} records vs {n_fail_a} in the analysis")
    for r in records:
        conv = r["converged"]
        if r["completed"] != (all(conv) and len(conv) == int(cfg["study"]["steps"])):
            bad.append(f"{r['id']}: completed={r['completed']} but converged={conv}")
        if not r["completed"] and (conv[-1] or not all(conv[:-1])):
            bad.append(f"{r['id']}: an incomplete path must end at its only unconverged step")
        if r["completed"]:
            if not r["Omega_xx"][-1] > r["Omega0_xx"]:
                bad.append(f"{r['id']}: Omega_xx {r['Omega_xx'][-1]:.4f} <= Omega0_xx "
                           f"{r['Omega0_xx']:.4f}")
            if not r["affine"]["Omega_xx"][-1] > r["Omega0_xx"]:
                bad.append(f"{r['id']}: affine Omega_xx not above Omega0_xx")
        for label, P in (("network", [p for p, c in zip(r["P_xx"], conv) if c]),
                         ("affine", r["affine"]["P_xx"])):
            P = np.asarray([0.0] + P, float)
            tol = 1e-8 * alpha + 1e-6 * np.max(np.abs(P))
            if np.any(np.diff(P) < -tol):
                bad.append(f"{r['id']}: {label} P_xx not monotone in strain: {P.tolist()}")
    return bad

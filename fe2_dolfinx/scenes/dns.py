"""A scene's whole-network reference (``fe2 dns SCENE``): one network filling the sample.

Reads a validated scene (:mod:`.schema`) and builds what FE² approximates: the sample of
``[mesh] size`` (a rectangle) filled with one fibril network grown by the region's
fibrillogenesis law at the RVE's nucleation density, held by the scene's grips, the other
edges free, solved by the micro engine (:mod:`fe2_dolfinx.micro.dns`). Lengths are scaled by
the region's ``averaging_length`` l (the RVE unit); grip displacements in outputs are in the
scene's length unit again, forces in the fibril-law unit, as FE²'s (``docs/theory.md`` §10).

Outputs (``outdir``), written as the run goes:

* ``forces.csv``: as an FE² run's (``step, load, <grip>_ux, <grip>_uy, <grip>_Rx, <grip>_Ry``)
  plus Newton iterations, residual, cut-backs, wall and CPU seconds per step;
* ``probe.csv``: the central element's orientation and birefringence proxies per step (the
  segments whose reference midpoints lie in the cell of the scene's mesh nearest the sample
  centre, the FE² probe's cell; the columns of FE²'s ``snapshots/probe.csv``), and
  ``probes.csv``: every probe box asked for, one row per step and box;
* ``run.json``: scene input, provenance, the sample's statistics (fibrils, nodes, segments,
  gripped nodes, fibril length density against the RVE's), the step records;
* ``network.npz``: the cleaned sample network; ``state_NNNN.npz``: node positions at the
  stops of the load path and at the end; ``state_last.npz``: the latest step's equilibrium
  (positions, angles, load, next increment), from which a stopped run goes on
  (``resume=True``, ``fe2 dns --resume``); ``deformed_network.png`` (with ``plot=True``).

Not dolfinx: this runs without the FEniCSx stack (and serially; the engine is not parallel).
"""
from __future__ import annotations

import csv
import json
import logging
import os
import time
from pathlib import Path

import numpy as np

from ..errors import InputError, SceneError
from .schema import Scene

log = logging.getLogger(__name__)

__all__ = ["dns_from_scene", "run_dns", "central_cell_box", "cell_boxes", "DNSRun"]

#: the region parameters the whole network uses (the rest of a network region's params, e.g.
#: q_form, leave_saddles, batch sizes, are FE²-only and ignored)
_USED = ("generate", "clean", "alpha", "beta", "K", "rotation", "cap", "cap_offset",
         "theta_barrier", "averaging_length", "newton", "solver", "backend")


def cell_boxes(scene: Scene) -> np.ndarray:
    """(nx ny, 2, 2) reference boxes [[x0, y0], [x1, y1]] of a rectangle scene's cells (scene
    length unit), in the order of their midpoints by y, then x."""
    m = scene.tables["mesh"]
    (Lx, Ly), (nx, ny), (ox, oy) = m["size"], m["divisions"], m["origin"]
    xs = ox + Lx * np.arange(nx + 1) / nx
    ys = oy + Ly * np.arange(ny + 1) / ny
    out = [[[xs[i], ys[j]], [xs[i + 1], ys[j + 1]]] for j in range(ny) for i in range(nx)]
    return np.array(out, dtype=float)


def central_cell_box(scene: Scene) -> np.ndarray:
    """(2, 2) box of the FE² probe cell: the cell whose reference midpoint is nearest to the
    domain centre, ties by smallest y, then x (as :class:`~fe2_dolfinx.macro.snapshots.
    MicroSnapshots`)."""
    boxes = cell_boxes(scene)
    mid = boxes.mean(axis=1)
    m = scene.tables["mesh"]
    c = np.asarray(m["origin"], float) + 0.5 * np.asarray(m["size"], float)
    d = np.linalg.norm(mid - c, axis=1)
    j = int(np.lexsort((mid[:, 0], mid[:, 1], np.round(d, 10)))[0])
    return boxes[j]


def _region(scene: Scene) -> dict:
    if scene.tables["mesh"]["type"] != "rectangle":
        raise SceneError("scene.mesh.type: the whole network needs a rectangle sample, got "
                         f"{scene.tables['mesh']['type']!r}")
    if len(scene.regions) != 1:
        raise SceneError(f"scene.regions: the whole network supports one region (one law "
                         f"filling the sample), got {len(scene.regions)}: "
                         f"{[r['name'] for r in scene.regions]}")
    reg = scene.regions[0]
    if "fibril_density" in reg["params"]:
        raise SceneError(f"scene.regions[0].params.fibril_density = "
                         f"{reg['params']['fibril_density']!r}: the whole network is grown at "
                         f"the averaging length's density; give averaging_length instead")
    if reg["model"] not in ("network", "affine") or "generate" not in reg["params"]:
        raise SceneError(f"scene.regions[0]: the whole network grows the region's "
                         f"fibrillogenesis law: expected model \"network\" with "
                         f"params.generate, got model {reg['model']!r} with params keys "
                         f"{sorted(reg['params'])}")
    return reg


#: draws of the region's law averaged for the RVE's fibril length density
RVE_DRAWS = 8
#: the sample's fibril length density is matched to the RVE's to this relative tolerance, in
#: at most this many corrections of the nucleation density
LENGTH_MATCH_TOL = 0.005
LENGTH_MATCH_ITER = 4


def _rve_length_density(gen: dict, clean: bool) -> float:
    """Mean total fibril length of ``RVE_DRAWS`` unit-RVE draws of the region's law (the
    fibril length per averaging area the scene implies, P22), the scene's own draw first."""
    from ..micro.clean import clean_network
    from ..micro.generate import derived_seed, generate_network
    seed = int(gen.get("seed", 0))
    tot = []
    for k in range(RVE_DRAWS):
        net = generate_network(int(gen["fibrils"]), float(gen.get("kappa", 0.0)),
                               float(gen.get("mean_angle", 0.0)),
                               seed if k == 0 else derived_seed(seed, "draw", k))
        if clean:
            net, _ = clean_network(net)
        tot.append(net.total_length)
    return float(np.mean(tot))


def dns_from_scene(scene: Scene, *, seed: int | None = None, backend: str | None = None,
                   density: str = "length"):
    """The gripped whole network of a scene: (WholeNetwork, DNSLoadPath, info dict).

    Args:
        seed: the sample network's generator seed (default ``derived_seed(s, "sample", 0)``
            of the region's ``generate.seed`` s: a draw independent of the RVE's).
        backend: the engine backend (default the region's ``backend`` or "auto").
        density: "length" (default): the sample's nucleation density is corrected until its
            fibril length per unit area (after clean-up) is the RVE law's (P22: the scene's
            fibril density is ``ρ = Σ L_R / l``; ``docs/theory.md`` §10); "nucleation": the
            RVE's fibril count per averaging area as it is (the sample then holds more fibril
            length per area, since its fibrils are not cut at the averaging areas' edges).

    Raises:
        SceneError: a scene the whole network cannot represent (not a rectangle, several
            regions, a grip on a side that is not a rectangle side, a free grip component).
    """
    from dataclasses import fields

    from ..micro.dns import DNS_NEWTON, DNSLoadPath, SampleGrip, WholeNetwork, build_sample
    from ..micro.equilibrium import NewtonOptions
    from ..micro.registry import network_settings
    reg = _region(scene)
    p = {k: v for k, v in reg["params"].items() if k in _USED}
    gen = dict(p["generate"])
    st = network_settings(p)          # checked, the network model's defaults filled in
    ell = st["averaging_length"]
    size_mm = np.asarray(scene.tables["mesh"]["size"], float)
    size = tuple(round(float(v), 12) for v in size_mm / ell)
    grips = []
    for i, bc in enumerate(scene.bcs):
        if bc["boundary"] not in ("left", "right", "bottom", "top"):
            raise SceneError(f"scene.bcs[{i}].boundary: the whole network grips rectangle "
                             f"sides, got {bc['boundary']!r}")
        if any(v is None for v in bc["displacement"]):
            raise SceneError(f"scene.bcs[{i}].displacement: a free component is not supported "
                             f"by the whole network, got {bc['displacement']}")
        grips.append(SampleGrip(bc["name"], bc["boundary"],
                                tuple(float(v) / ell for v in bc["displacement"])))
    from ..micro.generate import derived_seed
    s = derived_seed(int(gen.get("seed", 0)), "sample", 0) if seed is None else int(seed)
    if density not in ("length", "nucleation"):
        raise InputError(f"density: expected 'length' or 'nucleation', got {density!r}")
    t0 = time.perf_counter()
    kappa, mu, N = float(gen.get("kappa", 0.0)), float(gen.get("mean_angle", 0.0)), \
        float(gen["fibrils"])
    clean = bool(p.get("clean", True))
    rho_rve = _rve_length_density(gen, clean)
    dens, tries, best = N, [], None
    for it in range(1 + (LENGTH_MATCH_ITER if density == "length" else 0)):
        built = build_sample(size, dens, kappa, mu, s, grips, clean=clean)
        rho = built[0].total_length / (size[0] * size[1])
        tries.append({"nucleation_density": dens, "length_density_ratio": rho / rho_rve})
        if best is None or abs(rho / rho_rve - 1) < abs(best[1] - 1):
            best = (built, rho / rho_rve, dens)
        if density == "nucleation" or abs(rho / rho_rve - 1.0) <= LENGTH_MATCH_TOL:
            break
        # the length density grows about as the square root of the nucleation density (each
        # new density is a new draw: a small sample's own scatter can keep the match above
        # the tolerance; the closest try is kept)
        dens = dens * (rho_rve / rho) ** 2
    (net, which, report), _, dens = best
    t_gen = time.perf_counter() - t0
    newton = dict(p.get("newton") or {})
    bad = sorted(set(newton) - {f.name for f in fields(NewtonOptions)})
    if bad:
        raise SceneError(f"scene.regions[0].params.newton: unknown key(s) {bad}")
    model = WholeNetwork(net, which, grips, law=st["law"], angular=st["angular"],
                         rotation=st["rotation"], cap=st["cap"], cap_offset=st["cap_offset"],
                         newton=NewtonOptions(**{**DNS_NEWTON, **newton}),
                         solver=st["solver"], backend=backend or st["backend"])
    ld = scene.tables["load"]
    path = DNSLoadPath(target=ld["target"], initial_step=ld["initial_step"],
                       min_step=ld["min_step"], max_step=ld["max_step"], growth=ld["growth"],
                       cutback=ld["cutback"], stops=tuple(ld["stops"]))
    info = _sample_info(model, gen, s, ell, size_mm, report, t_gen, rho_rve)
    info.update(density_mode=density, nucleation_density=dens, density_tries=tries)
    return model, path, info


def _sample_info(model, gen, seed, ell, size_mm, report, t_gen, rho_rve) -> dict:
    """The sample's statistics, with the fibril length density against the RVE law's."""
    net = model.network
    a, b = net.size
    rho = net.total_length / (a * b)
    counts = np.bincount(model.grip_of, minlength=len(model.grips))
    return {"size": [float(v) for v in size_mm], "size_averaging_lengths": [a, b],
            "averaging_length": ell, "density_per_averaging_area": float(gen["fibrils"]),
            "seed": int(seed), "n_fibrils": int(net.meta.get("n_fibrils", 0)),
            "nodes": net.n_nodes, "segments": net.n_segments,
            "free_dofs": int(model.topo.nf),
            "gripped_nodes": {g.name: int(c) for g, c in zip(model.grips, counts)},
            "length_density": rho, "rve_length_density": rho_rve,
            "length_density_ratio": rho / rho_rve,
            "generation_s": t_gen, "clean": None if report is None else report.as_dict(),
            "backend": model.backend, "solver": model.solver, "rotation": model.rotation,
            "cap": model.cap, "topology_sha1": net.meta.get("topology_sha1")}


class DNSRun:
    """A finished (or stopped) whole-network run: the model, its steps and the folder."""

    def __init__(self, model, steps, outdir, record):
        self.model, self.steps, self.outdir, self.record = model, steps, Path(outdir), record

    @property
    def failed(self):
        return self.model.failed


class _Writer:
    """forces.csv, probe(s).csv, run.json and the stop states, written per step."""

    def __init__(self, outdir, model, record, ell, probes, save_at, keep_steps=None,
                 spent=(0.0, 0.0)):
        self.outdir = Path(outdir)
        self.outdir.mkdir(parents=True, exist_ok=True)
        self.model, self.record, self.ell = model, record, ell
        self.probes = probes
        self.save_at = sorted(save_at)
        # wall and CPU seconds of the run's earlier part (a resumed run's totals include it)
        self.t0, self.c0 = time.perf_counter() - spent[0], time.process_time() - spent[1]
        names = [g.name for g in model.grips]
        head = ["step", "load"]
        for g in names:
            head += [f"{g}_ux", f"{g}_uy", f"{g}_Rx", f"{g}_Ry"]
        self.keys = ["gamma", "gamma_xx", "gamma_yy", "phi", "phi_deg", "cos_phi", "sin_phi",
                     "Omega_xx", "Omega_xy", "Omega_yy", "segments", "area"]
        heads = {"forces.csv": head + ["newton_iterations", "residual", "cutbacks", "wall", "cpu",
                                       "stable", "predictor"],
                 "probe.csv": ["step", "load", "probe_x", "probe_y"] + self.keys,
                 "probes.csv": ["step", "load", "probe", "x0", "y0", "x1", "y1"] + self.keys}
        files = {}
        for name, h in heads.items():
            rows = _rows_up_to(self.outdir / name, h, keep_steps) if keep_steps else []
            f = open(self.outdir / name, "w", newline="")
            w = csv.writer(f)
            w.writerow(h)
            w.writerows(rows)
            f.flush()
            files[name] = (f, w)
        (self.fcsv, self.fw), (self.pcsv, self.pw), (self.acsv, self.aw) = \
            files["forces.csv"], files["probe.csv"], files["probes.csv"]
        self._write_json()

    def __call__(self, model, rec, x, eq):
        from ..micro.dns import probe_box
        row = [rec.step, rec.load]
        for g in model.grips:
            ux, uy = rec.displacement[g.name]
            rx, ry = rec.reactions[g.name]
            row += [ux * self.ell, uy * self.ell, rx, ry]
        self.fw.writerow(row + [rec.iterations, rec.residual, rec.cutbacks, rec.wall, rec.cpu,
                                "" if rec.stable is None else int(rec.stable), rec.predictor])
        self.fcsv.flush()
        for k, (name, box) in enumerate(self.probes.items()):
            lo, hi = np.asarray(box, float) / self.ell
            pr = probe_box(model, x, lo, hi)
            vals = [pr[kk] for kk in self.keys]
            if k == 0:
                c = 0.5 * (np.asarray(box[0]) + np.asarray(box[1]))
                self.pw.writerow([rec.step, rec.load, float(c[0]), float(c[1])] + vals)
            self.aw.writerow([rec.step, rec.load, name, *np.ravel(box).tolist()] + vals)
        self.pcsv.flush()
        self.acsv.flush()
        self._last = (rec.step, rec.load, x)
        if any(abs(rec.load - a) < 1e-9 for a in self.save_at):
            self._save_state()
        tmp = self.outdir / "state_last.tmp.npz"
        np.savez(tmp, x=x, theta=eq.theta[0], load=rec.load, step=rec.step,
                 next_dlam=rec.next_dlam)
        self.record["steps"].append(rec.to_dict())
        self._write_json()
        os.replace(tmp, self.outdir / "state_last.npz")     # after the records it belongs to

    def _write_json(self):
        self.record["wall_s"] = time.perf_counter() - self.t0
        self.record["cpu_s"] = time.process_time() - self.c0
        tmp = self.outdir / "run.json.tmp"
        with open(tmp, "w") as f:
            json.dump(self.record, f, indent=1, default=_jsonable)
        os.replace(tmp, self.outdir / "run.json")

    def _save_state(self):
        step, load, x = self._last
        f = self.outdir / f"state_{step:04d}.npz"
        if not f.is_file():
            np.savez(f, x=x, load=load, step=step)

    def close(self, status, error=None):
        if getattr(self, "_last", None) is not None:      # the last state, stop or not
            self._save_state()
        self.record["status"] = status
        if error:
            self.record["error"] = error
        self._write_json()
        for f in (self.fcsv, self.pcsv, self.acsv):
            f.close()


def _rows_up_to(path: Path, head: list, steps: int) -> list:
    """The data rows of a run's CSV file with step ≤ ``steps`` (a resumed run keeps them).

    Raises:
        InputError: the file is missing or has other columns than ``head``.
    """
    try:
        with open(path, newline="") as f:
            rows = list(csv.reader(f))
    except OSError as exc:
        raise InputError(f"resume: cannot read {path} ({exc})") from None
    if not rows or rows[0] != head:
        raise InputError(f"resume: {path} has the columns {rows[0] if rows else []}, "
                         f"expected {head}")
    return [r for r in rows[1:] if r and int(r[0]) <= steps]


def _resume_point(outdir: Path, info: dict) -> dict:
    """Where a stopped whole-network run in ``outdir`` goes on: its record and the latest
    saved equilibrium (``state_last.npz``, else the latest ``state_NNNN.npz``).

    Raises:
        InputError: no run to resume there, a finished one, another sample, or no state.
    """
    try:
        rec = json.loads((outdir / "run.json").read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise InputError(f"resume: no whole-network run record in {outdir} ({exc})") from None
    if rec.get("status") == "completed":
        raise InputError(f"resume: the run in {outdir} is completed; nothing to resume")
    old = rec.get("sample", {})
    for k in ("seed", "size", "n_fibrils", "nodes", "segments", "free_dofs", "topology_sha1"):
        if old.get(k) != _jsonable_tree(info.get(k)):
            raise InputError(f"resume: the run in {outdir} is of another sample ({k} "
                             f"{old.get(k)!r}, this scene gives {info.get(k)!r})")
    cands = sorted(outdir.glob("state_[0-9][0-9][0-9][0-9].npz"))
    if (outdir / "state_last.npz").is_file():
        cands.append(outdir / "state_last.npz")
    best = None
    for f in cands:
        with np.load(f, allow_pickle=False) as z:
            st = {k: z[k] for k in z.files}
        if best is None or int(st["step"]) > int(best["step"]):
            best = st
    if best is None:
        raise InputError(f"resume: no saved state (state_*.npz) in {outdir}")
    k = int(best["step"])
    steps = [s for s in rec.get("steps", []) if int(s["step"]) <= k]
    if len(steps) != k:
        raise InputError(f"resume: {outdir}/run.json records {len(steps)} steps up to the "
                         f"saved state's step {k}")
    nxt = best.get("next_dlam")
    if nxt is None or not np.isfinite(float(nxt)):
        nxt = steps[-1].get("next_dlam") if steps else None
    if nxt is None and steps:       # a record without it: the largest of the last increments
        nxt = max(float(s["dlam"]) for s in steps[-3:])     # (the last may end at a stop)
    return {"record": rec, "steps": steps, "x": best["x"], "load": float(best["load"]),
            "step": k, "theta": best.get("theta"),
            "next_dlam": None if nxt is None else float(nxt),
            # the cost of the part kept: the steps' own seconds plus the set-up before them
            "spent": (float(sum(s["wall"] for s in steps)) + float(old.get("generation_s", 0.0)),
                      float(sum(s["cpu"] for s in steps)) + float(old.get("generation_s", 0.0)))}


def _jsonable_tree(o):
    return json.loads(json.dumps(o, default=_jsonable))


def _jsonable(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    return str(o)


def run_dns(scene: Scene, outdir=None, *, seed: int | None = None, probes: dict | None = None,
            plot: bool = False, backend: str | None = None,
            density: str = "length", resume: bool = False) -> DNSRun:
    """Run a scene's whole-network reference to its target load, writing as it goes.

    Args:
        outdir: output folder (default ``<scene output dir>_dns``).
        seed: the sample network's seed (default derived from the region's).
        probes: name -> box [[x0, y0], [x1, y1]] (scene length unit) of extra probes; the
            central element's box (:func:`central_cell_box`) is always the first, "central".
        plot: also draw the deformed network at the end (``deformed_network.png``).
        density: "length" or "nucleation" (:func:`dns_from_scene`).
        resume: go on with the stopped run in ``outdir`` (same scene and sample) from its
            latest saved equilibrium: its outputs up to that step are kept, its steps after it
            are taken again; the record's wall and CPU seconds include the part kept.

    Raises:
        InputError: ``resume`` without a stopped run of this sample in ``outdir``.

    Returns:
        the :class:`DNSRun` (``failed`` holds the message if the load path stopped early; its
        outputs up to there are written).
    """
    from ..micro.dns import solve_load_path
    from ..micro.network import save_network
    from ..provenance import git_commit, git_dirty, machine_info, utc_now
    outdir = Path(outdir or f"{scene.output_dir()}_dns")
    model, path, info = dns_from_scene(scene, seed=seed, backend=backend, density=density)
    ell = info["averaging_length"]
    allp = {"central": central_cell_box(scene).tolist()}
    for k, v in (probes or {}).items():
        allp[k] = np.asarray(v, float).tolist()
    record = {"kind": "whole-network reference",
              "scene": {"file": str(scene.path) if scene.path else None, "input": scene.raw},
              "provenance": {"machine": machine_info(), "git_commit": git_commit(),
                             "git_dirty": git_dirty(),
                             "started": utc_now()},
              "sample": info, "probes": allp, "load_path": path.__dict__ | {"stops": list(path.stops)},
              "status": "running", "steps": []}
    log.info("whole network: %s sample %.4g x %.4g (%.4g x %.4g averaging lengths), %d fibrils "
             "(%.4g nucleations per averaging area), %d nodes, %d segments, %d free dofs, "
             "gripped nodes %s, length density %.4f of the RVE's", scene.name, *info["size"],
             *info["size_averaging_lengths"], info["n_fibrils"],
             info["nucleation_density"], info["nodes"], info["segments"],
             info["free_dofs"], info["gripped_nodes"], info["length_density_ratio"])
    start = {}
    if resume:
        rp = _resume_point(outdir, info)
        record["steps"] = rp["steps"]
        record["resumed"] = rp["record"].get("resumed", []) + [
            {"from_step": rp["step"], "load": rp["load"], "at": utc_now(),
             "git_commit": record["provenance"]["git_commit"]}]
        record["provenance"]["started"] = rp["record"]["provenance"].get("started")
        start = dict(x_start=rp["x"], lam_start=rp["load"], theta_start=rp["theta"],
                     dlam_start=rp["next_dlam"], step_start=rp["step"])
        log.info("whole network: resuming %s at step %d, load %.5g", outdir, rp["step"],
                 rp["load"])
    writer = _Writer(outdir, model, record, ell, allp, list(path.stops) + [path.target],
                     keep_steps=start.get("step_start"), spent=rp["spent"] if resume else (0, 0))
    if not resume:
        save_network(model.network, outdir / "network.npz")
    steps = []
    try:
        steps = solve_load_path(model, path, on_step=[writer], **start)
    except BaseException as exc:
        writer.close("failed", f"{type(exc).__name__}: {exc}")
        raise
    if model.failed:
        writer.close("failed", model.failed)
    else:
        writer.close("completed")
    if plot and steps:
        plot_deformed_sample(outdir)
    return DNSRun(model, steps, outdir, record)


def plot_deformed_sample(outdir, out=None):
    """The sample's deformed network at the last saved state (reference in grey)."""
    from .postprocess import _plt
    plt = _plt()
    from matplotlib.collections import LineCollection
    from ..micro.network import load_network
    outdir = Path(outdir)
    rec = json.loads((outdir / "run.json").read_text())
    ell = rec["sample"]["averaging_length"]
    states = sorted(outdir.glob("state_*.npz"))
    if not states:
        return None
    z = np.load(states[-1], allow_pickle=False)
    x = z["x"]
    raw = np.load(outdir / "network.npz", allow_pickle=False)
    X, seg = raw["nodes"], raw["segments"]
    a, b = rec["sample"]["size"]
    fig, ax = plt.subplots(figsize=(6.0, float(np.clip(6.0 * b / max(a * 1.6, 1e-9), 3, 10))))
    ax.add_collection(LineCollection(ell * X[seg], colors="0.85", linewidths=0.3))
    ax.add_collection(LineCollection(ell * x[seg], colors="tab:blue", linewidths=0.3))
    allx = ell * np.concatenate([X, x])
    ax.set_xlim(allx[:, 0].min(), allx[:, 0].max())
    ax.set_ylim(allx[:, 1].min(), allx[:, 1].max())
    ax.set_aspect("equal")
    ax.set_title(f"whole network: {len(seg)} segments, load {float(z['load']):.3g}", fontsize=9)
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    fig.tight_layout()
    out = Path(out or outdir / "deformed_network.png")
    fig.savefig(out, dpi=130)
    plt.close(fig)
    return out

"""Studies of a scene: speed against error (``fe2 study speed-error``) and ensembles of runs
(``fe2 study ensemble``).

**Ensembles of runs.** A scene run K times, member k ≥ 1 with every generated micromesh's seed
replaced by ``derived_seed(seed, "run", k)`` (member 0 is the scene as written; the draws of
a micromesh ensemble follow from the member's seed). The members land on a common grid of
loads (``load.stops``), so mean and spread need no interpolation: grip force, the central
element's γ, φ (and for several scenes the force ratios to the first scene, member by member:
scene 3's wound / normal and mixed / normal), as bands in the figures
(:func:`~fe2_dolfinx.scenes.postprocess.plot_bands`).

**Speed against error.** A list of variants of a scene (mesh, RVE size, realisations, Q off,
H off, affine, load increment, micro tolerance, micromesh ensemble size N), each run as an
ensemble of K ≥ 1 runs, against a reference: the whole network of the sample
(:mod:`.dns`, ``reference = "dns"``), or, where the sample is too large for it, a variant
(e.g. the finest ensemble). Every row gives wall and CPU seconds, micro iterations, the grip
force's relative error at the reported strains and the central element's φ error, the
members' spread as the error bar; written as ``table.csv``, ``table.md`` and a log-log
figure of cost against error (``cost_error.png``), with ``study.json`` (everything, with
provenance).

A study file (TOML)::

    [study]
    name = "case2_speed_error"
    scene = "case2_dns"                # scene file (relative to this file) or packaged name
    set = []                           # overrides for every run
    strains = [0.1, 0.2, 0.3, 0.5]     # grip strains reported
    reference = "dns"                  # "dns" or the name of a variant
    dns_seeds = 1                      # whole-network samples averaged for the reference
    ranks = 1                          # MPI ranks of each FE² run (mpirun -n)

    [quick]                            # what --quick runs (CI): extra overrides, and the
    set = ["regions[0].params.generate.fibrils=20"]   # names of the rows kept, or its own
    variants = ["base", "mesh x2"]     # [[quick.variants]] tables
    strains = [0.05, 0.1]

    [[variants]]
    name = "mesh x2"
    group = "mesh"
    set = ["mesh.divisions=[6,10]"]
    seeds = 1                          # members of the row's ensemble of runs

A plain scene file instead of a study file gets :func:`default_variants` (the issue's list).

Every run is its own process (``python -m fe2_dolfinx.scenes.study --worker SPEC``, under
``mpirun -n P`` for ``ranks`` > 1): a failing run does not stop the study, and its CPU time is
measured by the operating system (``getrusage`` of the finished child, all ranks included).
A run whose folder already holds a completed run of the same spec is reused, so a stopped
study goes on where it was when called again.
"""
from __future__ import annotations

import copy
import csv
import json
import logging
import math
import os
import resource
import shlex
import subprocess
import sys
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError, SceneError
from .schema import apply_override, parse_scene

log = logging.getLogger(__name__)

__all__ = ["Variant", "Study", "load_study", "default_variants", "run_speed_error",
           "run_ensemble", "member_raw", "DEFAULT_STRAINS"]

DEFAULT_STRAINS = (0.1, 0.2, 0.3, 0.5)
#: strains of --quick on a plain scene file, and the fibril count of its micromeshes
QUICK_STRAINS = (0.05, 0.1)
QUICK_FIBRILS = 20
#: RVE sizes of the default variants (the issue's list)
DEFAULT_FIBRILS = (130, 270, 500, 850)


# ------------------------------------------------------------------ spec records
@dataclass
class Variant:
    """One row of a speed-error study: overrides of the scene, and its number of runs."""

    name: str
    group: str = ""
    set: list = field(default_factory=list)
    seeds: int = 1

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise InputError(f"variant: expected a name, got {self.name!r}")
        if isinstance(self.seeds, bool) or not isinstance(self.seeds, int) or self.seeds < 1:
            raise InputError(f"variant {self.name!r}: seeds expected an integer >= 1, got "
                             f"{self.seeds!r}")
        if not isinstance(self.set, list) or not all(isinstance(s, str) for s in self.set):
            raise InputError(f"variant {self.name!r}: set expected a list of KEY=VALUE "
                             f"strings, got {self.set!r}")


@dataclass
class Study:
    """A validated speed-error study."""

    name: str
    scene_path: Path
    set: list
    strains: list
    reference: str
    dns_seeds: int
    ranks: int
    variants: list
    timeout: float | None = None
    source: Path | None = None


def _scene_file(name, base: Path | None) -> Path:
    """A scene file: as given, beside ``base``, else a packaged scene (``case2_dns``)."""
    p = Path(name)
    for cand in ([base / p] if base is not None and not p.is_absolute() else []) + [p]:
        if cand.is_file():
            return cand.resolve()
    pk = Path(__file__).resolve().parent / (p.name if p.suffix else p.name + ".toml")
    if pk.is_file():
        return pk
    raise InputError(f"study: scene {str(name)!r} not found (beside the study file, nor a "
                     f"packaged scene)")


def _network_regions(raw: dict) -> list:
    return [i for i, r in enumerate(raw.get("regions", []))
            if r.get("model") in ("network", "affine") and "generate" in r.get("params", {})]


def default_variants(scene_raw: dict, quick: bool = False) -> list:
    """The issue's variant list for a scene: base; mesh × 2, × 3; RVE sizes 130 / 270 / 500 /
    850 fibrils; realisations (3 runs); Q off; H off; affine; load increment × 2 and ½; micro
    tolerance 1e-6; micromesh ensembles N = 4 and 16 (at most the cell count). ``quick``: mesh
    × 2 only, RVE sizes ×(1/25) of the list (at least 8 fibrils), 2 realisations, N = 2."""
    mesh = scene_raw.get("mesh", {})
    div = list(mesh.get("divisions", [4, 4]))
    ld = scene_raw.get("load", {})
    step0, stepmax = float(ld.get("initial_step", 0.1)), float(ld.get("max_step", 1.0))
    regs = _network_regions(scene_raw)
    base_f = [scene_raw["regions"][i]["params"]["generate"].get("fibrils") for i in regs]
    out = [Variant("base", "base")]
    for k in ((2,) if quick else (2, 3)):
        out.append(Variant(f"mesh x{k}", "mesh",
                           [f"mesh.divisions=[{div[0] * k},{div[1] * k}]"]))
    if regs:
        sizes = sorted({max(8, round(f / 25)) for f in DEFAULT_FIBRILS}) if quick \
            else list(DEFAULT_FIBRILS)
        for f in sizes:
            if [f] * len(regs) == base_f:
                continue
            out.append(Variant(f"fibrils {f}", "RVE size",
                               [f"regions[{i}].params.generate.fibrils={f}" for i in regs]))
        out.append(Variant("realisations", "realisations", [], seeds=2 if quick else 3))
    out.append(Variant("Q off", "Q", ["physics.use_Q=false"]))
    out.append(Variant("H off", "H", ["physics.higher_order=false"]))
    if regs:
        # the affine model has no Q and is driven by F alone: it runs without them (warned)
        out.append(Variant("affine", "affine", [f"regions[{i}].{k}" for i in regs for k in
                                                ("model=affine", "on_unsupported=warn")]))
    out.append(Variant("load step x2", "load increment",
                       [f"load.initial_step={min(2 * step0, 1.0):g}",
                        f"load.max_step={min(2 * stepmax, 1.0):g}"]))
    if not quick:
        out.append(Variant("load step x0.5", "load increment",
                           [f"load.initial_step={0.5 * step0:g}",
                            f"load.max_step={0.5 * stepmax:g}"]))
    if regs:
        out.append(Variant("micro rtol 1e-6", "micro tolerance",
                           [f"regions[{i}].params.newton={{rtol=1e-6}}" for i in regs]))
        cells = div[0] * div[1]
        for n in ((2,) if quick else (4, 16)):
            n = min(n, cells)
            out.append(Variant(f"ensemble N={n}", "ensemble",
                               [f"regions[{i}].ensemble={n}" for i in regs]))
    return out


def _checked_reference(ref: str, names: list, where: str) -> str:
    """``ref`` if it is "dns" or one of the variant ``names``; else an InputError naming
    ``where`` it came from."""
    if ref != "dns" and ref not in names:
        raise InputError(f"{where}: expected \"dns\" or a variant name {names}, got {ref!r}")
    return ref


def load_study(path, quick: bool = False, overrides=(), reference: str | None = None) -> Study:
    """A study from a study file (``[study]`` table) or a scene file (default variants).

    Args:
        reference: in place of the study's reference: "dns" or a variant name (``fe2 study
            speed-error --reference``).

    Raises:
        InputError: bad study keys or values (named), a missing scene, an unknown reference.
    """
    st = _load_study(path, quick, overrides)
    if reference is not None:
        st.reference = _checked_reference(reference, [v.name for v in st.variants],
                                          "--reference")
    return st


def _load_study(path, quick: bool, overrides) -> Study:
    p = Path(path)
    if not p.is_file():           # a packaged study (scenes/studies/), else a packaged scene
        pk = Path(__file__).resolve().parent / "studies" / (p.name if p.suffix else p.name + ".toml")
        p = pk if pk.is_file() else _scene_file(path, None)
    try:
        raw = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"study file {str(p)!r}: invalid TOML: {exc}") from exc
    if "study" not in raw:                       # a scene: the default variants
        scene = parse_scene(_overridden(p, overrides), p, create_models=False)
        strains, sets = list(DEFAULT_STRAINS), list(overrides)
        if quick:
            strains = list(QUICK_STRAINS)
            sets += [f"regions[{i}].params.generate.fibrils={QUICK_FIBRILS}"
                     for i in _network_regions(scene.raw)]
        return Study(scene.name + "_speed_error", p.resolve(), sets, strains, "dns", 1, 1,
                     default_variants(scene.raw, quick), source=None)
    allowed = {"study", "quick", "variants"}
    bad = sorted(set(raw) - allowed)
    if bad:
        raise InputError(f"study.{bad[0]}: unknown table; expected some of {sorted(allowed)}")
    st = dict(raw["study"])
    keys = {"name", "scene", "set", "strains", "reference", "dns_seeds", "ranks", "timeout"}
    bad = sorted(set(st) - keys)
    if bad:
        raise InputError(f"study.study.{bad[0]}: unknown key; expected some of {sorted(keys)}")
    if "scene" not in st:
        raise InputError("study.study.scene: missing; expected a scene file or packaged name")
    variants = [Variant(**v) if isinstance(v, dict) else None for v in raw.get("variants", [])]
    if any(v is None for v in variants):
        raise InputError("study.variants: expected [[variants]] tables")
    scene_path = _scene_file(st["scene"], p.parent)
    sets = list(st.get("set", [])) + list(overrides)
    strains = [float(s) for s in st.get("strains", DEFAULT_STRAINS)]
    if not variants:
        variants = default_variants(_overridden(scene_path, sets))
    if quick:
        q = dict(raw.get("quick", {}))
        badq = sorted(set(q) - {"set", "variants", "strains", "dns_seeds"})
        if badq:
            raise InputError(f"study.quick.{badq[0]}: unknown key; expected some of "
                             f"['dns_seeds', 'set', 'strains', 'variants']")
        sets += list(q.get("set", []))
        qv = q.get("variants")
        if qv and all(isinstance(v, dict) for v in qv):      # the quick study's own rows
            variants = [Variant(**v) for v in qv]
        elif qv:                                             # names of the study's rows
            keep = [str(v) for v in qv]
            missing = sorted(set(keep) - {v.name for v in variants})
            if missing:
                raise InputError(f"study.quick.variants: {missing} are not variants of the study")
            variants = [v for v in variants if v.name in keep]
        strains = [float(s) for s in q.get("strains", strains)]
        st["dns_seeds"] = q.get("dns_seeds", st.get("dns_seeds", 1))
    names = [v.name for v in variants]
    if len(set(names)) != len(names):
        raise InputError(f"study.variants: duplicate names in {names}")
    ref = _checked_reference(st.get("reference", "dns"), names, "study.study.reference")
    if not strains or any(not 0 < s < 10 for s in strains):
        raise InputError(f"study.study.strains: expected grip strains in (0, 10), got {strains}")
    return Study(st.get("name", p.stem), scene_path, sets, sorted(strains), ref,
                 int(st.get("dns_seeds", 1)), int(st.get("ranks", 1)), variants,
                 st.get("timeout"), source=p.resolve())


# ------------------------------------------------------------------ members
def member_raw(raw: dict, k: int) -> dict:
    """The scene input of member k of an ensemble of runs: member 0 as given; member k ≥ 1
    with each generated micromesh's seed s replaced by ``derived_seed(s, "run", k)``."""
    from ..micro.generate import derived_seed
    out = copy.deepcopy(raw)
    if k == 0:
        return out
    for i in _network_regions(out):
        gen = out["regions"][i]["params"]["generate"]
        gen["seed"] = derived_seed(int(gen.get("seed", 0)), "run", k)
    return out


def _grip(scene) -> tuple[str, int, float]:
    """(grip name, component, full-load displacement) of the pulled grip: the displacement bc
    with the largest prescribed component."""
    best = None
    for bc in scene.bcs:
        for c, v in enumerate(bc["displacement"]):
            if v is not None and (best is None or abs(v) > abs(best[2])):
                best = (bc["name"], c, float(v))
    if best is None or best[2] == 0:
        raise SceneError("study: the scene pulls no grip (every displacement is 0)")
    return best


def _strain_loads(scene, strains) -> tuple[list, list, float]:
    """Loads (fractions of full grip displacement) of the strains the scene reaches, those
    strains, and the grip length (mesh size along the pull)."""
    name, c, U = _grip(scene)
    L = float(scene.tables["mesh"]["size"][c])
    full = abs(U) / L                      # grip strain at load 1
    target = scene.tables["load"]["target"]
    got = [(s / full, s) for s in strains if s / full <= target + 1e-12]
    return [g[0] for g in got], [g[1] for g in got], L


def _with_stops(raw: dict, loads) -> dict:
    raw = copy.deepcopy(raw)
    ld = raw.setdefault("load", {})
    stops = {float(s) for s in ld.get("stops", [])} | {float(x) for x in loads if x < 1.0}
    target = float(ld.get("target", 1.0))
    ld["stops"] = sorted(s for s in stops if 0 < s < 1 and s < target - 1e-12)
    return raw


def _expand(raw: dict, assignment: str) -> list:
    """``regions[*].KEY=VALUE`` (and ``bcs[*]``) -> one assignment per entry of that array
    of the scene (so one override fits scenes with different numbers of regions, e.g. the
    three samples of scene 3)."""
    key = assignment.split("=", 1)[0]
    for table in ("regions", "bcs"):
        if key.startswith(f"{table}[*]"):
            n = len(raw.get(table, []))
            return [assignment.replace(f"{table}[*]", f"{table}[{i}]", 1) for i in range(n)]
    return [assignment]


def _overridden(scene_path: Path, sets) -> dict:
    """The scene file's input with the overrides applied (``regions[*]`` for every region)."""
    raw = tomllib.loads(Path(scene_path).read_text())
    for a in sets:
        for b in _expand(raw, a):
            apply_override(raw, b)
    return raw


# ------------------------------------------------------------------ running one run
def _spec_file(folder: Path) -> Path:
    return folder / "spec.json"


#: where a packaged scene file lies, in any checkout or installation
_PACKAGED = "/fe2_dolfinx/scenes/"


def _spec_key(spec: dict) -> dict:
    """A run spec as JSON would hold it, with a packaged scene's path reduced to its name in
    the package: a run made from one checkout, installation or container is the same run in
    another (the scene itself is compared whole, in ``raw``)."""
    key = json.loads(json.dumps(spec))
    path = str(key.get("path", "")).replace("\\", "/")
    if _PACKAGED in path:
        key["path"] = "package:" + path.rsplit(_PACKAGED, 1)[1]
    return key


def _same_spec(old: dict, spec: dict) -> bool:
    return _spec_key(old) == _spec_key(spec)


def _completed(folder: Path, spec: dict) -> bool:
    try:
        old = json.loads(_spec_file(folder).read_text())
        rec = json.loads((folder / "run.json").read_text())
        return _same_spec(old, spec) and rec.get("status") == "completed" and \
            (folder / "cost.json").is_file()
    except (OSError, json.JSONDecodeError):
        return False


def _stopped_dns(folder: Path, spec: dict) -> bool:
    """A whole-network run of the same spec in ``folder`` that was stopped (killed: its
    record still says running) with a saved equilibrium to go on from."""
    if spec.get("kind") != "dns":
        return False
    try:
        old = json.loads(_spec_file(folder).read_text())
        rec = json.loads((folder / "run.json").read_text())
    except (OSError, json.JSONDecodeError):
        return False
    return _same_spec(old, spec) and rec.get("status") == "running" and \
        any(folder.glob("state_*.npz"))


def run_one(spec: dict, folder: Path, ranks: int = 1, timeout=None) -> dict:
    """Run one FE² or whole-network run in its own process; returns its cost record
    (``wall_s``, ``cpu_s``, ``returncode``, ``reused``, ``resumed``). Reuses a completed run
    of the same spec in ``folder``; a stopped whole-network run of the same spec goes on from
    its latest saved equilibrium (its cost then is that of its run record: the kept steps'
    seconds, the sample's generation and the new part)."""
    folder = Path(folder)
    if _completed(folder, spec):
        cost = json.loads((folder / "cost.json").read_text())
        cost["reused"] = True
        return cost
    resume = _stopped_dns(folder, spec)
    folder.mkdir(parents=True, exist_ok=True)
    if not resume:
        for f in ("run.json", "forces.csv", "cost.json"):
            (folder / f).unlink(missing_ok=True)
        for f in folder.glob("state_*.npz"):
            f.unlink()
    # written whole (a --report beside a starting run reads either spec, never a part of one)
    tmp = folder / "spec.json.tmp"
    tmp.write_text(json.dumps(spec, indent=1))
    os.replace(tmp, _spec_file(folder))
    cmd = [sys.executable, "-m", "fe2_dolfinx.scenes.study", "--worker",
           str(_spec_file(folder))] + (["--resume"] if resume else [])
    if spec["kind"] == "fe2" and ranks > 1:
        cmd = ["mpirun", "-n", str(int(ranks))] + cmd
    env = dict(os.environ)
    env.setdefault("OMPI_ALLOW_RUN_AS_ROOT", "1")
    env.setdefault("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1")
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    with open(folder / "log.txt", "a" if resume else "w") as logf:       # a resumed run: appended
        try:
            p = subprocess.run(cmd, stdout=logf, stderr=subprocess.STDOUT, env=env,
                               timeout=timeout)
            rc = p.returncode
        except subprocess.TimeoutExpired:
            rc = -9
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    cost = {"wall_s": wall, "cpu_s": cpu, "returncode": rc, "ranks": ranks if
            spec["kind"] == "fe2" else 1, "command": shlex.join(cmd), "reused": False,
            "resumed": resume}
    if resume:
        try:
            rec = json.loads((folder / "run.json").read_text())
            cost.update(wall_s=float(rec["wall_s"]), cpu_s=float(rec["cpu_s"]),
                        this_part_wall_s=wall, this_part_cpu_s=cpu)
        except (OSError, json.JSONDecodeError, KeyError):
            pass
    (folder / "cost.json").write_text(json.dumps(cost, indent=1))
    return cost


def _worker(spec_path, resume: bool = False) -> int:
    """The worker process: one FE² run (with the probe element's extras) or one whole
    network (``resume``: going on with its stopped run), from a spec file written by
    :func:`run_one`."""
    from .._logging import setup_logging
    setup_logging(0, False)
    spec = json.loads(Path(spec_path).read_text())
    folder = Path(spec_path).parent
    from .schema import parse_scene
    if spec["kind"] == "dns":
        from .dns import run_dns
        scene = parse_scene(spec["raw"], Path(spec["path"]), create_models=False)
        res = run_dns(scene, folder, seed=spec.get("seed"), probes=spec.get("probes"),
                      density=spec.get("density", "length"), resume=resume)
        return 1 if res.failed else 0
    from mpi4py import MPI

    from ..errors import LoadStepError
    from ..macro.snapshots import MicroSnapshots
    from .runner import run_scene
    scene = parse_scene(spec["raw"], Path(spec["path"]))
    snaps = MicroSnapshots(folder, every=0)
    try:
        run_scene(scene, MPI.COMM_WORLD, folder, on_step=[snaps])
    except LoadStepError as exc:
        log.error("run failed: %s", exc)
        return 1
    finally:
        snaps.close()
    return 0


# ------------------------------------------------------------------ reading runs
def _read(folder: Path, loads, grip: str) -> dict:
    """Grip force and probe φ, γ of one run at the given loads (NaN where not reached)."""
    from .postprocess import _read_csv
    out = {"F": np.full(len(loads), np.nan), "phi": np.full(len(loads), np.nan),
           "gamma": np.full(len(loads), np.nan), "status": "missing", "micro_iterations": 0,
           "load": 0.0}
    folder = Path(folder)
    try:
        rec = json.loads((folder / "run.json").read_text())
    except (OSError, json.JSONDecodeError):
        return out
    out["status"] = rec.get("status", "?")
    steps = rec.get("steps", [])
    out["micro_iterations"] = int(sum(s.get("micro_iterations", s.get("iterations", 0))
                                      for s in steps))
    out["snes_iterations"] = int(sum(s.get("snes_iterations", 0) for s in steps))
    if not (folder / "forces.csv").is_file():
        return out
    f = _read_csv(folder / "forces.csv")
    if len(f.get("load", [])) == 0:
        return out
    lam = f["load"]
    out["load"] = float(lam[-1])
    probe = folder / ("probe.csv" if (folder / "probe.csv").is_file() else
                      "snapshots/probe.csv")
    pr = _read_csv(probe) if probe.is_file() else None
    phi_deg = _probe_phi_deg(pr) if pr is not None else None
    for j, x in enumerate(loads):
        hit = np.flatnonzero(np.abs(lam - x) <= 1e-9)
        if len(hit):
            out["F"][j] = f[f"{grip}_Rx"][hit[-1]] if f"{grip}_Rx" in f else np.nan
        if pr is not None and len(pr.get("load", [])):
            h2 = np.flatnonzero(np.abs(pr["load"] - x) <= 1e-9)
            if len(h2):
                out["phi"][j] = phi_deg[h2[-1]] if phi_deg is not None else np.nan
                out["gamma"][j] = pr.get("gamma", np.full(len(pr["load"]), np.nan))[h2[-1]]
    return out


def _probe_phi_deg(pr: dict):
    """φ (deg) per row of a probe.csv: that of the row's Ω (the cell's Gauss-point mean Ω, or
    the whole network's box Ω) where the Ω columns are there, else the ``phi`` column. Runs
    written before the probe took φ from the mean Ω hold in ``phi`` the points' arithmetic
    mean, wrong where they straddle 0°/180° (``macro.snapshots.cell_mean_extras``)."""
    from ..micro.stats import birefringence
    if all(f"Omega_{a}" in pr for a in ("xx", "xy", "yy")):
        om = np.stack([np.stack([pr["Omega_xx"], pr["Omega_xy"]], -1),
                       np.stack([pr["Omega_xy"], pr["Omega_yy"]], -1)], -2)
        return birefringence(om, 1.0, 1.0)["phi_deg"]
    return np.degrees(pr["phi"]) if "phi" in pr else None


def _read_probes(folder: Path, loads, name: str) -> np.ndarray:
    """φ (deg) of a named DNS probe at the loads."""
    path = Path(folder) / "probes.csv"
    out = np.full(len(loads), np.nan)
    if not path.is_file():
        return out
    rows = list(csv.DictReader(open(path, newline="")))
    for r in rows:
        if r["probe"] != name:
            continue
        for j, x in enumerate(loads):
            if abs(float(r["load"]) - x) <= 1e-9:
                out[j] = float(r["phi_deg"])
    return out


def _axial(d):
    """Axial angle difference (deg) wrapped to (−90, 90]."""
    return (np.asarray(d, float) + 90.0) % 180.0 - 90.0


def _cell_probe_name(div) -> str:
    return f"mesh_{int(div[0])}x{int(div[1])}"


# ------------------------------------------------------------------ the speed-error study
def _cost_so_far(folder: Path, spec: dict | None = None) -> dict | None:
    """The cost record of a run already in ``folder`` (completed: its ``cost.json``; running
    or stopped: the seconds its run record has so far, which hold every kept step of every
    part, where a ``cost.json`` can be of an earlier part whose driver was stopped with it), or
    None where there is no run, or where its ``spec.json`` is not ``spec`` (a run of an
    earlier definition of the variant)."""
    if spec is not None:
        try:
            old = json.loads(_spec_file(folder).read_text())
        except (OSError, json.JSONDecodeError):
            return None
        if not _same_spec(old, spec):
            log.warning("study --report: %s is a run of another spec (an earlier definition "
                        "of its variant?): left out", folder)
            return None
    try:
        cost = {**json.loads((folder / "cost.json").read_text()), "reused": True}
    except (OSError, json.JSONDecodeError):
        cost = None
    try:
        rec = json.loads((folder / "run.json").read_text())
    except (OSError, json.JSONDecodeError):
        return cost
    if rec.get("status") == "completed" and cost is not None:
        return cost
    kept = {"wall_s": float(rec.get("wall_s", np.nan)), "cpu_s": float(rec.get("cpu_s", np.nan))}
    if cost is not None and not kept["cpu_s"] > float(cost.get("cpu_s", np.nan)):
        return cost
    return {**(cost or {"returncode": None}), **kept, "reused": True, "partial": True}


def run_speed_error(study: Study, outdir=None, only=None, report: bool = False) -> dict:
    """Run a speed-error study; write ``table.csv``, ``table.md``, ``cost_error.png`` and
    ``study.json`` into ``outdir`` (default ``out_study_<name>``); returns the summary.

    ``report``: run nothing; the tables from the runs already in ``outdir``, completed or not
    (a stopped or running run gives its forces up to where it got, its status in the table,
    and its seconds so far; a variant without any run is left out)."""
    from ..provenance import git_commit, git_dirty, machine_info, utc_now
    from .dns import central_cell_box
    outdir = Path(outdir or f"out_study_{study.name}")
    outdir.mkdir(parents=True, exist_ok=True)
    base_raw = _overridden(study.scene_path, study.set)
    base = parse_scene(copy.deepcopy(base_raw), study.scene_path, create_models=False)
    loads, strains, _ = _strain_loads(base, study.strains)
    if not loads:
        raise InputError(f"study: the scene reaches none of the strains {study.strains}")
    grip = _grip(base)[0]
    variants = [v for v in study.variants if only is None or v.name in only
                or v.name == study.reference]
    # every variant's scene (validated before any run) and its central cell's box; the
    # reference probes the boxes of all the study's variants, not only the selected ones, so
    # that a later call with another --only reuses the completed whole-network runs
    vraw, boxes = {}, {}
    for v in study.variants:
        raw = _overridden(study.scene_path, study.set + v.set)
        raw = _with_stops(raw, loads)
        sc = parse_scene(copy.deepcopy(raw), study.scene_path, create_models=False)
        if _strain_loads(sc, study.strains)[0] != loads:
            raise InputError(f"study: variant {v.name!r} changes the grip or the target; "
                             f"expected the base's loads {loads}")
        if v in variants:
            vraw[v.name] = raw
        div = sc.tables["mesh"]["divisions"]
        boxes[_cell_probe_name(div)] = central_cell_box(sc).tolist()
    record = {"study": study.name, "scene": str(study.scene_path), "set": study.set,
              "strains": strains, "loads": loads, "grip": grip, "reference": study.reference,
              "provenance": {"machine": machine_info(), "git_commit": git_commit(),
                             "git_dirty": git_dirty(),
                             "started": utc_now()},
              "variants": [v.__dict__ for v in variants], "runs": {}}
    rows = {}
    # the reference first: the whole network (its probes: every variant mesh's central cell)
    if study.reference == "dns":
        members = []
        for k in range(study.dns_seeds):
            from ..micro.generate import derived_seed
            reg = base_raw["regions"][_network_regions(base_raw)[0]]
            seed = derived_seed(int(reg["params"]["generate"].get("seed", 0)), "sample", k)
            spec = {"kind": "dns", "raw": _with_stops(base_raw, loads),
                    "path": str(study.scene_path), "seed": seed, "probes": boxes,
                    "density": "length"}
            folder = outdir / "runs" / "dns" / f"s{k}"
            log.info("study %s: whole network, sample %d/%d -> %s", study.name, k + 1,
                     study.dns_seeds, folder)
            cost = _cost_so_far(folder, spec) if report else run_one(spec, folder, 1,
                                                                      study.timeout)
            if cost is None:
                continue
            got = _read(folder, loads, grip)
            got["phi_by_mesh"] = {n: _read_probes(folder, loads, n).tolist() for n in boxes}
            members.append((cost, got, folder))
        if not members:
            raise InputError(f"study --report: no whole-network run in {outdir / 'runs' / 'dns'}")
        rows["dns"] = _row("whole network", "reference", members, loads, None)
    for v in variants:
        members = []
        for k in range(v.seeds):
            spec = {"kind": "fe2", "raw": member_raw(vraw[v.name], k),
                    "path": str(study.scene_path)}
            folder = outdir / "runs" / _slug(v.name) / f"m{k}"
            log.info("study %s: %s, run %d/%d -> %s", study.name, v.name, k + 1, v.seeds,
                     folder)
            cost = _cost_so_far(folder, spec) if report else run_one(spec, folder, study.ranks,
                                                               study.timeout)
            if cost is None:
                continue
            got = _read(folder, loads, grip)
            members.append((cost, got, folder))
            log.info("  %s: %s, %.1f s wall, %.1f s CPU, F at %s: %s", v.name, got["status"],
                     cost["wall_s"], cost["cpu_s"], strains,
                     np.array2string(got["F"], precision=5))
        if not members:
            continue
        sc_div = vraw[v.name]["mesh"]["divisions"]
        rows[v.name] = _row(v.name, v.group, members, loads, _cell_probe_name(sc_div))
        _write_outputs(outdir, study, record, rows, strains)      # as it goes
    summary = _write_outputs(outdir, study, record, rows, strains, final=True)
    return summary


def _slug(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)


def _row(name, group, members, loads, probe_name) -> dict:
    F = np.array([m[1]["F"] for m in members])
    phi = np.array([m[1]["phi"] for m in members])
    if probe_name is None:     # the whole network: φ per mesh's central cell
        phi_by = {n: np.array([m[1]["phi_by_mesh"][n] for m in members])
                  for n in members[0][1]["phi_by_mesh"]}
    else:
        phi_by = None
    return {"name": name, "group": group, "runs": len(members),
            "status": [m[1]["status"] for m in members],
            "wall_s": float(sum(m[0]["wall_s"] for m in members)),
            "cpu_s": float(sum(m[0]["cpu_s"] for m in members)),
            "micro_iterations": int(sum(m[1]["micro_iterations"] for m in members)),
            "F": F, "phi": phi, "phi_by_mesh": phi_by, "probe": probe_name,
            "folders": [str(m[2]) for m in members],
            "reused": [bool(m[0].get("reused")) for m in members]}


def _mean_sd(a):
    a = np.asarray(a, float)
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(a)
        n = ok.sum(axis=0)
        mean = np.where(n > 0, np.nansum(np.where(ok, a, 0), axis=0) / np.maximum(n, 1), np.nan)
        var = np.where(n > 1, np.nansum(np.where(ok, (a - mean) ** 2, 0), axis=0)
                       / np.maximum(n - 1, 1), np.nan)
    return mean, np.sqrt(var), n


def _axial_mean_sd(a):
    """Mean and spread of axial angles (deg, period 180) over members (axis 0): the mean of
    the doubled angles' unit vectors, halved; the spread √(−2 ln R)/2 (the circular standard
    deviation of the doubled angles, halved; NaN for a single member)."""
    a = np.radians(2.0 * np.asarray(a, float))
    ok = np.isfinite(a)
    n = ok.sum(axis=0)
    c = np.where(ok, np.cos(a), 0).sum(axis=0)
    s_ = np.where(ok, np.sin(a), 0).sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(n > 0, np.degrees(0.5 * np.arctan2(s_, c)) % 180.0, np.nan)
        R = np.hypot(c, s_) / np.maximum(n, 1)
        sd = np.where(n > 1, np.degrees(0.5 * np.sqrt(-2.0 * np.log(np.clip(R, 1e-300, 1)))),
                      np.nan)
    return mean, sd, n


def _errors(rows: dict, ref_name: str, strains) -> list:
    """Per row: mean grip force and relative error (and the members' spread relative to the
    reference) at each strain; the central element's φ and its error (deg; against the
    whole network's φ over the same element's box, or the reference variant's own central
    element)."""
    ref = rows.get(ref_name)
    out = []
    if ref is None:
        return out
    Fr, _, _ = _mean_sd(ref["F"])
    by_mesh = ref.get("phi_by_mesh")
    base_probe = next((r["probe"] for r in rows.values() if r["probe"]), None)
    for name, r in rows.items():
        Fm, Fs, n = _mean_sd(r["F"])
        err = (Fm - Fr) / Fr
        spread = Fs / np.abs(Fr)
        if name == ref_name:
            # the reference row: its φ (the whole network's over the base mesh's element)
            phis = by_mesh[base_probe] if by_mesh and base_probe in by_mesh else r["phi"]
            pm, ps, _ = _axial_mean_sd(phis)
            perr = np.full_like(pm, np.nan)
        else:
            pr = (_axial_mean_sd(by_mesh[r["probe"]])[0] if by_mesh and r["probe"] in by_mesh
                  else _axial_mean_sd(ref["phi"])[0])
            pm, ps, _ = _axial_mean_sd(r["phi"])
            perr = _axial(pm - pr)
        out.append({"name": name, "group": r["group"], "runs": r["runs"],
                    "status": ",".join(sorted(set(r["status"]))),
                    "wall_s": r["wall_s"], "cpu_s": r["cpu_s"],
                    "micro_iterations": r["micro_iterations"],
                    "F": Fm.tolist(), "F_err": err.tolist(), "F_spread": spread.tolist(),
                    "phi": pm.tolist(), "phi_err": perr.tolist(), "phi_spread": ps.tolist(),
                    "members_at_strain": n.tolist(),
                    "cost_ratio": r["cpu_s"] / ref["cpu_s"] if ref["cpu_s"] > 0 else np.nan})
    return out


def _fmt(x, spec=".4g"):
    return "" if x is None or not np.isfinite(x) else format(x, spec)


def _write_outputs(outdir: Path, study: Study, record: dict, rows: dict, strains,
                   final=False) -> dict:
    ref = "dns" if study.reference == "dns" else study.reference
    table = _errors(rows, ref, strains)
    pct = [f"{100 * s:g}%" for s in strains]
    # CSV
    head = ["variant", "group", "runs", "status", "wall_s", "cpu_s", "cost_ratio",
            "micro_iterations"]
    for p in pct:
        head += [f"F@{p}", f"F_err@{p}", f"F_spread@{p}"]
    for p in pct:
        head += [f"phi@{p}", f"phi_err_deg@{p}", f"phi_spread_deg@{p}"]
    with open(outdir / "table.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(head)
        for t in table:
            row = [t["name"], t["group"], t["runs"], t["status"], t["wall_s"], t["cpu_s"],
                   t["cost_ratio"], t["micro_iterations"]]
            for j in range(len(strains)):
                row += [t["F"][j], t["F_err"][j], t["F_spread"][j]]
            for j in range(len(strains)):
                row += [t["phi"][j], t["phi_err"][j], t["phi_spread"][j]]
            w.writerow(row)
    # markdown
    refdesc = ("the whole network of the sample (`fe2 dns`, %d sample%s)"
               % (study.dns_seeds, "" if study.dns_seeds == 1 else "s")
               if ref == "dns" else f"the variant {ref!r}")
    lines = [f"Study `{study.name}`: scene `{Path(study.scene_path).name}`"
             + (f" with {' '.join(study.set)}" if study.set else "") + ".",
             f"Reference: {refdesc}. Errors: grip force relative to the reference's mean; "
             f"± the spread (standard deviation) of the row's runs relative to the "
             f"reference; φ: the central element's extinction angle, "
             f"difference in degrees (the reference's φ over the same element's box).", "",
             "| variant | runs | status | wall s | CPU s | CPU / ref | micro its | "
             + " | ".join(f"F err @ {p}" for p in pct) + " | "
             + " | ".join(f"φ err @ {p} (deg)" for p in pct) + " |",
             "|---|---:|---|---:|---:|---:|---:|" + "---:|" * (2 * len(pct))]
    for t in table:
        cells = []
        for j in range(len(strains)):
            e, s = t["F_err"][j], t["F_spread"][j]
            cells.append("" if not np.isfinite(e) else
                         f"{100 * e:+.1f} %" + (f" ± {100 * s:.1f}" if np.isfinite(s) else ""))
        for j in range(len(strains)):
            pe, ps = t["phi_err"][j], t["phi_spread"][j]
            cells.append("" if not np.isfinite(pe) else
                         f"{pe:+.1f}" + (f" ± {ps:.1f}" if np.isfinite(ps) else ""))
        lines.append(f"| {t['name']} | {t['runs']} | {t['status']} | {_fmt(t['wall_s'], '.1f')} "
                     f"| {_fmt(t['cpu_s'], '.1f')} | {_fmt(t['cost_ratio'], '.3g')} | "
                     f"{t['micro_iterations']} | " + " | ".join(cells) + " |")
    good = [t["name"] for t in table if t["name"] != ref and t["cost_ratio"] <= 0.2
            and all(np.isfinite(e) and abs(e) <= 0.02 for e in t["F_err"])]
    lines += ["", "Rows within 2 % of the reference's grip force at every strain for at most "
              "20 % of its CPU time: " + (", ".join(good) if good else "none") + "."]
    (outdir / "table.md").write_text("\n".join(lines) + "\n")
    record["table"] = table
    record["rows"] = {k: {kk: (vv.tolist() if isinstance(vv, np.ndarray) else
                               ({a: b.tolist() for a, b in vv.items()} if isinstance(vv, dict)
                                else vv)) for kk, vv in r.items()} for k, r in rows.items()}
    record["finished"] = bool(final)
    with open(outdir / "study.json.tmp", "w") as f:
        json.dump(record, f, indent=1, default=lambda o: o.tolist() if isinstance(
            o, np.ndarray) else (o.item() if isinstance(o, np.generic) else str(o)))
    os.replace(outdir / "study.json.tmp", outdir / "study.json")
    if final:
        from .postprocess import plot_cost_error
        plot_cost_error(table, strains, outdir / "cost_error.png", ref, refdesc)
    return record


# ------------------------------------------------------------------ ensembles of runs
def run_ensemble(scene_paths, seeds: int, outdir=None, overrides=(), ranks: int = 1,
                 points: int = 10, timeout=None) -> dict:
    """Run each scene ``seeds`` times (members, :func:`member_raw`) on a common load grid
    (``points`` loads equally spaced up to the target), and write ``ensemble.csv`` (mean,
    spread, min, max of grip force, γ, φ per scene and load; force ratios to the first scene,
    member by member), ``ensemble.json`` and the band figures. Returns the summary."""
    from ..provenance import git_commit, git_dirty, machine_info, utc_now
    if seeds < 1:
        raise InputError(f"seeds: expected an integer >= 1, got {seeds}")
    paths = [_scene_file(p, None) for p in scene_paths]
    scenes = []
    for p in paths:
        raw = _overridden(p, overrides)
        sc = parse_scene(copy.deepcopy(raw), p, create_models=False)
        target = sc.tables["load"]["target"]
        grid = [target * (j + 1) / points for j in range(points)]
        scenes.append((p, _with_stops(raw, grid), sc, grid))
    name = "_".join(sc.name for _, _, sc, _ in scenes)
    outdir = Path(outdir or f"out_ensemble_{name}")
    outdir.mkdir(parents=True, exist_ok=True)
    res = {"scenes": [str(p) for p in paths], "seeds": seeds, "set": list(overrides),
           "provenance": {"machine": machine_info(), "git_commit": git_commit(),
                             "git_dirty": git_dirty(),
                          "started": utc_now()}, "members": {}}
    data = {}
    for p, raw, sc, grid in scenes:
        grip = _grip(sc)[0]
        _, _, L = _strain_loads(sc, [1.0])
        full = abs(_grip(sc)[2]) / L
        mem = []
        for k in range(seeds):
            folder = outdir / "runs" / sc.name / f"m{k}"
            spec = {"kind": "fe2", "raw": member_raw(raw, k), "path": str(p)}
            log.info("ensemble: %s member %d/%d -> %s", sc.name, k + 1, seeds, folder)
            cost = run_one(spec, folder, ranks, timeout)
            got = _read(folder, grid, grip)
            mem.append(got | {"cost": cost, "folder": str(folder)})
        data[sc.name] = {"strain": [full * g for g in grid], "load": grid,
                         "F": np.array([m["F"] for m in mem]),
                         "gamma": np.array([m["gamma"] for m in mem]),
                         "phi": np.array([m["phi"] for m in mem])}
        res["members"][sc.name] = [{k: (v.tolist() if isinstance(v, np.ndarray) else v)
                                    for k, v in m.items()} for m in mem]
    first = scenes[0][2].name
    ratios = {}
    for _, _, sc, _ in scenes[1:]:
        a, b = data[sc.name]["F"], data[first]["F"]
        if a.shape == b.shape:
            ratios[f"{sc.name}/{first}"] = a / b
    rows = []
    for nm, d in data.items():
        for key in ("F", "gamma", "phi"):
            m, s, n = (_axial_mean_sd if key == "phi" else _mean_sd)(d[key])
            lo = np.nanmin(d[key], axis=0) if np.any(np.isfinite(d[key])) else m
            hi = np.nanmax(d[key], axis=0) if np.any(np.isfinite(d[key])) else m
            for j in range(len(d["load"])):
                rows.append([nm, key, d["load"][j], d["strain"][j], m[j], s[j], lo[j], hi[j],
                             int(n[j])])
    for nm, r in ratios.items():
        m, s, n = _mean_sd(r)
        d = data[first]
        for j in range(len(d["load"])):
            rows.append([nm, "F_ratio", d["load"][j], d["strain"][j], m[j], s[j],
                         np.nanmin(r[:, j]) if np.any(np.isfinite(r[:, j])) else np.nan,
                         np.nanmax(r[:, j]) if np.any(np.isfinite(r[:, j])) else np.nan,
                         int(n[j])])
    with open(outdir / "ensemble.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["scene", "quantity", "load", "strain", "mean", "sd", "min", "max",
                    "members"])
        w.writerows(rows)
    res["ratios"] = {k: v.tolist() for k, v in ratios.items()}
    res["data"] = {k: {kk: (vv.tolist() if isinstance(vv, np.ndarray) else vv)
                       for kk, vv in v.items()} for k, v in data.items()}
    (outdir / "ensemble.json").write_text(json.dumps(res, indent=1, default=str))
    from .postprocess import plot_bands
    res["figures"] = [str(f) for f in plot_bands(data, ratios, outdir)]
    return res


# ------------------------------------------------------------------ worker entry point
if __name__ == "__main__":
    if len(sys.argv) in (3, 4) and sys.argv[1] == "--worker" and \
            sys.argv[3:] in ([], ["--resume"]):
        sys.exit(_worker(sys.argv[2], resume=len(sys.argv) == 4))
    print("usage: python -m fe2_dolfinx.scenes.study --worker SPEC.json "
          "(the study's worker; use `fe2 study`)", file=sys.stderr)
    sys.exit(2)

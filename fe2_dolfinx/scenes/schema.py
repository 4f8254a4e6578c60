"""Scene files (TOML): the schema, validation and the validated scene record.

Validation happens before any work (no dolfinx import here): every unknown key and bad value
raises :class:`~fe2_dolfinx.errors.SceneError` naming it, e.g.
``scene.solver.snes_rtl: unknown key; expected one of [...]``. See ``docs/macro.md`` for the
keys. Standard library only.
"""
from __future__ import annotations

import copy
import dataclasses
import logging
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from ..config import LoadPath, SNESOptions, StallRule
from ..errors import InputError, SceneError

log = logging.getLogger(__name__)

__all__ = ["Scene", "load_scene", "parse_scene", "apply_override", "SCHEMA", "MESH_DIR",
           "PETSC_OPTIONS", "petsc_option_checker", "LIMITS", "ENSEMBLE_SEP", "draw_seeds",
           "base_region_name"]

#: separator of a region's name and its draw in the sub-region names of a micromesh ensemble
#: (``tissue#0``, ``tissue#1``, ...; see :func:`draw_seeds`); not allowed in region names
ENSEMBLE_SEP = "#"

#: the packaged meshes: package data (fe2_dolfinx/meshes), found by any install
MESH_DIR = Path(__file__).resolve().parents[1] / "meshes"

_SIDES = ("left", "right", "bottom", "top")

#: sane bounds of a scene's sizes (a value outside is refused, naming the key). Lengths: any
#: unit, but a mesh side beyond these loses the coordinates' precision or overflows the
#: geometric tolerances (1e-8 of the domain size); divisions: a quad count far beyond any FE²
#: run (each cell holds 4-16 RVEs), which the mesh generator would try to allocate
#: (2**63 - 1 divisions crashed it)
LIMITS = {"length": (1e-6, 1e6), "divisions": 4096, "cells": 1_000_000, "scene_bytes": 1 << 20}


# ---------------------------------------------------------------------- value checkers
def _num(where, v, lo=-math.inf, hi=math.inf, lo_open=False):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise SceneError(f"{where}: expected a finite number, got {v!r}")
    if v < lo or v > hi or (lo_open and v == lo):
        rng = f"{'(' if lo_open else '['}{lo}, {hi}]"
        raise SceneError(f"{where}: expected a number in {rng}, got {v!r}")
    return float(v)


def _pos(where, v):
    return _num(where, v, 0.0, lo_open=True)


def _length(where, v):
    """A positive length (mesh size) within :data:`LIMITS`."""
    lo, hi = LIMITS["length"]
    v = _num(where, v, 0.0, hi, lo_open=True)
    if v < lo:
        raise SceneError(f"{where}: expected a length >= {lo:g} (smaller sizes lose the "
                         f"coordinates' precision; change the unit), got {v!r}")
    return v


def _coord(where, v):
    """A coordinate or a displacement: |v| within the largest length of :data:`LIMITS`."""
    hi = LIMITS["length"][1]
    return _num(where, v, -hi, hi)


def _int(where, v, lo=None, hi=None):
    if isinstance(v, bool) or not isinstance(v, int):
        raise SceneError(f"{where}: expected an integer, got {v!r}")
    if lo is not None and v < lo:
        raise SceneError(f"{where}: expected an integer >= {lo}, got {v!r}")
    if hi is not None and v > hi:
        raise SceneError(f"{where}: expected an integer <= {hi}, got {v!r}")
    return int(v)


def _ints(lo, hi=None):
    return lambda w, v: _int(w, v, lo, hi)


def _nums(lo=-math.inf, hi=math.inf, lo_open=False):
    return lambda w, v: _num(w, v, lo, hi, lo_open)


def _bool(where, v):
    if not isinstance(v, bool):
        raise SceneError(f"{where}: expected true or false, got {v!r}")
    return v


def _str(where, v, choices=None):
    if not isinstance(v, str):
        raise SceneError(f"{where}: expected a string, got {v!r}")
    if choices is not None and v not in choices:
        raise SceneError(f"{where}: expected one of {list(choices)}, got {v!r}")
    return v


def _pair(where, v, item):
    if not isinstance(v, list) or len(v) != 2:
        raise SceneError(f"{where}: expected a list of 2 values, got {v!r}")
    return [item(f"{where}[{i}]", x) for i, x in enumerate(v)]


def _table(where, v):
    if not isinstance(v, dict):
        raise SceneError(f"{where}: expected a table, got {v!r}")
    return dict(v)


def _choice(*choices):
    return lambda w, v: _str(w, v, choices)


def _scene_check(check):
    """A :mod:`fe2_dolfinx.config` field check raising :class:`SceneError` (lists for tuples,
    as TOML has them)."""
    def wrapped(where, v):
        try:
            out = check(where, v)
        except SceneError:
            raise
        except InputError as exc:
            raise SceneError(str(exc)) from None
        return list(out) if isinstance(out, tuple) else out
    return wrapped


def _fields_table(cls, prefix: str = "", checks: dict | None = None) -> dict:
    """Schema entries ``prefix + name -> (check, default)`` of a config dataclass's fields:
    each default and check written once, in :mod:`fe2_dolfinx.config` (``checks`` supplies
    one for a field without its own)."""
    out = {}
    for f in dataclasses.fields(cls):
        check = f.metadata.get("check")
        check = _scene_check(check) if check is not None else (checks or {})[f.name]
        default = list(f.default) if isinstance(f.default, tuple) else f.default
        out[prefix + f.name] = (check, default)
    return out


# ---------------------------------------------------------------------- PETSc options
#: a PETSc type name: lower-case letters, digits and "_" (checked against PETSc's registered
#: types by :func:`fe2_dolfinx.macro.petsc_options.check_petsc_options`)
_PETSC_NAME = re.compile(r"[a-z][a-z0-9_]{0,63}")
#: the options prefix: letters and digits, ending with "_" (never empty: without a prefix the
#: options would go into PETSc's global options database, for every solver object)
_PREFIX = re.compile(r"[A-Za-z][A-Za-z0-9]{0,31}_")


def _petsc_name(where, v):
    v = _str(where, v)
    if not _PETSC_NAME.fullmatch(v):
        raise SceneError(f"{where}: expected a PETSc type name (lower-case letters, digits and "
                         f"_), got {v!r}")
    return v


def _monitor(where, v):
    if v == "":                   # PETSc's spelling of "on, default viewer"
        return True
    if not isinstance(v, bool):
        raise SceneError(f"{where}: expected true or false (or \"\"; a monitor or view prints to the "
                         f"standard output; a viewer argument such as \"ascii:FILE\" is refused: "
                         f"a scene writes no file through PETSc), got {v!r}")
    return v


def _prefix(where, v):
    v = _str(where, v)
    if not _PREFIX.fullmatch(v):
        raise SceneError(f"{where}: expected a non-empty options prefix of letters and digits "
                         f"ending with \"_\" (e.g. \"fe2_\"; an empty prefix would put the options "
                         f"into PETSc's global database), got {v!r}")
    return v


_TOL = _nums(0.0, 1.0)            # relative tolerances
_ABS = _nums(0.0, 1e300)          # absolute tolerances: finite, >= 0
_INT32 = 2 ** 31 - 1              # PETSc's integers

#: the PETSc options a scene may set (under its prefix), each with its value check; any other
#: key is refused (no output viewer, options file, debugger, log or Python type can be named).
#: Types are names checked against PETSc before a run and by ``fe2 run --check``; monitors and
#: views take true/false and print to the standard output. MUMPS: only the controls that
#: change the factorisation (not ICNTL 1-3, the output streams, nor 22, out-of-core files).
PETSC_OPTIONS = {
    # types
    "snes_type": _petsc_name, "ksp_type": _petsc_name, "pc_type": _petsc_name,
    "pc_factor_mat_solver_type": _petsc_name, "pc_factor_mat_ordering_type": _petsc_name,
    "snes_linesearch_type": _choice("bt", "basic", "l2", "cp", "nleqerr"),
    "pc_factor_shift_type": _choice("none", "nonzero", "positive_definite", "inblocks"),
    "ksp_norm_type": _choice("none", "preconditioned", "unpreconditioned", "natural"),
    # tolerances and counts
    "snes_divergence_tolerance": _nums(-1.0, 1e300),
    "snes_max_funcs": _ints(1, _INT32),
    "snes_max_fail": _ints(0, 10_000), "snes_max_linear_solve_fail": _ints(0, 10_000),
    "snes_lag_jacobian": _ints(-2, 10_000), "snes_lag_preconditioner": _ints(-2, 10_000),
    "snes_linesearch_order": _ints(1, 3),
    "snes_linesearch_damping": _nums(0.0, 1e3, lo_open=True),
    "snes_linesearch_minlambda": _TOL, "snes_linesearch_maxstep": _nums(0.0, 1e300, lo_open=True),
    "snes_linesearch_rtol": _TOL, "snes_linesearch_atol": _ABS, "snes_linesearch_ltol": _TOL,
    "ksp_rtol": _TOL, "ksp_atol": _ABS, "ksp_divtol": _nums(0.0, 1e300, lo_open=True),
    "ksp_max_it": _ints(1, _INT32), "ksp_gmres_restart": _ints(1, 10_000),
    "ksp_error_if_not_converged": _bool,
    "pc_factor_shift_amount": _ABS, "pc_factor_levels": _ints(0, 100),
    "pc_factor_fill": _nums(0.0, 1e6, lo_open=True),
    # monitors and views (to the standard output)
    **{k: _monitor for k in ("snes_monitor", "snes_converged_reason", "snes_linesearch_monitor",
                             "snes_view", "ksp_monitor", "ksp_monitor_true_residual",
                             "ksp_converged_reason", "ksp_view")},
    # the solver's defaults with their own checks (fe2_dolfinx.config.SNESOptions)
    **{f.name: _scene_check(f.metadata["check"]) for f in dataclasses.fields(SNESOptions)
       if "check" in f.metadata},
}
#: MUMPS controls allowed as ``mat_mumps_icntl_N`` / ``mat_mumps_cntl_N``
_MUMPS_ICNTL = {4, 6, 7, 8, 10, 11, 12, 13, 14, 23, 24, 25, 28, 29, 35, 36, 38}
_MUMPS_CNTL = set(range(1, 8))
_MUMPS_KEY = re.compile(r"mat_mumps_(icntl|cntl)_(\d{1,2})")


def petsc_option_checker(key: str):
    """The value check of an allowed PETSc option ``key`` (without prefix), or None."""
    if key in PETSC_OPTIONS:
        return PETSC_OPTIONS[key]
    m = _MUMPS_KEY.fullmatch(key)
    if m and m.group(1) == "icntl" and int(m.group(2)) in _MUMPS_ICNTL:
        return _ints(-_INT32 - 1, _INT32)
    if m and m.group(1) == "cntl" and int(m.group(2)) in _MUMPS_CNTL:
        return _nums(-1e300, 1e300)
    return None


def _petsc_table(where, v):
    t = _table(where, v)
    out = {}
    for k, x in t.items():
        check = petsc_option_checker(k) if isinstance(k, str) else None
        if check is None:
            raise SceneError(f"{where}.{k}: not an allowed PETSc option; expected one of "
                             f"{sorted(PETSC_OPTIONS)} or mat_mumps_icntl_N (N in "
                             f"{sorted(_MUMPS_ICNTL)}) / mat_mumps_cntl_N (N in 1-7), without "
                             f"the prefix or '-' (docs/security.md)")
        out[k] = check(f"{where}.{k}", x)
    return out


def _mesh_file(where, v):
    v = _str(where, v)
    if not v or Path(v).suffix not in (".msh", ".geo"):
        raise SceneError(f"{where}: expected a gmsh .msh file (or a .geo script, run only with "
                         f"--allow-geo), got {v!r}")
    return v


def _out_dir(where, v):
    """A scene writes only below the current folder: a relative path without "..". (A folder
    anywhere else is the user's choice: ``--out``.)"""
    v = _str(where, v)
    p = Path(v)
    if not v.strip() or "\0" in v or p.is_absolute() or ".." in p.parts or v.startswith("~"):
        raise SceneError(f"{where}: expected a relative folder below the current one (no "
                         f"absolute path, no '..'; give any other folder with --out), got {v!r}")
    return v


#: a scene name: it names the default output folder out_<name>, so no path separators
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.+-]{0,99}")


def _name(where, v):
    v = _str(where, v)
    if not _NAME.fullmatch(v):
        raise SceneError(f"{where}: expected a name of letters, digits and _ . + - (it names the "
                         f"output folder out_<name>), got {v!r}")
    return v


# ---------------------------------------------------------------------- schema
#: table -> key -> (checker, default); a default of ``_REQ`` marks a required key
_REQ = object()

SCHEMA = {
    "scene": {"name": (_name, "scene"), "description": (_str, "")},
    "mesh": {
        "type": (_choice("rectangle", "gmsh"), "rectangle"),
        "size": (lambda w, v: _pair(w, v, _length), [1.0, 1.0]),
        "divisions": (lambda w, v: _pair(w, v, _ints(1, LIMITS["divisions"])), [4, 4]),
        "origin": (lambda w, v: _pair(w, v, _coord), [0.0, 0.0]),
        "file": (_mesh_file, None),
    },
    "load": {
        "target": (lambda w, v: _num(w, v, 0.0, 1.0, lo_open=True), 1.0),
        **_fields_table(LoadPath),
    },
    "physics": {
        "use_Q": (_bool, False),
        "higher_order": (_bool, False),
        "quadrature_degree": (_ints(1, 100), 2),
        "warm_start": (_choice("latest", "committed"), "latest"),
    },
    "solver": {
        "prefix": (_prefix, "fe2_"),
        **_fields_table(SNESOptions, checks=PETSC_OPTIONS),
        **_fields_table(StallRule, prefix="stall_"),
        "petsc_options": (_petsc_table, {}),
    },
    "work": {
        "reuse": (_bool, False),
        "reuse_factor": (lambda w, v: _num(w, v, 0.0, 1.0, lo_open=True), 0.1),
        "share": (_bool, True),
        "balance": (_choice("cost", "off"), "cost"),
    },
    "output": {
        "dir": (_out_dir, None),
        "xdmf": (_bool, True),
        "extras": (_bool, False),
        "every": (_ints(1, 1_000_000), 1),
        "checkpoint": (_ints(0, 1_000_000), 1),
    },
}

REGION_KEYS = {"name": (_str, _REQ), "model": (_str, _REQ), "params": (_table, {}),
               "ensemble": (lambda w, v: _int(w, v, 1), 1),
               "select": (_choice("all", "rest"), None),
               "box": (lambda w, v: _pair(w, v, lambda w2, x: _pair(w2, x, _coord)), None),
               "physical": (_str, None),
               "on_unsupported": (_choice("error", "warn"), "error")}

BC_KEYS = {"boundary": (_str, _REQ), "type": (_choice("clamped", "displacement"), _REQ),
           "displacement": (None, None), "name": (_str, None)}

TOP_KEYS = set(SCHEMA) | {"regions", "bcs"}


def _check_table(where: str, raw, keys: dict) -> dict:
    raw = _table(where, raw)
    bad = [k for k in raw if k not in keys]
    if bad:
        raise SceneError(f"{where}.{bad[0]}: unknown key; expected one of {sorted(keys)}")
    out = {}
    for k, (check, default) in keys.items():
        if k in raw:
            out[k] = check(f"{where}.{k}", raw[k]) if check is not None else raw[k]
        elif default is _REQ:
            raise SceneError(f"{where}.{k}: missing; a required key")
        else:
            out[k] = copy.deepcopy(default)
    return out


def _disp_component(where, v):
    if v == "free":
        return None
    return _coord(where, v)


# ---------------------------------------------------------------------- the record
@dataclass
class Scene:
    """A validated scene (plain data; see docs/macro.md for the keys).

    Attributes:
        raw: the scene as read (after overrides), for provenance.
        path: the scene file (None for an in-memory scene).
        tables: validated tables ``scene``, ``mesh``, ``load``, ``physics``, ``solver``,
            ``work``, ``output`` with defaults filled in.
        regions: validated ``[[regions]]`` entries.
        bcs: validated ``[[bcs]]`` entries; ``displacement`` as [ux|None, uy|None].
        models: the micro models, one per region (when created): draw 0 of the region.
        draws: per region, the list of its ``ensemble`` micro models (independent draws of
            the region's micromesh law, :func:`draw_seeds`; ``draws[i][0] is models[i]``).
        allow_geo: run a gmsh ``.geo`` script named by ``mesh.file`` that is not one of the
            packaged meshes (``fe2 run --allow-geo``); a script can run any command
            (``docs/security.md``).
    """

    raw: dict
    path: Path | None
    tables: dict
    regions: list
    bcs: list
    models: list = field(default_factory=list)
    draws: list = field(default_factory=list)
    allow_geo: bool = False

    @property
    def name(self) -> str:
        return self.tables["scene"]["name"]

    @property
    def base_dir(self) -> Path:
        return self.path.parent if self.path is not None else Path.cwd()

    def mesh_file(self) -> Path:
        """The gmsh file: as given, else relative to the scene folder, else a packaged mesh.

        Raises:
            SceneError: no such file, or a ``.geo`` script outside the packaged meshes while
                :attr:`allow_geo` is off.
        """
        f = Path(self.tables["mesh"]["file"])
        for cand in (f, self.base_dir / f, MESH_DIR / f, MESH_DIR / f.name):
            if cand.is_file():
                break
        else:
            raise SceneError(f"scene.mesh.file: no such file {str(f)!r} (looked beside the "
                             f"scene and in {MESH_DIR})")
        if cand.suffix == ".geo" and not self.allow_geo and not self.packaged_mesh(cand):
            raise SceneError(f"scene.mesh.file: {str(cand)!r} is a gmsh script, which can run "
                             f"any command as you; refused without --allow-geo (only the "
                             f"packaged meshes' scripts run without it; a .msh file is read as "
                             f"data; docs/security.md)")
        return cand

    @staticmethod
    def packaged_mesh(path: Path) -> bool:
        """True if ``path`` (links resolved) is a file of the packaged meshes folder."""
        try:
            return Path(path).resolve().parent == MESH_DIR.resolve()
        except OSError:
            return False

    def load_path(self) -> LoadPath:
        """The ``[load]`` table's load stepping (all but ``target``)."""
        ld = dict(self.tables["load"])
        ld.pop("target")
        return LoadPath(**ld)

    def stall_rule(self) -> StallRule:
        """The ``[solver]`` table's ``stall_*`` keys."""
        s = self.tables["solver"]
        return StallRule(**{f.name: s["stall_" + f.name] for f in dataclasses.fields(StallRule)})

    def snes_options(self) -> dict:
        """The PETSc options (without prefix) as MacroSolver takes them (not the stall rule:
        :meth:`stall_rule`).

        Monitors and views (``snes_monitor = true``) become options without a value (PETSc's
        default viewer, the standard output); ``false`` ones are left out.
        """
        s = dict(self.tables["solver"])
        s.pop("prefix")
        for f in dataclasses.fields(StallRule):
            s.pop("stall_" + f.name)
        extra = s.pop("petsc_options")
        s.update(extra)
        for k in [k for k, check in PETSC_OPTIONS.items() if check is _monitor and k in s]:
            if s[k]:
                s[k] = None
            else:
                del s[k]
        return s

    def output_dir(self) -> Path:
        d = self.tables["output"]["dir"]
        return Path(d) if d else Path(f"out_{self.name}")


def parse_scene(raw: dict, path: Path | None = None, *, create_models: bool = True,
                allow_import_paths: bool = False) -> Scene:
    """Validate a scene dict (as from tomllib) and optionally create its micro models.

    ``allow_import_paths``: accept ``model = "module:factory"`` (imports and runs code the
    scene names: only for a trusted scene; :mod:`fe2_dolfinx.micro.registry`).

    Raises:
        SceneError: the first unknown key or bad value, named ``scene.<table>.<key>``.
    """
    raw = _table("scene", raw)
    bad = [k for k in raw if k not in TOP_KEYS]
    if bad:
        raise SceneError(f"scene.{bad[0]}: unknown key; expected one of {sorted(TOP_KEYS)}")
    tables = {t: _check_table(f"scene.{t}", raw.get(t, {}), keys) for t, keys in SCHEMA.items()}
    mesh = tables["mesh"]
    if mesh["type"] == "gmsh" and not mesh["file"]:
        raise SceneError("scene.mesh.file: missing; required for type = \"gmsh\"")
    if mesh["type"] == "rectangle" and mesh["file"]:
        raise SceneError("scene.mesh.file: not used by type = \"rectangle\"; remove it or set "
                         "type = \"gmsh\"")
    nx, ny = mesh["divisions"]
    if nx * ny > LIMITS["cells"]:
        raise SceneError(f"scene.mesh.divisions: expected at most {LIMITS['cells']} cells "
                         f"(nx * ny), got {nx} x {ny} = {nx * ny}")
    for table, make in (("load", Scene.load_path), ("solver", Scene.stall_rule)):
        try:                            # the checks across fields of the config dataclasses
            make(Scene(raw, path, tables, [], []))
        except InputError as exc:
            raise SceneError(f"scene.{table}: {exc}") from None
    if tables["work"]["reuse_factor"] >= 1.0:
        raise SceneError(f"scene.work.reuse_factor: expected a number in (0, 1), got "
                         f"{tables['work']['reuse_factor']}")
    if tables["work"]["reuse"] and tables["physics"]["warm_start"] != "latest":
        raise SceneError("scene.work.reuse: needs scene.physics.warm_start = \"latest\" (a "
                         "reused point keeps its last solve's state as its warm start), got "
                         f"{tables['physics']['warm_start']!r}")
    if tables["physics"]["quadrature_degree"] not in (2, 4, 6):
        # Gauss rules on quads: 2 -> 2x2, 4 -> 3x3, 6 -> 4x4 (odd degrees give the same rules)
        raise SceneError(f"scene.physics.quadrature_degree: expected 2, 4 or 6, got "
                         f"{tables['physics']['quadrature_degree']}")

    regs_raw = raw.get("regions")
    if not isinstance(regs_raw, list) or not regs_raw:
        raise SceneError("scene.regions: missing; expected at least one [[regions]] table")
    regions, names = [], set()
    for i, r in enumerate(regs_raw):
        where = f"scene.regions[{i}]"
        reg = _check_table(where, r, REGION_KEYS)
        sel = [k for k in ("select", "box", "physical") if reg[k] is not None]
        if len(sel) != 1:
            raise SceneError(f"{where}: expected exactly one of select / box / physical, got "
                             f"{sel or 'none'}")
        if reg["physical"] is not None and mesh["type"] != "gmsh":
            raise SceneError(f"{where}.physical: needs a gmsh mesh (scene.mesh.type = \"gmsh\")")
        if reg["select"] == "rest" and any(r["select"] == "rest" for r in regions):
            raise SceneError(f"{where}.select: only one region may take the \"rest\"")
        if reg["name"] in names:
            raise SceneError(f"{where}.name: duplicate region name {reg['name']!r}")
        if ENSEMBLE_SEP in reg["name"]:
            raise SceneError(f"{where}.name: {reg['name']!r} contains {ENSEMBLE_SEP!r}, which "
                             f"names the draws of a micromesh ensemble; choose another name")
        if reg["ensemble"] > 1:
            _check_ensemble(where, reg)
        names.add(reg["name"])
        regions.append(reg)

    bcs_raw = raw.get("bcs")
    if not isinstance(bcs_raw, list) or not bcs_raw:
        raise SceneError("scene.bcs: missing; expected at least one [[bcs]] table")
    bcs = []
    for i, b in enumerate(bcs_raw):
        where = f"scene.bcs[{i}]"
        bc = _check_table(where, b, BC_KEYS)
        if mesh["type"] == "rectangle" and bc["boundary"] not in _SIDES:
            raise SceneError(f"{where}.boundary: expected one of {list(_SIDES)} on a rectangle, "
                             f"got {bc['boundary']!r}")
        if bc["type"] == "clamped":
            if bc["displacement"] is not None:
                raise SceneError(f"{where}.displacement: not used by type = \"clamped\"")
            bc["displacement"] = [0.0, 0.0]
        else:
            if bc["displacement"] is None:
                raise SceneError(f"{where}.displacement: missing; expected [ux, uy] with numbers "
                                 f"or \"free\"")
            bc["displacement"] = _pair(f"{where}.displacement", bc["displacement"],
                                       _disp_component)
            if bc["displacement"] == [None, None]:
                raise SceneError(f"{where}.displacement: both components free; drop the bc")
        bc["name"] = bc["name"] or bc["boundary"]
        bcs.append(bc)
    if len({b["name"] for b in bcs}) != len(bcs):
        raise SceneError("scene.bcs: duplicate names; give each [[bcs]] a distinct name")

    scene = Scene(raw=raw, path=path, tables=tables, regions=regions, bcs=bcs)
    if create_models:
        scene.draws = [[_create(scene, i, r, allow_import_paths, seed) for seed in draw_seeds(r)]
                       for i, r in enumerate(regions)]
        scene.models = [d[0] for d in scene.draws]
    return scene


def _check_ensemble(where: str, reg: dict) -> None:
    """An ensemble redraws a generated micromesh: the model must grow one from a seed."""
    gen = reg["params"].get("generate")
    if reg["model"] not in ("network", "affine") or not isinstance(gen, dict):
        raise SceneError(f"{where}.ensemble: {reg['ensemble']} draws need a generated "
                         f"micromesh (model \"network\" or \"affine\" with params.generate), "
                         f"got model {reg['model']!r} with params keys "
                         f"{sorted(reg['params'])}")
    seed = gen.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise SceneError(f"{where}.params.generate.seed: expected an integer >= 0 (the "
                         f"ensemble's draws are derived from it), got {seed!r}")


def draw_seeds(reg: dict) -> list:
    """Generator seeds of a validated region's ``ensemble`` draws, or ``[None]`` (one model
    from the params as given) without an ensemble.

    Draw 0 keeps the region's own ``generate.seed`` (so ``ensemble = 1`` and the first draw of
    any ensemble are the scene's micromesh); draw k ≥ 1 gets
    ``derived_seed(seed, "draw", k)`` (:func:`~fe2_dolfinx.micro.generate.derived_seed`).
    """
    n = reg.get("ensemble", 1)
    if n <= 1:
        return [None]
    seed = int(reg["params"]["generate"].get("seed", 0))
    from ..micro.generate import derived_seed
    return [seed] + [derived_seed(seed, "draw", k) for k in range(1, n)]


def base_region_name(name: str) -> str:
    """The scene region a (sub-)region name belongs to: ``"tissue#3"`` -> ``"tissue"``."""
    return name.split(ENSEMBLE_SEP, 1)[0]


def _create(scene: Scene, i: int, reg: dict, allow_import_paths: bool = False, seed=None):
    from ..errors import InputError
    from ..micro.registry import create_model
    params = dict(reg["params"])
    if seed is not None:            # a draw of the region's ensemble
        params["generate"] = dict(params["generate"], seed=int(seed))
    try:
        model = create_model(reg["model"], base_dir=scene.base_dir,
                             allow_import_paths=allow_import_paths, **params)
    except InputError as exc:
        raise SceneError(f"scene.regions[{i}].params: {exc}") from exc
    except (TypeError, ValueError) as exc:
        raise SceneError(f"scene.regions[{i}] (model {reg['model']!r}): {exc}") from exc
    _check_capabilities(scene, i, reg, model)
    return model


def _check_capabilities(scene: Scene, i: int, reg: dict, model) -> None:
    """Q (physics.use_Q) and H (physics.higher_order) from a model that cannot give them:
    an error, or a warning where the region says ``on_unsupported = "warn"``."""
    phys = scene.tables["physics"]
    missing = [f"{what} (physics.{key} = true; the model's {attr} is false)"
               for what, key, attr in (("Q", "use_Q", "supports_Q"),
                                       ("H", "higher_order", "supports_H"))
               if phys[key] and not getattr(model, attr, False)]
    if not missing:
        return
    msg = (f"scene.regions[{i}] ({reg['name']!r}, model {reg['model']!r}): the scene asks for "
           f"{' and '.join(missing)}, which this model cannot give")
    if reg["on_unsupported"] == "warn":
        log.warning("%s; on_unsupported = \"warn\": this region runs with Q = 0 and/or its "
                    "micro problem driven by F alone", msg)
        return
    raise SceneError(f"{msg}; turn them off in [physics], or set "
                     f"regions[{i}].on_unsupported = \"warn\" to run this region without them")


#: one part of a ``--set`` key: a name, optionally with an index into an array of tables
_KEY_PART = re.compile(r"([A-Za-z0-9_-]+)(?:\[(\d+)\])?")


def apply_override(raw: dict, assignment: str) -> None:
    """Apply ``table.key=VALUE`` (VALUE in TOML syntax; a bare word is a string) in place.

    ``regions[0].params.K=0.01`` indexes arrays of tables (a non-negative integer index).

    Raises:
        SceneError: no ``=``, a malformed key (``regions[a]``, ``regions[0]]``, an empty part),
            an index past the end, or a path through a value that is not a table.
    """
    if "=" not in assignment:
        raise SceneError(f"--set {assignment!r}: expected KEY=VALUE")
    key, val = assignment.split("=", 1)
    key = key.strip()
    try:
        value = tomllib.loads(f"v = {val}")["v"]
    except tomllib.TOMLDecodeError:
        value = val
    parts = key.split(".")
    parsed = []
    for part in parts:
        m = _KEY_PART.fullmatch(part)
        if m is None:
            raise SceneError(f"--set {key}: expected a key like table.key or regions[0].params.K "
                             f"(names of letters, digits, _ and -, an optional [index] with a "
                             f"non-negative integer), got the part {part!r}")
        parsed.append((m.group(1), None if m.group(2) is None else int(m.group(2))))
    node = raw
    where = "scene"
    for j, (part, idx) in enumerate(parsed):
        last = j == len(parsed) - 1
        if not isinstance(node, dict):
            raise SceneError(f"--set {key}: {where} is not a table")
        if idx is not None:
            seq = node.get(part)
            if not isinstance(seq, list) or idx >= len(seq):
                n = len(seq) if isinstance(seq, list) else 0
                raise SceneError(f"--set {key}: {where}.{part} has no entry [{idx}] (it has {n})")
            if last:
                seq[idx] = value
            else:
                node = seq[idx]
            where = f"{where}.{part}[{idx}]"
        elif last:
            node[part] = value
        else:
            node = node.setdefault(part, {})
            where = f"{where}.{part}"
            if not isinstance(node, dict):
                raise SceneError(f"--set {key}: {where} is not a table")


def load_scene(path, overrides=(), *, create_models: bool = True,
               allow_geo: bool = False, allow_import_paths: bool = False) -> Scene:
    """Read and validate a scene file (TOML), with ``--set`` style overrides.

    Args:
        path: the .toml file, or the name of a packaged scene (``case2_small``).
        overrides: ``KEY=VALUE`` strings applied before validation.
        allow_geo: let ``mesh.file`` name a gmsh ``.geo`` script outside the packaged meshes
            (see :class:`Scene`).
        allow_import_paths: see :func:`parse_scene`.

    Raises:
        SceneError: unreadable file, bad TOML, unknown key or bad value.
    """
    p = Path(path)
    if not p.is_file():
        cand = Path(__file__).resolve().parent / (p.name if p.suffix else p.name + ".toml")
        if cand.is_file():
            p = cand
        else:
            raise SceneError(f"scene file {str(path)!r}: not found (nor a packaged scene "
                             f"{cand.name!r})")
    try:
        size = p.stat().st_size
        if size > LIMITS["scene_bytes"]:
            raise SceneError(f"scene file {str(p)!r}: expected a TOML file of at most "
                             f"{LIMITS['scene_bytes']} bytes, got {size} bytes")
        text = p.read_bytes().decode("utf-8")
    except OSError as exc:
        raise SceneError(f"scene file {str(p)!r}: cannot read it ({exc.strerror or exc})") from None
    except UnicodeDecodeError as exc:
        raise SceneError(f"scene file {str(p)!r}: expected a UTF-8 text (TOML) file, got bytes "
                         f"that are not text (at byte {exc.start})") from None
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"scene file {str(p)!r}: invalid TOML: {exc}") from None
    for a in overrides:
        apply_override(raw, a)
    scene = parse_scene(raw, p.resolve(), create_models=create_models,
                        allow_import_paths=allow_import_paths)
    scene.allow_geo = bool(allow_geo)
    return scene

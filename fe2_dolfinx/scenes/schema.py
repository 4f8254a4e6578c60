"""Scene files (TOML): the schema, validation and the validated scene record.

Validation happens before any work (no dolfinx import here): every unknown key and bad value
raises :class:`~fe2_dolfinx.errors.SceneError` naming it, e.g.
``scene.solver.snes_rtl: unknown key; expected one of [...]``. See ``docs/macro.md`` for the
keys. Standard library only.
"""
from __future__ import annotations

import copy
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import SceneError

__all__ = ["Scene", "load_scene", "parse_scene", "apply_override", "SCHEMA", "MESH_DIR"]

#: packaged meshes live beside the package, in the repository's meshes/ folder
MESH_DIR = Path(__file__).resolve().parents[2] / "meshes"

_SIDES = ("left", "right", "bottom", "top")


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


def _int(where, v, lo=None):
    if isinstance(v, bool) or not isinstance(v, int):
        raise SceneError(f"{where}: expected an integer, got {v!r}")
    if lo is not None and v < lo:
        raise SceneError(f"{where}: expected an integer >= {lo}, got {v!r}")
    return int(v)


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


def _stops(where, v):
    """Loads the path lands on (``LoadPath.stops``): numbers strictly between 0 and 1."""
    if not isinstance(v, list):
        raise SceneError(f"{where}: expected a list of loads in (0, 1), got {v!r}")
    out = []
    for i, x in enumerate(v):
        x = _num(f"{where}[{i}]", x)
        if not 0.0 < x < 1.0:
            raise SceneError(f"{where}[{i}]: expected a load in (0, 1) (the target itself is "
                             f"always reached), got {x!r}")
        out.append(x)
    return sorted(out)


def _table(where, v):
    if not isinstance(v, dict):
        raise SceneError(f"{where}: expected a table, got {v!r}")
    return dict(v)


def _choice(*choices):
    return lambda w, v: _str(w, v, choices)


def _petsc_value(where, v):
    if isinstance(v, (bool, int, float, str)):
        return v
    raise SceneError(f"{where}: expected a number, string or boolean, got {v!r}")


def _petsc_table(where, v):
    t = _table(where, v)
    return {k: _petsc_value(f"{where}.{k}", x) for k, x in t.items()}


# ---------------------------------------------------------------------- schema
#: table -> key -> (checker, default); a default of ``_REQ`` marks a required key
_REQ = object()

SCHEMA = {
    "scene": {"name": (_str, "scene"), "description": (_str, "")},
    "mesh": {
        "type": (_choice("rectangle", "gmsh"), "rectangle"),
        "size": (lambda w, v: _pair(w, v, _pos), [1.0, 1.0]),
        "divisions": (lambda w, v: _pair(w, v, lambda w2, x: _int(w2, x, 1)), [4, 4]),
        "origin": (lambda w, v: _pair(w, v, _num), [0.0, 0.0]),
        "file": (_str, None),
    },
    "load": {
        "target": (lambda w, v: _num(w, v, 0.0, 1.0, lo_open=True), 1.0),
        "initial_step": (lambda w, v: _num(w, v, 0.0, 1.0, lo_open=True), 0.1),
        "min_step": (lambda w, v: _num(w, v, 0.0, 1.0, lo_open=True), 1e-4),
        "max_step": (lambda w, v: _num(w, v, 0.0, 1.0, lo_open=True), 1.0),
        "growth": (lambda w, v: _num(w, v, 1.0, 10.0), 1.5),
        "grow_below": (lambda w, v: _int(w, v, 0), 4),
        "cutback": (lambda w, v: _num(w, v, 0.0, 1.0, lo_open=True), 0.5),
        "max_cutbacks": (lambda w, v: _int(w, v, 0), 8),
        "hold_after_cutback": (_bool, True),
        "predictor": (_choice("tangent", "extrapolate", "previous"), "extrapolate"),
        "stops": (_stops, []),
    },
    "physics": {
        "use_Q": (_bool, False),
        "higher_order": (_bool, False),
        "quadrature_degree": (lambda w, v: _int(w, v, 1), 2),
        "warm_start": (_choice("latest", "committed"), "latest"),
    },
    "solver": {
        "prefix": (_str, "fe2_"),
        "snes_type": (_str, "newtonls"),
        "snes_linesearch_type": (_choice("bt", "basic", "l2", "cp", "nleqerr"), "bt"),
        "snes_linesearch_max_it": (lambda w, v: _int(w, v, 1), 4),
        "snes_rtol": (lambda w, v: _num(w, v, 0.0, 1.0), 1e-9),
        "snes_atol": (lambda w, v: _num(w, v, 0.0), 1e-10),
        "snes_stol": (lambda w, v: _num(w, v, 0.0, 1.0), 0.0),
        "snes_max_it": (lambda w, v: _int(w, v, 1), 20),
        "stall_rtol": (lambda w, v: _num(w, v, 0.0, 1.0), 1e-5),
        "stall_its": (lambda w, v: _int(w, v, 1), 5),
        "ksp_type": (_str, "preonly"),
        "pc_type": (_str, "lu"),
        "pc_factor_mat_solver_type": (_str, "mumps"),
        "petsc_options": (_petsc_table, {}),
    },
    "work": {
        "reuse": (_bool, False),
        "reuse_factor": (lambda w, v: _num(w, v, 0.0, 1.0, lo_open=True), 0.1),
        "share": (_bool, True),
        "balance": (_choice("cost", "off"), "cost"),
    },
    "output": {
        "dir": (_str, None),
        "xdmf": (_bool, True),
        "extras": (_bool, False),
        "every": (lambda w, v: _int(w, v, 1), 1),
        "checkpoint": (lambda w, v: _int(w, v, 0), 1),
    },
}

REGION_KEYS = {"name": (_str, _REQ), "model": (_str, _REQ), "params": (_table, {}),
               "select": (_choice("all", "rest"), None),
               "box": (lambda w, v: _pair(w, v, lambda w2, x: _pair(w2, x, _num)), None),
               "physical": (_str, None)}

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
    return _num(where, v)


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
        models: the micro models, one per region (when created).
    """

    raw: dict
    path: Path | None
    tables: dict
    regions: list
    bcs: list
    models: list = field(default_factory=list)

    @property
    def name(self) -> str:
        return self.tables["scene"]["name"]

    @property
    def base_dir(self) -> Path:
        return self.path.parent if self.path is not None else Path.cwd()

    def mesh_file(self) -> Path:
        """The gmsh file: as given, else relative to the scene folder, else in meshes/."""
        f = Path(self.tables["mesh"]["file"])
        for cand in (f, self.base_dir / f, MESH_DIR / f, MESH_DIR / f.name):
            if cand.is_file():
                return cand
        raise SceneError(f"scene.mesh.file: no such file {str(f)!r} (looked beside the scene "
                         f"and in {MESH_DIR})")

    def snes_options(self) -> dict:
        s = dict(self.tables["solver"])
        s.pop("prefix")
        extra = s.pop("petsc_options")
        s.update(extra)
        return s

    def output_dir(self) -> Path:
        d = self.tables["output"]["dir"]
        return Path(d) if d else Path(f"out_{self.name}")


def parse_scene(raw: dict, path: Path | None = None, *, create_models: bool = True) -> Scene:
    """Validate a scene dict (as from tomllib) and optionally create its micro models.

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
    ld = tables["load"]
    if not ld["min_step"] <= ld["initial_step"] <= ld["max_step"]:
        raise SceneError(f"scene.load: expected min_step <= initial_step <= max_step, got "
                         f"{ld['min_step']}, {ld['initial_step']}, {ld['max_step']}")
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
        scene.models = [_create(scene, i, r) for i, r in enumerate(regions)]
    return scene


def _create(scene: Scene, i: int, reg: dict):
    from ..errors import InputError
    try:
        from ..micro.registry import create_model
    except ImportError:                                     # pragma: no cover
        from ..micro.analytic import NeoHookean

        def create_model(name, **params):
            if name != "neo-hookean":
                raise InputError(f"micro model {name!r}: unknown; expected ['neo-hookean']")
            params.pop("base_dir", None)
            return NeoHookean(**params)
    params = dict(reg["params"])
    if reg["model"] in ("network", "affine"):
        params.setdefault("base_dir", str(scene.base_dir))
    try:
        return create_model(reg["model"], **params)
    except InputError as exc:
        raise SceneError(f"scene.regions[{i}].params: {exc}") from exc
    except (TypeError, ValueError) as exc:
        raise SceneError(f"scene.regions[{i}] (model {reg['model']!r}): {exc}") from exc


def apply_override(raw: dict, assignment: str) -> None:
    """Apply ``table.key=VALUE`` (VALUE in TOML syntax; a bare word is a string) in place.

    ``regions[0].params.K=0.01`` indexes arrays of tables.
    """
    if "=" not in assignment:
        raise SceneError(f"--set {assignment!r}: expected KEY=VALUE")
    key, val = assignment.split("=", 1)
    try:
        value = tomllib.loads(f"v = {val}")["v"]
    except tomllib.TOMLDecodeError:
        value = val
    node = raw
    parts = key.strip().split(".")
    for j, part in enumerate(parts):
        idx = None
        if part.endswith("]") and "[" in part:
            part, idx = part[:-1].split("[")
            idx = int(idx)
        last = j == len(parts) - 1
        if idx is not None:
            seq = node.get(part)
            if not isinstance(seq, list) or idx >= len(seq):
                raise SceneError(f"--set {key}: scene.{part} has no entry [{idx}]")
            if last:
                seq[idx] = value
            else:
                node = seq[idx]
        elif last:
            node[part] = value
        else:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise SceneError(f"--set {key}: scene.{part} is not a table")


def load_scene(path, overrides=(), *, create_models: bool = True) -> Scene:
    """Read and validate a scene file (TOML), with ``--set`` style overrides.

    Args:
        path: the .toml file, or the name of a packaged scene (``case2_small``).
        overrides: ``KEY=VALUE`` strings applied before validation.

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
        raw = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"scene file {str(p)!r}: invalid TOML: {exc}") from exc
    for a in overrides:
        apply_override(raw, a)
    return parse_scene(raw, p.resolve(), create_models=create_models)

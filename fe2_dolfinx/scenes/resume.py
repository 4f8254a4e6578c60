"""Whether a checkpoint is of the scene a run resumes with: scene knowledge, not checkpoint I/O.

A checkpoint (:mod:`fe2_dolfinx.macro.checkpoint`) stores the scene record it was written
under; a resumed run must be of the same scene apart from what says how to get there, not
where: the ``output``, ``work``, ``solver`` and ``load`` tables, and the method options
:data:`METHOD_PARAMS` and :data:`METHOD_KEYS`. A change of those is logged; another scene is
refused. Models built differently from the same input (the code changed, e.g. a new default)
are only warned about.

Not collective (every rank reaches the same verdict from the same inputs).
"""
from __future__ import annotations

import json
import logging

from ..errors import InputError

log = logging.getLogger(__name__)

__all__ = ["METHOD_PARAMS", "check_resumed_scene", "scene_difference", "method_changes"]

#: region parameters that choose how an equilibrium is found, not which one the scene asks
#: for; a resumed run may change them (said in the log, recorded in its run.json). ``solver``:
#: the first micro solve (newton | minimize). Replayed at the paper's size (scene 2, 9 x 15,
#: 20 points of the first sweep at 27.25 %) both solvers give P equal to 5e-11. ``newton``:
#: the micro solvers' tolerances and iteration budgets (the chord model's 9 x 15 run needed
#: more than 300 stabilised iterations at one point from 37.9 % on: 2488, stable).
METHOD_PARAMS = ("solver", "newton")

#: scene keys outside the regions that also only choose how equilibria are found: (table,
#: key). ``physics.warm_start``: where each micro solve starts (the latest iterate's state or
#: the committed one).
METHOD_KEYS = (("physics", "warm_start"),)

#: scene tables that as a whole only choose how the macro equilibrium is found: ``solver``
#: (SNES and KSP types, tolerances, the stall rule; a committed step is converged to the
#: tolerances it was taken with, recorded in its run's run.json) and ``load`` (how the path
#: steps: increments, growth, cut-backs, predictor; and where it ends or lands: target,
#: stops). The study's load-step rows (× 2, × 0.5) change the grip force by less than 1e-3.
METHOD_TABLES = ("solver", "load")


def check_resumed_scene(saved: dict, scene: dict, path, say: bool = True) -> None:
    """Refuse resuming ``scene`` (this run's scene record) from a checkpoint written under
    ``saved`` (its ``scene`` metadata) when they are different scenes.

    Args:
        saved: the checkpoint's scene record (``{"input": ..., "models": ...}``).
        scene: this run's scene record.
        path: the checkpoint (for the message).
        say: log the allowed differences (True on one rank only).

    Raises:
        InputError: naming the first difference.
    """
    saved = saved or {}
    diff = scene_difference({"input": saved.get("input", {})}, {"input": scene.get("input", {})})
    if diff:
        raise InputError(f"resume: the checkpoint {str(path)!r} is of another scene: {diff}")
    for what in method_changes(saved.get("input", {}), scene.get("input", {})):
        if say:
            log.warning("resume: %s (a method option: the run goes on with it)", what)
    for table, key in METHOD_KEYS:
        a = ((saved.get("input", {}) or {}).get(table) or {}).get(key)
        b = ((scene.get("input", {}) or {}).get(table) or {}).get(key)
        if a != b and say:
            log.warning("resume: %s.%s = %r here, %r in the checkpoint (a method option: the "
                        "run goes on with it)", table, key, b, a)
    for table in METHOD_TABLES:
        a = (saved.get("input", {}) or {}).get(table) or {}
        b = (scene.get("input", {}) or {}).get(table) or {}
        if a != b and say:
            changed = {k: (a.get(k), b.get(k)) for k in sorted(set(a) | set(b))
                       if a.get(k) != b.get(k)}
            log.warning("resume: %s", ", ".join(f"{table}.{k} = {new!r} here, {old!r} in the "
                                                f"checkpoint" for k, (old, new) in
                                                changed.items())
                        + " (a method option: the run goes on with it)")
    w_old = (saved.get("input", {}) or {}).get("work", {}) or {}
    w_new = (scene.get("input", {}) or {}).get("work", {}) or {}
    if w_old != w_new and say:
        log.warning("resume: work = %s here, %s in the checkpoint (how the micro work is "
                    "spent: the run goes on with it)", w_new, w_old)
    # the same input can build other models when the code changed (a new default): allowed,
    # but said (run.json's provenance records both commits)
    for k, (a, b) in enumerate(zip(saved.get("models", []), scene.get("models", []))):
        ra, rb = str(a.get("repr", "")), str(b.get("repr", ""))
        if ra != rb and say:
            i = next((j for j, (x, y) in enumerate(zip(ra, rb)) if x != y), min(len(ra), len(rb)))
            log.warning("resume: region %d's micro model differs from the checkpoint's (code "
                        "changed since?): ...%s... here, ...%s... there", k,
                        rb[max(0, i - 30):i + 40], ra[max(0, i - 30):i + 40])


def method_changes(saved: dict, now: dict) -> list[str]:
    """'regions[k].params.NAME = new here, old in the checkpoint' for every changed
    :data:`METHOD_PARAMS` entry (an absent entry reads as the model's default, shown None)."""
    out = []
    for k, (a, b) in enumerate(zip(saved.get("regions", []), now.get("regions", []))):
        pa, pb = a.get("params", {}) or {}, b.get("params", {}) or {}
        for name in METHOD_PARAMS:
            if pa.get(name) != pb.get(name):
                out.append(f"regions[{k}].params.{name} = {pb.get(name)!r} here, "
                           f"{pa.get(name)!r} in the checkpoint")
    return out


def scene_difference(saved: dict, now: dict) -> str:
    """'' if the scene inputs agree apart from output, work, :data:`METHOD_PARAMS`,
    :data:`METHOD_KEYS` and :data:`METHOD_TABLES`, else the first key."""
    def strip(d):
        d = json.loads(json.dumps(d, default=_jsonable))
        d.get("input", {}).pop("output", None)
        d.get("input", {}).pop("work", None)    # how the micro work is spent, not the physics
        for table in METHOD_TABLES:
            d.get("input", {}).pop(table, None)
        for r in d.get("input", {}).get("regions", []) or []:
            for name in METHOD_PARAMS:
                (r.get("params") or {}).pop(name, None)
        for table, key in METHOD_KEYS:
            (d.get("input", {}).get(table) or {}).pop(key, None)
        return d

    a, b = strip(saved), strip(now)

    def first(x, y, where):
        if isinstance(x, dict) and isinstance(y, dict):
            for k in sorted(set(x) | set(y)):
                if k not in x or k not in y:
                    return f"{where}{k} present in only one"
                r = first(x[k], y[k], f"{where}{k}.")
                if r:
                    return r
            return ""
        if isinstance(x, list) and isinstance(y, list) and len(x) == len(y):
            for i, (xi, yi) in enumerate(zip(x, y)):
                r = first(xi, yi, f"{where.rstrip('.')}[{i}].")
                if r:
                    return r
            return ""
        return "" if x == y else f"{where.rstrip('.')} = {y!r} here, {x!r} in the checkpoint"

    return first(a, b, "")


def _jsonable(o):
    """numpy scalars and arrays as JSON values (what the checkpoint's metadata hold)."""
    if hasattr(o, "tolist"):
        return o.tolist()
    return str(o)

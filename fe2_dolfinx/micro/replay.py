"""Replay files: one micro point's failed (or unstable) evaluation, saved so that it can be
re-run with one command (``fe2 rve --replay FILE``).

A replay file (``.npz``, read without pickle) holds everything the evaluation depended on:

==================  ==============  ======================================================
key                 shape / dtype   meaning
==================  ==============  ======================================================
``spec``            0-d str         JSON: the micro model as the registry builds it,
                                    ``{"name": ..., "params": {...}}`` (paths absolute)
``F``               (2, 2) float64  the deformation gradient asked for
``H``               (2, 2, 2)       the second gradient (absent: driven by F only)
``state/<key>``     (1, ...)        the start state's arrays (the point's committed or warm
                                    start state: the network RVE's free-node positions,
                                    drive, sensitivities)
``history_F``       (k, 2, 2)       optional: the F of the load steps that led there
``note``            0-d str         JSON: where it came from (scene, region, Gauss point,
                                    step, the failure reason seen)
==================  ==============  ======================================================

Pure numpy; never imports dolfinx, petsc4py or mpi4py.
"""
from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np

from ..errors import InputError
from .protocol import ArrayState, Kinematics, MicroResponse, Want

log = logging.getLogger(__name__)

__all__ = ["save_replay", "load_replay", "run_replay"]


def save_replay(path, spec: dict, F, state: ArrayState, H=None, history_F=None,
                note: dict | None = None) -> Path:
    """Write one point's evaluation to ``path`` (.npz). ``state`` holds that one point."""
    if state.n != 1:
        raise InputError(f"save_replay: expected the state of one point, got {state.n}")
    arrays = {"spec": np.array(json.dumps(spec, default=str)),
              "F": np.asarray(F, float).reshape(2, 2),
              "note": np.array(json.dumps(note or {}, default=str))}
    if H is not None:
        arrays["H"] = np.asarray(H, float).reshape(2, 2, 2)
    if history_F is not None:
        arrays["history_F"] = np.asarray(history_F, float).reshape(-1, 2, 2)
    for k, a in state.arrays.items():
        arrays[f"state/{k}"] = np.asarray(a)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez_compressed(tmp, **arrays)
    tmp.replace(path)
    return path


def load_replay(path) -> dict:
    """Read a replay file: ``spec``, ``F``, ``H`` (or None), ``state`` (ArrayState),
    ``history_F`` (or None), ``note``.

    Raises:
        InputError: not a readable replay file (named, with what is missing).
    """
    path = Path(path)
    try:
        z = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise InputError(f"replay file {path}: cannot read it as .npz ({exc})") from None
    with z:
        missing = [k for k in ("spec", "F") if k not in z.files]
        if missing:
            raise InputError(f"replay file {path}: missing {missing}; expected a file written "
                             "by fe2_dolfinx.micro.replay.save_replay")
        state = {k[len("state/"):]: z[k] for k in z.files if k.startswith("state/")}
        return {"spec": json.loads(str(z["spec"])), "F": z["F"],
                "H": z["H"] if "H" in z.files else None,
                "state": ArrayState(1, state),
                "history_F": z["history_F"] if "history_F" in z.files else None,
                "note": json.loads(str(z["note"])) if "note" in z.files else {}}


def run_replay(path, want: Want = Want(tangent=True, Q=False, extras=True)):
    """Rebuild the model from the file's spec and evaluate the point again.

    Returns:
        (the model, the loaded record, the :class:`~.protocol.MicroResponse`).
    """
    from .registry import create_model
    rec = load_replay(path)
    spec = rec["spec"]
    model = create_model(spec["name"], allow_import_paths=bool(spec.get("allow_import_paths")),
                         **spec.get("params", {}))
    H = None if rec["H"] is None else rec["H"][None]
    kin = Kinematics(rec["F"][None], H)
    want = Want(tangent=want.tangent, Q=want.Q and getattr(model, "supports_Q", False),
                extras=want.extras)
    resp: MicroResponse = model.evaluate(kin, rec["state"], want)
    return model, rec, resp

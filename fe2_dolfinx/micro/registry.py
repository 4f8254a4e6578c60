"""Names -> micro models, for scene files and command lines (meshio-style registry).

``create_model(name, **params)`` builds a model from plain (TOML/JSON) parameters; unknown names
and keys raise :class:`~fe2_dolfinx.errors.InputError` naming them. Users register their own
models with :func:`register_model`. The table is filled at import with "network", "affine" and
"neo-hookean".

Network parameters (for "network" and "affine"):

* ``network``: path of a ``.npz`` network file, **or** ``generate = {fibrils, kappa,
  mean_angle, seed}`` to grow one (see :func:`~.generate.generate_network`);
* ``clean`` (default True): prune dangling ends and unloaded parts (:func:`~.clean.clean_network`);
* ``alpha``, ``beta`` (fibril law, eq. 14), ``K`` (rotational stiffness), ``rotation``
  ("chord" | "energy" | "none"), ``cap`` ("macro" | number | "none"), ``cap_offset``,
  ``theta_barrier``, ``averaging_length`` (macro length units), ``newton`` (dict of
  :class:`~.equilibrium.NewtonOptions` fields), ``q_form`` ("objective" | "paper", network only:
  ``docs/theory.md`` §5), ``leave_saddles`` (network, energy rotation: replace converged saddle
  points by the stable state energy minimisation finds next to them; default false), ``solver``
  ("auto" | "minimize" | "newton", network only: the first solve of each evaluation; "auto",
  the default, is "minimize" for an energy-based rotation and "newton" for the chord model),
  ``backend`` ("auto" | "numba" | "numpy", network only: the compiled engine or the numpy
  reference; "auto", the default, is numba where it imports, see :mod:`~.backend`).
"""
from __future__ import annotations

import logging
from dataclasses import fields
from pathlib import Path
from typing import Callable

from ..errors import InputError
from .protocol import MicroModel

log = logging.getLogger(__name__)

__all__ = ["register_model", "create_model", "available_models", "build_network"]

_REGISTRY: dict[str, Callable[..., MicroModel]] = {}


def register_model(name: str, factory: Callable[..., MicroModel], *, overwrite: bool = False) -> None:
    """Register ``factory(**params) -> MicroModel`` under ``name``."""
    if name in _REGISTRY and not overwrite:
        raise InputError(f"micro model {name!r} is already registered")
    _REGISTRY[name] = factory


def available_models() -> list[str]:
    return sorted(_REGISTRY)


def create_model(name: str, **params) -> MicroModel:
    """Build the micro model registered as ``name`` from plain parameters."""
    if name not in _REGISTRY:
        raise InputError(f"micro model {name!r}: unknown; expected one of {available_models()}")
    return _REGISTRY[name](**params)


def _check_keys(where: str, params: dict, allowed) -> None:
    bad = sorted(set(params) - set(allowed))
    if bad:
        raise InputError(f"{where}: unknown key(s) {bad}; expected some of {sorted(allowed)}")


_GEN_KEYS = {"fibrils", "kappa", "mean_angle", "seed"}


def build_network(network=None, generate=None, clean=True, base_dir=None):
    """The network of a model spec: loaded from a file or generated, then cleaned.

    Returns:
        (Network, report or None)
    """
    from .clean import clean_network
    from .network import load_network

    if (network is None) == (generate is None):
        raise InputError("network model: expected exactly one of 'network' (a .npz path) or "
                         f"'generate' (generator parameters), got network={network!r}, generate={generate!r}")
    if network is not None:
        path = Path(network)
        if not path.is_absolute() and base_dir is not None:
            path = Path(base_dir) / path
        net = load_network(path)
    else:
        if not isinstance(generate, dict):
            raise InputError(f"generate: expected a table of {sorted(_GEN_KEYS)}, got {generate!r}")
        _check_keys("generate", generate, _GEN_KEYS)
        if "fibrils" not in generate:
            raise InputError("generate.fibrils: missing; expected a positive integer")
        from .generate import generate_network
        net = generate_network(int(generate["fibrils"]), float(generate.get("kappa", 0.0)),
                               float(generate.get("mean_angle", 0.0)), int(generate.get("seed", 0)))
    report = None
    if clean:
        net, report = clean_network(net)
        log.info("network cleaned: %s", report)
    return net, report


def _law_and_spring(alpha, beta, K, theta_barrier):
    from .laws import AngularSpring, ExponentialLaw
    return ExponentialLaw(alpha=float(alpha), beta=float(beta)), AngularSpring(K=float(K), theta_barrier=float(theta_barrier))


def _parse_cap(cap):
    if cap in (None, "none", "None", False):
        return None
    if cap == "macro":
        return "macro"
    try:
        return float(cap)
    except (TypeError, ValueError):
        raise InputError(f"cap: expected 'macro', 'none' or a stretch > 1, got {cap!r}") from None


def _network_factory(network=None, generate=None, clean=True, alpha=40.0, beta=6.0, K=0.0,
                     rotation="chord", cap="macro", cap_offset=0.05, theta_barrier=0.01,
                     averaging_length=1.0, newton=None, q_form="objective", leave_saddles=False,
                     solver="auto", backend="auto", base_dir=None):
    from .equilibrium import NewtonOptions
    from .rve import NetworkRVE

    net, _ = build_network(network, generate, clean, base_dir)
    law, spring = _law_and_spring(alpha, beta, K, theta_barrier)
    newton = dict(newton or {})
    _check_keys("newton", newton, {f.name for f in fields(NewtonOptions)})
    return NetworkRVE(net, law=law, angular=spring, rotation=rotation, cap=_parse_cap(cap),
                      cap_offset=float(cap_offset), averaging_length=float(averaging_length),
                      newton=NewtonOptions(**newton), q_form=q_form,
                      leave_saddles=bool(leave_saddles), solver=solver, backend=backend)


def _affine_factory(network=None, generate=None, clean=True, alpha=40.0, beta=6.0, K=0.0,
                    rotation="chord", cap="none", cap_offset=0.05, theta_barrier=0.01,
                    averaging_length=1.0, newton=None, base_dir=None):
    # K, rotation, cap_offset, theta_barrier and newton are accepted (and unused) so that a scene
    # can switch a region between "network" and "affine" by changing the name only.
    from .affine import AffineNetwork
    from .laws import ExponentialLaw

    net, _ = build_network(network, generate, clean, base_dir)
    c = _parse_cap(cap)
    return AffineNetwork(net, law=ExponentialLaw(alpha=float(alpha), beta=float(beta)),
                         cap=None if c == "macro" else c, averaging_length=float(averaging_length))


def _neo_hookean_factory(**params):
    from .analytic import NeoHookean
    params.pop("base_dir", None)
    return NeoHookean(**params)


register_model("network", _network_factory)
register_model("affine", _affine_factory)
register_model("neo-hookean", _neo_hookean_factory)

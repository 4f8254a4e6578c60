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
from . import params as _p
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
    model = _REGISTRY[name](**params)
    # how to build it again (replay files, run records): the name and the plain parameters
    spec = {"name": name, "params": {k: (str(Path(v).resolve()) if k == "base_dir" and v else v)
                                     for k, v in params.items()}}
    try:
        model.spec = spec
    except (AttributeError, TypeError):     # a frozen or slotted model: no spec kept
        pass
    return model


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
        if not isinstance(network, (str, Path)) or not str(network):
            raise InputError(f"network: expected the path of a .npz network file, got {network!r}")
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
        net = generate_network(_p.integer("generate.fibrils", generate["fibrils"], 1, MAX_FIBRILS),
                               _p.real("generate.kappa", generate.get("kappa", 0.0), 0.0),
                               _p.real("generate.mean_angle", generate.get("mean_angle", 0.0)),
                               _p.integer("generate.seed", generate.get("seed", 0), 0, 2 ** 63 - 1))
    report = None
    if _p.flag("clean", clean):
        net, report = clean_network(net)
        log.info("network cleaned: %s", report)
    return net, report


#: generated networks: at most this many fibrils (the paper's largest is about 1130; the
#: generator's cost and the RVE's memory grow with it)
MAX_FIBRILS = 100_000


def _law_and_spring(alpha, beta, K, theta_barrier):
    from .laws import AngularSpring, ExponentialLaw
    return (ExponentialLaw(alpha=_p.real("alpha", alpha, 0.0, lo_open=True),
                           beta=_p.real("beta", beta, 0.0, lo_open=True)),
            AngularSpring(K=_p.real("K", K, 0.0),
                          theta_barrier=_p.real("theta_barrier", theta_barrier, 0.0)))


def _parse_cap(cap):
    if cap is None or cap is False or cap in ("none", "None"):
        return None
    if cap == "macro":
        return "macro"
    if isinstance(cap, bool) or not isinstance(cap, (int, float)):
        raise InputError(f"cap: expected 'macro', 'none' or a stretch > 1, got {cap!r}")
    return _p.real("cap", cap, 1.0, lo_open=True)


#: ranges of the micro Newton options (``newton = {...}``): key -> (lo, hi, lo_open)
_NEWTON_RANGES = {"rtol": (0.0, 1.0, True), "rtol_start": (0.0, 1.0, False),
                  "max_iter": (1, 100_000, False), "max_step": (0.0, 1e3, True),
                  "max_rotation": (0.0, 1e3, True), "max_dstretch": (0.0, 1e3, True),
                  "ls_max": (0, 100, False), "mu0": (0.0, 1e6, True),
                  "mu_reject": (0.0, 1e6, True), "xtol": (0.0, 1.0, False),
                  "max_gap_closure": (0.0, 1.0, False)}


def _newton_options(newton):
    """NewtonOptions from a plain table, every value type- and range-checked."""
    from .equilibrium import NewtonOptions
    newton = _p.table("newton", newton)
    kinds = {f.name: type(f.default) for f in fields(NewtonOptions)}
    _check_keys("newton", newton, kinds)
    out = {}
    for k, v in newton.items():
        lo, hi, lo_open = _NEWTON_RANGES.get(k, (0.0, float("inf"), False))
        out[k] = (_p.integer(f"newton.{k}", v, lo, hi) if kinds[k] is int
                  else _p.real(f"newton.{k}", v, lo, hi, lo_open=lo_open))
    return NewtonOptions(**out)


def _no_free_node(net, where="network"):
    """InputError if the network has no free (interior) node: nothing to solve for."""
    if len(net.interior) == 0:
        raise InputError(f"{where}: the network has no free node after clean-up ({net.summary()}); "
                         f"expected a network with interior nodes (more fibrils, e.g. "
                         f"generate.fibrils >= 10), or the 'affine' model")


def _network_factory(network=None, generate=None, clean=True, alpha=40.0, beta=6.0, K=0.0,
                     rotation="chord", cap="macro", cap_offset=0.05, theta_barrier=0.01,
                     averaging_length=1.0, newton=None, q_form="objective", leave_saddles=False,
                     solver="auto", backend="auto", base_dir=None):
    from .rve import NetworkRVE

    net, _ = build_network(network, generate, clean, base_dir)
    _no_free_node(net)
    law, spring = _law_and_spring(alpha, beta, K, theta_barrier)
    return NetworkRVE(net, law=law, angular=spring,
                      rotation=_p.choice("rotation", rotation, ("chord", "energy", "none")),
                      cap=_parse_cap(cap), cap_offset=_p.real("cap_offset", cap_offset, 0.0, 10.0),
                      averaging_length=_p.real("averaging_length", averaging_length, 0.0, 1e6,
                                               lo_open=True),
                      newton=_newton_options(newton),
                      q_form=_p.choice("q_form", q_form, ("objective", "paper")),
                      leave_saddles=_p.flag("leave_saddles", leave_saddles),
                      solver=_p.choice("solver", solver, ("auto", "minimize", "newton")),
                      backend=_p.choice("backend", backend, ("auto", "numba", "numpy")))


def _affine_factory(network=None, generate=None, clean=True, alpha=40.0, beta=6.0, K=0.0,
                    rotation="chord", cap="none", cap_offset=0.05, theta_barrier=0.01,
                    averaging_length=1.0, newton=None, base_dir=None):
    # K, rotation, cap_offset, theta_barrier and newton are accepted (and unused) so that a scene
    # can switch a region between "network" and "affine" by changing the name only.
    from .affine import AffineNetwork

    net, _ = build_network(network, generate, clean, base_dir)
    c = _parse_cap(cap)
    law, _ = _law_and_spring(alpha, beta, K, theta_barrier)        # checks the unused ones too
    _p.choice("rotation", rotation, ("chord", "energy", "none"))
    _p.real("cap_offset", cap_offset, 0.0, 10.0)
    _newton_options(newton)
    return AffineNetwork(net, law=law, cap=None if c == "macro" else c,
                         averaging_length=_p.real("averaging_length", averaging_length, 0.0, 1e6,
                                                  lo_open=True))


def _neo_hookean_factory(**params):
    from .analytic import NeoHookean
    params.pop("base_dir", None)
    for k, v in params.items():     # numbers, or pairs of numbers (q0, b, a): never booleans
        if isinstance(v, (list, tuple)):
            for i, x in enumerate(v):
                _p.real(f"{k}[{i}]", x)
        else:
            _p.real(k, v)
    return NeoHookean(**params)


register_model("network", _network_factory)
register_model("affine", _affine_factory)
register_model("neo-hookean", _neo_hookean_factory)

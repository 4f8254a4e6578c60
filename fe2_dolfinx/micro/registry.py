"""Names -> micro models, for scene files and command lines (meshio-style registry).

``create_model(name, **params)`` builds a model from plain (TOML/JSON) parameters; unknown names
and keys raise :class:`~fe2_dolfinx.errors.InputError` naming them. A model name comes from one
of three places (``docs/plugins.md``):

1. **Built-in**: "network", "affine" and "neo-hookean", filled at import.
2. **Installed plug-ins**: entry points of the group :data:`ENTRY_POINT_GROUP`
   (``fe2_dolfinx.micro_models``), ``name = "module:factory"`` in the plug-in's
   ``pyproject.toml``. They are listed from the installed packages' metadata
   (:mod:`importlib.metadata`) and imported only when a scene uses them. A plug-in cannot
   replace a built-in name (it is skipped, with a warning); two packages declaring the same
   name make that name an error naming both.
3. **At run time**: :func:`register_model` (Python code: demos, tests, notebooks).

A scene may also name ``"module:factory"`` directly: that imports and runs code the scene's
author chose, so it is refused unless the caller passes ``allow_import_paths=True`` (the command
line: ``fe2 run --allow-import-paths``). Treat such a scene as a program. Entry points are the
main road.

Factories: ``factory(**params) -> MicroModel``, with ``params`` the scene's
``[regions.params]`` table. **Path settings**: a factory lists the keys whose values are file
paths in an attribute ``path_params`` (a tuple of key names; a dotted name reaches into a nested
table, ``"law.file"``). Relative paths there are resolved from ``base_dir`` (the scene's folder)
before the factory is called, for every model, built-in or not. :func:`model_provider` says
which package (and version) provides a name; ``run.json`` records it per region.

Network parameters (for "network" and "affine"):

* ``network``: path of a ``.npz`` network file, **or** ``generate = {fibrils, kappa,
  mean_angle, seed}`` to grow one (see :func:`~.generate.generate_network`);
* ``clean`` (default True): prune dangling ends and unloaded parts (:func:`~.clean.clean_network`),
  merging nodes closer than 1e-9; ``clean = {merge_tol = 1e-3}`` merges nodes closer than
  that (contracts the short segments of a generated network: 5-30 below 1e-3 at 555 fibrils,
  on which the chord model's micro solve often fails, ``docs/results.md``);
* ``alpha``, ``beta`` (fibril law, eq. 14), ``K`` (rotational stiffness), ``rotation``
  ("chord" | "energy" | "none"), ``cap`` ("macro" | number | "none"), ``cap_offset``,
  ``theta_barrier``, ``averaging_length`` (macro length units; default 1), **or**
  ``fibril_density`` ρ (fibril length per area, macro units: the averaging length is then
  eq. 22's ``l = Σ L_R / ρ`` of the cleaned micromesh, so that micromeshes of other fibril
  counts, or an ensemble's draws, represent the same material), ``newton`` (dict of
  :class:`~.equilibrium.NewtonOptions` fields), ``q_form`` ("objective" | "paper", network only:
  ``docs/theory.md`` §5), ``leave_saddles`` (network, energy rotation: replace converged saddle
  points by the stable state energy minimisation finds next to them; default false), ``solver``
  ("auto" | "minimize" | "stabilized" | "newton", network only: the first solve of each
  evaluation; "auto", the default, is "minimize" for an energy-based rotation and
  "stabilized" for the chord model),
  ``backend`` ("auto" | "numba" | "numpy", network only: the compiled engine or the numpy
  reference; "auto", the default, is numba where it imports, see :mod:`~.backend`).
"""
from __future__ import annotations

import copy
import importlib
import logging
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any, Callable

from .. import __version__
from ..errors import InputError
from . import params as _p
from .protocol import MicroModel

log = logging.getLogger(__name__)

__all__ = ["register_model", "create_model", "available_models", "build_network",
           "network_settings",
           "model_provider", "list_models", "load_factory", "resolve_path_params",
           "refresh_plugins", "shadowed_plugins", "ModelProvider", "ENTRY_POINT_GROUP"]

#: the entry-point group installed packages declare their micro models in
ENTRY_POINT_GROUP = "fe2_dolfinx.micro_models"

_PROJECT = "fe2-dolfinx"


@dataclass(frozen=True)
class ModelProvider:
    """Where a micro model name comes from (recorded per region in ``run.json``).

    Attributes:
        name: the name a scene gives in ``[[regions]] model``.
        source: "built-in", "entry point" (an installed plug-in), "registered"
            (:func:`register_model` at run time) or "import path" (a trusted scene's
            ``module:factory``).
        target: the factory as ``module:attribute``.
        package: the installed distribution that provides it (None: not known, e.g. a
            module on ``PYTHONPATH``).
        version: that distribution's version (None where unknown).
    """

    name: str
    source: str
    target: str
    package: str | None = None
    version: str | None = None

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass
class _Entry:
    provider: ModelProvider
    factory: Callable[..., MicroModel] | None = None
    entry_point: Any = None            # importlib.metadata.EntryPoint, loaded on first use
    error: str | None = None           # a name two packages declare: an error when used


# built-ins and run-time registrations (name -> entry); plug-ins are scanned lazily
_REGISTRY: dict[str, _Entry] = {}
_PLUGINS: dict[str, _Entry] | None = None
_SHADOWED: list[ModelProvider] = []


def _target(obj) -> str:
    return f"{getattr(obj, '__module__', '?')}:{getattr(obj, '__qualname__', repr(obj))}"


def _distribution_of_module(module: str) -> tuple[str | None, str | None]:
    """(distribution, version) that installed the top-level package of ``module``."""
    from importlib import metadata
    top = module.split(".")[0]
    if top == "fe2_dolfinx":
        return _PROJECT, __version__
    try:
        names = metadata.packages_distributions().get(top) or []
    except Exception:  # noqa: BLE001 - broken metadata of some other package: unknown
        names = []
    if not names:
        return None, None
    try:
        return names[0], metadata.version(names[0])
    except metadata.PackageNotFoundError:
        return names[0], None


def register_model(name: str, factory: Callable[..., MicroModel], *, overwrite: bool = False) -> None:
    """Register ``factory(**params) -> MicroModel`` under ``name`` (at run time).

    ``factory.path_params`` (optional tuple of key names) lists its path-valued settings (see
    the module docstring). A name of a built-in or an earlier registration raises
    :class:`InputError` unless ``overwrite``; a registered name hides a plug-in of that name.
    """
    _check_name(name)
    if not callable(factory):
        raise InputError(f"register_model({name!r}): expected a callable factory, got {factory!r}")
    if name in _REGISTRY and not overwrite:
        raise InputError(f"micro model {name!r} is already registered "
                         f"({_REGISTRY[name].provider.source}, {_REGISTRY[name].provider.target})")
    _REGISTRY[name] = _Entry(ModelProvider(name, "registered", _target(factory)), factory)


def _check_name(name) -> None:
    if not isinstance(name, str) or not name or ":" in name:
        raise InputError(f"micro model name: expected a non-empty string without ':' "
                         f"(':' marks an import path), got {name!r}")


def _register_builtin(name: str, factory) -> None:
    _REGISTRY[name] = _Entry(ModelProvider(name, "built-in", _target(factory), _PROJECT,
                                           __version__), factory)


def refresh_plugins() -> None:
    """Forget the scanned entry points (the next look-up scans the installed packages again)."""
    global _PLUGINS
    _PLUGINS = None


def _plugins() -> dict[str, _Entry]:
    """Entry points of :data:`ENTRY_POINT_GROUP`, by name (scanned once, nothing imported)."""
    global _PLUGINS
    if _PLUGINS is not None:
        return _PLUGINS
    from importlib import metadata
    found: dict[str, list] = {}
    try:
        eps = metadata.entry_points(group=ENTRY_POINT_GROUP)
    except Exception as exc:  # noqa: BLE001 - some package's broken metadata must not stop us
        log.warning("micro model plug-ins: reading the installed packages' entry points "
                    "failed: %s", exc)
        eps = ()
    for ep in eps:
        found.setdefault(ep.name, []).append(ep)
    out: dict[str, _Entry] = {}
    _SHADOWED.clear()
    for name, group in sorted(found.items()):
        provs = []
        group.sort(key=lambda ep: str(getattr(getattr(ep, "dist", None), "name", "")))
        for ep in group:
            dist = getattr(ep, "dist", None)
            provs.append(ModelProvider(name, "entry point", ep.value,
                                       dist.metadata["Name"] if dist is not None else None,
                                       dist.version if dist is not None else None))
        if name in _REGISTRY and _REGISTRY[name].provider.source == "built-in" or ":" in name:
            _SHADOWED.extend(provs)
            log.warning("micro model plug-in %r of %s: skipped (%s)", name, provs[0].package,
                        "':' is not allowed in a name" if ":" in name else "a built-in's name")
            continue
        e = _Entry(provs[0], entry_point=group[0])
        if len(group) > 1:
            e.error = (f"micro model {name!r}: declared by several installed packages "
                       f"({', '.join(f'{p.package} {p.version} ({p.target})' for p in provs)}); "
                       f"uninstall all but one")
        out[name] = e
    _PLUGINS = out
    return out


def _lookup(name: str) -> _Entry | None:
    if name in _REGISTRY:
        return _REGISTRY[name]
    return _plugins().get(name)


def available_models() -> list[str]:
    """The names a scene can use: built-ins, registered ones and installed plug-ins."""
    return sorted(set(_REGISTRY) | set(_plugins()))


def list_models() -> list[ModelProvider]:
    """Every model name with its provider (nothing is imported); plug-ins skipped for taking
    a built-in's name are not listed (see :func:`shadowed_plugins`)."""
    return [_lookup(n).provider for n in available_models()]


def shadowed_plugins() -> list[ModelProvider]:
    """Plug-in entry points that are not used because they take a built-in's name."""
    _plugins()
    return list(_SHADOWED)


def _import_path(name: str):
    mod, _, attr = name.partition(":")
    if not mod or not attr:
        raise InputError(f"micro model {name!r}: expected an import path 'module:factory'")
    try:
        obj = importlib.import_module(mod)
    except ImportError as exc:
        raise InputError(f"micro model {name!r}: cannot import module {mod!r}: {exc}") from exc
    for part in attr.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError:
            raise InputError(f"micro model {name!r}: module {mod!r} has no attribute "
                             f"{attr!r}") from None
    return obj


def _unknown(name: str) -> InputError:
    hint = ""
    if "." in name and ":" not in name:
        mod, attr = name.rsplit(".", 1)
        hint = (f"; an import path is written 'module:factory' (here '{mod}:{attr}') and needs "
                f"--allow-import-paths; an installed plug-in declares an entry point in the group "
                f"{ENTRY_POINT_GROUP!r}")
    return InputError(f"micro model {name!r}: unknown; expected one of {available_models()}{hint}")


def load_factory(name: str, *, allow_import_paths: bool = False):
    """The factory of ``name`` and its :class:`ModelProvider` (imports a plug-in on first use).

    Raises:
        InputError: unknown name; an import path without ``allow_import_paths``; a plug-in
            that fails to import or that two packages declare.
    """
    if not isinstance(name, str) or not name:
        raise InputError(f"micro model: expected a model name, got {name!r}")
    if ":" in name:
        if not allow_import_paths:
            raise InputError(
                f"micro model {name!r}: an import path runs code that the scene names; it is "
                f"allowed only for a trusted scene (fe2 run --allow-import-paths, or "
                f"allow_import_paths=True). Installed plug-ins declare their models as entry "
                f"points in the group {ENTRY_POINT_GROUP!r} instead")
        factory = _import_path(name)
        if not callable(factory):
            raise InputError(f"micro model {name!r}: expected a callable factory, got {factory!r}")
        pkg, ver = _distribution_of_module(getattr(factory, "__module__", "") or name.split(":")[0])
        return factory, ModelProvider(name, "import path", name, pkg, ver)
    e = _lookup(name)
    if e is None:
        raise _unknown(name)
    if e.error:
        raise InputError(e.error)
    if e.factory is None:
        p = e.provider
        try:
            e.factory = e.entry_point.load()
        except Exception as exc:  # noqa: BLE001 - any error in the plug-in's import
            raise InputError(f"micro model {name!r} (entry point {p.target} of package "
                             f"{p.package} {p.version}): failed to load: "
                             f"{type(exc).__name__}: {exc}") from exc
        if not callable(e.factory):
            f, e.factory = e.factory, None
            raise InputError(f"micro model {name!r} (entry point {p.target} of package "
                             f"{p.package}): expected a callable factory, got {f!r}")
    return e.factory, e.provider


def model_provider(name: str, *, allow_import_paths: bool = True) -> ModelProvider:
    """The provider of ``name`` (for an import path: from the module, which is imported)."""
    if ":" in str(name):
        return load_factory(name, allow_import_paths=allow_import_paths)[1]
    e = _lookup(name)
    if e is None:
        raise _unknown(name)
    p = e.provider
    if p.source == "registered" and p.package is None:
        pkg, ver = _distribution_of_module(p.target.split(":")[0])
        p = ModelProvider(p.name, p.source, p.target, pkg, ver)
    return p


def resolve_path_params(factory, params: dict, base_dir) -> dict:
    """``params`` with the factory's path settings made absolute from ``base_dir``.

    ``factory.path_params`` lists the keys (dotted for nested tables). A relative string (or
    each relative string of a list) there becomes ``base_dir / value``; ``~`` is expanded.
    Returns a copy; ``params`` is not modified.
    """
    keys = getattr(factory, "path_params", ()) or ()
    if isinstance(keys, str):
        keys = (keys,)
    params = copy.deepcopy(dict(params))
    if base_dir is None:
        return params

    def fix(v):
        if isinstance(v, str) and v:
            p = Path(v).expanduser()
            return str(p if p.is_absolute() else Path(base_dir) / p)
        if isinstance(v, list):
            return [fix(x) for x in v]
        return v

    for key in keys:
        *parents, last = str(key).split(".")
        node = params
        for part in parents:
            node = node.get(part) if isinstance(node, dict) else None
        if isinstance(node, dict) and last in node:
            node[last] = fix(node[last])
    return params


def create_model(name: str, *, base_dir=None, allow_import_paths: bool = False,
                 **params) -> MicroModel:
    """Build the micro model ``name`` from plain parameters.

    Args:
        name: a built-in, registered or plug-in name, or (trusted scenes only) an import
            path ``module:factory``.
        base_dir: folder relative path settings (``factory.path_params``) are resolved from;
            the scene's folder when called for a scene. None: left as given (relative to
            the working directory).
        allow_import_paths: accept ``module:factory`` names (executes the module's code).
        **params: the factory's parameters.

    Raises:
        InputError: unknown name or key, bad value, a plug-in that cannot be loaded.
    """
    factory, _ = load_factory(name, allow_import_paths=allow_import_paths)
    resolved = resolve_path_params(factory, params, base_dir)
    model = factory(**resolved)
    # how to build it again (replay files, run records): the name and the plain parameters,
    # path settings resolved
    spec = {"name": name, "params": resolved}
    if allow_import_paths and ":" in name:
        spec["allow_import_paths"] = True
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
    if isinstance(clean, dict):
        _check_keys("clean", clean, {"merge_tol"})
        tol = _p.real("clean.merge_tol", clean.get("merge_tol", CLEAN_MERGE_TOL), 0.0, MAX_MERGE_TOL)
        net, report = clean_network(net, merge_tol=tol)
        log.info("network cleaned (merge_tol %g): %s", tol, report)
    elif _p.flag("clean", clean):
        net, report = clean_network(net, merge_tol=CLEAN_MERGE_TOL)
        log.info("network cleaned: %s", report)
    return net, report


#: the clean-up's default merge tolerance (RVE units): nodes closer than this are one node
CLEAN_MERGE_TOL = 1e-9
#: the largest merge tolerance a scene may ask for (a tenth of the unit RVE: beyond that the
#: clean-up would merge whole fibril segments, at 500 fibrils their median length is 0.03)
MAX_MERGE_TOL = 0.1


#: generated networks: at most this many fibrils (the paper's largest is about 1130; the
#: generator's cost and the RVE's memory grow with it)
MAX_FIBRILS = 100_000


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
                  "max_iter": (1, 100_000, False),
                  "max_iter_stabilized": (1, 100_000, False), "max_step": (0.0, 1e3, True),
                  "max_rotation": (0.0, 1e3, True), "max_dstretch": (0.0, 1e3, True),
                  "ls_max": (0, 100, False), "mu0": (0.0, 1e6, True),
                  "mu_first": (0.0, 1e6, True), "mu_reject": (0.0, 1e6, True),
                  "xtol": (0.0, 1.0, False),
                  "max_gap_closure": (0.0, 1.0, False), "kink_landing": (0.0, 1.0, False)}


def _newton_options(newton):
    """NewtonOptions from a plain table, every value type- and range-checked."""
    from .equilibrium import NewtonOptions
    newton = _p.table("newton", newton)
    kinds = {f.name: type(f.default) for f in fields(NewtonOptions)}
    _check_keys("newton", newton, kinds)
    out = {}
    for k, v in newton.items():
        lo, hi, lo_open = _NEWTON_RANGES.get(k, (0.0, float("inf"), False))
        out[k] = (_p.flag(f"newton.{k}", v) if kinds[k] is bool
                  else _p.integer(f"newton.{k}", v, lo, hi) if kinds[k] is int
                  else _p.real(f"newton.{k}", v, lo, hi, lo_open=lo_open))
    return NewtonOptions(**out)


def _no_free_node(net, where="network"):
    """InputError if the network has no free (interior) node: nothing to solve for."""
    if len(net.interior) == 0:
        raise InputError(f"{where}: the network has no free node after clean-up ({net.summary()}); "
                         f"expected a network with interior nodes (more fibrils, e.g. "
                         f"generate.fibrils >= 10), or the 'affine' model")


#: the network models' scene parameters: name -> check (``check(key, value) -> value``), by the
#: object they configure. The defaults are those of the constructors (:class:`~.laws.
#: ExponentialLaw`, :class:`~.laws.AngularSpring`, :class:`~.rve.NetworkRVE`,
#: :class:`~.affine.AffineNetwork`): a parameter a scene leaves out is not passed at all.
_LAW_PARAMS = {"alpha": lambda k, v: _p.real(k, v, 0.0, lo_open=True),
               "beta": lambda k, v: _p.real(k, v, 0.0, lo_open=True)}
_SPRING_PARAMS = {"K": lambda k, v: _p.real(k, v, 0.0),
                  "theta_barrier": lambda k, v: _p.real(k, v, 0.0)}
_RVE_PARAMS = {
    "rotation": lambda k, v: _p.choice(k, v, ("chord", "energy", "none")),
    "cap": lambda k, v: _parse_cap(v),
    "cap_offset": lambda k, v: _p.real(k, v, 0.0, 10.0),
    "averaging_length": lambda k, v: _p.real(k, v, 0.0, 1e6, lo_open=True),
    "fibril_density": lambda k, v: _p.real(k, v, 0.0, 1e12, lo_open=True),
    "newton": lambda k, v: _newton_options(v),
    "q_form": lambda k, v: _p.choice(k, v, ("objective", "paper")),
    "leave_saddles": _p.flag,
    "solver": lambda k, v: _p.choice(k, v, ("auto", "minimize", "newton", "stabilized")),
    "backend": lambda k, v: _p.choice(k, v, ("auto", "numba", "numpy")),
}
#: accepted (checked, unused) by the affine model, so that a scene can switch a region between
#: "network" and "affine" by changing the name only
_AFFINE_UNUSED = ("rotation", "cap_offset", "newton")       # and K, theta_barrier


def _density_length(params: dict, rve: dict, net) -> None:
    """Paper eq. 22: with ``fibril_density`` ρ given, ``rve["averaging_length"]`` becomes
    ``Σ L_R / ρ`` (``Σ L_R``: the micromesh's total fibril length, RVE units); the key
    ``fibril_density`` is removed from ``rve``. Raises InputError when both are given."""
    rho = rve.pop("fibril_density", None)
    if rho is None:
        return
    if "averaging_length" in params:
        raise InputError(f"network model: give averaging_length or fibril_density, not both "
                         f"(got averaging_length = {params['averaging_length']!r} and "
                         f"fibril_density = {params['fibril_density']!r})")
    total = net.total_length
    if not total > 0:
        raise InputError(f"network model: fibril_density needs a micromesh with fibrils, got "
                         f"a total fibril length of {total!r}")
    rve["averaging_length"] = total / rho
    log.info("averaging length %.6g from fibril_density %.6g (eq. 22: total fibril length "
             "%.6g RVE units)", rve["averaging_length"], rho, total)


def _given(params: dict, checks: dict) -> dict:
    """The checked values of the ``params`` that ``checks`` knows (the others are left out)."""
    return {k: checks[k](k, v) for k, v in params.items() if k in checks}


def network_settings(params: dict) -> dict:
    """The network model's settings from scene parameters, checked, with
    :class:`~.rve.NetworkRVE`'s defaults (and the laws') where a parameter is not given: ``law``,
    ``angular`` and every key of the RVE (``rotation``, ``cap``, ...). Keys that are not the
    model's settings (``network``, ``generate``, ``clean``) are ignored. For the whole-network
    reference, which takes the scene's network region as it is."""
    from dataclasses import fields as dc_fields

    from .laws import AngularSpring, ExponentialLaw
    from .rve import NetworkRVE

    defaults = {f.name: (f.default_factory() if callable(f.default_factory) else f.default)
                for f in dc_fields(NetworkRVE)}
    out = {k: defaults[k] for k in _RVE_PARAMS if k in defaults}
    out.update(_given(params, _RVE_PARAMS))
    if "fibril_density" in out:
        raise InputError(f"network settings: fibril_density = {out['fibril_density']!r} sets "
                         f"the averaging length per micromesh (eq. 22); here give "
                         f"averaging_length itself")
    out["law"] = ExponentialLaw(**_given(params, _LAW_PARAMS))
    out["angular"] = AngularSpring(**_given(params, _SPRING_PARAMS))
    return out


def _network_factory(network=None, generate=None, clean=True, **params):
    from .laws import AngularSpring, ExponentialLaw
    from .rve import NetworkRVE

    _check_keys("network model", params, {**_LAW_PARAMS, **_SPRING_PARAMS, **_RVE_PARAMS})
    law, spring = _given(params, _LAW_PARAMS), _given(params, _SPRING_PARAMS)
    rve = _given(params, _RVE_PARAMS)
    net, _ = build_network(network, generate, clean)
    _no_free_node(net)
    _density_length(params, rve, net)
    return NetworkRVE(net, law=ExponentialLaw(**law), angular=AngularSpring(**spring), **rve)


def _affine_factory(network=None, generate=None, clean=True, **params):
    from .affine import AffineNetwork
    from .laws import ExponentialLaw

    used = ("cap", "averaging_length", "fibril_density")
    _check_keys("affine model", params, {**_LAW_PARAMS, **_SPRING_PARAMS,
                                         **{k: _RVE_PARAMS[k] for k in used + _AFFINE_UNUSED}})
    law = _given(params, _LAW_PARAMS)
    _given(params, _SPRING_PARAMS)                                  # checked, unused
    rest = _given(params, {k: _RVE_PARAMS[k] for k in used + _AFFINE_UNUSED})
    net, _ = build_network(network, generate, clean)
    _density_length(params, rest, net)
    kw = {k: rest[k] for k in ("cap", "averaging_length") if k in rest}
    if kw.get("cap") == "macro":            # the macro stretch cap is the network model's
        kw["cap"] = None
    return AffineNetwork(net, law=ExponentialLaw(**law), **kw)


def _neo_hookean_factory(**params):
    from .analytic import NeoHookean
    for k, v in params.items():     # numbers, or pairs of numbers (q0, b, a): never booleans
        if isinstance(v, (list, tuple)):
            for i, x in enumerate(v):
                _p.real(f"{k}[{i}]", x)
        else:
            _p.real(k, v)
    return NeoHookean(**params)


# the network file is a path setting: resolved from the scene's folder (create_model)
_network_factory.path_params = ("network",)
_affine_factory.path_params = ("network",)

_register_builtin("network", _network_factory)
_register_builtin("affine", _affine_factory)
_register_builtin("neo-hookean", _neo_hookean_factory)

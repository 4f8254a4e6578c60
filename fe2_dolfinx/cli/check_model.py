"""``fe2 check-model NAME``: the conformance check of a micro model, from the command line.

Builds the model ``NAME`` through the registry (a built-in, an installed plug-in's entry point,
or with ``--allow-import-paths`` a ``module:factory``) from ``--set KEY=VALUE`` parameters (TOML
values, as in a scene's ``[regions.params]``), evaluates it at random kinematics near the
identity and runs :func:`fe2_dolfinx.micro.conformance.check_micro_model`: the state, the
declared extras, the optional geometry, tangents against finite differences, objectivity and
batch = one by one. Exit status 0 when every check passes, 1 otherwise (each failure printed).
Numpy only: no dolfinx needed.
"""
from __future__ import annotations

import tomllib

from ..errors import InputError

__all__ = ["add_parser"]


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "check-model", help="check a micro model against the protocol (conformance)",
        description="Run the micro-model conformance check (state, extras, geometry, tangents, "
                    "objectivity, batching) on a model of the registry.")
    p.add_argument("name", help="model name (built-in, plug-in entry point, or module:factory)")
    p.add_argument("--set", dest="params", action="append", default=[], metavar="KEY=VALUE",
                   help="a model parameter as a TOML value (repeatable), e.g. "
                        "'generate={fibrils=30, seed=1}'")
    p.add_argument("--points", type=int, default=3, help="points evaluated together (default 3)")
    p.add_argument("--strain", type=float, default=0.05,
                   help="size of the random F - I (default 0.05)")
    p.add_argument("--seed", type=int, default=0, help="seed of the random kinematics")
    p.add_argument("--no-H", action="store_true",
                   help="F only, even for a model that supports H")
    p.add_argument("--allow-import-paths", action="store_true",
                   help="accept NAME = 'module:factory' (runs that module's code)")
    p.set_defaults(func=run)


def _params(items) -> dict:
    out = {}
    for item in items:
        key, sep, val = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise InputError(f"--set: expected KEY=VALUE, got {item!r}")
        try:
            out[key] = tomllib.loads(f"v = {val}")["v"]
        except tomllib.TOMLDecodeError:
            raise InputError(f"--set {key}: expected a TOML value (number, true/false, "
                             f"\"text\", [list] or {{table}}), got {val!r}") from None
    return out


def run(args) -> int:
    import numpy as np

    from ..micro.conformance import check_micro_model
    from ..micro.protocol import Kinematics
    from ..micro.registry import create_model

    if args.points < 1:
        raise InputError(f"--points: expected an integer >= 1, got {args.points}")
    model = create_model(args.name, allow_import_paths=args.allow_import_paths,
                         **_params(args.params))
    rng = np.random.default_rng(args.seed)
    n = args.points
    F = np.eye(2) + args.strain * rng.standard_normal((n, 2, 2))
    H = None
    if getattr(model, "supports_H", False) and not args.no_H:
        H = 0.1 * rng.standard_normal((n, 2, 2, 2))
        H = 0.5 * (H + np.swapaxes(H, 2, 3))        # symmetric in its last two indices
    rep = check_micro_model(model, Kinematics(F, H), raise_on_failure=False)
    for key, err in sorted(rep.errors.items()):
        print(f"  {key:16s} {err:.2e}")
    if rep.ok:
        print(f"{args.name}: conforms ({n} points{', with H' if H is not None else ''})")
        return 0
    for f in rep.failures:
        print(f"FAIL {f}")
    print(f"{args.name}: {len(rep.failures)} failure(s)")
    return 1

"""``fe2 dns SCENE.toml``: the whole-network reference of a scene (one network filling the
sample, gripped as the scene grips it, solved by the micro engine).

    fe2 dns SCENE [--set KEY=VALUE ...] [--out DIR] [--seed S] [--check] [--plot]

SCENE and ``--set`` as for ``fe2 run``. The sample is the scene's rectangle, filled at the
region's fibril count per averaging area (``docs/theory.md`` §10). Outputs: ``forces.csv``
(grip forces in FE²'s units), ``probe.csv`` (central element), ``run.json``, ``network.npz``,
``state_NNNN.npz``. Serial (the engine is not parallel): do not start it under mpirun.
"""
from __future__ import annotations

import argparse
import logging

log = logging.getLogger(__name__)

__all__ = ["add_parser"]


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "dns", help="the whole-network reference of a scene",
        description="One fibril network filling the scene's sample at the micromesh's density, "
                    "grown by the same law, gripped as the scene grips it (free edges free), "
                    "solved by the micro engine: the ground truth for FE²'s own error.")
    p.add_argument("scene", help="scene .toml file, or the name of a packaged scene")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scene key (TOML value), e.g. mesh.size=[0.6,1.0]")
    p.add_argument("--out", default=None, help="output folder (default out_<scene>_dns)")
    p.add_argument("--seed", type=int, default=None,
                   help="the sample network's generator seed (default: derived from the "
                        "region's, derived_seed(seed, 'sample', 0))")
    p.add_argument("--backend", choices=("auto", "numba", "numpy"), default=None,
                   help="micro engine backend (default: the region's, else auto)")
    p.add_argument("--density", choices=("length", "nucleation"), default="length",
                   help="match the sample's fibril length per area to the RVE law's (default), "
                        "or use the RVE's fibril count per averaging area as it is")
    p.add_argument("--plot", action="store_true", help="draw the deformed network at the end")
    p.add_argument("--resume", action="store_true",
                   help="go on with the stopped run in --out from its latest saved equilibrium "
                        "(same scene and sample; its outputs up to there are kept)")
    p.add_argument("--check", action="store_true",
                   help="build the sample network, print its statistics and stop")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import json

    from ..scenes import load_scene
    from ..scenes.dns import dns_from_scene, run_dns
    scene = load_scene(args.scene, args.overrides, create_models=False)
    if args.check:
        _, _, info = dns_from_scene(scene, seed=args.seed, backend=args.backend,
                                    density=args.density)
        print(json.dumps({k: v for k, v in info.items() if k != "clean"}, indent=1))
        return 0
    if args.resume and not args.out:
        log.error("fe2 dns --resume: give the stopped run's folder with --out")
        return 2
    res = run_dns(scene, args.out, seed=args.seed, plot=args.plot, backend=args.backend,
                  density=args.density, resume=args.resume)
    if res.failed:
        log.error("whole network: %s (outputs so far in %s)", res.failed, res.outdir)
        return 1
    last = res.steps[-1] if res.steps else None
    if last is not None:
        log.info("done: %d steps, load %.6g, grip forces %s, outputs in %s", len(res.steps),
                 last.load, {k: round(v[0], 6) for k, v in last.reactions.items()}, res.outdir)
    return 0

"""``fe2 study``: studies of a scene, each run its own process.

    fe2 study speed-error STUDY_OR_SCENE.toml [--quick] [--out DIR] [--only NAME ...]
                                              [--set KEY=VALUE ...] [--ranks P]
                                              [--reference NAME] [--report]
    fe2 study ensemble SCENE [SCENE ...] --seeds K [--points N] [--out DIR]
                                              [--set KEY=VALUE ...] [--ranks P]

``speed-error``: the variants of a study file (or the default list for a scene file) against
the reference (the whole network of the sample, or a variant); writes ``table.csv``,
``table.md``, ``cost_error.png``, ``study.json``. ``--reference``: the study's reference
replaced by "dns" or a variant (with ``--report``: the same runs measured against another
reference, e.g. the finest ensemble at strains the whole network has not reached).
``--quick``: the study's ``[quick]`` subset (CI size). Calling it again reuses the runs already
completed. ``ensemble``: each scene K times with derived seeds; mean and spread of grip force,
central γ and φ, and the force ratios to the first scene; writes ``ensemble.csv``,
``ensemble.json`` and band figures. See ``fe2_dolfinx/scenes/study.py``.
"""
from __future__ import annotations

import argparse
import logging

log = logging.getLogger(__name__)

__all__ = ["add_parser"]


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("study", help="speed-against-error studies, ensembles of runs",
                              description="Studies of a scene (each run its own process).")
    sub = p.add_subparsers(dest="study", metavar="<study>")
    s = sub.add_parser("speed-error", help="variants against a reference: cost and error",
                       description="Run a list of variants of a scene against a reference "
                                   "(the whole network, or the finest ensemble) and write a "
                                   "table of cost and error and a log-log figure.")
    s.add_argument("study_file", help="study .toml (a [study] table) or a scene file / name")
    s.add_argument("--quick", action="store_true", help="the study's quick subset (CI)")
    s.add_argument("--out", default=None, help="output folder (default out_study_<name>)")
    s.add_argument("--only", nargs="+", default=None, metavar="NAME",
                   help="run these variants only (and the reference)")
    s.add_argument("--set", dest="overrides", action="append", default=[],
                   metavar="KEY=VALUE", help="override a scene key for every run "
                   "(regions[*].KEY: every region)")
    s.add_argument("--ranks", type=int, default=None, help="MPI ranks per FE² run")
    s.add_argument("--list", action="store_true", help="list the variants and stop")
    s.add_argument("--reference", default=None, metavar="NAME",
                   help="measure against this instead of the study's reference: \"dns\" (the "
                        "whole network) or a variant name")
    s.add_argument("--report", action="store_true",
                   help="run nothing: the tables from the runs already in --out, running or "
                        "stopped ones included (their status and forces so far)")
    s.set_defaults(func=_speed_error)
    e = sub.add_parser("ensemble", help="the same scene(s) with K seeds: mean and spread",
                       description="Run each scene K times with derived micromesh seeds and "
                                   "write the mean and spread (bands) of grip force, the "
                                   "central element's γ and φ, and the force ratios to the "
                                   "first scene.")
    e.add_argument("scenes", nargs="+", help="scene files or packaged names")
    e.add_argument("--seeds", type=int, required=True, help="members K")
    e.add_argument("--points", type=int, default=10, help="loads on the common grid")
    e.add_argument("--out", default=None, help="output folder")
    e.add_argument("--set", dest="overrides", action="append", default=[],
                   metavar="KEY=VALUE", help="override a scene key for every run "
                   "(regions[*].KEY: every region of each scene)")
    e.add_argument("--ranks", type=int, default=1, help="MPI ranks per run")
    e.set_defaults(func=_ensemble)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def _speed_error(args: argparse.Namespace) -> int:
    from ..scenes.study import load_study, run_speed_error
    study = load_study(args.study_file, quick=args.quick, overrides=args.overrides,
                       reference=args.reference)
    if args.ranks:
        study.ranks = int(args.ranks)
    if args.list:
        for v in study.variants:
            print(f"{v.name:24s} {v.group:18s} runs {v.seeds}  {' '.join(v.set)}")
        print(f"reference: {study.reference}; strains {study.strains}; set {study.set}")
        return 0
    res = run_speed_error(study, args.out, only=args.only, report=args.report)
    log.info("study %s done: %d rows; table in %s", study.name, len(res["table"]),
             args.out or f"out_study_{study.name}")
    return 0


def _ensemble(args: argparse.Namespace) -> int:
    from ..scenes.study import run_ensemble
    res = run_ensemble(args.scenes, args.seeds, args.out, args.overrides, args.ranks,
                       args.points)
    log.info("ensemble done: %s", res.get("figures"))
    return 0

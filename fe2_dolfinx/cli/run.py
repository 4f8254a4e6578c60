"""``fe2 run SCENE.toml``: run an FE² scene (also under ``mpirun -n P fe2 run ...``).

    fe2 run SCENE [--set KEY=VALUE ...] [--out DIR] [--check] [--resume RUN]
                  [--allow-import-paths]

SCENE is a scene file or the name of a packaged scene (``fe2 run case2_small``). ``--set``
overrides any scene key before validation (TOML values: ``--set mesh.divisions=[9,15]``,
``--set regions[0].params.K=0.01``). ``--check`` validates the scene (and builds its micro
models) without running. The scene is validated completely before any FE work starts.
``--resume RUN`` goes on from the checkpoint (``checkpoint.npz``, written after every accepted
step) of an earlier run of the same scene, into a new ``--out`` folder.
``--allow-import-paths`` lets a region name its model as ``module:factory``: that imports and
runs code the scene chose, so use it for scenes you trust only (installed plug-ins need no flag:
they are found by entry point, ``docs/plugins.md``).
"""
from __future__ import annotations

import argparse
import logging

log = logging.getLogger(__name__)

__all__ = ["add_parser"]


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "run", help="run an FE² scene file",
        description="Run an FE² scene: mesh, regions with micro models, grips, load path, "
                    "solver options, outputs (XDMF fields, forces.csv, run.json).")
    p.add_argument("scene", help="scene .toml file, or the name of a packaged scene")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scene key (TOML value), e.g. mesh.divisions=[9,15]")
    p.add_argument("--out", default=None, help="output folder (default: scene output.dir, "
                                                "else out_<scene name>)")
    p.add_argument("--check", action="store_true", help="validate the scene and stop")
    p.add_argument("--resume", default=None, metavar="RUN",
                   help="continue from the checkpoint of an earlier run of this scene (its "
                        "folder or checkpoint.npz); --out must be a new folder")
    p.add_argument("--allow-import-paths", action="store_true",
                   help="trust the scene: accept models named 'module:factory' (runs that "
                        "code); installed plug-ins need no flag")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..scenes import load_scene

    scene = load_scene(args.scene, args.overrides,         # SceneError before any work
                       allow_import_paths=args.allow_import_paths)
    if scene.tables["mesh"]["type"] == "gmsh":
        scene.mesh_file()                                    # a missing mesh file, too
    if args.check:
        log.info("scene %s: valid (%d regions, %d bcs)", scene.name, len(scene.regions),
                 len(scene.bcs))
        return 0
    from mpi4py import MPI

    from ..scenes.runner import run_scene
    res = run_scene(scene, MPI.COMM_WORLD, args.out, resume=args.resume)
    if MPI.COMM_WORLD.rank == 0 and res.records:
        last = res.records[-1]
        log.info("done: %d steps, lam %.6g, outputs in %s", len(res.records), last.load,
                 res.writer.outdir)
    return 0

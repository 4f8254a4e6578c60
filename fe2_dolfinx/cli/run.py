"""``fe2 run SCENE.toml``: run an FE² scene (also under ``mpirun -n P fe2 run ...``).

    fe2 run SCENE [--set KEY=VALUE ...] [--out DIR] [--check] [--resume RUN] [--allow-geo]
                  [--allow-import-paths]

SCENE is a scene file or the name of a packaged scene (``fe2 run case2_small``). ``--set``
overrides any scene key before validation (TOML values: ``--set mesh.divisions=[9,15]``,
``--set regions[0].params.K=0.01``). ``--check`` validates the scene (and builds its micro
models, finds the mesh file, checks the PETSc options against PETSc and the output folder)
without running. The scene is validated completely before any FE work starts.
``--resume RUN`` goes on from the checkpoint (``checkpoint.npz``, written after every accepted
step) of an earlier run of the same scene, into a new ``--out`` folder. ``--allow-geo`` lets
``mesh.file`` name a gmsh ``.geo`` script that is not one of the packaged meshes: a script
can run any command (``docs/security.md``); a ``.msh`` file is read as data.
``--allow-import-paths`` lets a region name its model as ``module:factory``: that imports and
runs code the scene chose, so use it for scenes you trust only (installed plug-ins need no flag:
they are found by entry point, ``docs/plugins.md``).

Exit status: 0 completed (every committed micro equilibrium stable, or a model that does not
judge stability), 3 completed with unstable committed micro equilibria (the answer is not
unique: said in the log and in ``run.json``'s ``verdict`` and ``unstable``), 2 bad input,
1 the load path failed.
"""
from __future__ import annotations

import argparse
import logging

log = logging.getLogger(__name__)

__all__ = ["add_parser", "EXIT_UNSTABLE"]

#: exit status of a run that completed with unstable committed micro equilibria
EXIT_UNSTABLE = 3


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "run", help="run an FE² scene file",
        description="Run an FE² scene: mesh, regions with micro models, grips, load path, "
                    "solver options, outputs (XDMF fields, forces.csv, run.json). Exit status "
                    f"0 completed, {EXIT_UNSTABLE} completed with unstable micro equilibria, "
                    "2 bad input, 1 failed.")
    p.add_argument("scene", help="scene .toml file, or the name of a packaged scene")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scene key (TOML value), e.g. mesh.divisions=[9,15]")
    p.add_argument("--out", default=None, help="output folder (default: scene output.dir, "
                                                "else out_<scene name>)")
    p.add_argument("--check", action="store_true", help="validate the scene and stop")
    p.add_argument("--resume", default=None, metavar="RUN",
                   help="continue from the checkpoint of an earlier run of this scene (its "
                        "folder or checkpoint.npz); --out must be a new folder")
    p.add_argument("--allow-geo", action="store_true",
                   help="run a gmsh .geo script named by mesh.file (a script can run any "
                        "command; packaged meshes and .msh files need no flag)")
    p.add_argument("--allow-import-paths", action="store_true",
                   help="trust the scene: accept models named 'module:factory' (runs that "
                        "code); installed plug-ins need no flag")
    p.set_defaults(func=run)


def _check(scene, args) -> None:
    """What ``--check`` adds to the validation (the mesh file is found for every run): the
    PETSc options, the output folder and the checkpoint to resume from (each an InputError
    naming it)."""
    from ..macro.checkpoint import checkpoint_path, read_meta
    from ..macro.petsc_options import check_petsc_options
    from ..scenes.runner import check_output_dir
    from mpi4py import MPI
    check_petsc_options(scene.snes_options(), parallel=MPI.COMM_WORLD.size > 1)
    check_output_dir(args.out or scene.output_dir())
    if args.resume is not None:
        read_meta(checkpoint_path(args.resume))


def run(args: argparse.Namespace) -> int:
    from ..scenes import load_scene

    scene = load_scene(args.scene, args.overrides, allow_geo=args.allow_geo,   # SceneError
                       allow_import_paths=args.allow_import_paths)
    if scene.tables["mesh"]["type"] == "gmsh":
        scene.mesh_file()                                    # a missing mesh file, too
    if args.check:
        _check(scene, args)
        log.info("scene %s: valid (%d regions, %d bcs)", scene.name, len(scene.regions),
                 len(scene.bcs))
        return 0
    from mpi4py import MPI

    from ..scenes.runner import run_scene
    res = run_scene(scene, MPI.COMM_WORLD, args.out, resume=args.resume)
    rec = res.writer.record
    if rec.get("verdict") == "unstable":
        u = rec["unstable"]
        if MPI.COMM_WORLD.rank == 0:
            log.warning("finished, NOT a unique answer: %d of %d steps committed unstable micro "
                        "equilibria (up to %d points; run.json verdict 'unstable'); outputs in "
                        "%s", u["steps"], len(rec["steps"]), u["max_points"], res.writer.outdir)
        return EXIT_UNSTABLE
    if MPI.COMM_WORLD.rank == 0 and res.records:
        last = res.records[-1]
        log.info("done: %d steps, lam %.6g, outputs in %s", len(res.records), last.load,
                 res.writer.outdir)
    return 0

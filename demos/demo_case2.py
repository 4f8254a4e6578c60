# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: light
# ---

# # Scene 2 (the paper's Case 2): a cross-loaded tissue equivalent in uniaxial extension
#
# Chandran & Barocas stretch a 3 mm (x) × 5 mm (y) collagen gel whose fibrils lie nearly
# perpendicular to the stretch (von Mises κ = 0.3 about 88°), to 1.5 mm (50 % engineering
# strain), with the left edge clamped and the right edge gripped (U_X = U, U_Y = 0), the long
# edges free. Every Gauss point of a 9 × 15 quad mesh carries the same 500-fibril micromesh with
# a small rotational stiffness K = 0.005. The figures of the paper (Figs. 5-6):
#
# * grip force vs strain, with the retardation proxy γ and its components γ_xx, γ_yy of the
#   central element (``force_retardation.png``);
# * the extinction angle components cos φ, sin φ of the central element
#   (``extinction_angle.png``);
# * the deformed mesh with each element's deformed micromesh drawn inside it
#   (``deformed_micromeshes_stepNNNN.png``) and three micromeshes enlarged
#   (``rve_closeups_stepNNNN.png``).
#
# The paper-resolution scene is ``fe2_dolfinx/scenes/case2.toml`` (``--full``). This script's
# default is the **reduced** size ``case2_reduced.toml``, which finishes in a few minutes on 2
# cores; ``--tiny`` (``case2_tiny.toml``) is the test size. The three are packaged scene files
# (``fe2 run case2_tiny`` runs the same scene without the snapshots). Nothing is tuned toward
# the paper's picture: the choices and their reasons are in ``docs/results.md``.
#
# Run: ``mpirun -n 2 .venv/bin/python demos/demo_case2.py [--tiny|--full] [--out DIR]``
# (or serially). Outputs: the run folder (XDMF, forces.csv, run.json, snapshots/) plus the PNGs
# and ``demo_summary.json``.

# +
from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path

import numpy as np

import fe2_dolfinx.scenes

#: the packaged scene files
SCENES = Path(fe2_dolfinx.scenes.__file__).resolve().parent

#: loads of the deformed-micromesh snapshots before the end (the paper's 1/3 and 2/3 of the
#: extension: 10 / 20 % in Case 3, 0.5 / 1 mm in Case 2); the load path lands on them exactly
#: (``load.stops``), so the drawings are at these strains and not at the first step past them
SNAPSHOT_LOADS = (1 / 3, 2 / 3)
#: the scene file of each size
SCENE_FILES = {"tiny": "case2_tiny.toml", "reduced": "case2_reduced.toml", "full": "case2.toml"}


def parse(argv=None):
    p = argparse.ArgumentParser(description="Scene 2 (Case 2): cross-loaded TE, FE²")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--tiny", action="store_true", help="test size (seconds)")
    g.add_argument("--full", action="store_true", help="the paper's resolution (case2.toml)")
    p.add_argument("--out", default=None, help="output folder (default out_demo_case2[_tiny|_full])")
    p.add_argument("--mesh", type=int, nargs=2, default=None, metavar=("NX", "NY"))
    p.add_argument("--fibrils", type=int, default=None)
    p.add_argument("--seed", type=int, default=None, help="micromesh generator seed")
    p.add_argument("--K", type=float, default=None, help="rotational stiffness")
    p.add_argument("--rotation", choices=("chord", "energy"), default=None)
    p.add_argument("--extension", type=float, default=None, help="grip displacement (mm)")
    p.add_argument("--model", choices=("network", "affine"), default="network")
    p.add_argument("--set", dest="overrides", action="append", default=[],
                   help="any further scene override KEY=VALUE")
    p.add_argument("--leave-saddles", action="store_true",
                   help="replace the micro saddle points Newton converges to by the stable "
                        "state next to them (energy rotation; NetworkRVE.leave_saddles)")
    p.add_argument("--micro-solver", choices=("newton", "minimize"), default=None,
                   help="first solve of each micro evaluation (NetworkRVE.solver; 'minimize' "
                        "needs the energy rotation); default: the scene's, auto = minimize with "
                        "the energy rotation, newton with chord")
    p.add_argument("--no-plots", action="store_true")
    p.add_argument("--resume", default=None, metavar="RUN",
                   help="go on from the checkpoint of an earlier run of the same scene (its "
                        "folder); --out must be a new folder")
    return p.parse_args(argv)
# -

# ## The scene
#
# The scene file of the chosen size, with the command line's choices (mesh, fibrils, extension,
# rotation model, ...) set in the scene's table before it is validated, so the run record
# (``run.json``) says exactly what ran; ``--set KEY=VALUE`` reaches any other key.

# +
def scene_changes(raw: dict, a) -> list[str]:
    """Set the command line's choices in the scene table ``raw`` (in place).

    Returns:
        The changes as ``key = value`` lines, for the demo's summary.
    """
    reg = raw["regions"][0]
    params = reg["params"]
    changes = []

    def put(table: dict, key: str, value, name: str) -> None:
        table[key] = value
        changes.append(f"{name} = {value!r}")

    if a.mesh is not None:
        put(raw["mesh"], "divisions", list(a.mesh), "mesh.divisions")
    for key, value in (("fibrils", a.fibrils), ("seed", a.seed)):
        if value is not None:
            put(params["generate"], key, value, f"regions[0].params.generate.{key}")
    if a.extension is not None:
        put(raw["bcs"][1], "displacement", [a.extension, 0.0], "bcs[1].displacement")
    put(raw.setdefault("load", {}), "stops", list(SNAPSHOT_LOADS), "load.stops")
    if a.model == "affine":
        # the affine model: same micromesh and law, nodes follow F (no K, no rotation, no Q)
        put(reg, "model", "affine", "regions[0].model")
        for key in ("use_Q", "higher_order"):
            put(raw.setdefault("physics", {}), key, False, f"physics.{key}")
        for key in ("K", "rotation", "newton"):
            params.pop(key, None)
    else:
        for key, value in (("K", a.K), ("rotation", a.rotation), ("solver", a.micro_solver),
                           ("leave_saddles", True if a.leave_saddles else None)):
            if value is not None:
                put(params, key, value, f"regions[0].params.{key}")
    return changes
# -

# ## Running it
#
# ``run_demo`` is collective: every rank calls it (the tests call it in-process under
# ``mpirun``). The snapshot hook (:mod:`fe2_dolfinx.macro.snapshots`) keeps the central
# element's birefringence proxies every step and every element's deformed micromesh at 1/3,
# 2/3 and the end of the path. A load path that fails is reported, not hidden: the outputs hold
# the last converged state and the summary says where it stopped.

# +
def run_demo(argv=None, comm=None) -> dict:
    from mpi4py import MPI

    from fe2_dolfinx.errors import LoadStepError
    from fe2_dolfinx.macro.snapshots import MicroSnapshots
    from fe2_dolfinx.scenes import postprocess as pp
    from fe2_dolfinx.scenes.runner import run_scene
    from fe2_dolfinx.scenes.schema import apply_override, parse_scene
    import tomllib

    comm = comm or MPI.COMM_WORLD
    a = parse(argv)
    size = "tiny" if a.tiny else "full" if a.full else "reduced"
    out = Path(a.out or (f"out_demo_case2" + ("" if size == "reduced" else f"_{size}")
                         + ("_affine" if a.model == "affine" else "")))
    path = SCENES / SCENE_FILES[size]
    raw = tomllib.loads(path.read_text())
    ov = scene_changes(raw, a)
    for o in a.overrides:             # the user's own --set KEY=VALUE
        apply_override(raw, o)
    ov += list(a.overrides)
    scene = parse_scene(raw, path)
    snaps = MicroSnapshots(out, at_loads=SNAPSHOT_LOADS + (1.0,), previous=a.resume)
    t0 = time.perf_counter()
    failure = None
    try:
        run_scene(scene, comm, out, on_step=[snaps], resume=a.resume)
    except LoadStepError as exc:
        failure = str(exc)
    snaps.final(comm=comm)
    snaps.close()
    wall = time.perf_counter() - t0
    comm.barrier()
    summary = None
    if comm.rank == 0:
        summary = pp.run_summary(out)
        summary.update(size=size, overrides=ov, wall_demo_s=wall, failure=failure,
                       out=str(out), target=scene.tables["load"]["target"])
        if not a.no_plots:
            summary["figures"] = [str(p) for p in pp.postprocess_run(out, all_snapshots=True)]
        (out / "demo_summary.json").write_text(json.dumps(summary, indent=1))
    return comm.bcast(summary, root=0)
# -

# ## Checks
#
# Every load step converged (or the failure is reported), and the grip force rises with the
# extension (uniaxial extension of a tension-only network: a drop would be a solver artefact).

# +
def check(summary: dict) -> None:
    from fe2_dolfinx.scenes import postprocess as pp
    if summary["failure"]:
        raise AssertionError(f"load path failed at strain {summary['final_strain']:.3f}: "
                             f"{summary['failure']}")
    assert summary["status"] == "completed", summary["status"]
    # the load path reached its target (1 unless --set load.target=... shortened it)
    assert summary["load"] > summary["target"] - 1e-9, (summary["load"], summary["target"])
    f = pp.read_forces(summary["out"])
    dF = np.diff(f["F"])
    assert np.all(dF > -1e-6 * max(1.0, np.abs(f["F"]).max())), \
        f"grip force not monotone in extension: {f['F']}"
    print(f"checks passed: {summary['steps']} steps converged, force monotone "
          f"(final {summary['final_force']:.4g} at strain {summary['final_strain']:.3f})")


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    for name in ("fe2_dolfinx.micro", "fe2_dolfinx.micro.registry"):
        logging.getLogger(name).setLevel(logging.WARNING)
    s = run_demo()
    from mpi4py import MPI
    if MPI.COMM_WORLD.rank == 0:
        keys = ("size", "status", "wall_s", "ranks", "steps", "snes_iterations",
                "micro_iterations", "micro_failures", "cutbacks", "q_ratio_max", "final_strain",
                "final_force")
        print(json.dumps({k: s[k] for k in keys}))
        check(s)
# -

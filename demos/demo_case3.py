# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: light
# ---

# # Scene 3 (the paper's Case 3): a wound in normal skin in uniaxial extension
#
# Chandran & Barocas compare three square samples pulled to 30 % along x with the grips of
# Case 2 (left edge clamped, right edge U_X = U, U_Y = 0): all normal skin (micromesh from a von
# Mises distribution, mean 52.1°, κ = 0.832), all wound (mean 0°, κ = 1.51), and normal skin
# with the central 5 × 5 of 11 × 11 elements wound; about 550 fibrils per micromesh, one
# micromesh per tissue type. Figures (paper Figs. 7-9):
#
# * force vs grip displacement of the three (``force_curves.png``) and the force ratios at the
#   end of the path (``demo_summary.json``);
# * the deformed meshes at 1/3, 2/3 and all of the extension (10/20/30 % at full size) with the
#   wound region shaded and each element's micromesh drawn in it
#   (``<run>/deformed_micromeshes_stepNNNN.png``);
# * the deformed micromeshes at the middle, the middle of a free surface and a corner
#   (``<run>/rve_closeups_stepNNNN.png``).
#
# The paper gives no size for the square: the scenes (``case3_*.toml``) take 10 mm (our
# choice; docs/results.md). The wound region is a box in physical coordinates (x, y in
# [2.727, 7.273] mm, the central 5 × 5 cells of 11 × 11); on a coarser mesh the cells whose
# midpoints lie in that box are wound (the central 3 × 3 of 5 × 5, the central cell of 3 × 3).
#
# Run: ``mpirun -n 2 .venv/bin/python demos/demo_case3.py [--tiny|--full] [--out DIR]
# [--only normal,wound,mixed]``.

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
KINDS = ("normal", "wound", "mixed")
#: the scene file of a sample at each size: case3_<kind>_tiny.toml, case3_<kind>_reduced.toml,
#: case3_<kind>.toml (full)
SUFFIX = {"tiny": "_tiny", "reduced": "_reduced", "full": ""}


def parse(argv=None):
    p = argparse.ArgumentParser(description="Scene 3 (Case 3): wound in normal skin, FE²")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--tiny", action="store_true", help="test size (seconds)")
    g.add_argument("--full", action="store_true", help="the paper's resolution (case3_*.toml)")
    p.add_argument("--out", default=None, help="output folder (default out_demo_case3[_tiny|_full])")
    p.add_argument("--only", default=",".join(KINDS), help="comma-separated subset of "
                                                           "normal,wound,mixed")
    p.add_argument("--mesh", type=int, nargs=2, default=None, metavar=("NX", "NY"))
    p.add_argument("--fibrils", type=int, default=None)
    p.add_argument("--seed-offset", type=int, default=0, help="added to both generator seeds")
    p.add_argument("--K", type=float, default=None)
    p.add_argument("--rotation", choices=("chord", "energy"), default=None)
    p.add_argument("--extension", type=float, default=None, help="grip displacement (mm)")
    p.add_argument("--leave-saddles", action="store_true",
                   help="replace the micro saddle points Newton converges to by the stable "
                        "state next to them (energy rotation; NetworkRVE.leave_saddles)")
    p.add_argument("--micro-solver", choices=("newton", "minimize"), default=None,
                   help="first solve of each micro evaluation (NetworkRVE.solver; 'minimize' "
                        "needs the energy rotation); default: the scene's, auto = minimize with "
                        "the energy rotation, newton with chord")
    p.add_argument("--no-plots", action="store_true")
    p.add_argument("--resume", default=None, metavar="RUN",
                   help="go on from the checkpoints of an earlier run (its top folder, holding "
                        "normal/, wound/, mixed/); --out must be a new folder")
    return p.parse_args(argv)
# -

# ## The scenes
#
# Each run is its packaged scene file of the chosen size, with the command line's choices set
# region by region in the scene's table before it is validated, so the mixed run uses exactly
# the two micromeshes of the homogeneous runs.

# +
def scene_changes(raw: dict, a) -> list[str]:
    """Set the command line's choices in the scene table ``raw`` (in place).

    Returns:
        The changes as ``key = value`` lines, for the demo's summary.
    """
    changes = []

    def put(table: dict, key: str, value, name: str) -> None:
        table[key] = value
        changes.append(f"{name} = {value!r}")

    if a.mesh is not None:
        put(raw["mesh"], "divisions", list(a.mesh), "mesh.divisions")
    if a.extension is not None:
        put(raw["bcs"][1], "displacement", [a.extension, 0.0], "bcs[1].displacement")
    put(raw.setdefault("load", {}), "stops", list(SNAPSHOT_LOADS), "load.stops")
    for i, reg in enumerate(raw["regions"]):
        params, gen = reg["params"], reg["params"]["generate"]
        if a.fibrils is not None:
            put(gen, "fibrils", a.fibrils, f"regions[{i}].params.generate.fibrils")
        if a.seed_offset:
            put(gen, "seed", gen["seed"] + a.seed_offset, f"regions[{i}].params.generate.seed")
        for key, value in (("K", a.K), ("rotation", a.rotation), ("solver", a.micro_solver),
                           ("leave_saddles", True if a.leave_saddles else None)):
            if value is not None:
                put(params, key, value, f"regions[{i}].params.{key}")
    return changes


def run_one(a, kind, out, comm):
    import tomllib

    from fe2_dolfinx.errors import LoadStepError
    from fe2_dolfinx.macro.snapshots import MicroSnapshots
    from fe2_dolfinx.scenes.runner import run_scene
    from fe2_dolfinx.scenes.schema import parse_scene
    size = "tiny" if a.tiny else "full" if a.full else "reduced"
    path = SCENES / f"case3_{kind}{SUFFIX[size]}.toml"
    raw = tomllib.loads(path.read_text())
    ov = scene_changes(raw, a)
    scene = parse_scene(raw, path)
    prev = None if a.resume is None else Path(a.resume) / kind
    if prev is not None and not prev.exists():
        # the earlier run stopped before this sample began: it starts from the beginning
        logging.getLogger(__name__).info("resume: %s has no %s/ (not started there): "
                                         "running it from the start", a.resume, kind)
        prev = None
    snaps = MicroSnapshots(out, at_loads=SNAPSHOT_LOADS + (1.0,), previous=prev)
    failure = None
    try:
        run_scene(scene, comm, out, on_step=[snaps], resume=prev)
    except LoadStepError as exc:
        failure = str(exc)
    snaps.final(comm=comm)
    snaps.close()
    return size, ov, failure
# -

# ## Running the three samples
#
# ``run_demo`` is collective (the tests call it in-process under ``mpirun``).

# +
def run_demo(argv=None, comm=None) -> dict:
    from mpi4py import MPI

    from fe2_dolfinx.scenes import postprocess as pp
    comm = comm or MPI.COMM_WORLD
    a = parse(argv)
    kinds = [k for k in a.only.split(",") if k]
    bad = [k for k in kinds if k not in KINDS]
    if bad:
        raise SystemExit(f"--only: unknown {bad}; expected some of {list(KINDS)}")
    size = "tiny" if a.tiny else "full" if a.full else "reduced"
    top = Path(a.out or ("out_demo_case3" + ("" if size == "reduced" else f"_{size}")))
    runs = {}
    for kind in kinds:
        t0 = time.perf_counter()
        _, ov, failure = run_one(a, kind, top / kind, comm)
        runs[kind] = dict(overrides=ov, failure=failure, wall_demo_s=time.perf_counter() - t0)
    comm.barrier()
    summary = None
    if comm.rank == 0:
        for kind in kinds:
            d = top / kind
            runs[kind].update(pp.run_summary(d))
            runs[kind]["out"] = str(d)
            if not a.no_plots:
                runs[kind]["figures"] = [str(p) for p in pp.postprocess_run(d, all_snapshots=True)]
        summary = {"size": size, "runs": runs, "out": str(top)}
        F = {k: r["final_force"] for k, r in runs.items() if not r["failure"]}
        if "normal" in F:
            summary["force_ratios_to_normal"] = {k: v / F["normal"] for k, v in F.items()}
        if not a.no_plots:
            summary["force_curves"] = str(pp.plot_force_curves(
                {k: top / k for k in kinds}, top / "force_curves.png",
                title="Case 3: grip force vs displacement"))
        (top / "demo_summary.json").write_text(json.dumps(summary, indent=1))
    return comm.bcast(summary, root=0)
# -

# ## Checks
#
# Every step of every run converged (or the failure is reported), each grip force rises with
# the extension, and the mixed sample's force lies between the all-normal and all-wound ones
# (reported, not asserted: it is a result, not an invariant).

# +
def check(summary: dict) -> None:
    from fe2_dolfinx.scenes import postprocess as pp
    for kind, r in summary["runs"].items():
        if r["failure"]:
            raise AssertionError(f"{kind}: load path failed at strain {r['final_strain']:.3f}: "
                                 f"{r['failure']}")
        assert r["status"] == "completed" and r["load"] > 1 - 1e-9, (kind, r["status"])
        f = pp.read_forces(r["out"])
        assert np.all(np.diff(f["F"]) > -1e-6 * max(1.0, np.abs(f["F"]).max())), \
            f"{kind}: grip force not monotone: {f['F']}"
    print("checks passed: " + ", ".join(
        f"{k} {r['steps']} steps, final force {r['final_force']:.4g}"
        for k, r in summary["runs"].items()))
    if "force_ratios_to_normal" in summary:
        print("force ratios to all-normal at the end of the path:",
              {k: round(v, 4) for k, v in summary["force_ratios_to_normal"].items()})


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    for name in ("fe2_dolfinx.micro", "fe2_dolfinx.micro.registry"):
        logging.getLogger(name).setLevel(logging.WARNING)
    s = run_demo()
    from mpi4py import MPI
    if MPI.COMM_WORLD.rank == 0:
        check(s)
# -

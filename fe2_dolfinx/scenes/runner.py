"""Running a validated scene: mesh, regions, grips, solver, outputs. Collective.

Imports dolfinx (through :mod:`fe2_dolfinx.macro`); the schema module does not.
"""
from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._platform import limit_heap_fragmentation
from ..errors import SceneError
from .schema import ENSEMBLE_SEP, Scene, draw_seeds

log = logging.getLogger(__name__)

__all__ = ["build_scene", "run_scene", "SceneRun", "check_output_dir"]


@dataclass
class SceneRun:
    """A finished (or failed) scene run: the wiring, the writer and the step records."""

    setup: object
    writer: object
    records: list


def _mesh(scene: Scene, comm):
    from ..macro import _compat
    from ..macro.build import rectangle
    m = scene.tables["mesh"]
    if m["type"] == "rectangle":
        return rectangle(comm, m["size"], m["divisions"], m["origin"]), None, None, {}
    f = scene.mesh_file()             # SceneError for a .geo script without allow_geo
    msh, ct, ft, names = _compat.read_gmsh(str(f), comm, allow_script=f.suffix == ".geo")
    _compat.fix_coordinate_element(msh)
    if msh.topology.cell_name() != "quadrilateral":
        raise SceneError(f"scene.mesh.file: expected a quadrilateral mesh, got "
                         f"{msh.topology.cell_name()} cells (recombine in gmsh)")
    return msh, ct, ft, names


def _facets(scene, msh, ft, names, bc, i):
    from ..macro.build import side_facets
    b = bc["boundary"]
    sides = ("left", "right", "bottom", "top")
    if ft is not None and b in names and names[b][0] == msh.topology.dim - 1:
        return ft.indices[ft.values == names[b][1]]
    if b in sides:                 # bounding-box side (rectangles, or gmsh without that name)
        return side_facets(msh, b)
    raise SceneError(f"scene.bcs[{i}].boundary: no physical curve named {b!r} in the mesh "
                     f"(have {sorted(k for k, v in names.items() if v[0] == 1)})")


def _cells(scene, rule, ct, names, reg, i):
    from ..macro.build import cells_in_box
    if reg["select"] == "all":
        return np.arange(rule.n_own_cells)
    if reg["select"] == "rest":
        return None
    if reg["box"] is not None:
        (x0, y0), (x1, y1) = reg["box"]
        return cells_in_box(rule, (min(x0, x1), min(y0, y1)), (max(x0, x1), max(y0, y1)))
    p = reg["physical"]
    if p not in names or names[p][0] != 2:
        raise SceneError(f"scene.regions[{i}].physical: no physical surface named {p!r} "
                         f"(have {sorted(k for k, v in names.items() if v[0] == 2)})")
    cells = ct.indices[ct.values == names[p][1]]
    return cells[cells < rule.n_own_cells]          # cell tags include ghost cells


def _draws(scene: Scene) -> list:
    """Each region's micro models: its ensemble's draws, or its one model."""
    return scene.draws if scene.draws else [[m] for m in scene.models]


def _ensemble(reg: dict, draws: list):
    from ..macro.build import Ensemble
    seed = int(reg["params"]["generate"].get("seed", 0))
    return Ensemble(list(draws), seed, [f"{reg['name']}{ENSEMBLE_SEP}{k}"
                                        for k in range(len(draws))])


def build_scene(scene: Scene, comm):
    """Wire the scene's run (mesh, regions, grips, solver). Collective."""
    from ..macro.build import build_fe2
    from ..macro.coupling import WorkOptions
    from ..macro.problem import Grip
    from ..macro.quadrature import QuadratureRule

    from ..macro.collective import together
    from ..macro.petsc_options import check_petsc_options
    if not scene.models:
        raise SceneError("scene: models were not created (parse with create_models=True)")
    with together(comm, "checking the PETSc options"):        # one verdict for every rank
        check_petsc_options(scene.snes_options(), parallel=comm.size > 1)
    msh, ct, ft, names = _mesh(scene, comm)
    phys = scene.tables["physics"]
    rule = QuadratureRule(msh, phys["quadrature_degree"])
    regions = [(reg["name"], _ensemble(reg, draws) if len(draws) > 1 else draws[0],
                _cells(scene, rule, ct, names, reg, i))
               for i, (reg, draws) in enumerate(zip(scene.regions, _draws(scene)))]
    counts = comm.allreduce(np.array([0 if c is None else len(c) for _, _, c in regions]))
    for (name, _, c), n in zip(regions, counts):
        if c is not None and n == 0:
            raise SceneError(f"scene.regions: region {name!r} selects no cell")
    # every cell in exactly one region ("rest" takes what the others leave); collective check
    cover = np.zeros(rule.n_own_cells, dtype=int)
    for _, _, c in regions:
        if c is not None:
            cover[np.asarray(c, dtype=np.int64)] += 1
    has_rest = any(c is None for _, _, c in regions)
    bad = comm.allreduce(np.array([int(np.count_nonzero(cover > 1)),
                                   0 if has_rest else int(np.count_nonzero(cover == 0))]))
    if bad[0]:
        raise SceneError(f"scene.regions: {bad[0]} cells are selected by more than one region")
    if bad[1]:
        raise SceneError(f"scene.regions: {bad[1]} cells belong to no region (add a region with "
                         f"select = \"rest\")")
    grips = [Grip(bc["name"], _facets(scene, msh, ft, names, bc, i), tuple(bc["displacement"]))
             for i, bc in enumerate(scene.bcs)]
    S = build_fe2(msh, regions, grips, use_Q=phys["use_Q"], use_H=phys["higher_order"],
                  quadrature_degree=phys["quadrature_degree"],
                  snes_options=scene.snes_options(), load_path=scene.load_path(),
                  stall=scene.stall_rule(),
                  prefix=scene.tables["solver"]["prefix"], warm_start=phys["warm_start"],
                  work=WorkOptions(**scene.tables["work"]))
    return S


def check_output_dir(outdir) -> Path:
    """InputError unless ``outdir`` is a folder or can be made: nothing in its path is a file,
    and a folder can be made in the nearest existing one (tried with a temporary folder, removed
    at once: ``--check`` leaves nothing behind). Not collective."""
    import tempfile

    from ..errors import InputError
    outdir = Path(outdir)
    if outdir.exists() and not outdir.is_dir():
        raise InputError(f"output folder {str(outdir)!r}: exists and is not a folder; expected a "
                         f"folder (give another --out)")
    parent = outdir
    while not parent.exists() and parent.parent != parent:
        parent = parent.parent
    if not parent.is_dir():
        raise InputError(f"output folder {str(outdir)!r} cannot be made: {str(parent)!r} is a "
                         f"file, not a folder")
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".fe2-check-", dir=parent))
    except OSError as exc:
        raise InputError(f"output folder {str(outdir)!r} cannot be made: no folder can be made "
                         f"in {str(parent)!r} ({exc.strerror or exc})") from None
    return outdir


def _scene_record(scene: Scene) -> dict:
    from ..micro.registry import model_provider
    models = []
    for reg, m, draws in zip(scene.regions, scene.models, _draws(scene)):
        # which package (and version) provided the model: built-in, plug-in, import path
        d = {"region": reg["name"], "model": reg["model"], "repr": repr(m),
             "provider": model_provider(reg["model"]).as_dict()}
        net = getattr(m, "network", None)
        if net is not None and getattr(net, "meta", None):
            d["network_meta"] = net.meta
        if len(draws) > 1:       # the ensemble's micromeshes (sub-regions region#k)
            d["ensemble"] = [{"subregion": f"{reg['name']}{ENSEMBLE_SEP}{k}", "seed": s,
                              "topology_sha1": getattr(getattr(dm, "network", None), "meta",
                                                       {}).get("topology_sha1"),
                              "n_segments": getattr(getattr(dm, "network", None),
                                                    "n_segments", None)}
                             for k, (s, dm) in enumerate(zip(draw_seeds(reg), draws))]
        models.append(d)
    return {"file": str(scene.path) if scene.path else None, "input": scene.raw,
            "models": models}


def run_scene(scene: Scene, comm, outdir=None, on_step=(), resume=None) -> SceneRun:
    """Run a scene to its target load, writing outputs as it goes. Collective.

    ``on_step``: extra hooks ``f(solver, record)`` run after the writer's on every accepted
    step (e.g. :class:`~fe2_dolfinx.macro.snapshots.MicroSnapshots`). A checkpoint
    (``checkpoint.npz``, :mod:`fe2_dolfinx.macro.checkpoint`) is written after every
    ``output.checkpoint``-th accepted step (default 1; 0: none). ``resume``: a checkpoint file
    or the folder of an earlier run of the same scene: the load path goes on from its last
    converged step; ``forces.csv`` and ``run.json`` of the new folder hold the whole path.
    The new folder must not be the old one (its fields file would be overwritten). A resumed
    run writes the resumed state's checkpoint into its folder before its first step, so any run
    folder can be resumed from, even one whose run had nothing left to do.

    Raises:
        LoadStepError: the load path failed (outputs hold the last converged state).
        InputError: ``resume`` names no readable checkpoint of this scene, or the same folder.
    """
    limit_heap_fragmentation()
    from ..errors import InputError
    from ..macro.checkpoint import Checkpointer, checkpoint_path, load_checkpoint, read_meta
    from ..macro.io import RunWriter
    from .resume import check_resumed_scene
    from ..macro.collective import together
    out = scene.tables["output"]
    outdir = Path(outdir or scene.output_dir())
    record = _scene_record(scene)
    meta = None
    target = scene.tables["load"]["target"]
    with together(comm, "checking the output folder and the checkpoint"):
        check_output_dir(outdir)
        if resume is not None:
            ck = checkpoint_path(resume)
            if ck.parent.resolve() == outdir.resolve():
                raise InputError(f"resume: the output folder {str(outdir)!r} is the folder of "
                                 f"the checkpoint; give the resumed run a new folder (nothing "
                                 f"written there is overwritten)")
            saved = read_meta(ck)          # clear errors before anything is built
            check_resumed_scene(saved.get("scene") or {}, record, ck, say=comm.rank == 0)
            lam = saved["lam"]
            if lam > target + 1e-12:
                raise InputError(f"resume: the checkpoint {str(ck)!r} is at lam {lam:.6g}, past "
                                 f"this scene's load.target {target:.6g}; expected a target >= "
                                 f"{lam:.6g}")
    S = build_scene(scene, comm)
    if resume is not None:
        meta = load_checkpoint(S, ck)
    writer = RunWriter(S, outdir, record, xdmf=out["xdmf"],
                       extras=out["extras"], every=out["every"],
                       previous_steps=meta["steps"] if meta else (),
                       resumed_from=ck if meta else None)
    S.solver.on_step.append(writer.on_step)
    S.solver.on_failure.append(writer.on_failure)
    if out["checkpoint"] > 0:
        ckp = Checkpointer(S, outdir, record, lambda: writer.record["steps"],
                           every=out["checkpoint"])
        S.solver.on_step.append(ckp)
        if meta is not None:
            # the new folder holds the resumed state at once: a resumed run that takes no
            # step (it was complete, or is stopped before its first) can be resumed from in turn
            ckp.write(S.solver)
    S.solver.on_step.extend(on_step)
    S.problem.replay_dir = outdir / "micro_failures"
    if comm.rank == 0:
        log.info("scene %s: %d cells, %d Gauss points, %d ranks, regions %s, Q %s, H %s",
                 scene.name, S.msh.topology.index_map(2).size_global,
                 S.msh.topology.index_map(2).size_global * S.rule.nq, comm.size,
                 [r["name"] for r in scene.regions], scene.tables["physics"]["use_Q"],
                 scene.tables["physics"]["higher_order"])
        wk = scene.tables["work"]
        log.info("micro work: reuse %s (factor %g), share %s, balance %s", wk["reuse"],
                 wk["reuse_factor"], wk["share"], wk["balance"])
    records = S.solver.solve(scene.tables["load"]["target"])
    writer.finish()
    return SceneRun(S, writer, records)

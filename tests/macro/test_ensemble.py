"""Micromesh ensembles: a region with ``ensemble = N`` gets N independent draws of its
micromesh law spread over its elements; the assignment, hence the whole run, does not depend
on the rank count; N = 1 is the one-micromesh scene; checkpoints and snapshots keep working
(serial and np2)."""
from __future__ import annotations

import copy
import csv

import numpy as np
import pytest

pytest.importorskip("dolfinx")

from mpi4py import MPI  # noqa: E402

from fe2_dolfinx.errors import InputError, SceneError  # noqa: E402
from fe2_dolfinx.scenes import parse_scene  # noqa: E402
from fe2_dolfinx.scenes.runner import run_scene  # noqa: E402

pytestmark = pytest.mark.mpi

#: 2 x 3 quads (6 cells), 40-fibril micromeshes, 3 draws: 2 cells per draw; Q and H on
SCENE = {
    "scene": {"name": "ens"},
    "mesh": {"size": [3.0, 5.0], "divisions": [2, 3]},
    "regions": [{"name": "tissue", "model": "network", "select": "all", "ensemble": 3,
                 "params": {"generate": {"fibrils": 40, "kappa": 0.3, "mean_angle": 88.0,
                                         "seed": 1},
                            "alpha": 40.0, "beta": 6.0, "K": 0.005, "rotation": "energy",
                            "averaging_length": 0.1}}],
    "bcs": [{"boundary": "left", "type": "clamped"},
            {"boundary": "right", "type": "displacement", "displacement": [0.15, 0.0]}],
    "load": {"initial_step": 0.5, "max_step": 0.5},
    "physics": {"use_Q": True, "higher_order": True},
    # superlu_dist: the resumed path is compared with the uninterrupted one bit for bit
    # (micro iteration counts). MUMPS on 2 ranks is not bitwise repeatable: the same run
    # differed in about 1 of 17 tries by one micro iteration, from the first macro solve
    # on; superlu_dist repeated 124 of 124 (docs/performance.md, "Reproducibility").
    "solver": {"snes_rtol": 1e-10, "snes_atol": 1e-10,
               "pc_factor_mat_solver_type": "superlu_dist"},
    "output": {"xdmf": False},
}


def _scene(n=3, **load):
    raw = copy.deepcopy(SCENE)
    raw["regions"][0]["ensemble"] = n
    raw["load"].update(load)
    return parse_scene(raw)


def _assignment(setup, comm):
    """{sub-region: sorted reference midpoints of its cells} over all ranks."""
    rule = setup.rule
    mids = rule.cell_midpoints()
    out = {}
    for r in setup.coupler.regions:
        cells = np.unique(r.points // rule.nq)
        got = comm.allgather(mids[cells].round(9).tolist())
        out[r.name] = sorted(tuple(p) for part in got for p in part)
    return out


def test_draws_are_independent_and_draw_0_is_the_scene_micromesh():
    sc, one = _scene(3), _scene(1)
    seeds = [m.network.meta["seed"] for m in sc.draws[0]]
    assert seeds[0] == 1 and len(set(seeds)) == 3
    shas = {m.network.meta["topology_sha1"] for m in sc.draws[0]}
    assert len(shas) == 3
    assert sc.models[0] is sc.draws[0][0]
    assert one.draws[0][0].network.meta["topology_sha1"] == \
        sc.draws[0][0].network.meta["topology_sha1"]


def test_ensemble_run_is_rank_independent_and_balanced(tmp_out):
    world = MPI.COMM_WORLD
    rw = run_scene(_scene(3), world, tmp_out / "world")
    a_world = _assignment(rw.setup, world)
    rs = run_scene(_scene(3), MPI.COMM_SELF, tmp_out / f"self{world.rank}")
    a_self = _assignment(rs.setup, MPI.COMM_SELF)
    assert sorted(a_world) == ["tissue#0", "tissue#1", "tissue#2"]
    assert a_world == a_self                              # the same cells get the same draw
    assert [len(v) for v in a_world.values()] == [2, 2, 2]
    Rw = np.array([r.reactions["right"] for r in rw.records])
    Rs = np.array([r.reactions["right"] for r in rs.records])
    assert [r.snes_iterations for r in rw.records] == [r.snes_iterations for r in rs.records]
    np.testing.assert_allclose(Rw, Rs, rtol=1e-8, atol=1e-10 * np.abs(Rs).max())
    # three micromeshes are not one: the force differs from the one-micromesh scene's
    r1 = run_scene(_scene(1), world, tmp_out / "one")
    R1 = np.array([r.reactions["right"] for r in r1.records])
    assert [r.name for r in r1.setup.coupler.regions] == ["tissue"]
    assert abs(R1[-1, 0] - Rw[-1, 0]) > 1e-3 * abs(R1[-1, 0])


def test_ensemble_checkpoint_resume_gives_the_same_path(tmp_out):
    comm = MPI.COMM_WORLD
    whole = run_scene(_scene(3), comm, tmp_out / "whole")
    stop = whole.records[0].load
    run_scene(_scene(3, target=stop), comm, tmp_out / "first")
    rest = run_scene(_scene(3), comm, tmp_out / "rest", resume=tmp_out / "first")
    comm.barrier()
    assert len(rest.records) == len(whole.records) - 1
    a = list(csv.DictReader(open(tmp_out / "whole" / "forces.csv")))
    b = list(csv.DictReader(open(tmp_out / "rest" / "forces.csv")))
    assert len(a) == len(b)
    for ra, rb in zip(a, b):
        assert ra["micro_iterations"] == rb["micro_iterations"]
        assert float(rb["right_Rx"]) == pytest.approx(float(ra["right_Rx"]), rel=1e-9)
    # another ensemble size is another scene
    with pytest.raises(InputError, match="another scene"):
        run_scene(_scene(2), comm, tmp_out / "other", resume=tmp_out / "first")


def test_ensemble_snapshots_and_figure(tmp_out):
    from fe2_dolfinx.macro.snapshots import MicroSnapshots
    from fe2_dolfinx.scenes.postprocess import plot_deformed_micromeshes
    comm = MPI.COMM_WORLD
    snaps = MicroSnapshots(tmp_out / "run", every=1)
    run_scene(_scene(3), comm, tmp_out / "run", on_step=[snaps])
    snaps.close()
    comm.barrier()
    if comm.rank == 0:
        files = sorted((tmp_out / "run" / "snapshots").glob("topology_*.npz"))
        assert [f.name for f in files] == [f"topology_tissue#{k}.npz" for k in range(3)]
        s = np.load(sorted((tmp_out / "run" / "snapshots").glob("step_*.npz"))[-1])
        assert sorted(set(s["region"].tolist())) == [0, 1, 2]     # every cell has its draw
        for k in range(3):
            x = s[f"rve_tissue#{k}"]
            assert np.all(np.isfinite(x[s["region"] == k]))
        assert plot_deformed_micromeshes(tmp_out / "run").is_file()


def test_ensemble_input_errors():
    raw = copy.deepcopy(SCENE)
    raw["regions"][0]["params"].pop("generate")
    raw["regions"][0]["params"]["network"] = "some.npz"
    with pytest.raises(SceneError, match=r"regions\[0\].ensemble: 3 draws need a generated"):
        parse_scene(raw, create_models=False)
    raw = copy.deepcopy(SCENE)
    raw["regions"][0]["name"] = "tis#sue"
    with pytest.raises(SceneError, match="contains '#'"):
        parse_scene(raw, create_models=False)
    raw = copy.deepcopy(SCENE)
    raw["regions"][0]["ensemble"] = 0
    with pytest.raises(SceneError, match=r"regions\[0\].ensemble: expected an integer >= 1"):
        parse_scene(raw, create_models=False)


def test_more_draws_than_cells_fails_clearly(tmp_out):
    raw = copy.deepcopy(SCENE)
    raw["regions"][0]["ensemble"] = 7
    raw["regions"][0]["params"]["generate"]["fibrils"] = 20
    with pytest.raises(InputError, match="ensemble of 7 micromeshes on 6 cells"):
        run_scene(parse_scene(raw), MPI.COMM_WORLD, tmp_out / "x")

"""Checkpoint and resume: a run stopped halfway and resumed gives the uninterrupted run's load
path (same steps, same forces, same micro iterations); bad resumes fail clearly, before any
work and without touching what was written (serial and np2)."""
from __future__ import annotations

import copy
import csv
import json

import numpy as np
import pytest

pytest.importorskip("dolfinx")

from mpi4py import MPI  # noqa: E402

from fe2_dolfinx.errors import InputError  # noqa: E402
from fe2_dolfinx.scenes import parse_scene  # noqa: E402
from fe2_dolfinx.scenes.runner import run_scene  # noqa: E402

pytestmark = pytest.mark.mpi

#: a network scene small enough for a test: 2 x 2 quads, 40 fibrils, energy rotation, Q and
#: the higher-order mode on (so the micro state holds positions, drive and 12-column
#: sensitivities), 4 load steps
SCENE = {
    "scene": {"name": "ck"},
    "mesh": {"size": [3.0, 5.0], "divisions": [2, 2]},
    "regions": [{"name": "tissue", "model": "network", "select": "all",
                 "params": {"generate": {"fibrils": 40, "kappa": 0.3, "mean_angle": 88.0,
                                         "seed": 1},
                            "alpha": 40.0, "beta": 6.0, "K": 0.005, "rotation": "energy",
                            "averaging_length": 0.1}}],
    "bcs": [{"boundary": "left", "type": "clamped"},
            {"boundary": "right", "type": "displacement", "displacement": [0.3, 0.0]}],
    "load": {"initial_step": 0.2, "max_step": 0.3},
    "physics": {"use_Q": True, "higher_order": True},
    # superlu_dist: the resumed path is compared with the uninterrupted one bit for bit
    # (micro iteration counts). MUMPS on 2 ranks is not bitwise repeatable: the same run
    # differed in about 1 of 17 tries by one micro iteration, from the first macro solve
    # on; superlu_dist repeated 124 of 124 (docs/performance.md, "Reproducibility").
    "solver": {"snes_rtol": 1e-10, "snes_atol": 1e-10,
               "pc_factor_mat_solver_type": "superlu_dist"},
    "output": {"xdmf": False},
}


def _scene(**load):
    raw = copy.deepcopy(SCENE)
    raw["load"].update(load)
    return parse_scene(raw)


def _rows(folder):
    return list(csv.DictReader(open(folder / "forces.csv")))


@pytest.mark.parametrize("predictor", ["extrapolate", "quadratic"])
def test_resume_continues_the_same_load_path(tmp_out, predictor):
    """The quadratic predictor's third state (the load before the last two) is in the
    checkpoint too: without it the first resumed step would be a secant step."""
    comm = MPI.COMM_WORLD
    whole = run_scene(_scene(predictor=predictor), comm, tmp_out / "whole")
    assert len(whole.records) >= 3
    stop = whole.records[1].load                  # stop at a step of "whole" (its second)
    first = run_scene(_scene(target=stop, predictor=predictor), comm, tmp_out / "first")
    rest = run_scene(_scene(predictor=predictor), comm, tmp_out / "rest",
                     resume=tmp_out / "first")
    comm.barrier()
    assert len(first.records) >= 1 and len(rest.records) >= 1
    a, b = _rows(tmp_out / "whole"), _rows(tmp_out / "rest")
    assert len(a) == len(b) == len(whole.records)
    for ra, rb in zip(a, b):
        assert ra["step"] == rb["step"] and float(ra["load"]) == pytest.approx(float(rb["load"]), rel=1e-14)
        # same iterates: micro iteration counts equal, forces to round-off
        assert ra["micro_iterations"] == rb["micro_iterations"], (ra, rb)
        assert float(rb["right_Rx"]) == pytest.approx(float(ra["right_Rx"]), rel=1e-9, abs=1e-12)
    rec = json.load(open(tmp_out / "rest" / "run.json"))
    assert rec["status"] == "completed"
    assert rec["resumed_from"]["after_step"] == len(first.records)
    assert [s["step"] for s in rec["steps"]] == list(range(1, len(a) + 1))
    # the first run's outputs are untouched and its checkpoint is at its last step
    assert len(_rows(tmp_out / "first")) == len(first.records)
    assert (tmp_out / "rest" / "checkpoint.npz").is_file()


def test_a_resumed_run_that_takes_no_step_can_be_resumed_from(tmp_out):
    # seen at full size: a sample resumed after it had completed left no checkpoint in its new
    # folder, and the next resume of that folder failed with "no checkpoint"
    comm = MPI.COMM_WORLD
    run_scene(_scene(target=0.2), comm, tmp_out / "a")
    again = run_scene(_scene(target=0.2), comm, tmp_out / "b", resume=tmp_out / "a")
    assert again.records == []
    comm.barrier()
    with np.load(tmp_out / "a" / "checkpoint.npz") as za, \
            np.load(tmp_out / "b" / "checkpoint.npz") as zb:
        assert sorted(za.files) == sorted(zb.files)
        ma, mb = json.loads(str(za["meta"])), json.loads(str(zb["meta"]))
        assert ma["lam"] == mb["lam"] and ma["steps"] == mb["steps"] and ma["dlam"] == mb["dlam"]
        for k in za.files:             # same mesh, same ranks: the same gather order
            if k != "meta":
                np.testing.assert_array_equal(za[k], zb[k], err_msg=k)
    on = run_scene(_scene(target=0.4), comm, tmp_out / "c", resume=tmp_out / "b")
    assert len(on.records) >= 1 and len(_rows(tmp_out / "c")) == 1 + len(on.records)


def test_bad_resume_fails_before_any_work(tmp_out):
    comm = MPI.COMM_WORLD
    run_scene(_scene(target=0.2), comm, tmp_out / "a")
    before = (tmp_out / "a" / "forces.csv").read_text()
    with pytest.raises(InputError, match="is the folder of the checkpoint"):
        run_scene(_scene(), comm, tmp_out / "a", resume=tmp_out / "a")
    with pytest.raises(InputError, match="no checkpoint at"):
        run_scene(_scene(), comm, tmp_out / "b", resume=tmp_out / "nowhere")
    other = copy.deepcopy(SCENE)
    other["regions"][0]["params"]["K"] = 0.5
    with pytest.raises(InputError, match=r"another scene: .*K = 0.5 here, 0.005 in the checkpoint"):
        run_scene(parse_scene(other), comm, tmp_out / "c", resume=tmp_out / "a")
    other = copy.deepcopy(SCENE)
    other["mesh"]["divisions"] = [2, 3]
    with pytest.raises(InputError, match="another scene: input.mesh.divisions"):
        run_scene(parse_scene(other), comm, tmp_out / "d", resume=tmp_out / "a")
    comm.barrier()
    assert (tmp_out / "a" / "forces.csv").read_text() == before
    if comm.rank == 0:
        (tmp_out / "junk.npz").write_bytes(b"not a checkpoint")
    comm.barrier()
    with pytest.raises(InputError, match="is not a readable checkpoint"):
        run_scene(_scene(), comm, tmp_out / "e", resume=tmp_out / "junk.npz")


def test_a_resume_may_change_the_micro_solver_but_not_the_physics(tmp_out, caplog):
    """``params.solver``, ``physics.warm_start`` and the ``[solver]`` and ``[load]`` tables (how
    an equilibrium is found, how the path steps) may change on resume, said in the log; ``leave_saddles`` (which equilibrium is
    committed) may not."""
    comm = MPI.COMM_WORLD
    run_scene(_scene(target=0.2), comm, tmp_out / "a")
    other = copy.deepcopy(SCENE)
    other["regions"][0]["params"]["solver"] = "minimize"
    other["regions"][0]["params"]["newton"] = {"max_iter_stabilized": 500}
    other.setdefault("physics", {})["warm_start"] = "committed"
    other.setdefault("solver", {})["stall_rtol"] = 1e-4
    other["load"]["grow_below"] = 5
    other["load"]["target"] = 0.4
    with caplog.at_level("WARNING", logger="fe2_dolfinx.macro.checkpoint"):
        on = run_scene(parse_scene(other), comm, tmp_out / "b", resume=tmp_out / "a")
    assert on.records and on.records[-1].load == pytest.approx(0.4)
    if comm.rank == 0:
        assert any("params.solver = 'minimize' here, None in the checkpoint" in r.getMessage()
                   for r in caplog.records)
        assert any("params.newton = {'max_iter_stabilized': 500} here" in r.getMessage()
                   for r in caplog.records)
        assert any("physics.warm_start = 'committed' here" in r.getMessage()
                   for r in caplog.records)
        assert any("solver.stall_rtol = 0.0001 here" in r.getMessage() for r in caplog.records)
        assert any("load.grow_below = 5 here" in r.getMessage() for r in caplog.records)
    rec = json.loads((tmp_out / "b" / "run.json").read_text())
    assert rec["scene"]["input"]["regions"][0]["params"]["solver"] == "minimize"
    other["regions"][0]["params"]["leave_saddles"] = True
    with pytest.raises(InputError, match="another scene: .*leave_saddles present in only one"):
        run_scene(parse_scene(other), comm, tmp_out / "c", resume=tmp_out / "a")


def test_checkpoint_holds_what_resuming_needs(tmp_out):
    comm = MPI.COMM_WORLD
    run = run_scene(_scene(target=0.4), comm, tmp_out / "a")
    with np.load(tmp_out / "a" / "checkpoint.npz") as z:
        meta = json.loads(str(z["meta"]))
        n_points = len(z["r0.x"])
        Y = z["r0.s.Y"]
        assert z["u"].shape == z["dof_x"].shape == (9, 2)      # 3 x 3 vertices, 2 components
    assert meta["lam"] == pytest.approx(run.records[-1].load)
    assert len(meta["steps"]) == len(run.records)
    assert n_points == 2 * 2 * 4
    assert Y.dtype == np.float16 and Y.shape[2] == 12          # driven by H: 12 columns

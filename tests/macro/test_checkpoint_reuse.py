"""Checkpoint and resume with reuse and balancing on: the solve records (kinematics, response,
tangent, curvature and cost of each point's last solve) travel in the checkpoint, so a resumed
run reuses exactly what the uninterrupted one does (same micro iterations, same points reused,
forces to round-off). Serial and np2."""
from __future__ import annotations

import copy
import csv

import numpy as np
import pytest

pytest.importorskip("dolfinx")

from mpi4py import MPI  # noqa: E402

from fe2_dolfinx.scenes import parse_scene  # noqa: E402
from fe2_dolfinx.scenes.runner import run_scene  # noqa: E402
from test_checkpoint import SCENE  # noqa: E402

pytestmark = pytest.mark.mpi


def _scene(reuse=True, **load):
    raw = copy.deepcopy(SCENE)
    raw["load"].update(load)
    raw["work"] = {"reuse": reuse, "balance": "cost"}
    raw["solver"] = {"snes_rtol": 1e-8, "snes_atol": 1e-10,
                     "pc_factor_mat_solver_type": "superlu_dist"}    # (test_checkpoint.py)
    return parse_scene(raw)


def test_resume_with_reuse_continues_the_same_load_path(tmp_out):
    comm = MPI.COMM_WORLD
    whole = run_scene(_scene(), comm, tmp_out / "whole")
    assert len(whole.records) >= 3
    assert sum(r.micro_points_reused for r in whole.records[2:]) > 0
    stop = whole.records[1].load
    first = run_scene(_scene(target=stop), comm, tmp_out / "first")
    # the checkpoint restores the records exactly (same mesh, same ranks: same point order)
    from fe2_dolfinx.macro.checkpoint import load_checkpoint
    from fe2_dolfinx.scenes.runner import build_scene
    S = build_scene(_scene(), comm)
    load_checkpoint(S, tmp_out / "first")
    want = first.setup.coupler.state_dict()[0]["records"]
    got = S.coupler.state_dict()[0]["records"]
    assert sorted(want) == sorted(got) and "theta" in want
    for k in want:
        np.testing.assert_array_equal(got[k], want[k], err_msg=k)
    rest = run_scene(_scene(), comm, tmp_out / "rest", resume=tmp_out / "first")
    comm.barrier()
    a = list(csv.DictReader(open(tmp_out / "whole" / "forces.csv")))
    b = list(csv.DictReader(open(tmp_out / "rest" / "forces.csv")))
    assert len(a) == len(b) == len(whole.records)
    for ra, rb in zip(a, b):
        assert ra["micro_iterations"] == rb["micro_iterations"], (ra, rb)
        assert ra["points_reused"] == rb["points_reused"], (ra, rb)
        assert float(rb["right_Rx"]) == pytest.approx(float(ra["right_Rx"]), rel=1e-9, abs=1e-12)
    for r1, r2 in zip(whole.records[2:], rest.records):
        np.testing.assert_allclose(r1.reuse_bound, r2.reuse_bound, rtol=1e-6, atol=1e-20)


def test_a_resume_may_switch_reuse_on(tmp_out, caplog):
    """``[work]`` is how the micro work is spent, not the physics: a checkpoint written with
    reuse off resumes with reuse on (the records start empty: costs only), said in the log."""
    comm = MPI.COMM_WORLD
    run_scene(_scene(reuse=False, target=0.2), comm, tmp_out / "a")
    with caplog.at_level("WARNING", logger="fe2_dolfinx.macro.checkpoint"):
        on = run_scene(_scene(target=0.4), comm, tmp_out / "b", resume=tmp_out / "a")
    assert on.records and on.records[-1].load == pytest.approx(0.4)
    if comm.rank == 0:
        assert any("resume: work = " in r.getMessage() for r in caplog.records)

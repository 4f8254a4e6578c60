"""Reuse on reduced network scenes (scene 2, the cross-loaded tissue equivalent, and scene 3,
the wound in skin with two micromeshes): the committed grip forces with reuse on equal those
with reuse off to the Newton tolerance, and fewer micro solves are made. Tiny sizes (40-fibril
networks, energy rotation, fixed load steps); serial (the rank count is the business of
test_rank_independence.py, which runs a network with reuse and balancing on)."""
from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("dolfinx")

from mpi4py import MPI  # noqa: E402

from fe2_dolfinx.scenes import load_scene  # noqa: E402
from fe2_dolfinx.scenes.runner import run_scene  # noqa: E402

COMMON = ["load.growth=1.0", "output.xdmf=false", "output.extras=false", "output.checkpoint=0"]
SCENES = {
    "case2": ["mesh.divisions=[2,3]",
              "regions[0].params.generate={ fibrils = 40, kappa = 0.3, mean_angle = 88.0, "
              "seed = 1 }",
              'regions[0].params.rotation="energy"', "bcs[1].displacement=[0.3,0.0]",
              "load.initial_step=0.25", "load.max_step=0.25"],
    "case3_mixed": ["mesh.divisions=[3,3]",
                    "regions[0].params.generate={ fibrils = 40, kappa = 1.51, mean_angle = 0.0, "
                    "seed = 12 }",
                    "regions[1].params.generate={ fibrils = 40, kappa = 0.832, "
                    "mean_angle = 52.1, seed = 11 }",
                    'regions[0].params.rotation="energy"', 'regions[1].params.rotation="energy"',
                    "bcs[1].displacement=[1.0,0.0]", "load.initial_step=0.25",
                    "load.max_step=0.25"],
}


def _run(name, reuse, out):
    scene = load_scene(name, COMMON + SCENES[name] + [f"work.reuse={str(reuse).lower()}"])
    return run_scene(scene, MPI.COMM_WORLD, out).records


@pytest.mark.parametrize("name", sorted(SCENES))
def test_reuse_keeps_the_committed_grip_forces(name, tmp_out):
    off = _run(name, False, tmp_out / "off")
    on = _run(name, True, tmp_out / "on")
    assert [r.load for r in on] == [r.load for r in off] and len(on) == 4
    scene = load_scene(name, COMMON + SCENES[name])
    rtol, atol = scene.tables["solver"]["snes_rtol"], scene.tables["solver"]["snes_atol"]
    for a, b in zip(off, on):
        tol = max(atol, rtol * a.residual_history[0], rtol * b.residual_history[0])
        for grip in a.reactions:
            # a free-dof residual r moves the grip reactions by about |r| (theory §7)
            assert np.abs(a.reactions[grip] - b.reactions[grip]).max() <= 4 * tol, (grip, tol)
        assert b.residual_history[-1] + b.reuse_bound <= tol * (1 + 1e-12)
    solved_off = sum(r.micro_point_evaluations for r in off)
    solved_on = sum(r.micro_point_evaluations for r in on)
    assert sum(r.micro_points_reused for r in on) > 0
    assert solved_on < solved_off

"""No silent wrong answers: values that used to be converted or accepted quietly are refused
with the key named, and a run whose committed micro equilibria are unstable says so in the
log, in run.json and in its exit status. Serial and under ``mpirun -n 2``."""
from __future__ import annotations

import json

import numpy as np
import pytest

from robust_helpers import SCENE, barrier, write_on_rank0

pytestmark = pytest.mark.mpi

NETWORK = SCENE.replace('model = "neo-hookean"', 'model = "network"').replace(
    'params = { mu = 1.0, lam = 2.0 }',
    'params = { generate = { fibrils = 30, seed = 2 }, K = 0.1, rotation = "energy" }')


@pytest.mark.parametrize("override,message", [
    # region params: no float()/int()/bool() conversion
    ("regions[0].params.K=true", "K: expected a finite number, got True"),
    ("regions[0].params.generate.fibrils=40.7", "generate.fibrils: expected an integer, got 40.7"),
    ("regions[0].params.generate.seed=1.5", "generate.seed: expected an integer, got 1.5"),
    ('regions[0].params.generate.kappa="0.3"', "generate.kappa: expected a finite number, got '0.3'"),
    ("regions[0].params.generate.fibrils=100000000", "generate.fibrils: expected an integer in [1, 100000]"),
    ("regions[0].params.leave_saddles=\"no\"", "leave_saddles: expected true or false, got 'no'"),
    ("regions[0].params.cap=true", "cap: expected 'macro', 'none' or a stretch > 1, got True"),
    ("regions[0].params.cap_offset=-0.1", "cap_offset: expected a number in [0, 10], got -0.1"),
    ("regions[0].params.averaging_length=1e300", "averaging_length: expected a number in (0, 1e+06]"),
    ("regions[0].params.newton.rtol=nan", "newton.rtol: expected a finite number, got nan"),
    ("regions[0].params.newton.max_iter=-1", "newton.max_iter: expected an integer in [1, 100000], got -1"),
    ("regions[0].params.newton.max_iter=10.0", "newton.max_iter: expected an integer, got 10.0"),
    ("regions[0].params.rotation=\"spring\"", "rotation: expected one of ['chord', 'energy', 'none']"),
    # sizes and counts
    ("mesh.size=[1e300,1]", "scene.mesh.size[0]: expected a number in (0.0, 1000000.0], got 1e+300"),
    ("mesh.size=[1e-300,1]", "scene.mesh.size[0]: expected a length >= 1e-06"),
    ("mesh.origin=[1e300,0]", "scene.mesh.origin[0]: expected a number in [-1000000.0, 1000000.0]"),
    ("mesh.divisions=[9223372036854775807,1]", "scene.mesh.divisions[0]: expected an integer <= 4096"),
    ("mesh.divisions=[4000,4000]", "scene.mesh.divisions: expected at most 1000000 cells"),
    ("bcs[1].displacement=[1e300,0]", "scene.bcs[1].displacement[0]: expected a number in"),
    ("load.max_cutbacks=99999999", "scene.load.max_cutbacks: expected an integer <= 10000"),
])
def test_values_refused_with_the_key_named(work, fe2, override, message):
    write_on_rank0(work / "scene.toml", NETWORK)
    rc, err = fe2("run", work / "scene.toml", "--check", "--set", override)
    assert rc == 2, err
    assert message in err and "Traceback" not in err


def test_neo_hookean_params_are_numbers(work, fe2):
    write_on_rank0(work / "scene.toml", SCENE)
    rc, err = fe2("run", work / "scene.toml", "--check", "--set", "regions[0].params.mu=true")
    assert rc == 2 and "mu: expected a finite number, got True" in err, err


# ------------------------------------------------------------------ unstable committed points
class _ReportsUnstable:
    """Neo-Hooke (stable in truth) that reports its points beyond 2 % strain unstable, as an
    energy-based network RVE reports a negative stiffness eigenvalue."""

    name, supports_Q, supports_H = "reports-unstable", True, False

    def __init__(self, **params):
        from fe2_dolfinx.micro.analytic import NeoHookean
        params.pop("base_dir", None)
        self.inner = NeoHookean(**params)

    def initial_state(self, n):
        from fe2_dolfinx.micro.protocol import ArrayState
        return ArrayState(n, {})

    def evaluate(self, kin, state, want):
        r = self.inner.evaluate(kin, state, want)
        r.stable = np.max(np.abs(kin.F - np.eye(2)), axis=(1, 2)) <= 0.02
        return r


@pytest.fixture
def unstable_model():
    from fe2_dolfinx.micro import registry
    registry.register_model("reports-unstable", _ReportsUnstable, overwrite=True)
    yield "reports-unstable"
    registry._REGISTRY.pop("reports-unstable", None)


def test_a_run_with_unstable_committed_points_says_so(work, fe2, caplog, unstable_model):
    scene = SCENE.replace('model = "neo-hookean"', f'model = "{unstable_model}"')
    write_on_rank0(work / "scene.toml", scene)
    rc, err = fe2("run", work / "scene.toml", "--out", work / "run")
    assert rc == 3, err                                   # not 0: the answer is not unique
    rec = json.loads((work / "run" / "run.json").read_text())
    assert rec["status"] == "completed" and rec["verdict"] == "unstable"
    assert rec["unstable"]["steps"] >= 1 and rec["unstable"]["max_points"] >= 1
    from mpi4py import MPI
    if MPI.COMM_WORLD.rank == 0:
        assert "committed micro equilibria are UNSTABLE" in err
        assert "finished, NOT a unique answer" in err
        assert any(r.levelname == "WARNING" and "UNSTABLE" in r.getMessage()
                   for r in caplog.records)
    # the same scene with a stable model: exit 0, verdict "stable"
    write_on_rank0(work / "scene.toml", SCENE)
    rc, err = fe2("run", work / "scene.toml", "--out", work / "run_stable")
    assert rc == 0, err
    rec = json.loads((work / "run_stable" / "run.json").read_text())
    assert rec["verdict"] == "stable" and "unstable" not in rec
    barrier()

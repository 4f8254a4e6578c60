"""The example micro model of docs/micro_models.md (examples/micro_model/springs.py) runs: it
passes the conformance check, registers, and carries its small FE² strip to the full load with
micromesh snapshots, serially and under mpirun."""
from __future__ import annotations

import csv
import importlib.util

import numpy as np
import pytest

pytest.importorskip("dolfinx")

from mpi4py import MPI  # noqa: E402

pytestmark = pytest.mark.mpi


def _example(repo_root):
    path = repo_root / "examples" / "micro_model" / "springs.py"
    spec = importlib.util.spec_from_file_location("springs_example", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_springs_example_runs(repo_root, tmp_out):
    mod = _example(repo_root)
    out = tmp_out / "springs"
    res = mod.main(["--out", str(out)], comm=MPI.COMM_WORLD)
    assert res["conformance"]["dPdF"] < 1e-6                 # checked (main raises otherwise)
    recs = res["records"]
    assert recs[-1]["load"] == 1.0
    rx = [r["reactions"]["right"][0] for r in recs]
    assert rx[0] > 0 and np.all(np.diff(rx) > 0)               # the strip pulls back harder
    if MPI.COMM_WORLD.rank == 0:
        snaps = out / "snapshots"
        assert (snaps / "topology_springs.npz").is_file()
        with np.load(sorted(snaps.glob("step_*.npz"))[-1]) as z:
            x = z["rve_springs"]
            assert x.shape[1:] == (len(np.load(snaps / "topology_springs.npz")["nodes"]), 2)
            assert np.all(np.isfinite(x))
        with open(snaps / "probe.csv", newline="") as f:
            hist = [float(r["max_stretch"]) for r in csv.DictReader(f)]
        assert len(hist) == len(recs) and hist[0] > 1.0 and np.all(np.diff(hist) >= 0)


def test_springs_example_model_alone(repo_root):
    """The model without the macro side: its history only grows, and unloading keeps it."""
    mod = _example(repo_root)
    from fe2_dolfinx.micro.protocol import Kinematics, Want
    m = mod.make_springs(generate={"fibrils": 30, "seed": 1})
    s0 = m.initial_state(1)
    r1 = m.evaluate(Kinematics(np.diag([1.2, 1.0])[None]), s0, Want(extras=True))
    r2 = m.evaluate(Kinematics(np.eye(2)[None]), r1.state, Want(extras=True))
    assert r1.extras["max_stretch"][0] > 1.15
    assert r2.extras["max_stretch"][0] == r1.extras["max_stretch"][0]
    np.testing.assert_allclose(r2.P, 0.0, atol=1e-14)           # unloaded: no stress
    with pytest.raises(Exception, match="k: expected a positive number"):
        mod.make_springs(generate={"fibrils": 30, "seed": 1}, k=-1.0)

"""Snapshots and checkpoint/resume with a micro model that implements only the written protocol.

The model below knows nothing of the network RVE: its state is an ArrayState holding a history
array (the largest det F each point has seen, and the number of committed evaluations), it has
no geometry (no micromesh), and it declares one extra. Everything the macro side does with
micro state (checkpoints, resume, probe, snapshots) must go through the protocol and the
coupler's ``state_dict`` / ``load_state_dict`` / ``evaluate_extras``.
"""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("dolfinx")

from mpi4py import MPI  # noqa: E402

from fe2_dolfinx.macro.checkpoint import Checkpointer, load_checkpoint  # noqa: E402
from fe2_dolfinx.macro.snapshots import MicroSnapshots  # noqa: E402
from fe2_dolfinx.macro.solver import LoadPath  # noqa: E402
from fe2_dolfinx.micro.analytic import neo_hookean_dPdF, neo_hookean_P  # noqa: E402
from fe2_dolfinx.micro.conformance import check_micro_model  # noqa: E402
from fe2_dolfinx.micro.protocol import (ArrayState, Kinematics, MicroGeometry,  # noqa: E402
                                        MicroResponse, Want)
from macro_helpers import setup_strip  # noqa: E402

pytestmark = pytest.mark.mpi


class HistoryModel:
    """Neo-Hookean stress; state ``hist`` (n, 2): [max det F seen, committed steps]."""

    name, supports_Q, supports_H = "history", False, False
    extra_shapes = {"max_J": ()}

    def initial_state(self, n_points):
        h = np.zeros((n_points, 2))
        h[:, 0] = 1.0
        return ArrayState(int(n_points), {"hist": h})

    def evaluate(self, kin, state, want=Want()):
        n = kin.n
        F = kin.F
        J = np.linalg.det(F)
        hist = state["hist"].copy()
        hist[:, 0] = np.maximum(hist[:, 0], J)
        hist[:, 1] += 1.0
        r = MicroResponse(P=neo_hookean_P(F, 1.0, 2.0), state=ArrayState(n, {"hist": hist}),
                          converged=J > 0, iterations=np.zeros(n, int), residual=np.zeros(n))
        if want.tangent:
            r.dPdF = neo_hookean_dPdF(F, 1.0, 2.0)
        if want.Q:
            r.Q = np.zeros((n, 2))
            if want.tangent:
                r.dQdF = np.zeros((n, 2, 2, 2))
        if want.extras:
            r.extras = {"max_J": hist[:, 0].copy()}
        return r


def test_history_model_conforms():
    m = HistoryModel()
    assert not isinstance(m, MicroGeometry)
    F = np.eye(2) + 0.1 * np.random.default_rng(0).standard_normal((3, 2, 2))
    check_micro_model(m, Kinematics(F))


def _run(comm, outdir, target, resume=None, prefix="po_"):
    # warm_start "committed": a history variable must grow from the last converged state,
    # not from the trial states of Newton iterates
    # growth 1: the whole path and the path stopped at 0.5 take the same steps
    S = setup_strip(comm, HistoryModel(), ux=0.6,
                    path=LoadPath(initial_step=0.25, growth=1.0), prefix=prefix,
                    warm_start="committed")
    snaps = MicroSnapshots(outdir, every=1, previous=resume)
    ck = Checkpointer(S, outdir, {"input": {"test": "protocol-only"}},
                      lambda: [r.to_dict() for r in S.solver.records])
    if resume is not None:
        load_checkpoint(S, resume)
    S.solver.on_step += [snaps, ck]
    S.solver.solve(target)
    snaps.final()
    snaps.close()
    return S


def _probe(outdir):
    with open(outdir / "snapshots" / "probe.csv", newline="") as f:
        return list(csv.DictReader(f))


def test_snapshots_and_resume_with_a_protocol_only_model(tmp_path):
    comm = MPI.COMM_WORLD
    base = Path(comm.bcast(str(tmp_path), root=0))      # one folder for every rank
    whole = _run(comm, base / "whole", 1.0, prefix="pow_")
    _run(comm, base / "first", 0.5, prefix="pof_")
    rest = _run(comm, base / "rest", 1.0, resume=base / "first", prefix="por_")
    assert rest.solver.lam == 1.0
    # the resumed path lands where the whole one did: displacement and micro history
    np.testing.assert_allclose(rest.u.x.array, whole.u.x.array, rtol=0, atol=1e-10)
    a, b = whole.coupler.state_dict()[0]["state"], rest.coupler.state_dict()[0]["state"]
    np.testing.assert_allclose(b["hist"], a["hist"], rtol=0, atol=1e-10)
    n_steps = len(whole.solver.records)
    assert np.all(a["hist"][:, 1] == n_steps)         # one committed evaluation per step
    assert np.all(a["hist"][:, 0] > 1.0)              # the strip was stretched
    if comm.rank == 0:
        pw, pr = _probe(base / "whole"), _probe(base / "rest")
        assert [r["step"] for r in pr] == [r["step"] for r in pw]
        assert "max_J" in pw[0]
        np.testing.assert_allclose([float(r["max_J"]) for r in pr],
                                   [float(r["max_J"]) for r in pw], rtol=1e-10)
        assert float(pw[-1]["max_J"]) > float(pw[0]["max_J"]) > 1.0
        snap = sorted((base / "rest" / "snapshots").glob("step_*.npz"))
        assert len(snap) == n_steps
        with np.load(snap[-1]) as z:
            assert not any(k.startswith("rve_") for k in z.files)    # no geometry: no meshes
            assert "u_vertices" in z.files
        assert not list((base / "rest" / "snapshots").glob("topology_*.npz"))

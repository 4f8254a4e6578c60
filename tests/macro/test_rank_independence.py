"""Reactions do not depend on the number of ranks (serial answer computed on COMM_SELF)."""
from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("dolfinx")

from mpi4py import MPI  # noqa: E402

from fe2_dolfinx.micro.analytic import NeoHookean  # noqa: E402
from macro_helpers import setup_strip  # noqa: E402

pytestmark = pytest.mark.mpi


def _run(comm, prefix):
    model = NeoHookean(1.0, 2.0, q0=(0.05, -0.1), c_QF=0.2, c_PH=0.1, c_QH=0.1)
    S = setup_strip(comm, model, div=(4, 6), ux=1.2, uy=0.1, use_Q=True, use_H=True,
                    prefix=prefix)
    recs = S.solver.solve()
    return np.array([np.concatenate([r.reactions["left"], r.reactions["right"]])
                     for r in recs]), [r.snes_iterations for r in recs]


def test_reactions_rank_independent():
    world = MPI.COMM_WORLD
    R_world, its_world = _run(world, "rw_")     # world first: its forms fill the JIT cache
    R_self, its_self = _run(MPI.COMM_SELF, "rs_")
    assert its_world == its_self
    scale = np.abs(R_self).max()
    # the issue asks 1e-8 relative; both solves converge to |R| < 1e-12, so this holds easily
    assert np.abs(R_world - R_self).max() <= 1e-8 * scale


def _run_network(comm, prefix, work):
    from fe2_dolfinx.macro.solver import LoadPath
    from fe2_dolfinx.micro.registry import create_model
    model = create_model("network", generate={"fibrils": 40, "kappa": 0.3, "mean_angle": 88.0,
                                              "seed": 1},
                         K=0.005, rotation="energy", averaging_length=0.1)
    S = setup_strip(comm, model, div=(3, 4), ux=0.15, use_Q=True, use_H=True, prefix=prefix,
                    path=LoadPath(initial_step=0.5, max_step=0.5, growth=1.0),
                    snes_options={"snes_rtol": 1e-10, "snes_atol": 1e-10, "snes_max_it": 15},
                    work=work)
    recs = S.solver.solve()
    return (np.array([np.concatenate([r.reactions["left"], r.reactions["right"]])
                      for r in recs]), recs)


def test_network_reactions_rank_independent_with_balancing_and_reuse():
    """Solves moved between ranks by recorded cost, states travelling with them, and reuse
    on: the grip forces are those of the serial run (1e-8, as the analytic test)."""
    from fe2_dolfinx.macro.coupling import WorkOptions
    world = MPI.COMM_WORLD
    work = WorkOptions(reuse=True, balance="cost")
    R_world, rec_world = _run_network(world, "nw_", work)
    R_self, rec_self = _run_network(MPI.COMM_SELF, "ns_", work)
    assert [r.load for r in rec_world] == [r.load for r in rec_self]
    scale = np.abs(R_self).max()
    assert np.abs(R_world - R_self).max() <= 1e-8 * scale
    assert sum(r.micro_points_reused for r in rec_world) > 0
    if world.size > 1:     # the network's costs differ from point to point: solves moved
        assert sum(r.micro_points_moved for r in rec_world) > 0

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

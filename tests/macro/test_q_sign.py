"""The sign of Q: a manufactured constant Q and the grip reactions.

Residual (docs/theory.md, forms.py): R(u; v) = ∫ P:∇v dA + ∫ Q·v dA, from Div P − Q = 0.
The discrete basis is a partition of unity, so summing R over all dofs of component c gives
R(u; e_c) = ∫ Q_c dA (∇e_c = 0). Free dofs have R = 0 at equilibrium, so the grip reactions
(the forces the grips exert, R at the grip dofs) satisfy Σ_grips R_c = +∫ Q_c dA = q0_c · area.
Physically: Q acts like the body force b = −Q, which the grips must balance.
"""
from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("dolfinx")

from mpi4py import MPI  # noqa: E402

from fe2_dolfinx.micro.analytic import NeoHookean  # noqa: E402
from macro_helpers import setup_strip  # noqa: E402

pytestmark = pytest.mark.mpi


@pytest.mark.parametrize("q0", [(0.0, 0.4), (-0.3, 0.1)])
def test_grip_reactions_balance_integral_of_Q(q0):
    comm = MPI.COMM_WORLD
    size = (3.0, 5.0)
    S = setup_strip(comm, NeoHookean(1.0, 2.0, q0=q0), size=size, ux=0.3, use_Q=True,
                    prefix="qsign_")
    rec = S.solver.solve()[-1]
    total = rec.reactions["left"] + rec.reactions["right"]
    area = size[0] * size[1]
    # |R| < 1e-12 at convergence, the sum over ~10 grip dofs is exact to ~1e-11
    np.testing.assert_allclose(total, np.asarray(q0) * area, rtol=0, atol=1e-10)
    # and the opposite sign is clearly wrong (guards against a vacuous test)
    assert np.abs(total + np.asarray(q0) * area).max() > 0.1

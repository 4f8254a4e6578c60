"""The assembled Jacobian matches central finite differences of the assembled residual.

Analytic point model with every tangent term on (dP/dF, dP/dH, dQ/dF, dQ/dH) on a distorted
(non-affine) quad mesh, so that H = grad grad u has all its components.
"""
from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("dolfinx")

from mpi4py import MPI  # noqa: E402

from fe2_dolfinx.macro import _compat  # noqa: E402
from fe2_dolfinx.macro.build import build_fe2, rectangle  # noqa: E402
from fe2_dolfinx.micro.analytic import NeoHookean  # noqa: E402
from macro_helpers import smooth_field, strip_grips  # noqa: E402

pytestmark = pytest.mark.mpi


def fd_check(S, h=1e-6, amp=0.08):
    """Relative error |K d - (R(x+hd) - R(x-hd))/2h| / |K d| for a smooth direction d."""
    prob = S.problem
    S.u.interpolate(lambda X: smooth_field(X, amp))
    prob.set_load(1.0)                     # iterate satisfies the grip values
    x = _compat.petsc_vec(S.u).copy()
    d = x.duplicate()
    tmp = S.u.copy()
    tmp.interpolate(lambda X: smooth_field(X[[1, 0, 2]], 1.0))
    _compat.petsc_vec(tmp).copy(d)
    _compat.set_bc(d, prob.bcs, None, 0.0)   # direction vanishes on the grip dofs
    bp, bm, Kd = x.duplicate(), x.duplicate(), x.duplicate()
    prob.residual(None, x + h * d, bp)
    prob.residual(None, x - h * d, bm)
    prob.jacobian(None, x, prob.A, prob.A)
    prob.A.mult(d, Kd)
    fd = (bp - bm) / (2 * h)
    return (fd - Kd).norm() / Kd.norm()


@pytest.mark.parametrize("use_Q,use_H", [(False, False), (True, False), (False, True),
                                         (True, True)])
def test_jacobian_matches_fd(use_Q, use_H):
    comm = MPI.COMM_WORLD
    msh = rectangle(comm, (3.0, 5.0), (3, 5))
    X = msh.geometry.x
    X[:, 0] += 0.08 * X[:, 1] * X[:, 0] - 0.05 * X[:, 1]      # non-affine distortion
    X[:, 1] += 0.06 * X[:, 0] ** 2
    model = NeoHookean(1.0, 2.0, q0=(0.1, 0.2), c_QF=0.7, b=(0.3, -1.1), c_PH=0.4,
                       a=(1.0, 0.5), c_QH=0.6)
    S = build_fe2(msh, [("all", model, None)], strip_grips(msh, 0.4, 0.1), use_Q=use_Q,
                  use_H=use_H, prefix="fd_")
    # central FD with h = 1e-6: truncation ~h^2 |R'''| ~ 1e-12, round-off ~ eps |R| / h ~ 1e-10
    assert fd_check(S) < 1e-7

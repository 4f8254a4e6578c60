"""Homogeneous patch test: one model everywhere, uniaxial stretch with a free lateral edge.

Grips: left ux = 0, right ux = d, bottom uy = 0 (a symmetry plane; compatible with the
homogeneous solution), top traction free, grips free in y. The exact solution is the
homogeneous F = diag(1 + d/Lx, l2) with P_yy(F) = 0, found here from the single point model.
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import brentq

pytest.importorskip("dolfinx")

from mpi4py import MPI  # noqa: E402

from fe2_dolfinx.macro.build import build_fe2, rectangle, side_facets  # noqa: E402
from fe2_dolfinx.macro.problem import Grip  # noqa: E402
from fe2_dolfinx.macro.solver import LoadPath  # noqa: E402
from fe2_dolfinx.micro.analytic import NeoHookean  # noqa: E402
from fe2_dolfinx.micro.protocol import Kinematics, Want  # noqa: E402
from macro_helpers import NO_STALL, TIGHT  # noqa: E402

pytestmark = pytest.mark.mpi


def single_point_uniaxial(model, l1):
    """(l2, P) of the point model under F = diag(l1, l2) with P_yy = 0 (xtol 1e-15)."""
    st = model.initial_state(1)

    def P(l2):
        return model.evaluate(Kinematics(np.diag([l1, l2])[None]), st, Want(tangent=False)).P[0]

    l2 = brentq(lambda s: P(s)[1, 1], 0.3, 1.5, xtol=1e-15, rtol=1e-15)
    return l2, P(l2)


def patch_grips(msh, d):
    return [Grip("left", side_facets(msh, "left"), (0.0, None)),
            Grip("right", side_facets(msh, "right"), (d, None)),
            Grip("bottom", side_facets(msh, "bottom"), (None, 0.0))]


def run_patch(comm, model, size=(3.0, 5.0), div=(3, 5), d=0.6, prefix="patch_", **kw):
    msh = rectangle(comm, size, div)
    S = build_fe2(msh, [("all", model, None)], patch_grips(msh, d), snes_options=dict(TIGHT), stall=NO_STALL,
                  load_path=LoadPath(initial_step=0.5), prefix=prefix, **kw)
    recs = S.solver.solve()
    return S, recs


def test_patch_neo_hooke():
    comm = MPI.COMM_WORLD
    model = NeoHookean(1.0, 2.0)
    size, d = (3.0, 5.0), 0.6
    S, recs = run_patch(comm, model, size, d=d)
    l1 = 1 + d / size[0]
    l2, P = single_point_uniaxial(model, l1)
    F, _ = S.coupler.kinematics()
    Fex = np.diag([l1, l2])
    err = np.abs(F - Fex).max() if len(F) else 0.0
    # uniform field to solver tolerance (|R| < 1e-12, well-conditioned 15-element mesh)
    assert comm.allreduce(err, op=MPI.MAX) < 1e-10
    Rx = recs[-1].reactions["right"][0]
    assert Rx == pytest.approx(P[0, 0] * size[1], rel=1e-10)
    assert recs[-1].reactions["left"][0] == pytest.approx(-P[0, 0] * size[1], rel=1e-10)
    assert abs(recs[-1].reactions["bottom"][1]) < 1e-10    # the symmetry plane carries nothing

"""FE² with the closed-form neo-Hooke point model reproduces a plain UFL hyperelastic solve."""
from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("dolfinx")

from dolfinx import fem  # noqa: E402
from mpi4py import MPI  # noqa: E402

from fe2_dolfinx.macro.reference import NeoHookeanUFLProblem  # noqa: E402
from fe2_dolfinx.macro.solver import LoadPath, MacroSolver  # noqa: E402
from fe2_dolfinx.micro.analytic import NeoHookean  # noqa: E402
from macro_helpers import NO_STALL, TIGHT, setup_strip, strip_grips  # noqa: E402

pytestmark = pytest.mark.mpi
MU, LAM = 1.0, 2.0


def _reference(S, grips, q0=None, prefix="ref_"):
    u = fem.Function(S.V)
    prob = NeoHookeanUFLProblem(S.V, u, grips, S.rule, MU, LAM, q0=q0)
    solver = MacroSolver(prob, LoadPath(initial_step=0.25), dict(TIGHT), prefix=prefix,
                         stall=NO_STALL)
    recs = solver.solve()
    return u, recs


@pytest.mark.parametrize("q0", [None, (0.3, -0.2)])
def test_fe2_equals_ufl_neo_hooke(q0):
    comm = MPI.COMM_WORLD
    model = NeoHookean(MU, LAM, q0=q0 or (0.0, 0.0))
    S = setup_strip(comm, model, ux=0.9, uy=0.2, use_Q=q0 is not None, prefix="fe2a_")
    recs = S.solver.solve()
    u_ref, recs_ref = _reference(S, S.problem.grips, q0)
    # same load path, same Newton iterations: the FE² tangent is the exact UFL derivative
    assert [r.snes_iterations for r in recs] == [r.snes_iterations for r in recs_ref]
    # displacements: both solves stop at |R| < 1e-12 with quadratic convergence, so the
    # difference is round-off amplified by the condition number (~1e2 here): 1e-12 is ample
    du = np.abs(S.u.x.array - u_ref.x.array).max()
    assert comm.allreduce(du, op=MPI.MAX) < 1e-12
    for r, rr in zip(recs, recs_ref):
        for g in ("left", "right"):
            np.testing.assert_allclose(r.reactions[g], rr.reactions[g], rtol=1e-11, atol=1e-12)
    assert abs(recs[-1].reactions["right"][0]) > 1.0       # a real load was carried

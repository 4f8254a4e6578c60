"""The load steps' predictors (``LoadPath.predictor``): every predictor reaches the same
converged path, and the quadratic one (Lagrange through the last three converged states) starts
its steps closer to the solution than the secant, once three states are known.

A large stretch of a neo-Hooke strip (90 % in four equal steps): the path u(lam) is smooth but
curved (the lateral contraction is not linear in the stretch), so the secant's error is
O(dlam^2) and the quadratic's O(dlam^3).
"""
from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("dolfinx")

from mpi4py import MPI  # noqa: E402

from fe2_dolfinx.macro.solver import LoadPath  # noqa: E402
from fe2_dolfinx.micro.analytic import NeoHookean  # noqa: E402
from macro_helpers import setup_strip  # noqa: E402

pytestmark = pytest.mark.mpi


def _path(predictor):
    path = LoadPath(initial_step=0.25, max_step=0.25, growth=1.0, predictor=predictor)
    S = setup_strip(MPI.COMM_WORLD, NeoHookean(1.0, 2.0), ux=2.7, path=path,
                    prefix=f"pred_{predictor}_")
    return S.solver.solve()


def test_predictors_reach_one_path_and_the_quadratic_starts_closer():
    recs = {p: _path(p) for p in ("extrapolate", "quadratic", "tangent")}
    ref = recs["extrapolate"]
    for p, rr in recs.items():
        assert [r.load for r in rr] == pytest.approx([0.25, 0.5, 0.75, 1.0]), p
        for a, b in zip(rr, ref):
            np.testing.assert_allclose(a.reactions["right"], b.reactions["right"], rtol=1e-9,
                                       atol=1e-9, err_msg=p)
    sec, quad = ([r.residual_history[0] for r in recs[p]] for p in ("extrapolate", "quadratic"))
    # steps 1 and 2 know fewer than three states: the same predictor (tangent, then secant)
    assert quad[:2] == pytest.approx(sec[:2], rel=1e-12)
    # from step 3 on the quadratic's |R0| is well below the secant's (measured: see the record)
    for k in (2, 3):
        assert quad[k] < 0.5 * sec[k], (k, quad, sec)
    its = {p: sum(r.snes_iterations for r in rr) for p, rr in recs.items()}
    assert its["quadratic"] <= its["extrapolate"], its


def _norms(a, b):
    return np.array([np.dot(a, a), np.dot(b, b)])


def test_quadratic_guess_is_exact_on_a_quadratic_path_and_limited():
    from fe2_dolfinx.macro.solver import quadratic_guess
    rng = np.random.default_rng(0)
    a, b, c = rng.normal(size=(3, 40))
    path = lambda lam: a + lam * b + 0.3 * lam ** 2 * c           # noqa: E731
    lams = (0.5, 0.35, 0.3)                                        # unequal increments
    got = quadratic_guess(0.7, lams, tuple(path(x) for x in lams), _norms)
    np.testing.assert_allclose(got, path(0.7), rtol=1e-12, atol=1e-12)
    # a sharp turn: the quadratic part is cut to the linear part's size
    us = (np.ones(40), np.zeros(40), np.ones(40))
    got = quadratic_guess(0.6, (0.5, 0.4, 0.3), us, _norms)
    lin = 0.1 * (us[0] - us[1]) / 0.1
    assert np.linalg.norm(got - us[0] - lin) == pytest.approx(np.linalg.norm(lin), rel=1e-12)

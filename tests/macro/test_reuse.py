"""Reuse of micro solutions under error control (docs/theory.md §11), on the macro strip with
the closed-form model (Q and H on): reuse on and off give the same committed grip forces to the
Newton tolerance, with fewer micro solves; the acceptance test |R| + B and its re-solve path;
the switches. Serial and under mpirun -n 2."""
from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("dolfinx")

from mpi4py import MPI  # noqa: E402

from fe2_dolfinx.macro.coupling import WorkOptions  # noqa: E402
from fe2_dolfinx.macro.problem import MacroProblem  # noqa: E402
from fe2_dolfinx.macro.solver import LoadPath  # noqa: E402
from fe2_dolfinx.micro.analytic import NeoHookean  # noqa: E402
from macro_helpers import setup_strip  # noqa: E402

pytestmark = pytest.mark.mpi

#: production-like tolerances (the scenes use 1e-8 / 1e-8): reuse is tied to them
OPTS = {"snes_rtol": 1e-8, "snes_atol": 1e-10, "snes_max_it": 20}
PATH = LoadPath(initial_step=0.2, max_step=0.2, growth=1.0)


def _model():
    return NeoHookean(1.0, 2.0, q0=(0.05, -0.1), c_QF=0.2, c_PH=0.1, c_QH=0.1)


def _run(work, prefix, comm=MPI.COMM_WORLD, problem_class=None):
    S = setup_strip(comm, _model(), div=(4, 6), ux=1.2, uy=0.1, use_Q=True, use_H=True,
                    prefix=prefix, path=PATH, snes_options=dict(OPTS), work=work)
    if problem_class is not None:
        S.problem.__class__ = problem_class
    return S, S.solver.solve()


def _tolerances(recs):
    """The absolute Newton tolerance of each step: max(atol, rtol |R0|)."""
    return np.array([max(OPTS["snes_atol"], OPTS["snes_rtol"] * r.residual_history[0])
                     for r in recs])


def _forces(recs):
    return np.array([np.concatenate([r.reactions["left"], r.reactions["right"]]) for r in recs])


def test_reuse_gives_the_same_forces_with_fewer_solves():
    _, off = _run(WorkOptions(reuse=False), "ru0_")
    S, on = _run(WorkOptions(reuse=True), "ru1_")
    assert [r.load for r in on] == [r.load for r in off]
    # both converged to |R| <= tol (reuse: |R| + B <= tol); a free-dof residual r moves the
    # grip reactions by about |r| (docs/theory.md §7): the forces agree to a few tolerances
    tol = np.maximum(_tolerances(off), _tolerances(on))
    diff = np.abs(_forces(on) - _forces(off)).max(axis=1)
    assert np.all(diff <= 4 * tol), (diff, tol)
    solved_off = sum(r.micro_point_evaluations for r in off)
    solved_on = sum(r.micro_point_evaluations for r in on)
    reused = sum(r.micro_points_reused for r in on)
    assert reused > 0 and solved_on < solved_off
    assert sum(r.micro_points_reused for r in off) == 0
    # every accepted iterate respected the acceptance test, with its bound recorded
    for r, t in zip(on, _tolerances(on)):
        assert r.residual_history[-1] + r.reuse_bound <= t * (1 + 1e-12)
        assert 0 <= r.reuse_max_error < 1e-3
    # the committed state is consistent: committed micro records are those of the memo
    assert S.coupler.memory[0].have.any()


class _Pessimist(MacroProblem):
    """Reports the bound of the linearised points a million times too large: the acceptance
    test then fails whenever anything is linearised, and the solver must solve those points
    again at the iterate (the path a bad estimate would take)."""

    @property
    def approximation_bound(self):
        return 1e6 * self.coupler.bound


def test_a_failed_acceptance_solves_the_linearised_points_again():
    _, off = _run(WorkOptions(reuse=False), "rv0_")
    S, on = _run(WorkOptions(reuse=True), "rv1_", problem_class=_Pessimist)
    assert sum(r.micro_points_verified for r in on) > 0
    tol = np.maximum(_tolerances(off), _tolerances(on))
    diff = np.abs(_forces(on) - _forces(off)).max(axis=1)
    assert np.all(diff <= 4 * tol), (diff, tol)
    # after the re-solve the accepted iterates are exact
    assert all(r.reuse_bound == 0.0 for r in on)
    assert not S.coupler._memo.approximated


def test_work_options_are_checked():
    with pytest.raises(ValueError, match="reuse_factor"):
        WorkOptions(reuse_factor=1.0)
    with pytest.raises(ValueError, match="balance"):
        WorkOptions(balance="rank")
    with pytest.raises(ValueError, match="warm_start"):
        setup_strip(MPI.COMM_WORLD, _model(), prefix="rw_", warm_start="committed",
                    work=WorkOptions(reuse=True))


def test_exact_sharing_solves_a_homogeneous_start_once():
    """At the first evaluation (u = 0) every point has F = I and the initial state: one
    solve serves all (exact sharing, on by default), with the same answer as without."""
    S, on = _run(WorkOptions(), "sh1_")
    _, off = _run(WorkOptions(share=False), "sh0_")
    n = MPI.COMM_WORLD.allreduce(S.rule.n_own)
    assert on[0].micro_points_shared == n - 1
    assert off[0].micro_points_shared == 0
    np.testing.assert_allclose(_forces(on), _forces(off), rtol=1e-12, atol=1e-14)

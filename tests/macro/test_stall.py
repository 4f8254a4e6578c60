"""The stall rule: a residual that saw-tooths below stall_rtol·|R₀| (micro states switching
between equilibria) is accepted after stall_its iterations, and recorded as such; without the
rule the same step ends in DIVERGED_MAX_IT (a cut-back).

The micro model is the analytic neo-Hooke law plus a stress jitter of relative size 1e-9 that
changes with every evaluation (as when RVEs jump between nearby equilibria): the Newton
converges quadratically to |R| ≈ 1e-9·|P| and can go no lower, far above the absolute 1e-16
asked, far below stall_rtol = 1e-6 of |R₀|.
"""
from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("dolfinx")

from mpi4py import MPI  # noqa: E402

from fe2_dolfinx.errors import LoadStepError  # noqa: E402
from fe2_dolfinx.macro.solver import STALL_REASON, LoadPath, StallRule  # noqa: E402
from fe2_dolfinx.micro.analytic import NeoHookean  # noqa: E402
from fe2_dolfinx.micro.protocol import ArrayState  # noqa: E402
from macro_helpers import setup_strip  # noqa: E402

pytestmark = pytest.mark.mpi


class Jittery:
    """NeoHookean whose P is multiplied by (1 + 1e-9·s), s = ±1 alternating per point and per
    evaluation (a uniform factor would leave the equilibrium exact)."""

    name, supports_Q, supports_H = "jittery", True, False

    def __init__(self):
        self.inner, self.calls = NeoHookean(1.0, 2.0), 0

    def initial_state(self, n):
        return ArrayState(n, {})

    def evaluate(self, kin, state, want):
        self.calls += 1
        r = self.inner.evaluate(kin, state, want)
        s = (-1.0) ** (self.calls + np.arange(kin.n))
        r.P = r.P * (1.0 + 1e-9 * s)[:, None, None]
        return r


OPTS = {"snes_rtol": 1e-14, "snes_atol": 1e-16, "snes_max_it": 12}


def test_stall_rule_accepts_a_saw_tooth_residual():
    S = setup_strip(MPI.COMM_WORLD, Jittery(), ux=0.3, prefix="st_",
                    path=LoadPath(initial_step=1.0, max_cutbacks=0),
                    snes_options=dict(OPTS), stall=StallRule(rtol=1e-6, its=5))
    rec = S.solver.solve()[-1]
    assert rec.reason == STALL_REASON and rec.load == 1.0 and rec.cutbacks == 0
    h = rec.residual_history
    assert rec.snes_iterations == 5 and len(h) == 6
    assert h[-1] <= 1e-6 * h[0] and h[-1] > OPTS["snes_atol"]


def test_without_the_stall_rule_the_same_step_fails():
    S = setup_strip(MPI.COMM_WORLD, Jittery(), ux=0.3, prefix="st0_",
                    path=LoadPath(initial_step=1.0, max_cutbacks=0),
                    snes_options=dict(OPTS), stall=StallRule(rtol=0.0))
    with pytest.raises(LoadStepError, match="DIVERGED_MAX_IT"):
        S.solver.solve()


def test_stall_rule_leaves_quadratic_convergence_alone():
    S = setup_strip(MPI.COMM_WORLD, NeoHookean(1.0, 2.0), ux=0.3, prefix="st1_",
                    path=LoadPath(initial_step=1.0),
                    snes_options={"snes_rtol": 1e-12, "snes_atol": 0.0, "snes_max_it": 12})
    rec = S.solver.solve()[-1]
    assert rec.reason == "CONVERGED_FNORM_RELATIVE"
    assert rec.residual_history[-1] <= 1e-12 * rec.residual_history[0]

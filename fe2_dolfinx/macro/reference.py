"""A plain UFL hyperelastic problem: the reference the FE² pipeline is verified against.

The same 2-D compressible neo-Hookean law as :mod:`fe2_dolfinx.micro.analytic`, written in UFL
and differentiated by UFL, on the same quadrature rule, grips and SNES driver. Used by the
verification tests and by ``benchmarks/bench_macro.py`` (FE² overhead ratio).
"""
from __future__ import annotations

import ufl
from dolfinx import fem

from .coupling import Timings
from .problem import Grip, GripProblem
from .quadrature import QuadratureRule

__all__ = ["NeoHookeanUFLProblem"]


class NeoHookeanUFLProblem(GripProblem):
    """Plain UFL neo-Hooke: W = mu/2 (I1 - 2) - mu ln J + lam/2 (ln J)^2, optional body term q0.

    Args:
        V, u: displacement space and Function.
        grips: the grips.
        rule: quadrature rule (the same as the FE² run, so both integrate identically).
        mu, lam: material constants (stress unit).
        q0: optional constant (2,) Q term: the residual gets + ∫ q0·v (Q sign convention).
        comm: communicator; timings: stage timers (new if None).

    Collective: construction.
    """

    def __init__(self, V, u, grips: list[Grip], rule: QuadratureRule, mu: float, lam: float,
                 q0=None, comm=None, timings: Timings | None = None):
        v, du = ufl.TestFunction(V), ufl.TrialFunction(V)
        msh = V.mesh
        F = ufl.Identity(2) + ufl.grad(u)
        Fit = ufl.inv(F).T
        lnJ = ufl.ln(ufl.det(F))
        P = fem.Constant(msh, float(mu)) * (F - Fit) + fem.Constant(msh, float(lam)) * lnJ * Fit
        R = ufl.inner(P, ufl.grad(v)) * rule.dx
        if q0 is not None:
            R += ufl.dot(fem.Constant(msh, tuple(float(c) for c in q0)), v) * rule.dx
        self.R_ufl = R
        self.K_ufl = ufl.derivative(R, u, du)
        self._setup(V, u, grips, comm if comm is not None else msh.comm, timings or Timings())

    def update(self, tangent: bool) -> bool:
        return True

"""A closed-form compressible neo-Hookean point model: the verification double of the network RVE.

It implements :class:`fe2_dolfinx.micro.protocol.MicroModel` exactly (batch-first, pure, exact
tangents) so that the macro solver can be checked against a plain UFL hyperelastic solve, and
its Q / H tangent wiring against finite differences before the network RVE exists.

Strain energy per reference area (2-D, i.e. a membrane with the plane quantities only)::

    W(F) = mu/2 (I1 - 2) - mu ln J + lam/2 (ln J)^2,    I1 = F:F,  J = det F

    P      = mu (F - F^-T) + lam ln J F^-T
    dP/dF  = mu d_ik d_JL + (mu - lam ln J) Fi_Jk Fi_Li + lam Fi_Ji Fi_Lk      (Fi = F^-1)

Optional synthetic terms (not physics; they exist to exercise the macro wiring):

* ``q0`` (2,): a constant body-force term, Q = q0.
* ``c_QF`` with direction ``b`` (2,): Q_i += c_QF (F - I)_iJ b_J, so dQ_i/dF_kL = c_QF d_ik b_L.
* ``c_PH`` with direction ``a`` (2,): P_iJ += c_PH H_iJK a_K (only when ``kin.H`` is given),
  dP_iJ/dH_kLM = c_PH d_ik (d_JL a_M + d_JM a_L)/2 (symmetrised in L, M as the protocol asks).
* ``c_QH``: Q_i += c_QH H_iKK (a Laplacian-like term), dQ_i/dH_kLM = c_QH d_ik d_LM.

Units: mu, lam in the stress unit (force per length); q0 and c_QF in force per area; c_PH in
force; c_QH in force per length.

numpy only: never imports dolfinx, ufl, petsc4py or mpi4py.
"""
from __future__ import annotations

import numpy as np

from .protocol import ArrayState, Kinematics, MicroResponse, Want, cauchy_stress

__all__ = ["NeoHookean", "neo_hookean_P", "neo_hookean_dPdF"]

_I2 = np.eye(2)


def _det(F: np.ndarray) -> np.ndarray:
    """det of (n, 2, 2) in closed form (batched LAPACK is ~10x slower for 2x2)."""
    return F[:, 0, 0] * F[:, 1, 1] - F[:, 0, 1] * F[:, 1, 0]


def _inv(F: np.ndarray, J: np.ndarray | None = None) -> np.ndarray:
    """Inverse of (n, 2, 2) in closed form."""
    J = _det(F) if J is None else J
    Fi = np.empty_like(F)
    Fi[:, 0, 0], Fi[:, 1, 1] = F[:, 1, 1], F[:, 0, 0]
    Fi[:, 0, 1], Fi[:, 1, 0] = -F[:, 0, 1], -F[:, 1, 0]
    return Fi / J[:, None, None]


def neo_hookean_P(F: np.ndarray, mu: float, lam: float) -> np.ndarray:
    """First Piola stress of the 2-D compressible neo-Hookean law.

    Args:
        F: (n, 2, 2) deformation gradients with det F > 0.
        mu, lam: Lamé-like constants (stress unit).

    Returns:
        (n, 2, 2) P, force index first.
    """
    J = _det(F)
    FiT = np.swapaxes(_inv(F, J), 1, 2)
    lnJ = np.log(J)
    return mu * (F - FiT) + lam * lnJ[:, None, None] * FiT


def neo_hookean_dPdF(F: np.ndarray, mu: float, lam: float) -> np.ndarray:
    """Exact tangent dP_iJ/dF_kL of :func:`neo_hookean_P`.

    Returns:
        (n, 2, 2, 2, 2) array indexed [p, i, J, k, L].
    """
    J = _det(F)
    Fi = _inv(F, J)
    lnJ = np.log(J)
    eye4 = np.einsum("ik,JL->iJkL", _I2, _I2)
    return (mu * eye4[None]
            + (mu - lam * lnJ)[:, None, None, None, None] * np.einsum("pJk,pLi->piJkL", Fi, Fi)
            + lam * np.einsum("pJi,pLk->piJkL", Fi, Fi))


class NeoHookean:
    """Closed-form compressible neo-Hookean point model (with optional synthetic Q/H terms).

    Args:
        mu: shear modulus (stress unit), > 0.
        lam: first Lamé constant (stress unit), > -mu.
        q0: (2,) constant body-force term added to Q (force per area).
        c_QF: coefficient of the synthetic F-dependent Q term (force per area).
        b: (2,) direction of the synthetic F-dependent Q term.
        c_PH: coefficient of the synthetic H-dependent stress term (force).
        a: (2,) direction of the synthetic H-dependent stress term.
        c_QH: coefficient of the synthetic H-dependent Q term (force per length).

    Points with det F <= 0 (or non-finite F) are reported as not converged; their outputs are
    those of F = I (finite, meaningless), as the protocol asks.
    """

    name = "neo-hookean"
    #: the extras of evaluate with want.extras: key -> per-point shape
    extra_shapes = {"cauchy": (2, 2)}

    def __init__(self, mu: float = 1.0, lam: float = 1.0, q0=(0.0, 0.0), c_QF: float = 0.0,
                 b=(1.0, 0.0), c_PH: float = 0.0, a=(1.0, 0.5), c_QH: float = 0.0):
        if not mu > 0:
            raise ValueError(f"NeoHookean: expected mu > 0, got {mu}")
        if not lam > -mu:
            raise ValueError(f"NeoHookean: expected lam > -mu, got lam={lam}, mu={mu}")
        self.mu, self.lam = float(mu), float(lam)
        self.q0 = np.asarray(q0, dtype=float).reshape(2)
        self.b = np.asarray(b, dtype=float).reshape(2)
        self.a = np.asarray(a, dtype=float).reshape(2)
        self.c_QF, self.c_PH, self.c_QH = float(c_QF), float(c_PH), float(c_QH)
        self.supports_Q = True
        self.supports_H = self.c_PH != 0.0 or self.c_QH != 0.0
        # the synthetic terms are not objective (fixed directions, constant q0)
        self.objective = not (self.c_QF or self.c_PH or self.c_QH or np.any(self.q0))

    def __repr__(self) -> str:
        return (f"NeoHookean(mu={self.mu}, lam={self.lam}, q0={self.q0.tolist()}, "
                f"c_QF={self.c_QF}, c_PH={self.c_PH}, c_QH={self.c_QH})")

    def params(self) -> dict:
        """The model parameters as a JSON-serialisable dict (for run records)."""
        return {"mu": self.mu, "lam": self.lam, "q0": self.q0.tolist(), "c_QF": self.c_QF,
                "b": self.b.tolist(), "c_PH": self.c_PH, "a": self.a.tolist(),
                "c_QH": self.c_QH}

    def initial_state(self, n_points: int) -> ArrayState:
        """No history: an empty state bundle of ``n_points`` points."""
        return ArrayState(int(n_points), {})

    def evaluate(self, kin: Kinematics, state: ArrayState, want: Want = Want()) -> MicroResponse:
        """Evaluate all points (pure; not collective).

        Args:
            kin: kinematics of n points (H optional).
            state: an :class:`ArrayState` of n points (returned unchanged: no history).
            want: what to compute.

        Returns:
            A :class:`MicroResponse`; ``iterations`` are 0, ``residual`` 0.
        """
        n = kin.n
        if state.n != n:
            raise ValueError(f"NeoHookean.evaluate: state has {state.n} points, kin has {n}")
        F = kin.F
        with np.errstate(all="ignore"):
            J = _det(F)
        ok = np.isfinite(F).all(axis=(1, 2)) & np.isfinite(J) & (J > 0)
        Fs = np.where(ok[:, None, None], F, _I2)
        P = neo_hookean_P(Fs, self.mu, self.lam) if n else np.zeros((0, 2, 2))
        H = kin.H
        if H is not None:
            H = np.where(ok[:, None, None, None], H, 0.0)
            if self.c_PH:
                P = P + self.c_PH * np.einsum("piJK,K->piJ", H, self.a)
        resp = MicroResponse(P=P, state=state, converged=ok, iterations=np.zeros(n, dtype=int),
                             residual=np.zeros(n))
        if want.tangent:
            resp.dPdF = neo_hookean_dPdF(Fs, self.mu, self.lam) if n else np.zeros((0,) + (2,) * 4)
            if H is not None:
                dPdH = 0.5 * self.c_PH * (np.einsum("ik,JL,M->iJkLM", _I2, _I2, self.a)
                                          + np.einsum("ik,JM,L->iJkLM", _I2, _I2, self.a))
                resp.dPdH = np.broadcast_to(dPdH, (n,) + dPdH.shape).copy()
        if want.Q:
            Q = np.broadcast_to(self.q0, (n, 2)).copy()
            if self.c_QF:
                Q += self.c_QF * np.einsum("piJ,J->pi", Fs - _I2, self.b)
            if H is not None and self.c_QH:
                Q += self.c_QH * np.einsum("piKK->pi", H)
            resp.Q = Q
            if want.tangent:
                dQdF = self.c_QF * np.einsum("ik,L->ikL", _I2, self.b)
                resp.dQdF = np.broadcast_to(dQdF, (n, 2, 2, 2)).copy()
                if H is not None:
                    dQdH = self.c_QH * np.einsum("ik,LM->ikLM", _I2, _I2)
                    resp.dQdH = np.broadcast_to(dQdH, (n, 2, 2, 2, 2)).copy()
        if want.extras:
            Jc = _det(Fs)
            resp.extras["cauchy"] = cauchy_stress(P, Fs, Jc)
        return resp

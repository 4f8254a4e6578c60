"""The example plug-in's micro models and fibril law (numpy only, like fe2-dolfinx's micro side).

Both factories take the scene's ``[regions.params]`` table as keyword arguments and raise
:class:`fe2_dolfinx.errors.InputError` for bad values, as the built-in models do.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fe2_dolfinx.errors import InputError
from fe2_dolfinx.micro.protocol import ArrayState, Kinematics, MicroResponse, Want

__all__ = ["YeohPoint", "SoftplusLaw", "make_yeoh", "make_softplus_network"]


def _positive(where, v):
    try:
        v = float(v)
    except (TypeError, ValueError):
        raise InputError(f"{where}: expected a positive number, got {v!r}") from None
    if not (np.isfinite(v) and v > 0):
        raise InputError(f"{where}: expected a positive number, got {v!r}")
    return v


# ----------------------------------------------------------------------------- point model
@dataclass(frozen=True)
class YeohPoint:
    """Compressible 2-D Yeoh law, a closed-form point model (no history, no Q, no H).

    ``W(F) = c1 a + c2 a^2 + k/2 (ln J)^2`` with ``a = I1 - 2 - 2 ln J >= 0`` (``I1 = F:F``,
    ``J = det F``); c2 = 0 is the neo-Hookean law with ``mu = 2 c1``. With ``G = F - F^-T``:

        P      = 2 (c1 + 2 c2 a) G + k ln J F^-T
        dP/dF  = 8 c2 G_iJ G_kL + 2 (c1 + 2 c2 a)(d_ik d_JL + Fi_Jk Fi_Li)
                 + k (F^-T_iJ F^-T_kL - ln J Fi_Jk Fi_Li)

    Units: c1, c2, k in force per length (membrane stress).
    """

    c1: float = 0.5
    c2: float = 0.1
    k: float = 2.0
    name: str = "example-yeoh"

    supports_Q = False
    supports_H = False

    def initial_state(self, n_points: int) -> ArrayState:
        return ArrayState(int(n_points), {})

    def evaluate(self, kin: Kinematics, state, want: Want = Want()) -> MicroResponse:
        F = kin.F
        n = kin.n
        J = F[:, 0, 0] * F[:, 1, 1] - F[:, 0, 1] * F[:, 1, 0]
        ok = J > 0
        Js = np.where(ok, J, 1.0)                 # keep the arrays finite where J <= 0
        Fi = np.empty_like(F)
        Fi[:, 0, 0], Fi[:, 1, 1] = F[:, 1, 1], F[:, 0, 0]
        Fi[:, 0, 1], Fi[:, 1, 0] = -F[:, 0, 1], -F[:, 1, 0]
        Fi /= Js[:, None, None]
        FiT = np.swapaxes(Fi, 1, 2)
        lnJ = np.log(Js)
        a = np.einsum("piJ,piJ->p", F, F) - 2.0 - 2.0 * lnJ
        G = F - FiT
        s = 2.0 * (self.c1 + 2.0 * self.c2 * a)
        P = s[:, None, None] * G + self.k * lnJ[:, None, None] * FiT
        resp = MicroResponse(P=P, state=ArrayState(n, {}), converged=ok,
                             iterations=np.zeros(n, int), residual=np.zeros(n))
        if want.tangent:
            eye = np.einsum("ik,JL->iJkL", np.eye(2), np.eye(2))
            FF = np.einsum("pJk,pLi->piJkL", Fi, Fi)
            resp.dPdF = (8.0 * self.c2 * np.einsum("piJ,pkL->piJkL", G, G)
                         + s[:, None, None, None, None] * (eye[None] + FF)
                         + self.k * (np.einsum("piJ,pkL->piJkL", FiT, FiT)
                                     - lnJ[:, None, None, None, None] * FF))
        if want.Q:
            resp.Q = np.zeros((n, 2))              # no Q (supports_Q is False)
            if want.tangent:
                resp.dQdF = np.zeros((n, 2, 2, 2))
        return resp


def make_yeoh(c1=0.5, c2=0.1, k=2.0) -> YeohPoint:
    """Entry point ``example-yeoh``: ``params = {c1, c2, k}``."""
    if not (np.isfinite(float(c2)) and float(c2) >= 0):
        raise InputError(f"example-yeoh.c2: expected a number >= 0, got {c2!r}")
    return YeohPoint(c1=_positive("example-yeoh.c1", c1), c2=float(c2),
                     k=_positive("example-yeoh.k", k))


# ----------------------------------------------------------------------------- fibril law
@dataclass(frozen=True)
class SoftplusLaw:
    """A smooth toe-to-linear fibril law: ``f = k eps_t [ln(1 + exp(e / eps_t)) - ln 2]``.

    ``e = λ - 1``; ``df/dλ = k σ(e / eps_t)`` with σ the logistic function: half the stiffness
    k at rest, k in tension beyond a few ``eps_t`` (the linear region after the toe), tending
    to zero in compression (a buckling fibril), where the force is bounded below by
    ``-k eps_t ln 2``. Any object with ``force(lam, cap) -> (f, df/dλ)`` can be a network's
    law (``fe2_dolfinx.micro.laws``); this one ignores the cap (it is linear at large stretch
    already). ``force_scale`` sets the scale of the network's residual tolerance.

    Units: k in the force unit.
    """

    k: float = 40.0
    eps_t: float = 0.02

    @property
    def force_scale(self) -> float:
        return self.k

    @property
    def stiffness0(self) -> float:
        return 0.5 * self.k

    def force(self, lam, cap=None):
        x = (np.asarray(lam, dtype=float) - 1.0) / self.eps_t
        f = self.k * self.eps_t * (np.logaddexp(0.0, x) - np.log(2.0))
        df = self.k * 0.5 * (1.0 + np.tanh(0.5 * x))       # the logistic σ(x), overflow-free
        return f, df


def make_softplus_network(network=None, generate=None, clean=True, k=40.0, eps_t=0.02, K=0.0,
                          rotation="energy", averaging_length=1.0, newton=None):
    """Entry point ``example-softplus-network``: fe2-dolfinx's network RVE with :class:`SoftplusLaw`.

    ``network`` (a ``.npz`` file, relative to the scene's folder: it is listed in
    ``path_params``) or ``generate = {fibrils, kappa, mean_angle, seed}``; ``k``, ``eps_t`` of
    the law; ``K``, ``rotation``, ``averaging_length``, ``newton`` as for the built-in
    "network" model.
    """
    from fe2_dolfinx.micro.equilibrium import NewtonOptions
    from fe2_dolfinx.micro.laws import AngularSpring
    from fe2_dolfinx.micro.registry import build_network
    from fe2_dolfinx.micro.rve import NetworkRVE

    net, _ = build_network(network, generate, clean)
    law = SoftplusLaw(k=_positive("example-softplus-network.k", k),
                      eps_t=_positive("example-softplus-network.eps_t", eps_t))
    return NetworkRVE(net, law=law, angular=AngularSpring(K=float(K)), rotation=rotation,
                      cap=None, averaging_length=_positive("averaging_length", averaging_length),
                      newton=NewtonOptions(**dict(newton or {})), name="example-softplus-network")


# the settings that are file paths: fe2-dolfinx resolves them from the scene's folder
make_softplus_network.path_params = ("network",)

"""The network RVE micro model: boundary drive, equilibrium, averaged P and Q, exact tangents.

Each Gauss point carries one instance of the same network (the paper uses one micromesh at all
points of a region). The RVE is the unit square in RVE units; it stands for a material averaging
area of side ``l`` (the *averaging length*, in macro length units; paper eq. 20-22: ``l = η r``,
``η = Σ L_R / ρ`` from the fibril length density ρ).

Boundary drive (downscaling, see ``docs/theory.md`` §3): with ``Y = X_R − (½, ½)``,

    x_b = (½, ½) + F Y_b + (l/2) H : (Y_b ⊗ Y_b)

Averages (upscaling, §4): with the boundary reactions ``f_b = g_b`` of the converged network,

    P_iJ = (1 / l) Σ_b f_bi Y_bJ                                    (eq. 25-26)
    Q_i  = (1 / l²) Σ_b f_bi w_b − P_iJ H_kJk,
    w_b  = N_b · (F − I) · N_b + l N_bk H_kJL Y_bL N_bJ               (eq. 27-29)

Tangents come from condensing the converged Jacobian onto the drive modes (eq. 30-31), which
also gives the first-order predictor used for warm starts.

Pure numpy/scipy; never imports dolfinx, petsc4py or mpi4py.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from .equilibrium import (NetworkMechanics, NetworkTopology, NewtonOptions, condense,
                          solve_equilibrium)
from .laws import AngularSpring, ExponentialLaw
from .network import Network
from .protocol import ArrayState, Kinematics, MicroResponse, Want

log = logging.getLogger(__name__)

__all__ = ["NetworkRVE", "drive_modes", "macro_stretch", "orientation_and_birefringence"]

CENTER = np.array([0.5, 0.5])


def macro_stretch(F: np.ndarray):
    """Largest principal stretch of F (n, 2, 2) and its derivative d λ / dF (n, 2, 2)."""
    C = np.einsum("pki,pkj->pij", F, F)
    w, v = np.linalg.eigh(C)
    lam = np.sqrt(np.maximum(w[:, 1], 0.0))
    nvec = v[:, :, 1]
    dl = np.einsum("pkj,pj,pl->pkl", F, nvec, nvec) / np.maximum(lam, 1e-300)[:, None, None]
    return lam, dl


def drive_modes(Y: np.ndarray, l: float, with_H: bool) -> np.ndarray:
    """Boundary drive modes M (2 n_b, n_modes): dx_b / dθ with θ = (F flat, H flat).

    Mode ``2k + L`` is F_kL; mode ``4 + 4k + 2L + M`` is H_kLM (when ``with_H``).
    """
    nb = Y.shape[0]
    m = 12 if with_H else 4
    M = np.zeros((nb, 2, m))
    for k in range(2):
        for L in range(2):
            M[:, k, 2 * k + L] = Y[:, L]
            if with_H:
                for Mi in range(2):
                    M[:, k, 4 + 4 * k + 2 * L + Mi] = 0.5 * l * Y[:, L] * Y[:, Mi]
    return M.reshape(2 * nb, m)


def orientation_and_birefringence(x, segments, area=1.0):
    """Orientation tensor (eq. 32) and birefringence proxies (eq. 34-35) of positions x.

    Args:
        x: (n, N, 2) current node positions; segments: (m, 2).
        area: current RVE area (RVE units).

    Returns:
        dict of (n, ...) arrays: Omega (2, 2), length (total current length), gamma,
        gamma_xx = γ cos²φ, gamma_yy = γ sin²φ, phi (principal direction of the largest
        eigenvalue in [0, π)).
    """
    d = x[:, segments[:, 1]] - x[:, segments[:, 0]]
    ell = np.linalg.norm(d, axis=2)
    tot = ell.sum(axis=1)
    Om = np.einsum("pm,pmi,pmj->pij", 1.0 / np.maximum(ell, 1e-300), d, d) / tot[:, None, None]
    w, v = np.linalg.eigh(Om)
    gamma = (w[:, 1] - w[:, 0]) * tot / area
    phi = np.mod(np.arctan2(v[:, 1, 1], v[:, 0, 1]), np.pi)
    return dict(Omega=Om, length=tot, gamma=gamma, gamma_xx=gamma * np.cos(phi) ** 2,
                gamma_yy=gamma * np.sin(phi) ** 2, phi=phi)


@dataclass(eq=False)
class NetworkRVE:
    """Network RVE micro model (implements :class:`~.protocol.MicroModel`).

    Args:
        network: the micromesh (cleaned: every node connected to the boundary).
        law: segment force law (default: the paper's exponential law, α = 40, β = 6).
        angular: angular law (default: linear spring with K = 0 and the crossing barrier).
        rotation: "chord" (paper eq. 16), "energy" (angular spring from an energy) or "none".
        cap: stretch cap of the force law: "macro" (the paper: largest macro principal stretch +
            ``cap_offset``), a number (fixed cap), or None (no cap).
        averaging_length: l, the side of the material averaging area in macro length units.
            Scales P (∝ 1/l) and Q (∝ 1/l²); default 1.
        newton: Newton options.
        store_sensitivities: keep dx_free/dθ (float32) in the state for the first-order predictor.
    """

    network: Network
    law: object = field(default_factory=ExponentialLaw)
    angular: object = field(default_factory=AngularSpring)
    rotation: str = "chord"
    cap: object = "macro"
    cap_offset: float = 0.05
    averaging_length: float = 1.0
    newton: NewtonOptions = field(default_factory=NewtonOptions)
    store_sensitivities: bool = True
    name: str = "network"

    supports_Q = True
    supports_H = True

    def __post_init__(self):
        if not (np.isfinite(self.averaging_length) and self.averaging_length > 0):
            raise InputError(f"averaging_length: expected a positive length, got {self.averaging_length}")
        if not (self.cap is None or self.cap == "macro" or
                (isinstance(self.cap, (int, float)) and self.cap > 1)):
            raise InputError(f"cap: expected 'macro', a stretch > 1, or None, got {self.cap!r}")
        self.topo = NetworkTopology(self.network, self.rotation)
        self.mech = NetworkMechanics(self.topo, self.law,
                                     None if self.rotation == "none" else self.angular)
        X = self.network.nodes
        self.Y_b = X[self.topo.bnodes] - CENTER
        self.N_b = self.network.boundary_normals()
        self.Y_f = X[self.topo.fnodes] - CENTER

    # ----------------------------------------------------------------- protocol
    def initial_state(self, n_points: int) -> ArrayState:
        nf = self.topo.nf
        x0 = np.broadcast_to(self.network.nodes[self.topo.fnodes].ravel(), (n_points, nf)).copy()
        arrays = dict(x=x0, theta=np.zeros((n_points, 12)), has_Y=np.zeros(n_points, bool),
                      angles=np.broadcast_to(self.topo.theta0.astype(np.float32),
                                             (n_points, len(self.topo.theta0))).copy())
        if self.store_sensitivities:
            arrays["Y"] = np.zeros((n_points, nf, 12), np.float32)
        return ArrayState(n_points, arrays)

    def _positions(self, F, H, Yp):
        """Affine-plus-bilinear map of reference points Yp (k, 2) for all points: (n, k, 2)."""
        x = CENTER + np.einsum("pij,bj->pbi", F, Yp)
        if H is not None:
            x = x + 0.5 * self.averaging_length * np.einsum("pijk,bj,bk->pbi", H, Yp, Yp)
        return x

    def _caps(self, F):
        if self.cap is None:
            return None, None
        if self.cap == "macro":
            lam, dl = macro_stretch(F)
            return lam + self.cap_offset, dl
        return np.full(F.shape[0], float(self.cap)), None

    def evaluate(self, kin: Kinematics, state: ArrayState, want: Want = Want()) -> MicroResponse:
        t0 = time.perf_counter()
        n = kin.n
        F, H = kin.F, kin.H
        topo, l = self.topo, self.averaging_length
        with_H = H is not None
        theta = np.zeros((n, 12))
        theta[:, :4] = (F - np.eye(2)).reshape(n, 4)
        if with_H:
            theta[:, 4:] = H.reshape(n, 8)
        # boundary positions and initial guess (first-order predictor, eq. 30-31)
        xb = self._positions(F, H, self.Y_b)
        x = self._positions(F, H, self.network.nodes - CENTER)
        x[:, topo.bnodes] = xb
        xf = state["x"].copy()
        has_Y = state["has_Y"]
        if self.store_sensitivities and np.any(has_Y):
            dth = theta - state["theta"]
            xf[has_Y] += np.einsum("pfm,pm->pf", state["Y"][has_Y].astype(float), dth[has_Y])
        if np.any(~has_Y):
            xf[~has_Y] = self._positions(F[~has_Y], None if H is None else H[~has_Y], self.Y_f).reshape(-1, topo.nf)
        x[:, topo.fnodes] = xf.reshape(n, -1, 2)
        cap, dcap_dF = self._caps(F)
        angles = state["angles"].astype(float)
        eq = solve_equilibrium(self.mech, x, cap, self.newton, theta_ref=angles)
        if np.any(~eq.converged) and np.any(has_Y):
            # predictor overshoot: retry those points from the committed interior positions
            retry = ~eq.converged
            x2 = x[retry].copy()
            x2[:, topo.fnodes] = state["x"][retry].reshape(int(retry.sum()), -1, 2)
            eq2 = solve_equilibrium(self.mech, x2, None if cap is None else cap[retry],
                                    self.newton, theta_ref=angles[retry])
            for k in ("x", "converged", "iterations", "residual", "barrier", "theta"):
                getattr(eq, k)[retry] = getattr(eq2, k) if k != "iterations" else \
                    getattr(eq, k)[retry] + eq2.iterations
            eq.factorizations += eq2.factorizations
        x = eq.x
        t_eq = time.perf_counter() - t0
        # forces and (optionally) condensed sensitivities
        M = dcap = None
        if want.tangent or self.store_sensitivities:
            M = drive_modes(self.Y_b, l, with_H)
            if cap is not None and dcap_dF is not None:
                dcap = np.zeros((n, M.shape[1]))
                dcap[:, :4] = dcap_dF.reshape(n, 4)
        if want.tangent:
            dxi, dfb, g = condense(self.mech, x, M, cap, dcap, theta_ref=eq.theta)
        else:
            g = self.mech.evaluate(x, cap, need_K=False, theta_ref=eq.theta)["g"]
            dxi = dfb = None
        fb = g[:, topo.bdofs].reshape(n, -1, 2)                     # (n, nb, 2)
        P = np.einsum("pbi,bJ->piJ", fb, self.Y_b) / l
        resp = MicroResponse(P=P, state=None, converged=eq.converged, iterations=eq.iterations,
                             residual=eq.residual)
        m = None if M is None else M.shape[1]
        if want.tangent:
            dfb4 = dfb.reshape(n, -1, 2, m)
            dPdt = np.einsum("pbim,bJ->piJm", dfb4, self.Y_b) / l  # (n, 2, 2, m)
            resp.dPdF = dPdt[..., :4].reshape(n, 2, 2, 2, 2)
            if with_H:
                resp.dPdH = dPdt[..., 4:].reshape(n, 2, 2, 2, 2, 2)
        if want.Q:
            NN = np.einsum("bk,bJ->bkJ", self.N_b, self.N_b)
            Fm = F - np.eye(2)
            w = np.einsum("bkJ,pkJ->pb", NN, Fm)
            if with_H:
                w += l * np.einsum("bk,pkJL,bL,bJ->pb", self.N_b, H, self.Y_b, self.N_b)
                trH = np.einsum("pkJk->pJ", H)
            Q = np.einsum("pbi,pb->pi", fb, w) / l ** 2
            if with_H:
                Q -= np.einsum("piJ,pJ->pi", P, trH)
            resp.Q = Q
            if want.tangent:
                dw = np.zeros((len(self.N_b), m))
                dw[:, :4] = NN.reshape(-1, 4)
                if with_H:
                    Hm = 0.5 * l * (np.einsum("bk,bL,bM->bkLM", self.N_b, self.N_b, self.Y_b) +
                                    np.einsum("bk,bM,bL->bkLM", self.N_b, self.N_b, self.Y_b))
                    dw[:, 4:] = Hm.reshape(-1, 8)
                dQ = (np.einsum("pbim,pb->pim", dfb4, w) + np.einsum("pbi,bm->pim", fb, dw)) / l ** 2
                if with_H:
                    dQ -= np.einsum("piJm,pJ->pim", dPdt, trH)
                    eye = np.eye(2)
                    dtr = 0.5 * (np.einsum("piL,kM->pikLM", P, eye) + np.einsum("piM,kL->pikLM", P, eye))
                    dQ[..., 4:] -= dtr.reshape(n, 2, 8)
                resp.dQdF = dQ[..., :4].reshape(n, 2, 2, 2)
                if with_H:
                    resp.dQdH = dQ[..., 4:].reshape(n, 2, 2, 2, 2)
        if want.extras:
            ob = orientation_and_birefringence(x, topo.seg, area=np.linalg.det(F))
            J = np.linalg.det(F)
            ob["cauchy"] = np.einsum("piJ,pkJ->pik", P, F) / J[:, None, None]
            ob["barrier_segments"] = eq.barrier
            resp.extras = ob
        # trial state
        arrays = dict(x=x[:, topo.fnodes].reshape(n, -1), theta=theta,
                      has_Y=state["has_Y"].copy(), angles=eq.theta.astype(np.float32))
        if self.store_sensitivities:
            Ynew = state["Y"].copy()
            if dxi is not None:
                Ynew[:, :, :m] = dxi.astype(np.float32)
                if m < 12:
                    Ynew[:, :, m:] = 0
                arrays["has_Y"] = np.ones(n, bool)
            arrays["Y"] = Ynew
        resp.state = ArrayState(n, arrays)
        resp.info = dict(seconds=time.perf_counter() - t0, seconds_equilibrium=t_eq,
                         factorizations=eq.factorizations, failed=int(np.sum(~eq.converged)),
                         barrier_points=int(np.sum(eq.barrier > 0)))
        return resp

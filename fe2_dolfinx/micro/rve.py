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
from .stats import birefringence, orientation_tensor

log = logging.getLogger(__name__)

__all__ = ["NetworkRVE", "drive_modes", "macro_stretch"]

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
        q_form: "objective" (derived, ``docs/theory.md`` §5; Q = 0 without H) or "paper"
            (eq. 13 read literally with the full displacement gradient; not objective).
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
    q_form: str = "objective"
    name: str = "network"

    supports_Q = True
    supports_H = True

    def __post_init__(self):
        if not (np.isfinite(self.averaging_length) and self.averaging_length > 0):
            raise InputError(f"averaging_length: expected a positive length, got {self.averaging_length}")
        if self.q_form not in ("objective", "paper"):
            raise InputError(f"q_form: expected 'objective' or 'paper', got {self.q_form!r}")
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

    def _q_weights(self, F, H):
        """Boundary weights w (n, n_b) and trace term c (n, 2) of Q = Σ f w / l² − P c.

        objective form (default, ``docs/theory.md`` §5): the averaging area's boundary moves, as
        its centre moves, with ``v = F(X_b) F(X_0)⁻¹ − I ≈ l H(Y_b) F⁻¹``; with the current
        boundary normal ``n_b ∝ F⁻ᵀ N_b``: ``w_b = l n_b·(H Y_b F⁻¹)·n_b``,
        ``c_J = H_kJL F⁻¹_Lk``. paper form (eq. 13 read literally in the reference
        configuration, with the full displacement gradient ``u_k,I``):
        ``w_b = N_b·(F − I + l H Y_b)·N_b``, ``c_J = H_kJk``.
        Works for complex F, H (complex-step derivatives).
        """
        l, N, Y = self.averaging_length, self.N_b, self.Y_b
        n = F.shape[0]
        Hx = np.zeros((n, 2, 2, 2), dtype=F.dtype) if H is None else H
        if self.q_form == "paper":
            w = np.einsum("bk,pkJ,bJ->pb", N, F - np.eye(2), N) + \
                l * np.einsum("bk,pkJL,bL,bJ->pb", N, Hx, Y, N)
            c = np.einsum("pkJk->pJ", Hx)
            return w, c
        det = F[:, 0, 0] * F[:, 1, 1] - F[:, 0, 1] * F[:, 1, 0]
        Finv = np.stack([np.stack([F[:, 1, 1], -F[:, 0, 1]], -1),
                         np.stack([-F[:, 1, 0], F[:, 0, 0]], -1)], 1) / det[:, None, None]
        mvec = np.einsum("pJi,bJ->pbi", Finv, N)                  # F⁻ᵀ N
        nrm = np.sqrt(np.einsum("pbi,pbi->pb", mvec, mvec))       # complex-safe norm
        nb = mvec / nrm[..., None]
        A = np.einsum("pkJL,bL,pJI->pbkI", Hx, Y, Finv)           # H(Y_b) F⁻¹
        w = l * np.einsum("pbk,pbkI,pbI->pb", nb, A, nb)
        c = np.einsum("pkJL,pLk->pJ", Hx, Finv)
        return w, c

    def _q_weights_derivative(self, F, H, m):
        """dw/dθ (n, n_b, m) and dc/dθ (n, 2, m) by complex-step differentiation (exact to
        round-off: w and c are closed-form analytic functions of F and H)."""
        n = F.shape[0]
        h = 1e-30
        dw = np.zeros((n, len(self.N_b), m))
        dc = np.zeros((n, 2, m))
        Fc = F.astype(complex)
        Hc = None if H is None else H.astype(complex)
        for j in range(m):
            Fj, Hj = Fc.copy(), None if Hc is None else Hc.copy()
            if j < 4:
                Fj[:, j // 2, j % 2] += 1j * h
            else:
                k, L, M = np.unravel_index(j - 4, (2, 2, 2))
                Hj[:, k, L, M] += 1j * h
            w, c = self._q_weights(Fj, Hj)
            dw[..., j], dc[..., j] = w.imag / h, c.imag / h
        if m > 4:   # the protocol's H-derivatives are symmetrised in the last two indices
            for a in (dw, dc):
                hh = a[..., 4:].reshape(a.shape[:-1] + (2, 2, 2))
                a[..., 4:] = (0.5 * (hh + np.swapaxes(hh, -1, -2))).reshape(a.shape[:-1] + (8,))
        return dw, dc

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
            if with_H or self.q_form == "paper":
                w, c = self._q_weights(F, H)
                Q = np.einsum("pbi,pb->pi", fb, w) / l ** 2 - np.einsum("piJ,pJ->pi", P, c)
            else:
                w = c = None
                Q = np.zeros((n, 2))          # objective form: Q vanishes without H
            resp.Q = Q
            if want.tangent:
                if w is None:
                    dQ = np.zeros((n, 2, m))
                else:
                    dw, dc = self._q_weights_derivative(F, H, m)
                    dQ = (np.einsum("pbim,pb->pim", dfb4, w) + np.einsum("pbi,pbm->pim", fb, dw)) / l ** 2
                    dQ -= np.einsum("piJm,pJ->pim", dPdt, c) + np.einsum("piJ,pJm->pim", P, dc)
                resp.dQdF = dQ[..., :4].reshape(n, 2, 2, 2)
                if with_H:
                    resp.dQdH = dQ[..., 4:].reshape(n, 2, 2, 2, 2)
        if want.extras:
            J = np.linalg.det(F)
            Om, tot = orientation_tensor(x, topo.seg)
            ob = birefringence(Om, tot, J)     # current RVE area = det F (unit reference area)
            ob.update(Omega=Om, length=tot,
                      stretch=np.linalg.norm(x[:, topo.seg[:, 1]] - x[:, topo.seg[:, 0]], axis=2) / topo.L0)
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

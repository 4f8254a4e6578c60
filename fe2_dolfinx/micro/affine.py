"""The affine (statistical) fibril model on a network: nodes move with F, no equilibrium.

Every node follows the macro deformation, ``x = (½, ½) + F (X − (½, ½))``; each segment carries
the force of its affine stretch. The stress is the virial of the segment forces,

    P_iJ = (1 / l) Σ_s T_s e_si D_sJ,        D_s = X_s1 − X_s0 (reference segment vector),

which is ∂W/∂F of W = (1/l) Σ_s L_s ∫ f dλ, so the tangent is exact and symmetric. Angles
between fibrils do change under affine kinematics, but the paper's affine model counts fibril
stretch only, and so does this model. There is no Q (the affine field has no boundary fluctuation): ``supports_Q`` is
False and Q = 0 when asked; H is ignored. Used side by side with :class:`~.rve.NetworkRVE`.

Pure numpy; never imports dolfinx, petsc4py or mpi4py.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from .laws import ExponentialLaw
from .network import Network
from .protocol import ArrayState, Kinematics, MicroResponse, Want, cauchy_stress
from .stats import birefringence, orientation_tensor

__all__ = ["AffineNetwork"]


@dataclass(eq=False)
class AffineNetwork:
    """Affine fibril model (implements :class:`~.protocol.MicroModel`).

    Args:
        network: the micromesh.
        law: segment force law.
        cap: fixed stretch cap of the law or None (the affine model needs no Newton device).
        averaging_length: l, side of the averaging area in macro length units.
    """

    network: Network
    law: object = field(default_factory=ExponentialLaw)
    cap: float | None = None
    averaging_length: float = 1.0
    name: str = "affine"

    supports_Q = False
    supports_H = False

    def __post_init__(self):
        if not (np.isfinite(self.averaging_length) and self.averaging_length > 0):
            raise InputError(f"averaging_length: expected a positive length, got {self.averaging_length}")
        X = self.network.nodes
        s = self.network.segments
        self.D = X[s[:, 1]] - X[s[:, 0]]
        self.L0 = self.network.lengths0

    def initial_state(self, n_points: int) -> ArrayState:
        return ArrayState(int(n_points), {})

    # ----------------------------------------------------------------- geometry (optional protocol)
    @property
    def reference_nodes(self) -> np.ndarray:
        """(N, 2) reference node positions (unit RVE; :class:`~.protocol.MicroGeometry`)."""
        return self.network.nodes

    @property
    def segments(self) -> np.ndarray:
        """(S, 2) segment node pairs (:class:`~.protocol.MicroGeometry`)."""
        return self.network.segments

    def node_positions(self, kin: Kinematics, state: ArrayState) -> np.ndarray:
        """(n, N, 2): every node follows F, ``x = C + F (X − C)`` (H is not used)."""
        return 0.5 + np.einsum("pij,bj->pbi", kin.F, self.network.nodes - 0.5)

    @property
    def extra_shapes(self) -> dict:
        """The extras of :meth:`evaluate` with ``want.extras``: key -> per-point shape."""
        out = {k: () for k in ("gamma", "phi", "phi_deg", "gamma_xx", "gamma_yy", "cos_phi",
                               "sin_phi", "Omega1", "Omega2")}
        out.update(Omega=(2, 2), length=(), stretch=(self.network.n_segments,), cauchy=(2, 2))
        return out

    def evaluate(self, kin: Kinematics, state: ArrayState, want: Want = Want()) -> MicroResponse:
        t0 = time.perf_counter()
        F = kin.F
        n = kin.n
        l = self.averaging_length
        d = np.einsum("pij,mj->pmi", F, self.D)
        ell = np.linalg.norm(d, axis=2)
        e = d / np.maximum(ell, 1e-300)[..., None]
        lam = ell / self.L0
        cap = None if self.cap is None else np.full((n, 1), float(self.cap))
        T, dT = self.law.force(lam, cap)
        P = np.einsum("pm,pmi,mJ->piJ", T, e, self.D) / l
        ok = np.isfinite(P).all(axis=(1, 2)) & (np.linalg.det(F) > 0)
        resp = MicroResponse(P=P, state=ArrayState(n, {}), converged=ok,
                             iterations=np.zeros(n, int), residual=np.zeros(n))
        if want.tangent:
            ee = e[..., :, None] * e[..., None, :]
            k = (dT / self.L0)[..., None, None] * ee + \
                (T / np.maximum(ell, 1e-300))[..., None, None] * (np.eye(2) - ee)
            resp.dPdF = np.einsum("pmik,mJ,mL->piJkL", k, self.D, self.D) / l
        if want.Q:
            resp.Q = np.zeros((n, 2))
            if want.tangent:
                resp.dQdF = np.zeros((n, 2, 2, 2))
        if want.extras:
            x = self.node_positions(kin, state)
            Om, tot = orientation_tensor(x, self.network.segments)
            ex = birefringence(Om, tot, np.linalg.det(F))
            ex.update(Omega=Om, length=tot, stretch=lam,
                      cauchy=cauchy_stress(P, F))
            resp.extras = ex
        resp.info = dict(seconds=time.perf_counter() - t0)
        return resp

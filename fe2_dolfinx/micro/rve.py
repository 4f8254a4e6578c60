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
from .equilibrium import (TWO_PI, EquilibriumResult, NetworkMechanics, NetworkTopology,
                          NewtonOptions, _angle_ccw, condense, minimize_energy,
                          solve_equilibrium, solve_stabilized)
from .laws import AngularSpring, ExponentialLaw
from .network import Network
from .protocol import ArrayState, Kinematics, MicroResponse, Want, cauchy_stress
from .stats import birefringence, orientation_tensor

log = logging.getLogger(__name__)

__all__ = ["NetworkRVE", "drive_modes", "macro_stretch"]

CENTER = np.array([0.5, 0.5])
#: storage type of the predictor sensitivities dx_free/dθ kept in the state (float16: they only
#: seed Newton, so 3 significant digits are plenty; float64 gives the same predictor residual,
#: measured), and the largest magnitude kept (RVE lengths per unit drive; larger means a
#: (nearly) singular network, where the predictor is useless)
Y_DTYPE = np.float16
Y_MAX = 6e4
#: default points per batch of each backend (see ``NetworkRVE.batch_size``)
BATCH_SIZE = {"numpy": 64, "numba": 256}
#: points per call of the energy-minimisation fall-back (memory bound)
FALLBACK_CHUNK = 16
#: ``leave_saddles``: size of the random push off a saddle (fraction of the mean segment
#: length; the energy falls along a negative-curvature direction from any push with a component
#: along it, and 1e-3 of a segment is far above round-off yet far below a buckling amplitude;
#: 10 and 100 times smaller where it would take a segment past its angular neighbour) and the
#: seed of its generator (the same push at every call: results are reproducible)
SADDLE_KICK = 1e-3
SADDLE_SEED = 20261215


def _inv2(A: np.ndarray) -> np.ndarray:
    """Inverses of (n, 2, 2) matrices in closed form (numpy's batched inv costs a LAPACK call
    set-up per batch that shows on the hot path)."""
    det = A[:, 0, 0] * A[:, 1, 1] - A[:, 0, 1] * A[:, 1, 0]
    out = np.empty_like(A)
    out[:, 0, 0], out[:, 1, 1] = A[:, 1, 1], A[:, 0, 0]
    out[:, 0, 1], out[:, 1, 0] = -A[:, 0, 1], -A[:, 1, 0]
    return out / det[:, None, None]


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


def _failure_reasons(eq, stable, opts) -> np.ndarray:
    """(n,) why each point failed ("" where it converged to a stable state): an invalid state
    (NaN forces: a segment passed its angular neighbour at every attempt), a stalled residual
    (no acceptable step: the shift grew past 1e12), the iteration cap, or lost stability (a
    converged point whose Jacobian has a negative pivot). The compression barrier's segments
    are named where they act."""
    n = len(eq.converged)
    out = np.full(n, "", dtype=object)
    mu = np.zeros(n) if eq.mu is None else eq.mu
    bad = ~eq.converged
    out[bad & ~np.isfinite(eq.residual)] = "invalid state: a segment passed its angular neighbour"
    out[bad & np.isfinite(eq.residual) & (mu >= 1e12)] = "stalled residual"
    out[bad & np.isfinite(eq.residual) & (mu < 1e12)] = "iteration cap"
    if stable is not None:
        out[eq.converged & ~stable] = "lost stability"
    hit = (out != "") & (eq.barrier > 0)
    out[hit] = [f"{r}; {b} segment(s) in the compression barrier"
                for r, b in zip(out[hit], eq.barrier[hit])]
    return out


def _concatenate(parts: list) -> MicroResponse:
    """One response from the responses of consecutive point batches."""
    def cat(vals):
        return None if vals[0] is None else np.concatenate(vals)
    out = MicroResponse(P=cat([r.P for r in parts]), state=None,
                        converged=cat([r.converged for r in parts]),
                        iterations=cat([r.iterations for r in parts]),
                        residual=cat([r.residual for r in parts]))
    for k in ("dPdF", "Q", "dQdF", "dPdH", "dQdH", "stable", "failure"):
        setattr(out, k, cat([getattr(r, k) for r in parts]))
    out.extras = {k: np.concatenate([r.extras[k] for r in parts]) for k in parts[0].extras}
    out.state = ArrayState.concatenate([r.state for r in parts])
    out.info = {k: sum(r.info[k] for r in parts) for k in parts[0].info}
    out.info["batches"] = len(parts)
    return out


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
        predictor_H: once the RVE is driven by H, keep the eight H columns of dx_free/dθ too
            (default; without H only the four F columns are kept). False keeps the four F
            columns only (a third of the state) and moves the free nodes affinely with a
            change of H: measured on the tiny Case-3 wound scene, that poorer guess sends
            Newton to other (buckled) equilibria and into fall-backs (10× slower), so it is
            only for RVEs driven by F alone or where memory matters more. An experimental
            switch: ``tests/micro/test_condense.py`` compares the two guesses; no scene sets
            it.
        batch_size: points evaluated together (bounds memory; see :meth:`evaluate`); None
            (default): ``BATCH_SIZE`` of the backend (64 for the reference, whose vectorised
            assembly holds ~1 MB of local matrices per 500-fibril point; 256 for the compiled
            one, ~1 MB per point in all, where a large batch keeps the long tail of points that
            need many iterations vectorised in the factorisation).
        max_substeps: largest number of continuation substeps tried for a point that fails
            (2, 4, ... up to this; 1 disables).
        q_form: "objective" (derived, ``docs/theory.md`` §5; Q = 0 without H) or "paper"
            (eq. 13 read literally with the full displacement gradient; not objective).
        leave_saddles: energy-based models: a converged point whose K_ii has a negative
            eigenvalue (a saddle of the energy, which residual-based Newton can converge to) is
            pushed off it (a small random move of the free nodes, ``SADDLE_KICK`` of the mean
            segment length) and the energy minimised from there
            (:func:`~.equilibrium.minimize_energy`); the stable state found replaces the
            saddle (with a fresh factorisation for its tangent and inertia), else the saddle is
            kept and reported unstable. Only when the tangent is asked for (the inertia comes
            with it). Default False (opt-in): a saddle is not a state a network under load
            stays in, and on the reduced Case 3 (3 × 3, 80 fibrils) leaving them cost nothing
            (every one of up to 17 saddle points per step left, 21-27 s per sample either way,
            forces within 0.15 %); but the micro response then jumps between branches from one
            macro iteration to the next, and on scene 2 (3 × 5 × 500 fibrils) one load step
            needed 12 SNES iterations instead of 3 (residual bouncing at 1e-7; forces 0.03 %
            apart). Off, saddles are reported (``MicroResponse.stable``), not repaired
            (``docs/theory.md`` §2).
        solver: the first solve of every evaluation, and the fall-back of the others:
            ``"minimize"`` (energy-based models: Newton descent of the energy with
            inertia-controlled shifts, :func:`~.equilibrium.minimize_energy`, which ends at
            stable equilibria), ``"stabilized"`` (any model, the chord model's: the same
            shifted steps accepted by a non-monotone residual test,
            :func:`~.equilibrium.solve_stabilized`, which ends where every pivot is positive)
            or ``"newton"`` (damped Newton on the residual,
            :func:`~.equilibrium.solve_equilibrium`, which can stop at saddles; its fall-back
            is the model's descent). ``"auto"`` (default) is ``"minimize"`` for an
            energy-based rotation and ``"stabilized"`` for the chord model, which has no
            energy; the resolved name is what the model holds. A predicted start with NaN
            forces starts the descent from the mapped guess instead. Measured
            (``docs/performance.md``): the descent takes 2-2.6x fewer micro iterations than
            Newton on late load steps at the paper's size and ends at stable equilibria where
            Newton stops at saddles; the stabilised Newton carries the chord model through
            scene 1's strip-biaxial paths where Newton stalled at 2-5 % strain.
        backend: the engine's implementation: ``"numba"`` (compiled), ``"numpy"`` (the
            reference) or ``"auto"`` (default: numba where it imports; see
            :mod:`~.backend`). The resolved name is what the model holds.
    """

    network: Network
    law: object = field(default_factory=ExponentialLaw)
    angular: object = field(default_factory=AngularSpring)
    rotation: str = "chord"
    cap: object = "macro"
    cap_offset: float = 0.05
    averaging_length: float = 1.0
    newton: NewtonOptions = field(default_factory=NewtonOptions)
    predictor_H: bool = True
    q_form: str = "objective"
    max_substeps: int = 8
    batch_size: int | None = None
    leave_saddles: bool = False
    solver: str = "auto"
    backend: str = "auto"
    name: str = "network"

    supports_Q = True
    supports_H = True

    def __post_init__(self):
        if not (np.isfinite(self.averaging_length) and self.averaging_length > 0):
            raise InputError(f"averaging_length: expected a positive length, got {self.averaging_length}")
        if self.solver not in ("auto", "newton", "minimize", "stabilized"):
            raise InputError(f"solver: expected 'auto', 'newton', 'minimize' or 'stabilized', "
                             f"got {self.solver!r}")
        if self.solver == "auto":
            self.solver = "stabilized" if self.rotation == "chord" else "minimize"
        if self.solver == "minimize" and self.rotation == "chord":
            raise InputError("solver = 'minimize' needs an energy: the chord model (paper "
                             "eq. 16) has none; use rotation = 'energy' or solver = 'newton'")
        if self.q_form not in ("objective", "paper"):
            raise InputError(f"q_form: expected 'objective' or 'paper', got {self.q_form!r}")
        if not (self.cap is None or self.cap == "macro" or
                (isinstance(self.cap, (int, float)) and self.cap > 1)):
            raise InputError(f"cap: expected 'macro', a stretch > 1, or None, got {self.cap!r}")
        self.topo = NetworkTopology(self.network, self.rotation)
        self.mech = NetworkMechanics(self.topo, self.law,
                                     None if self.rotation == "none" else self.angular,
                                     backend=self.backend)
        self.backend = self.mech.backend
        if self.batch_size is None:
            self.batch_size = BATCH_SIZE[self.backend]
        X = self.network.nodes
        self.Y_b = X[self.topo.bnodes] - CENTER
        self.N_b = self.network.boundary_normals()
        self.Y_f = X[self.topo.fnodes] - CENTER

    # ----------------------------------------------------------------- protocol
    def initial_state(self, n_points: int) -> ArrayState:
        nf = self.topo.nf
        x0 = np.broadcast_to(self.network.nodes[self.topo.fnodes].ravel(), (n_points, nf)).copy()
        deg = self.topo.degenerate
        arrays = dict(x=x0, theta=np.zeros((n_points, 12)), has_Y=np.zeros(n_points, bool),
                      angles_degenerate=np.broadcast_to(self.topo.theta0[deg],
                                                        (n_points, int(deg.sum()))).copy())
        arrays["Y"] = np.zeros((n_points, nf, 4), Y_DTYPE)   # grows to 12 with H
        return ArrayState(n_points, arrays)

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
        """(n, N, 2) node positions: every node on the boundary drive's map of (F, H)
        (``x = C + F Y + ½ l H : Y Y``), the free nodes from the state
        (:class:`~.protocol.MicroGeometry`)."""
        x = self._positions(kin.F, kin.H, self.network.nodes - CENTER)
        x[:, self.topo.fnodes] = state["x"].reshape(kin.n, -1, 2)
        return x

    @property
    def extra_shapes(self) -> dict:
        """The extras :meth:`evaluate` returns with ``want.extras``: key -> per-point shape
        (the birefringence proxies of :func:`~.stats.birefringence`, ``Omega``, the total
        segment length ``length``, ``stretch`` per segment, ``cauchy``, and
        ``barrier_segments``, the count of segments in the compression barrier)."""
        out = {k: () for k in ("gamma", "phi", "phi_deg", "gamma_xx", "gamma_yy", "cos_phi",
                               "sin_phi", "Omega1", "Omega2")}
        out.update(Omega=(2, 2), length=(), stretch=(self.network.n_segments,),
                   cauchy=(2, 2), barrier_segments=())
        return out

    def state_angles(self, state) -> np.ndarray:
        """Unwrapped angles (n, n_triples) of the angular pairs in the state's configuration.

        Not stored: every accepted configuration has each (non-overlapping) pair's angle in
        (0, 2π) (a segment passing its neighbour is rejected), which is the principal value
        of the positions; only the few overlapping pairs (``topo.degenerate``), exempt from
        that check, keep their unwrapped angle in the state.
        """
        topo = self.topo
        n = state.n
        th = state["theta"]
        F = np.eye(2) + th[:, :4].reshape(n, 2, 2)
        H = th[:, 4:].reshape(n, 2, 2, 2) if np.any(th[:, 4:]) else None
        x = np.empty((n, topo.n_nodes, 2))
        x[:] = self.network.nodes
        x[:, topo.bnodes] = self._positions(F, H, self.Y_b)
        x[:, topo.fnodes] = state["x"].reshape(n, -1, 2)
        t = topo.triples
        ang = _angle_ccw(x[:, t[:, 1]] - x[:, t[:, 0]], x[:, t[:, 2]] - x[:, t[:, 0]])
        deg = topo.degenerate
        if np.any(deg):
            ref = state["angles_degenerate"]
            ang[:, deg] = ref + np.mod(ang[:, deg] - ref + np.pi, TWO_PI) - np.pi
        return ang

    def _positions(self, F, H, Yp):
        """Affine-plus-bilinear map of reference points Yp (k, 2) for all points: (n, k, 2)."""
        # as matrix products (x_i = C_i + F_ij Y_j + ½ l H_ijk Y_j Y_k): a three-operand einsum
        # costs 0.3 ms per 500-fibril point, measured
        x = CENTER + np.matmul(Yp, np.swapaxes(F, 1, 2))
        if H is not None:
            x += self._bilinear(H, Yp)
        return x

    def _bilinear(self, H, Yp):
        """The bilinear mode's displacement ``½ l H_ijk Y_j Y_k`` of reference points Yp (k, 2)
        for H (n, 2, 2, 2): (n, k, 2)."""
        YY = (Yp[:, :, None] * Yp[:, None, :]).reshape(len(Yp), 4)
        return (0.5 * self.averaging_length) * np.matmul(
            YY, np.swapaxes(H.reshape(len(H), 2, 4), 1, 2))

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
        """dw/dθ (n, n_b, m) and dc/dθ (n, 2, m) in closed form (``docs/theory.md`` §5).

        With F⁻¹ = G, m_b = Gᵀ N_b, n_b = m_b / |m_b|, A_b = (H Y_b) G (A_kI = H_kJL Y_bL G_JI)
        and s_b = (A_b + A_bᵀ) n_b, t_b = (s_b − n_b (n_b·s_b)) / |m_b|:

            ∂w_b/∂F_ab = −l [m_a (G t)_b + (A_bᵀ n_b)_a (G n_b)_b]
            ∂w_b/∂H_kJL = l n_bk (G n_b)_J Y_bL            ∂c_J/∂F_ab = −H_kJL G_La G_bk
            ∂c_J/∂H_kML = δ_JM G_Lk

        (the paper form: ∂w_b/∂F_ab = N_a N_b, ∂w_b/∂H_kJL = l N_k N_J Y_L, ∂c_J/∂H_kML =
        δ_JM δ_Lk); the H derivatives symmetrised in their last two indices, as the protocol's.
        :meth:`_q_weights_derivative_cs` (complex step) is the test oracle.
        """
        n = F.shape[0]
        l, N, Y = self.averaging_length, self.N_b, self.Y_b
        nb = len(N)
        dw = np.zeros((n, nb, m))
        dc = np.zeros((n, 2, m))
        Hx = np.zeros((n, 2, 2, 2)) if H is None else H
        if self.q_form == "paper":
            dw[..., :4] = np.einsum("ba,bc->bac", N, N).reshape(1, nb, 4)
            if m > 4:
                dwH = l * np.einsum("bk,bJ,bL->bkJL", N, N, Y)
                dcH = np.einsum("JM,Lk->JkML", np.eye(2), np.eye(2))
        else:
            det = F[:, 0, 0] * F[:, 1, 1] - F[:, 0, 1] * F[:, 1, 0]
            G = np.stack([np.stack([F[:, 1, 1], -F[:, 0, 1]], -1),
                          np.stack([-F[:, 1, 0], F[:, 0, 0]], -1)], 1) / det[:, None, None]
            mv = np.einsum("pJi,bJ->pbi", G, N)                     # Gᵀ N
            nrm = np.sqrt(np.einsum("pbi,pbi->pb", mv, mv))
            nv = mv / nrm[..., None]
            A = np.einsum("pkJL,bL,pJI->pbkI", Hx, Y, G)
            s = np.einsum("pbkI,pbI->pbk", A, nv) + np.einsum("pbIk,pbI->pbk", A, nv)
            t = (s - nv * np.einsum("pbi,pbi->pb", nv, s)[..., None]) / nrm[..., None]
            Gn = np.einsum("pJI,pbI->pbJ", G, nv)
            Gt = np.einsum("pJI,pbI->pbJ", G, t)
            Atn = np.einsum("pbkI,pbk->pbI", A, nv)
            dwF = -l * (np.einsum("pba,pbc->pbac", mv, Gt) + np.einsum("pba,pbc->pbac", Atn, Gn))
            dw[..., :4] = dwF.reshape(n, nb, 4)
            dc[..., :4] = -np.einsum("pkJL,pLa,pck->pJac", Hx, G, G).reshape(n, 2, 4)
            if m > 4:
                dwH = l * np.einsum("pbk,pbJ,bL->pbkJL", nv, Gn, Y)
                dcH = np.einsum("JM,pLk->pJkML", np.eye(2), G)
        if m > 4:
            dwH = 0.5 * (dwH + np.swapaxes(dwH, -1, -2))
            dcH = 0.5 * (dcH + np.swapaxes(dcH, -1, -2))
            dw[..., 4:] = dwH.reshape(dwH.shape[:-3] + (8,))
            dc[..., 4:] = dcH.reshape(dcH.shape[:-3] + (8,))
        return dw, dc

    def _q_weights_derivative_cs(self, F, H, m):
        """dw/dθ (n, n_b, m) and dc/dθ (n, 2, m) by complex-step differentiation (exact to
        round-off: w and c are closed-form analytic functions of F and H); the oracle of the
        closed form above."""
        n = F.shape[0]
        h = 1e-30
        # all m perturbations in one batch of m·n points (one call instead of m)
        Fc = np.repeat(F.astype(complex)[None], m, axis=0)                   # (m, n, 2, 2)
        Hc = None if H is None else np.repeat(H.astype(complex)[None], m, axis=0)
        for j in range(m):
            if j < 4:
                Fc[j, :, j // 2, j % 2] += 1j * h
            else:
                k, L, M = np.unravel_index(j - 4, (2, 2, 2))
                Hc[j, :, k, L, M] += 1j * h
        w, c = self._q_weights(Fc.reshape(m * n, 2, 2),
                               None if Hc is None else Hc.reshape(m * n, 2, 2, 2))
        dw = np.moveaxis(w.imag.reshape(m, n, -1) / h, 0, -1).copy()
        dc = np.moveaxis(c.imag.reshape(m, n, 2) / h, 0, -1).copy()
        if m > 4:   # the protocol's H-derivatives are symmetrised in the last two indices
            for a in (dw, dc):
                hh = a[..., 4:].reshape(a.shape[:-1] + (2, 2, 2))
                a[..., 4:] = (0.5 * (hh + np.swapaxes(hh, -1, -2))).reshape(a.shape[:-1] + (8,))
        return dw, dc

    def _initial_guess(self, F, H, theta, state, idx, predictor=True):
        """Positions (k, N, 2) for points ``idx``: boundary driven by (F, H); free nodes from the
        state plus the first-order predictor (eq. 30-31), limited to twice the largest boundary
        move (a floppy network's sensitivities can be huge). Without predictor (or without
        sensitivities), the committed configuration mapped by the incremental homogeneous
        deformation ``F F_old⁻¹`` plus the increment of the bilinear mode ``H − H_old`` (keeps
        short segments from being flipped by the boundary)."""
        topo = self.topo
        Fi, Hi = F[idx], None if H is None else H[idx]
        x = self._positions(Fi, Hi, self.network.nodes - CENTER)
        x[:, topo.bnodes] = self._positions(Fi, Hi, self.Y_b)
        Fo = np.eye(2) + state["theta"][idx][:, :4].reshape(-1, 2, 2)
        inc = np.einsum("pij,pjk->pik", Fi, _inv2(Fo))
        xo = state["x"][idx].reshape(len(idx), -1, 2)
        xm = CENTER + np.einsum("pij,pbj->pbi", inc, xo - CENTER)
        if H is not None:
            # the bilinear mode's increment as the boundary takes it: without it a free node
            # next to the boundary, on a short segment, was carried past its neighbour (the
            # chord model at scene 2's corners: the mapped start invalid from 10 % of the
            # increment on, valid to 25 % with it)
            dH = Hi - state["theta"][idx][:, 4:].reshape(-1, 2, 2, 2)
            xm += self._positions(np.zeros_like(Fi), dH, self.Y_f) - CENTER
        xf = xm.reshape(len(idx), -1)
        if not predictor:
            x[:, topo.fnodes] = xf.reshape(len(xf), -1, 2)
            return x
        xf = state["x"][idx].copy()
        has_Y = state["has_Y"][idx]
        if np.any(has_Y):
            dth = theta[idx][has_Y] - state["theta"][idx][has_Y]
            Ys = state["Y"][idx][has_Y].astype(float)
            m = Ys.shape[2]
            dx = np.einsum("pfm,pm->pf", Ys, dth[:, :m])
            if H is not None and m == 4:    # H modes: affine (see predictor_H)
                dH = dth[:, 4:].reshape(-1, 2, 2, 2)
                dx += self._bilinear(dH, self.Y_f).reshape(len(dx), -1)
            dx[~np.isfinite(dx)] = 0.0
            Fo = np.eye(2) + state["theta"][idx][has_Y, :4].reshape(-1, 2, 2)
            move = np.max(np.abs(np.einsum("pij,bj->pbi", Fi[has_Y] - Fo, self.Y_b)), axis=(1, 2))
            big = np.max(np.abs(dx), axis=1, initial=0.0)
            lim = 2.0 * move + 1e-12
            dx *= np.minimum(1.0, lim / np.maximum(big, 1e-300))[:, None]
            xf[has_Y] += dx
        if np.any(~has_Y):
            xf[~has_Y] = (CENTER + np.einsum("pij,pbj->pbi", inc[~has_Y], xo[~has_Y] - CENTER)).reshape(-1, topo.nf)
        x[:, topo.fnodes] = xf.reshape(len(xf), -1, 2)
        return x

    def _valid_start(self, x, cap, theta_ref) -> np.ndarray:
        """(n,) bool: the forces at positions x are finite (no segment moved past its angular
        neighbour); the solvers cannot repair an invalid start. One force-only evaluation."""
        g = self.mech.evaluate(x, cap, need_K=False, theta_ref=theta_ref)["g"]
        return np.all(np.isfinite(g), axis=1)

    def _descent(self, x, cap, theta_ref, max_iter=None, start=None):
        """The model's descent solve: energy minimisation for energy-based rotations,
        the stabilised Newton (:func:`~.equilibrium.solve_stabilized`) for the chord model
        (``start``: the evaluation at ``x`` with its stiffness, where already made)."""
        stabilized = self.rotation == "chord" or self.solver == "stabilized"
        f = solve_stabilized if stabilized else minimize_energy
        if max_iter is None:
            max_iter = self.newton.max_iter_stabilized if stabilized else self.newton.max_iter
        return f(self.mech, x, cap, self.newton, theta_ref=theta_ref, max_iter=max_iter,
                 start=start)

    def _solve(self, F, H, theta, cap, state):
        """Equilibrium at (F, H) for all points, with fall-backs for the points that fail:
        (1) with the Newton first solve, a restart from the committed configuration mapped by
        the incremental deformation (no predictor); (2) the descent solve (energy minimisation,
        or the stabilised Newton for the chord model) from the predictor's and the mapped
        guess; (3) continuation from the committed drive in adaptive substeps
        (:meth:`_continuation`)."""
        n = F.shape[0]
        idx = np.arange(n)
        angles = self.state_angles(state)
        x0 = self._initial_guess(F, H, theta, state, idx)
        if self.solver != "newton":
            # a predicted start that is invalid (a segment moved past its angular neighbour:
            # NaN forces; 22 of 25 points at a late scene-3 step) is replaced by the mapped
            # guess; the descent cannot repair an invalid start
            # (the check's evaluation, with the stiffness, is the descent's first one)
            ev0 = self.mech.evaluate(x0, cap, need_K=True, theta_ref=angles)
            bad = np.flatnonzero(~np.all(np.isfinite(ev0["g"]), axis=1))
            if len(bad):
                x0[bad] = self._initial_guess(F, H, theta, state, bad, predictor=False)
                evb = self.mech.evaluate(x0[bad], None if cap is None else cap[bad],
                                         need_K=True, theta_ref=angles[bad])
                for k in ("g", "K", "T", "theta", "valid"):
                    ev0[k][bad] = evb[k]
            eq = self._descent(x0, cap, angles, start=ev0)
        else:
            eq = solve_equilibrium(self.mech, x0, cap, self.newton, theta_ref=angles)
        del x0
        eq.substeps = np.ones(n, int)

        def merge(sel, sub, subsel=slice(None)):
            for k in ("x", "converged", "residual", "barrier", "theta", "g", "K"):
                getattr(eq, k)[sel] = getattr(sub, k)[subsel]
            if eq.factors is not None:
                eq.factors.forget(sel)      # their factorisations belong to the other solve

        def count(sel, sub):
            eq.iterations[sel] += sub.iterations
            eq.factorizations += sub.factorizations

        bad = np.flatnonzero(~eq.converged)
        if len(bad) and self.solver == "newton" and np.any(state["has_Y"][bad]):
            x2 = self._initial_guess(F, H, theta, state, bad, predictor=False)
            sub = solve_equilibrium(self.mech, x2, None if cap is None else cap[bad],
                                    self.newton, theta_ref=angles[bad])
            merge(bad, sub)
            count(bad, sub)
        # (2) the descent (passes folds of the equilibrium path, where residual-based Newton
        # stalls), from the predictor's guess, then the mapped one
        eq.energy_minimised = 0
        # (the predictor's guess was the first solve's start with a descent first solve)
        for predictor in ((False,) if self.solver != "newton" else (True, False)):
            bad = np.flatnonzero(~eq.converged)
            if len(bad) == 0:
                break
            # in chunks of FALLBACK_CHUNK points: bounds the memory of the shifted
            # factorisations (a failing batch can be the whole batch)
            for c in range(0, len(bad), FALLBACK_CHUNK):
                part = bad[c:c + FALLBACK_CHUNK]
                xg = self._initial_guess(F, H, theta, state, part, predictor=predictor)
                sub = self._descent(xg, None if cap is None else cap[part], angles[part])
                ok = sub.converged
                merge(part[ok], sub, ok)
                count(part, sub)
                eq.energy_minimised += int(ok.sum())
                del sub
        bad = np.flatnonzero(~eq.converged)
        if len(bad) and self.max_substeps > 1:
            sub, ok, nsub = self._continuation(F, H, theta, state, bad)
            merge(bad[ok], sub, ok)
            count(bad, sub)
            eq.substeps[bad] = nsub
        return eq

    def _continuation(self, F, H, theta, state, idx):
        """Micro load continuation of the points ``idx``: each walks its RVE's drive from the
        committed state (``state``'s θ) to the target θ in adaptive substeps, the macro step
        unchanged. Substep t → t + Δt (Δt = ½ first) with the descent solve from the last
        converged substep's configuration mapped by the incremental deformation; Δt is halved
        after a failure and grown by 1.5 after a success, for at most ``4 max_substeps``
        substep solves and down to ``1 / (8 max_substeps)``.

        Returns:
            (EquilibriumResult at the target for the points idx, converged (k,) bool,
            substeps taken (k,) int).
        """
        topo = self.topo
        k = len(idx)
        th0, th1 = state["theta"][idx], theta[idx]
        sub_state = state.take(idx)
        t = np.zeros(k)
        dt = np.full(k, 0.5)
        nsub = np.zeros(k, int)
        its = np.zeros(k, int)
        nfact = 0
        dt_min = 1.0 / (8 * self.max_substeps)
        out = EquilibriumResult(x=np.zeros((k, topo.n_nodes, 2)), converged=np.zeros(k, bool),
                                iterations=its, residual=np.full(k, np.inf),
                                barrier=np.zeros(k, int))
        out.theta = np.zeros((k, len(topo.triples)))
        out.g = np.zeros((k, topo.ndof))
        out.K = np.zeros((k, topo.nnz_K))
        active = np.arange(k)
        for _ in range(4 * self.max_substeps):
            active = active[(t[active] < 1.0) & (dt[active] >= dt_min)]
            if len(active) == 0:
                break
            tn = np.minimum(1.0, t[active] + dt[active])
            thj = th0[active] + (th1[active] - th0[active]) * tn[:, None]
            Fj = np.eye(2) + thj[:, :4].reshape(-1, 2, 2)
            Hj = None if H is None else thj[:, 4:].reshape(-1, 2, 2, 2)
            st = sub_state.take(active)
            xj = self._initial_guess(Fj, Hj, thj, st, np.arange(len(active)), predictor=False)
            ej = self._descent(xj, self._caps(Fj)[0], self.state_angles(st))
            its[active] += ej.iterations
            nfact += ej.factorizations
            nsub[active] += 1
            ok = ej.converged
            good = active[ok]
            arr = {key: a.copy() for key, a in sub_state.arrays.items()}
            arr["x"][good] = ej.x[ok][:, topo.fnodes].reshape(len(good), arr["x"].shape[1])
            arr["theta"][good] = thj[ok]
            arr["angles_degenerate"][good] = ej.theta[ok][:, topo.degenerate]
            sub_state = ArrayState(k, arr)
            t[good] = tn[ok]
            dt[good] = np.minimum(1.5 * dt[good], 1.0)
            dt[active[~ok]] *= 0.5
            at_end = ok & (tn >= 1.0)
            for f in ("x", "converged", "residual", "barrier", "theta", "g", "K"):
                getattr(out, f)[active[at_end]] = getattr(ej, f)[at_end]
        out.factorizations = nfact
        return out, t >= 1.0, nsub

    def _leave_saddles(self, eq, x, M, cap, dcap, dxi, dfb, g, stable):
        """Replace converged saddle points by the stable equilibria that energy minimisation
        finds from a small random push off them (see ``leave_saddles``). Returns the updated
        (x, dxi, dfb, g, stable); ``eq`` (its x, g, K, theta) is updated in place."""
        idx = np.flatnonzero(eq.converged & ~stable)
        if len(idx) == 0:
            return x, dxi, dfb, g, stable
        topo = self.topo
        rng = np.random.default_rng(SADDLE_SEED)      # reproducible: same answer every call
        push = rng.uniform(-1.0, 1.0, x[idx][:, topo.fnodes].shape)
        kick = np.full(len(idx), SADDLE_KICK * float(np.mean(topo.L0)))
        capi = None if cap is None else cap[idx]
        # a push that takes a segment past its angular neighbour (a tiny angle near the
        # barrier) is an invalid start: tried again 10 and 100 times smaller
        for _ in range(3):
            xs = x[idx].copy()
            xs[:, topo.fnodes] += kick[:, None, None] * push
            bad = ~self._valid_start(xs, capi, eq.theta[idx])
            if not np.any(bad):
                break
            kick[bad] *= 0.1
        sub = minimize_energy(self.mech, xs, capi, self.newton, theta_ref=eq.theta[idx])
        ok = np.flatnonzero(sub.converged)
        if len(ok):
            pts = idx[ok]
            out = condense(self.mech, sub.x[ok], M, None if cap is None else cap[pts],
                           None if dcap is None else dcap[pts], theta_ref=sub.theta[ok],
                           inertia=True)
            good = out[3] & (out[4] == 0)            # tangent fine and positive definite
            keep, pts = ok[good], pts[good]
            x = x.copy()
            x[pts] = sub.x[keep]
            eq.x = x
            for k in ("g", "K", "theta"):
                getattr(eq, k)[pts] = getattr(sub, k)[keep]
            dxi, dfb, g = dxi.copy(), dfb.copy(), g.copy()
            dxi[pts], dfb[pts], g[pts] = out[0][good], out[1][good], out[2][good]
            stable = stable.copy()
            stable[pts] = True
            eq.iterations[pts] += sub.iterations[keep]
            eq.factorizations += sub.factorizations + 1
            eq.saddles_left = len(pts)
        return x, dxi, dfb, g, stable

    def evaluate(self, kin: Kinematics, state: ArrayState, want: Want = Want()) -> MicroResponse:
        """Evaluate all points (pure, not collective), in batches of ``batch_size`` points.

        Batches bound the memory of the vectorised assembly (the local stiffness of one
        500-fibril point is ~1 MB, and a few temporaries of that size are alive at once) while
        keeping the per-batch vectorisation; results do not depend on the batch size.
        """
        n = kin.n
        if n == 0:          # a rank may own no point of this model's region
            return self._empty_response(kin, state, want)
        bs = max(1, int(self.batch_size))
        if n <= bs:
            return self._evaluate_batch(kin, state, want)
        parts = [self._evaluate_batch(kin.take(slice(i, i + bs)), state.take(np.arange(i, min(n, i + bs))), want)
                 for i in range(0, n, bs)]
        return _concatenate(parts)

    def _empty_response(self, kin: Kinematics, state: ArrayState, want: Want) -> MicroResponse:
        z = lambda *shape: np.zeros((0,) + shape)   # noqa: E731
        with_H = kin.H is not None
        r = MicroResponse(P=z(2, 2), state=state, converged=np.zeros(0, bool),
                          iterations=np.zeros(0, int), residual=z())
        if want.tangent:
            r.dPdF = z(2, 2, 2, 2)
            r.dPdH = z(2, 2, 2, 2, 2) if with_H else None
        if want.Q:
            r.Q = z(2)
            if want.tangent:
                r.dQdF = z(2, 2, 2)
                r.dQdH = z(2, 2, 2, 2) if with_H else None
        if want.extras:
            r.extras = {k: z(*shape) for k, shape in self.extra_shapes.items()}
        r.info = dict(seconds=0.0, seconds_equilibrium=0.0, substep_points=0, factorizations=0,
                      failed=0, barrier_points=0, energy_minimised=0, saddles_left=0)
        return r

    def _evaluate_batch(self, kin: Kinematics, state: ArrayState, want: Want) -> MicroResponse:
        t0 = time.perf_counter()
        n = kin.n
        F, H = kin.F, kin.H
        topo, l = self.topo, self.averaging_length
        with_H = H is not None
        theta = np.zeros((n, 12))
        theta[:, :4] = (F - np.eye(2)).reshape(n, 4)
        if with_H:
            theta[:, 4:] = H.reshape(n, 8)
        cap, dcap_dF = self._caps(F)
        eq = self._solve(F, H, theta, cap, state)
        x = eq.x
        t_eq = time.perf_counter() - t0
        # forces and condensed sensitivities (the tangent, and the predictor's dx_free/dθ)
        dcap = None
        M = drive_modes(self.Y_b, l, with_H)
        if cap is not None and dcap_dF is not None:
            dcap = np.zeros((n, M.shape[1]))
            dcap[:, :4] = dcap_dF.reshape(n, 4)
        if want.tangent:
            symmetric = self.rotation != "chord"
            out = condense(self.mech, x, M, cap, dcap, theta_ref=eq.theta, eq=eq,
                           inertia=True)
            dxi, dfb, g, cond_ok = out[:4]
            eq.converged &= cond_ok
            eq.factors = None                   # the factorisations are not needed any more
            # stability: K_ii positive definite (energy-based models: a minimum of the
            # energy); the chord force is not conservative: every pivot of its LDU positive,
            # the test of the stabilised Newton (docs/theory.md §6)
            stable = out[4] == 0
            eq.saddles_left = 0
            if symmetric and self.leave_saddles:
                x, dxi, dfb, g, stable = self._leave_saddles(eq, x, M, cap, dcap, dxi, dfb, g,
                                                             stable)
        else:
            g = eq.g
            dxi = dfb = stable = None
        fb = g[:, topo.bdofs].reshape(n, -1, 2)                     # (n, nb, 2)
        P = np.einsum("pbi,bJ->piJ", fb, self.Y_b) / l
        resp = MicroResponse(P=P, state=None, converged=eq.converged, iterations=eq.iterations,
                             residual=eq.residual)
        resp.stable = stable
        resp.failure = _failure_reasons(eq, stable, self.newton)
        m = M.shape[1]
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
            ob["cauchy"] = cauchy_stress(P, F, J)
            ob["barrier_segments"] = eq.barrier
            resp.extras = ob
        # trial state
        arrays = dict(x=x[:, topo.fnodes].reshape(n, -1), theta=theta,
                      has_Y=state["has_Y"].copy(),
                      angles_degenerate=eq.theta[:, topo.degenerate].copy())
        Yold = state["Y"]
        # four F columns; eight more once the RVE is driven by H (with predictor_H)
        mY = 12 if (with_H and self.predictor_H) else Yold.shape[2]
        Ynew = np.zeros((n, Yold.shape[1], mY), Y_DTYPE)
        k = min(mY, Yold.shape[2])
        Ynew[..., :k] = Yold[..., :k]
        if dxi is not None:
            # a (nearly) singular network gives useless sensitivities: keep them only where
            # finite and representable, else fall back to the affine guess next time
            mY = Ynew.shape[2]
            usable = np.all(np.abs(dxi[..., :mY]) < Y_MAX, axis=(1, 2))
            Ynew[usable] = 0
            Ynew[usable, :, :min(mY, m)] = dxi[usable][..., :mY].astype(Y_DTYPE)
            arrays["has_Y"] = usable.copy()
        arrays["Y"] = Ynew
        resp.state = ArrayState(n, arrays)
        resp.info = dict(seconds=time.perf_counter() - t0, seconds_equilibrium=t_eq,
                         substep_points=int(np.sum(eq.substeps > 1)),
                         energy_minimised=int(getattr(eq, "energy_minimised", 0)),
                         saddles_left=int(getattr(eq, "saddles_left", 0)),
                         factorizations=eq.factorizations, failed=int(np.sum(~eq.converged)),
                         barrier_points=int(np.sum(eq.barrier > 0)))
        return resp

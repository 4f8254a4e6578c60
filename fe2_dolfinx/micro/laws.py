"""Fibril force laws and rotational (inter-fibril angle) laws, vectorised.

A *segment law* gives the axial force ``f(λ)`` of a segment as a function of its stretch
``λ = ℓ / L`` (current over reference length), and ``df/dλ``. Tension is positive. The force is
independent of the segment's length (paper, eq. 14-15); the stored energy of a segment is
``L ∫ f dλ``, so the network with segment forces alone is hyperelastic.

An *angular law* gives the restoring "moment" ``m(θ, θ0)`` between two angularly neighbouring
segments at a crosslink, and ``dm/dθ``. How the moment becomes nodal forces (the paper's chord
force of eq. 16, or the energy-based angular spring) is decided in :mod:`.equilibrium`.

Users can add their own laws: any object with ``force(lam, cap) -> (f, dfdlam)`` (segment law) or
``moment(theta, theta0) -> (m, dmdtheta)`` (angular law), taking and returning numpy arrays of the
same shape, works. All laws here are frozen dataclasses and pure.

Units: forces in the force unit of ``alpha`` (the paper uses μN); angles in radians; moments of
the chord model are forces (force per radian times radians), of the energy model force × RVE
length.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError

__all__ = ["ExponentialLaw", "LinearLaw", "AngularSpring", "SegmentLaw", "AngularLaw"]


class SegmentLaw:
    """Protocol-like base: ``force(lam, cap)`` returns ``(f, df/dλ)``."""

    def force(self, lam: np.ndarray, cap=None):  # pragma: no cover - interface
        raise NotImplementedError


class AngularLaw:
    """Protocol-like base: ``moment(theta, theta0)`` returns ``(m, dm/dθ)``."""

    def moment(self, theta: np.ndarray, theta0: np.ndarray):  # pragma: no cover - interface
        raise NotImplementedError


def _compression_barrier(lam, lam_b, scale):
    """A C1 barrier force ``-scale·(λ_b/λ − 1)²`` for λ < λ_b (zero above), and its derivative.

    Keeps a strongly compressed segment from collapsing through zero length (where the
    exponential law is bounded below by −α and Newton stalls). It is far below the working
    range (default λ_b = 0.05), and :class:`~.equilibrium.NetworkSolver` reports when it acts.
    """
    below = lam < lam_b
    r = np.where(below, lam_b / np.maximum(lam, 1e-300) - 1.0, 0.0)
    f = -scale * r * r
    df = np.where(below, 2.0 * scale * r * lam_b / np.maximum(lam, 1e-300) ** 2, 0.0)
    return f, df


@dataclass(frozen=True)
class ExponentialLaw(SegmentLaw):
    """The paper's fibril law, eq. 14-15: ``f = α [exp(β ε) − 1]``, ``ε = (λ² − 1)/2``.

    Beyond a cap stretch ``λ_c`` the force continues along its tangent line
    (``f(λ_c) + f'(λ_c)(λ − λ_c)``), the paper's numerical device for Newton robustness. The cap
    is passed per call (the paper ties it to the macro stretch + 0.05, see
    :func:`~.rve.stretch_cap`); ``cap=None`` or ``inf`` means no cap.

    Attributes:
        alpha: force unit α (> 0), e.g. 40 μN in the paper.
        beta: nonlinearity β (≥ 0); β = 0 degenerates to zero force, so β > 0 is required.
        barrier_stretch: λ_b of the compression barrier (0 disables it).
        barrier_scale: barrier force scale in units of α.
    """

    alpha: float = 40.0
    beta: float = 6.0
    barrier_stretch: float = 0.05
    barrier_scale: float = 1.0

    def __post_init__(self):
        if not (np.isfinite(self.alpha) and self.alpha > 0):
            raise InputError(f"ExponentialLaw.alpha: expected a positive force unit, got {self.alpha}")
        if not (np.isfinite(self.beta) and self.beta > 0):
            raise InputError(f"ExponentialLaw.beta: expected a positive nonlinearity, got {self.beta}")
        if not (0 <= self.barrier_stretch < 1):
            raise InputError(f"ExponentialLaw.barrier_stretch: expected a value in [0, 1), "
                             f"got {self.barrier_stretch}")

    @property
    def force_scale(self) -> float:
        """The force scale used to judge equilibrium residuals (α)."""
        return self.alpha

    @property
    def stiffness0(self) -> float:
        """``df/dλ`` at λ = 1 (αβ)."""
        return self.alpha * self.beta

    def curvature(self, lam):
        """``d²f/dλ²`` of the exponential part (no cap, no barrier): ``αβ e (1 + βλ²)``,
        ``e = exp(β(λ² − 1)/2)`` (the cap continuation's sensitivity to the cap needs it)."""
        lam = np.asarray(lam, dtype=float)
        e = np.exp(self.beta * 0.5 * (lam * lam - 1.0))
        return self.alpha * self.beta * e * (1.0 + self.beta * lam * lam)

    def force(self, lam, cap=None):
        lam = np.asarray(lam, dtype=float)
        a, b = self.alpha, self.beta
        if cap is None:
            lc = np.inf
        else:
            lc = np.asarray(cap, dtype=float)
        le = np.minimum(lam, lc)
        e = np.exp(b * 0.5 * (le * le - 1.0))
        f = a * (e - 1.0)
        df = a * b * le * e
        over = lam > lc
        if np.any(over):
            f = np.where(over, f + df * (lam - le), f)
        if self.barrier_stretch > 0:
            fb, dfb = _compression_barrier(lam, self.barrier_stretch, self.barrier_scale * a)
            f = f + fb
            df = df + dfb
        return f, df


@dataclass(frozen=True)
class LinearLaw(SegmentLaw):
    """A linear spring ``f = k (λ − 1)`` (for verification: lattices, closed forms)."""

    k: float = 1.0

    def __post_init__(self):
        if not (np.isfinite(self.k) and self.k > 0):
            raise InputError(f"LinearLaw.k: expected a positive stiffness, got {self.k}")

    @property
    def force_scale(self) -> float:
        return self.k

    @property
    def stiffness0(self) -> float:
        return self.k

    def force(self, lam, cap=None):
        lam = np.asarray(lam, dtype=float)
        return self.k * (lam - 1.0), np.full_like(lam, self.k)


@dataclass(frozen=True)
class AngularSpring(AngularLaw):
    """Linear angular spring ``m = K (θ − θ0)`` plus a crossing barrier as θ → θ_min.

    The barrier (paper: "a large potential well when fibrils approached θ < 0.01 rad") is the
    C1 term ``m_b = −K_b · 2 ln(θ_b/θ)/θ`` for θ < θ_b (from the energy ``K_b ln²(θ/θ_b)``),
    which tends to −∞ as θ → 0, so neighbouring segments cannot rotate through each other.
    θ is the counter-clockwise angle between angular neighbours, in (0, 2π); an angle
    approaching 2π means the other angles at that node approach 0 and are caught there.

    Attributes:
        K: rotational stiffness (≥ 0); K = 0 switches the linear spring off.
        theta_barrier: θ_b in rad (0 disables the barrier).
        barrier_K: K_b, barrier strength (same unit as K); if None, ``max(K, 1e-3·force_scale)``
            is used by the solver (a barrier must act even with K = 0).
    """

    K: float = 0.0
    theta_barrier: float = 0.01
    barrier_K: float | None = None

    def __post_init__(self):
        if not (np.isfinite(self.K) and self.K >= 0):
            raise InputError(f"AngularSpring.K: expected a rotational stiffness >= 0, got {self.K}")
        if not (0 <= self.theta_barrier < np.pi / 2):
            raise InputError(f"AngularSpring.theta_barrier: expected a value in [0, pi/2), "
                             f"got {self.theta_barrier}")

    def spring(self, theta, theta0):
        """The linear spring alone: ``(K (θ − θ0), K)``."""
        theta = np.asarray(theta, dtype=float)
        return self.K * (theta - theta0), np.full_like(theta, self.K)

    def barrier(self, theta, barrier_K=None, theta_b=None):
        """The crossing barrier alone (a moment from the energy ``K_b ln²(θ/θ_b)``, θ < θ_b).

        ``theta_b`` (array like theta) overrides ``theta_barrier`` per pair (the solver uses
        ``min(theta_barrier, θ0/2)`` so that no pair starts inside its barrier); a pair with
        θ_b = 0 has no barrier.
        """
        theta = np.asarray(theta, dtype=float)
        Kb = self.barrier_K if self.barrier_K is not None else barrier_K
        tb = self.theta_barrier if theta_b is None else np.asarray(theta_b, dtype=float)
        if not (np.any(tb > 0) and Kb):
            return np.zeros_like(theta), np.zeros_like(theta)
        below = (theta < tb) & (tb > 0)
        th = np.where(below, np.maximum(theta, 1e-150), 1.0)   # θ ≤ 0 (crossed) gives huge values
        lg = np.log(np.where(below, tb, 1.0) / th)
        return (np.where(below, -2.0 * Kb * lg / th, 0.0),
                np.where(below, 2.0 * Kb * (1.0 + lg) / (th * th), 0.0))

    def moment(self, theta, theta0, barrier_K=None, theta_b=None):
        """Spring plus barrier: ``(m, dm/dθ)``."""
        m, dm = self.spring(theta, theta0)
        mb, dmb = self.barrier(theta, barrier_K, theta_b)
        return m + mb, dm + dmb

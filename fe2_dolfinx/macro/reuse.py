"""What each Gauss point remembers of its last micro solve: reuse under error control.

A point whose kinematics moved little since its last converged solve (with tangent) can take
its response from that solve and its tangent instead of solving again (``docs/theory.md`` §11):

    P ≈ P_s + ∂P/∂F : ΔF + ∂P/∂H ⋮ ΔH,      Q ≈ Q_s + ∂Q/∂F : ΔF + ∂Q/∂H ⋮ ΔH,

with the error estimate ``e = ½ s κ |Δθ|²`` (``s`` = :data:`CURVATURE_SAFETY`), ``θ = (F − I,
ℓ H)`` the kinematics made dimensionless with a macro length ℓ, and κ the curvature of the
response, estimated from the secant of the tangents of the point's last two solves
(``|A_new − A_old| / |θ_new − θ_old|``, the larger of the last two such estimates).

:class:`PointMemory` keeps these records for the points of one region on one rank, together
with each point's recorded cost (micro iterations of its last solves, for balancing) and a
snapshot taken at commit (a rollback returns to it, as the micro states do). Pure numpy, local
(nothing here is collective).
"""
from __future__ import annotations

import numpy as np

__all__ = ["PointMemory", "scaled_kinematics", "scaled_tangents", "KEYS", "SIZES",
           "CURVATURE_SAFETY", "MAX_MOVE"]

#: response fields a record holds, with their flat sizes (as the quadrature fields)
KEYS = ("P", "dPdF", "Q", "dQdF", "dPdH", "dQdH")
SIZES = {"P": 4, "dPdF": 16, "Q": 2, "dQdF": 8, "dPdH": 32, "dQdH": 16}
#: factor on the secant curvature estimate: the secant sees the second derivative along the
#: direction of the last move only; a later move may go another way. Measured (the ratio of the
#: true linearisation error to the estimate with factor 1, moves of 1e-4 .. 1e-6 in random
#: directions after one secant of 1e-2 / 1e-3): up to 0.5 along the secant's own direction
#: (the factor ½ of the second-order term), up to 6.1 for the neo-Hooke model (2000 points)
#: and 8.0 for a 40-fibril network RVE with H (40 points); 16 keeps twice that margin and
#: costs little, since the error grows with the square of the move (docs/theory.md §11)
CURVATURE_SAFETY = 16.0
#: the largest move |Δθ| over which a linearisation is used at all: a second-order estimate is
#: trusted for the small moves of late Newton iterates (1e-6 .. 1e-10 measured), not for the
#: moves of a load increment (1e-3 .. 1e-2)
MAX_MOVE = 1e-3


def scaled_kinematics(F: np.ndarray, H: np.ndarray | None, ell: float) -> np.ndarray:
    """θ = (F − I, ℓ H) flattened: (n, 12), dimensionless (H in 1/length, ℓ a length).

    Without H the last 8 entries are zero. ``+ 0.0`` turns −0 into +0, so equal values have
    equal bytes (the exact sharing test compares rows).
    """
    n = F.shape[0]
    th = np.zeros((n, 12))
    th[:, :4] = (F - np.eye(2)).reshape(n, 4)
    if H is not None:
        th[:, 4:] = ell * H.reshape(n, 8)
    return th + 0.0


def scaled_tangents(fields: dict, n: int, ell: float, use_Q: bool):
    """Scaled tangent matrices ∂P/∂θ (n, 4, 12) and ∂Q/∂θ (n, 2, 12) (zeros where absent)."""
    AP = np.zeros((n, 4, 12))
    AP[:, :, :4] = fields["dPdF"].reshape(n, 4, 4)
    if fields.get("dPdH") is not None:
        AP[:, :, 4:] = fields["dPdH"].reshape(n, 4, 8) / ell
    AQ = None
    if use_Q:
        AQ = np.zeros((n, 2, 12))
        if fields.get("dQdF") is not None:
            AQ[:, :, :4] = fields["dQdF"].reshape(n, 2, 4)
        if fields.get("dQdH") is not None:
            AQ[:, :, 4:] = fields["dQdH"].reshape(n, 2, 8) / ell
    return AP, AQ


class PointMemory:
    """Records of the last converged solve of ``n`` points of one region (on one rank).

    Args:
        n: number of points.
        keys: the response fields in play (a subset of :data:`KEYS`; ``P`` and ``dPdF`` always).
        ell: the macro length ℓ of the scaled kinematics (length unit).
        track: keep the responses, tangents and curvatures (needed for reuse; without, only
            the costs are recorded and nothing is reusable).

    Attributes (point-major):
        theta: (n, 12) scaled kinematics of the last solve (NaN: none yet).
        have: (n,) bool, the record holds a tangent (only such records are reused).
        fields: name -> (n, size) the last solve's response fields.
        kappa: (n, 2, 2) curvature estimates [P or Q][latest, previous] (inf: unknown).
        stable: (n,) bool, the last solve's stability verdict (True where not assessed).
        cost: (n, 2) micro iterations + 1 of the point's last solve that was the first of a step
            (column 0) and of its last later solve (column 1): the balancing weights.
        fresh: (n,) bool, solved since the last commit or rollback (picks the cost column).
    """

    def __init__(self, n: int, keys, ell: float, track: bool = True):
        self.n, self.ell, self.track = int(n), float(ell), bool(track)
        self.keys = tuple(k for k in KEYS if k in set(keys) | {"P", "dPdF"}) if track else ()
        self.use_Q = "Q" in self.keys
        m = self.n if track else 0          # untracked: zero-length record arrays
        self.theta = np.full((m, 12), np.nan)
        self.have = np.zeros(m, bool)
        self.fields = {k: np.zeros((m, SIZES[k])) for k in self.keys}
        self.kappa = np.full((m, 2, 2), np.inf)
        self.stable = np.ones(self.n, bool)
        self.has_stable = False       # the model has given stability verdicts
        self.cost = np.ones((self.n, 2))
        self.fresh = np.zeros(self.n, bool)
        self._snapshot = self._copy()

    # ------------------------------------------------------------------ estimates
    def curvature(self, idx=slice(None)) -> np.ndarray:
        """(k, 2) the curvature used in the estimates: safety × the larger of the last two
        secant estimates (the last one while only one is known), for P and Q (inf where
        none is known)."""
        if not self.track:
            return np.full((len(np.arange(self.n)[idx]), 2), np.inf)
        k = self.kappa[idx]
        last, prev = k[..., 0], k[..., 1]
        return CURVATURE_SAFETY * np.where(np.isfinite(prev), np.maximum(last, prev), last)

    def estimate(self, theta: np.ndarray, idx=slice(None)):
        """Error estimates of the linearisation at ``theta`` (k, 12) for the points ``idx``.

        Returns:
            (e, move): e (k, 2) the estimated errors |ΔP| (stress unit) and |ΔQ| (force per
            area), inf where the point has no usable record or moved more than
            :data:`MAX_MOVE`; move (k,) |Δθ|.
        """
        if not self.track:
            k = len(theta)
            return np.full((k, 2), np.inf), np.full(k, np.inf)
        d = theta - self.theta[idx]
        move = np.sqrt(np.einsum("pk,pk->p", d, d))
        kap = self.curvature(idx)
        with np.errstate(invalid="ignore", over="ignore"):
            e = 0.5 * kap * (move ** 2)[:, None]
        e[move == 0.0] = 0.0                       # inf * 0: an unmoved point is exact
        bad = ~self.have[idx] | ~np.isfinite(move) | (move > MAX_MOVE)
        e[bad] = np.inf
        if not self.use_Q:
            e[~bad, 1] = 0.0
        return e, move

    def predict(self, idx, theta: np.ndarray) -> dict:
        """The linearised response at ``theta`` (k, 12) of the points ``idx``: name -> (k, size)
        (the tangents are the record's)."""
        idx = np.asarray(idx)
        k = len(idx)
        rec = {name: self.fields[name][idx] for name in self.keys}
        AP, AQ = scaled_tangents(rec, k, self.ell, self.use_Q)
        d = theta - self.theta[idx]
        out = dict(rec)
        out["P"] = rec["P"] + np.einsum("pij,pj->pi", AP, d)
        if self.use_Q:
            out["Q"] = rec["Q"] + np.einsum("pij,pj->pi", AQ, d)
        return out

    # ------------------------------------------------------------------ records
    def store(self, idx, theta: np.ndarray, fields: dict, stable=None, iterations=None,
              tangent: bool = True) -> None:
        """Record a converged solve of the points ``idx`` at ``theta`` (k, 12).

        ``fields``: name -> (k, size) of the solve (the tangents where ``tangent``). The
        curvature estimate is updated from the old record where both hold a tangent and θ
        moved. ``iterations`` (k,) set the cost of the column the points are in (first solve
        of a step or later)."""
        idx = np.asarray(idx, dtype=np.int64)
        if len(idx) == 0:
            return
        if not self.track:
            if iterations is not None:
                col = self.fresh[idx].astype(int)
                self.cost[idx, col] = 1.0 + np.asarray(iterations, dtype=float)
            if stable is not None:
                self.stable[idx] = np.asarray(stable, bool)
                self.has_stable = True
            self.fresh[idx] = True
            return
        k = len(idx)
        if tangent:
            old = self.have[idx]
            if np.any(old):
                o = idx[old]
                d = theta[old] - self.theta[o]
                dist = np.sqrt(np.einsum("pk,pk->p", d, d))
                new = {name: np.asarray(fields[name])[old] for name in self.keys}
                AP1, AQ1 = scaled_tangents({n: self.fields[n][o] for n in self.keys}, len(o),
                                     self.ell, self.use_Q)
                AP2, AQ2 = scaled_tangents(new, len(o), self.ell, self.use_Q)
                moved = dist > 0
                for j, (A1, A2) in enumerate(((AP1, AP2), (AQ1, AQ2))):
                    if A1 is None:
                        continue
                    with np.errstate(divide="ignore", invalid="ignore"):
                        kap = np.linalg.norm((A2 - A1).reshape(len(o), -1), axis=1) / dist
                    om = o[moved]
                    self.kappa[om, j, 1] = self.kappa[om, j, 0]
                    self.kappa[om, j, 0] = kap[moved]
        for name in self.keys:
            val = fields.get(name)
            if val is not None:
                self.fields[name][idx] = np.reshape(val, (k, SIZES[name]))
        self.theta[idx] = theta
        self.have[idx] = bool(tangent)
        if stable is not None:
            self.stable[idx] = np.asarray(stable, bool)
            self.has_stable = True
        if iterations is not None:
            col = self.fresh[idx].astype(int)
            self.cost[idx, col] = 1.0 + np.asarray(iterations, dtype=float)
        self.fresh[idx] = True

    def costs(self, idx=slice(None)) -> np.ndarray:
        """(k,) the recorded cost of the next solve of the points ``idx``: the cost of their
        last first-of-a-step solve, or of their last later solve once solved in this step."""
        idx = np.arange(self.n)[idx]
        return self.cost[idx, self.fresh[idx].astype(int)]

    # ------------------------------------------------------------------ life cycle
    def _copy(self) -> dict:
        return {"theta": self.theta.copy(), "have": self.have.copy(),
                "kappa": self.kappa.copy(), "stable": self.stable.copy(),
                "cost": self.cost.copy(),
                **{f"f.{k}": v.copy() for k, v in self.fields.items()}}

    def _set(self, d: dict) -> None:
        self.theta, self.have = d["theta"].copy(), d["have"].copy()
        self.kappa, self.stable = d["kappa"].copy(), d["stable"].copy()
        self.cost = d["cost"].copy()
        for k in self.keys:
            self.fields[k] = d[f"f.{k}"].copy()

    def commit(self) -> None:
        """Keep the records as the committed ones; the next solves are first-of-a-step."""
        self.fresh[:] = False
        self._snapshot = self._copy()

    def rollback(self) -> None:
        """Return to the records at the last commit (their states are the committed ones)."""
        self._set(self._snapshot)
        self.fresh[:] = False

    def arrays(self) -> dict:
        """The committed records as point-major arrays (for checkpoints; without ``track``
        only the costs and stability verdicts)."""
        return {k: v.copy() for k, v in self._snapshot.items()
                if self.track or k in ("cost", "stable")}

    def load(self, arrays: dict) -> None:
        """Restore committed records written by :meth:`arrays` (rows already matched to this
        rank's points). Records written without ``track`` (costs only) restore the costs and
        leave the responses empty (nothing reusable until solved again); tracked records read
        without ``track`` restore the costs. Raises ValueError if names or shapes do not fit."""
        basic = {"cost", "stable"}
        want = {k: v for k, v in self._copy().items() if self.track or k in basic}
        arrays = {k: v for k, v in arrays.items() if k in want or k in basic}
        names = set(arrays)
        if not (names == set(want) or names == basic):
            raise ValueError(f"reuse records: expected arrays {sorted(want)}, got "
                             f"{sorted(arrays)}")
        for k, a in arrays.items():
            if a.shape != want[k].shape or a.dtype != want[k].dtype:
                raise ValueError(f"reuse records: {k!r} has shape {a.shape} ({a.dtype}), "
                                 f"expected {want[k].shape} ({want[k].dtype})")
        # values a damaged or edited file could hold that would make a reuse wrong
        bad = not np.all(np.isfinite(arrays["cost"]) & (arrays["cost"] >= 1))
        if "have" in arrays:
            h = arrays["have"]
            bad |= not np.all(np.isfinite(arrays["theta"][h]))
            bad |= any(not np.all(np.isfinite(arrays[k][h])) for k in arrays if k[:2] == "f.")
            bad |= bool(np.any(np.isnan(arrays["kappa"]) | (arrays["kappa"] < 0)))
        if bad:
            raise ValueError("reuse records: non-finite responses or kinematics of a recorded "
                             "point, a negative curvature or a cost below 1 (a damaged file?)")
        full = PointMemory(self.n, self.keys, self.ell, self.track)._copy()   # empty records
        full.update({k: np.asarray(v) for k, v in arrays.items()})
        self._set(full)
        self.fresh[:] = False
        self._snapshot = self._copy()

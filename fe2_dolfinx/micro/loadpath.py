"""Homogeneous load paths of one RVE: continuation in N steps with step halving on failure.

A load path drives one micro model (any :class:`~.protocol.MicroModel`: the network RVE, the
affine model, the neo-Hookean point model) through a sequence of deformation gradients and
returns one :class:`StepRecord` per nominal step. Paths (load parameter ``s = t · strain``,
``t = k / N``, k = 1..N):

* ``"uniaxial"``: ``F = diag(1 + s, λ_y)`` with the lateral stretch λ_y solved at every step so
  that the lateral stress vanishes, ``P_yy(λ_y) = 0`` (free lateral contraction). A safeguarded
  scalar Newton iteration on λ_y uses the consistent tangent ``∂P_yy/∂F_yy`` of the micro model
  (bisection inside a bracket where Newton would leave it or the tangent is not positive). Only
  ``P_yy`` is freed: the shear components of F stay 0, so an anisotropic network may carry
  ``P_xy ≠ 0`` (reported in the record).
* ``"strip-biaxial"``: ``F = diag(1 + s, 1)`` (lateral dimension held).
* ``"shear"``: simple shear ``F = [[1, s], [0, 1]]``.
* ``"F"``: a given final ``F_end``; ``F(t) = I + t (F_end − I)``.

Continuation. Every micro solve starts from the last *converged* state (warm start, with the
model's own first-order predictor where it keeps one: the network RVE does when the tangent was
computed, so the tangent is asked for by default). A nominal step that fails (any micro solve
of it not converged, or the lateral iteration not converged) is retried from the last converged
state with half the increment, up to ``max_halvings`` halvings; after a converged sub-step the
increment grows back (×2, at most the nominal one). If the budget is spent, the step is recorded
with ``converged=False`` (the values of the last attempt, meaningless but finite) and the path
stops there: :attr:`LoadPathResult.completed` is False. Nothing is hidden: every record says
how many sub-steps and halvings it took.

Pure numpy/scipy; never imports dolfinx, petsc4py or mpi4py.
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ..errors import InputError
from .protocol import Kinematics, MicroGeometry, MicroResponse, Want

log = logging.getLogger(__name__)

__all__ = ["PATHS", "LoadPathOptions", "StepRecord", "LoadPathResult", "run_load_path",
           "path_F", "node_positions"]

PATHS = ("uniaxial", "strip-biaxial", "shear", "F")


@dataclass(frozen=True)
class LoadPathOptions:
    """Options of :func:`run_load_path`.

    Attributes:
        max_halvings: halvings of the increment allowed within one nominal step before the path
            stops (6: down to 1/64 of the nominal increment).
        tangent: ask the model for its tangent at every solve (needed by the uniaxial lateral
            iteration; elsewhere it feeds the network RVE's first-order predictor, which makes
            the warm starts much better; costs one condensation per solve).
        lateral_rtol, lateral_atol: the uniaxial lateral iteration has converged when
            ``|P_yy| ≤ max(lateral_rtol · max|P|, lateral_atol · force_scale / l)``
            (``force_scale``: the fibril law's α, ``l`` the averaging length; the absolute part
            is ten times the default micro equilibrium tolerance, below which P_yy is noise).
        lateral_max_iter: lateral Newton iterations per (sub-)step.
        lateral_max_step: largest change of λ_y from one micro solve to the next (also caps
            the predictor). Floppy networks contract a lot (Poisson ratios of 5 and more at
            K = 0.01), and a micro solve from a state far away may not converge.
        lateral_backtracks: halvings of the lateral move after a micro solve that failed,
            before the (sub-)step counts as failed.
        positions: keep the equilibrium node positions of every step (for ``.npz`` output).
        stretches: keep the segment stretches of every step.
    """

    max_halvings: int = 6
    tangent: bool = True
    lateral_rtol: float = 1e-6
    lateral_atol: float = 1e-8
    lateral_max_iter: int = 30
    lateral_max_step: float = 0.02
    lateral_backtracks: int = 3
    positions: bool = False
    stretches: bool = False

    def __post_init__(self):
        if int(self.max_halvings) != self.max_halvings or self.max_halvings < 0:
            raise InputError(f"max_halvings: expected an integer >= 0, got {self.max_halvings!r}")
        if not (self.lateral_rtol > 0 and self.lateral_atol >= 0):
            raise InputError(f"lateral_rtol/atol: expected > 0 / >= 0, got "
                             f"{self.lateral_rtol!r}, {self.lateral_atol!r}")
        if int(self.lateral_max_iter) != self.lateral_max_iter or self.lateral_max_iter < 1:
            raise InputError(f"lateral_max_iter: expected a positive integer, "
                             f"got {self.lateral_max_iter!r}")
        if int(self.lateral_backtracks) != self.lateral_backtracks or self.lateral_backtracks < 0:
            raise InputError(f"lateral_backtracks: expected an integer >= 0, "
                             f"got {self.lateral_backtracks!r}")
        if not self.lateral_max_step > 0:
            raise InputError(f"lateral_max_step: expected > 0, got {self.lateral_max_step!r}")


@dataclass
class StepRecord:
    """The outcome of one nominal step of a load path (plain values; arrays are 2x2 lists).

    Attributes:
        step: 1-based step number.
        t: load fraction k / N.
        strain: the load parameter at this step (engineering strain, shear, or t for "F").
        F, P, cauchy: (2, 2) deformation gradient, first Piola stress, Cauchy stress.
        Omega, gamma, gamma_xx, gamma_yy, phi: orientation tensor and birefringence proxies
            (NaN where the model gives none).
        iterations: micro Newton iterations summed over all solves of the step.
        residual: final scaled micro residual.
        converged: whether the step converged (micro equilibrium and, for "uniaxial", the
            lateral condition).
        seconds: wall time of the step.
        substeps, halvings: sub-steps taken and increment halvings needed.
        solves: micro model evaluations in the step.
        lateral_stretch, lateral_iterations, lateral_residual: uniaxial only (else None):
            λ_y, lateral Newton iterations in the last sub-step, and P_yy.
        barrier_segments: segments in the compression barrier (network only, else None).
        stable: whether the equilibrium is stable (None where the model does not say).
        failure: why the step failed or is unstable ("" where fine; None where the model
            does not say).
        positions: (n_nodes, 2) equilibrium node positions (when asked; not in :meth:`as_dict`).
        stretch: (m,) segment stretches (when asked; not in :meth:`as_dict`).
    """

    step: int
    t: float
    strain: float
    F: list
    P: list
    cauchy: list
    Omega: list
    gamma: float
    gamma_xx: float
    gamma_yy: float
    phi: float
    iterations: int
    residual: float
    converged: bool
    seconds: float
    substeps: int = 1
    halvings: int = 0
    solves: int = 1
    lateral_stretch: float | None = None
    lateral_iterations: int | None = None
    lateral_residual: float | None = None
    barrier_segments: int | None = None
    stable: bool | None = None
    failure: str | None = None
    positions: np.ndarray | None = field(default=None, repr=False)
    stretch: np.ndarray | None = field(default=None, repr=False)

    def as_dict(self) -> dict:
        """The JSON-serialisable record (without the position and stretch arrays)."""
        d = {k: v for k, v in self.__dict__.items() if k not in ("positions", "stretch")}
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in d.items()}


@dataclass
class LoadPathResult:
    """All records of a load path.

    Attributes:
        records: one :class:`StepRecord` per step attempted (the last one is unconverged when
            the path stopped early).
        completed: all N steps converged.
        state: the last converged model state (to continue the path).
        response: the last converged :class:`~.protocol.MicroResponse` (or None).
        seconds: total wall time.
    """

    records: list
    completed: bool
    state: object
    response: MicroResponse | None
    seconds: float

    @property
    def strain(self) -> np.ndarray:
        return np.array([r.strain for r in self.records])

    @property
    def P(self) -> np.ndarray:
        return np.array([r.P for r in self.records])

    @property
    def converged(self) -> np.ndarray:
        return np.array([r.converged for r in self.records], bool)


def path_F(path: str, s: float, lateral: float = 1.0, F_end=None) -> np.ndarray:
    """The (2, 2) deformation gradient of ``path`` at load parameter ``s``.

    For "uniaxial" ``lateral`` is λ_y; for "F", ``s`` is the load fraction t and ``F_end`` the
    final F.
    """
    if path == "uniaxial":
        return np.array([[1.0 + s, 0.0], [0.0, lateral]])
    if path == "strip-biaxial":
        return np.array([[1.0 + s, 0.0], [0.0, 1.0]])
    if path == "shear":
        return np.array([[1.0, s], [0.0, 1.0]])
    if path == "F":
        return np.eye(2) + s * (np.asarray(F_end, float) - np.eye(2))
    raise InputError(f"path: expected one of {list(PATHS)}, got {path!r}")


def node_positions(model, F: np.ndarray, state, index: int = 0) -> np.ndarray | None:
    """All node positions (n_nodes, 2) of point ``index`` of a model state at macro F (2, 2),
    by the model's :class:`~.protocol.MicroGeometry`; None for a model without one."""
    if not isinstance(model, MicroGeometry):
        return None
    kin = Kinematics(np.asarray(F, dtype=float)[None])
    return np.asarray(model.node_positions(kin, state.take([index])))[0]


def _force_scale(model) -> float:
    law = getattr(model, "law", None)
    return float(getattr(law, "force_scale", 1.0))


def _validate(path, strain, steps, F_end):
    if path not in PATHS:
        raise InputError(f"path: expected one of {list(PATHS)}, got {path!r}")
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer, float)) \
            or int(steps) != steps or steps < 1:
        raise InputError(f"steps: expected a positive integer, got {steps!r}")
    if path == "F":
        if F_end is None:
            raise InputError("path 'F': expected the final deformation gradient F_end, got None")
        F_end = np.asarray(F_end, float)
        if F_end.shape != (2, 2) or not np.all(np.isfinite(F_end)):
            raise InputError(f"F_end: expected a finite 2x2 matrix, got {F_end.tolist()}")
        if np.linalg.det(F_end) <= 0:
            raise InputError(f"F_end: expected det F > 0, got det {np.linalg.det(F_end):.6g} "
                             f"for F = {F_end.tolist()}")
        return 1.0, F_end
    if strain is None or not math.isfinite(float(strain)):
        raise InputError(f"strain: expected a finite number, got {strain!r}")
    strain = float(strain)
    if path in ("uniaxial", "strip-biaxial") and strain <= -1:
        raise InputError(f"strain: expected an engineering strain > -1, got {strain}")
    return strain, None


class _Solver:
    """Solves one load level from a converged state (with the uniaxial lateral iteration)."""

    def __init__(self, model, path, F_end, opts):
        self.model, self.path, self.F_end, self.opts = model, path, F_end, opts
        self.want = Want(tangent=opts.tangent or path == "uniaxial", Q=False, extras=True)
        self.P_atol = opts.lateral_atol * _force_scale(model) / float(
            getattr(model, "averaging_length", 1.0))

    def evaluate(self, F, state):
        return self.model.evaluate(Kinematics(F[None]), state, self.want)

    def solve(self, s, state, lat_prev, lat_guess, ds):
        """Returns (ok, resp, F, lateral, lateral_iterations, solves, iterations)."""
        if self.path != "uniaxial":
            F = path_F(self.path, s, F_end=self.F_end)
            r = self.evaluate(F, state)
            return bool(r.converged[0]), r, F, None, None, 1, int(r.iterations[0])
        return self._lateral(s, state, lat_prev, lat_guess, ds)

    def _lateral(self, s, state, lam_prev, lam, ds):
        """Safeguarded Newton on λ_y for P_yy(λ_y) = 0 at axial load ``s``.

        Every micro solve starts from the last converged one (the committed state of the
        previous level first, then the lateral iterates); λ_y moves by at most
        ``lateral_max_step`` per solve, and a solve that fails is retried with half the
        lateral move (``lateral_backtracks`` times) before the sub-step is given up.
        """
        opts = self.opts
        hmax = opts.lateral_max_step
        lo, hi = -math.inf, math.inf         # bracket: P_yy(lo) < 0 < P_yy(hi)
        solves = its = 0
        r = F = None
        cur, lam_c = state, lam_prev          # last converged (state, λ_y)
        lam = lam_c + max(-hmax, min(hmax, lam - lam_c))
        k = 0
        pyy = float("nan")
        while True:
            F = path_F("uniaxial", s, lam)
            r = self.evaluate(F, cur)
            solves += 1
            its += int(r.iterations[0])
            back = 0
            while (not r.converged[0] and back < opts.lateral_backtracks
                   and abs(lam - lam_c) > 1e-9):
                back += 1
                lam = lam_c + 0.5 * (lam - lam_c)
                F = path_F("uniaxial", s, lam)
                r = self.evaluate(F, cur)
                solves += 1
                its += int(r.iterations[0])
            if not r.converged[0]:
                return False, r, F, lam, k, solves, its
            cur, lam_c = r.state, lam
            pyy = float(r.P[0, 1, 1])
            tol = max(opts.lateral_rtol * float(np.max(np.abs(r.P[0]))), self.P_atol)
            if abs(pyy) <= tol:
                return True, r, F, lam, k, solves, its
            if k == opts.lateral_max_iter or hi - lo < 1e-12:
                break                        # (a collapsed bracket: P_yy jumps across it)
            k += 1
            if pyy > 0:
                hi = min(hi, lam)
            else:
                lo = max(lo, lam)
            dyy = float(r.dPdF[0, 1, 1, 1, 1]) if r.dPdF is not None else float("nan")
            new = None
            if math.isfinite(dyy) and dyy > 0:
                new = lam + max(-hmax, min(hmax, -pyy / dyy))
            if new is None or not (lo < new < hi):
                if math.isfinite(lo) and math.isfinite(hi):
                    new = 0.5 * (lo + hi)
                else:                        # no bracket yet: move by the step limit
                    new = lam - math.copysign(hmax, pyy)
            lam = new if new > 0 else 0.5 * lam
        log.debug("uniaxial lateral iteration: |P_yy| = %.3g after %d iterations (lambda_y %.6g)",
                  abs(pyy), opts.lateral_max_iter, lam)
        return False, r, F, lam, opts.lateral_max_iter, solves, its


def _nanlist(shape):
    return np.full(shape, np.nan).tolist()


def _record(step, t, s, F, r: MicroResponse, *, ok, seconds, substeps, halvings, solves, its,
            lateral, lat_its, model, keep_pos, keep_str) -> StepRecord:
    ex = r.extras or {}

    def sc(key):
        return float(np.asarray(ex[key])[0]) if key in ex else float("nan")

    rec = StepRecord(
        step=step, t=float(t), strain=float(s), F=np.asarray(F).tolist(), P=r.P[0].tolist(),
        cauchy=np.asarray(ex["cauchy"][0]).tolist() if "cauchy" in ex else _nanlist((2, 2)),
        Omega=np.asarray(ex["Omega"][0]).tolist() if "Omega" in ex else _nanlist((2, 2)),
        gamma=sc("gamma"), gamma_xx=sc("gamma_xx"), gamma_yy=sc("gamma_yy"), phi=sc("phi"),
        iterations=int(its), residual=float(r.residual[0]), converged=bool(ok),
        seconds=float(seconds), substeps=int(substeps), halvings=int(halvings), solves=int(solves))
    if lateral is not None:
        rec.lateral_stretch = float(lateral)
        rec.lateral_iterations = int(lat_its)
        rec.lateral_residual = float(r.P[0, 1, 1])
    if "barrier_segments" in ex:
        rec.barrier_segments = int(np.asarray(ex["barrier_segments"])[0])
    if r.stable is not None:
        rec.stable = bool(r.stable[0])
    if r.failure is not None:
        rec.failure = str(r.failure[0])
    if keep_pos:
        rec.positions = node_positions(model, F, r.state)
    if keep_str and "stretch" in ex:
        rec.stretch = np.asarray(ex["stretch"][0]).copy()
    return rec


def run_load_path(model, path: str, strain: float | None = None, steps: int = 10, *,
                  F_end=None, options: LoadPathOptions = LoadPathOptions(), state=None,
                  on_step: Callable[[StepRecord], None] | None = None) -> LoadPathResult:
    """Drive one point of ``model`` along a homogeneous load path in ``steps`` steps.

    Args:
        model: a micro model (one point is evaluated).
        path: "uniaxial" (free lateral contraction, P_yy = 0), "strip-biaxial", "shear" or "F".
        strain: final engineering strain (uniaxial, strip-biaxial; > -1) or shear (shear).
        steps: number of nominal steps N (≥ 1).
        F_end: (2, 2) final deformation gradient for path "F" (det > 0).
        options: :class:`LoadPathOptions`.
        state: starting state of one point (default: the model's undeformed state).
        on_step: called with each :class:`StepRecord` as soon as it is known (for streaming).

    Returns:
        :class:`LoadPathResult`. Never raises for a hard point: an unconverged step is
        recorded with ``converged=False`` and ends the path.

    Raises:
        InputError: a bad path name, strain, step count or F_end.
    """
    t_start = time.perf_counter()
    s_end, F_end = _validate(path, strain, steps, F_end)
    steps = int(steps)
    opts = options
    solver = _Solver(model, path, F_end, opts)
    state = model.initial_state(1) if state is None else state
    records = []
    resp_last = None
    t_done = 0.0
    dt_nom = 1.0 / steps
    dt = dt_nom
    hist = [(0.0, 1.0)]                       # (t, λ_y) of converged levels, for the predictor
    completed = True
    for k in range(1, steps + 1):
        t_target = k / steps
        t0 = time.perf_counter()
        substeps = halvings = solves = its = 0
        ok = True
        last = None
        while t_target - t_done > 1e-12:
            t_try = min(t_done + dt, t_target)
            if t_target - t_try < 1e-9 * dt_nom:
                t_try = t_target
            (ta, la), (tb, lb) = (hist[-2] if len(hist) > 1 else hist[-1]), hist[-1]
            lat_guess = lb + (lb - la) * (t_try - tb) / (tb - ta) if tb > ta else lb
            ds = (t_try - t_done) * s_end
            ok_i, r, F, lat, lat_its, ns, ni = solver.solve(t_try * s_end, state, lb, lat_guess, ds)
            solves += ns
            its += ni
            last = (t_try, F, r, lat, lat_its)
            if ok_i:
                state, resp_last = r.state, r
                t_done = t_try
                substeps += 1
                if lat is not None:
                    hist.append((t_try, lat))
                dt = min(2.0 * dt, dt_nom)
            else:
                halvings += 1
                if halvings > opts.max_halvings:
                    ok = False
                    break
                dt *= 0.5
                log.info("step %d: no convergence at strain %.6g (residual %.3g); retrying with "
                         "increment %.4g of the path", k, t_try * s_end, float(r.residual[0]), dt)
        t_rec, F, r, lat, lat_its = last
        if ok:
            t_rec, r = t_target, resp_last
        rec = _record(k, t_target, t_rec * s_end, F, r, ok=ok, seconds=time.perf_counter() - t0,
                      substeps=substeps, halvings=halvings, solves=solves, its=its, lateral=lat,
                      lat_its=lat_its, model=model, keep_pos=opts.positions,
                      keep_str=opts.stretches)
        records.append(rec)
        log.info("step %d/%d strain %.5g: %s, iterations %d, residual %.2e%s%s", k, steps,
                 rec.strain, "converged" if ok else "NOT CONVERGED", rec.iterations, rec.residual,
                 "" if lat is None else f", lambda_y {lat:.6g} (P_yy {rec.lateral_residual:.2e})",
                 f", {substeps} sub-steps ({halvings} halvings)" if halvings else "")
        if on_step is not None:
            on_step(rec)
        if not ok:
            completed = False
            log.warning("load path stopped at step %d/%d (strain %.6g): no convergence after %d "
                        "halvings of the increment", k, steps, rec.strain, opts.max_halvings)
            break
    return LoadPathResult(records, completed, state, resp_last, time.perf_counter() - t_start)

"""The macro-micro coupling: kinematics at owned Gauss points -> micro models -> quadrature fields.

Life cycle of the micro state (per region):

* ``committed``: the state at the last converged load step (what a rollback returns to).
* ``start``: the warm start handed to the next evaluation. ``"latest"`` (default): the trial
  state of the most recent evaluation in this step, merged point by point (points that failed
  keep their previous start); ``"committed"``: always the committed state. Both are
  deterministic and independent of the rank count (a point's sequence of starts depends only on
  the global sequence of macro iterates).
* the memo: the last evaluation (F, H, responses). Residual and Jacobian at the same iterate
  share it: every evaluation computes the tangent too, so the Jacobian call is a memo hit (a
  network RVE gets its tangent from the Newton factorisation it already has, by refinement,
  where a separate Jacobian call at the same iterate would factorise every point again: about
  a third of the micro time; it costs the tangents of the last residual of a step and of
  rejected line-search trials).

Work (:class:`WorkOptions`, scene table ``[work]``, ``docs/theory.md`` §11): a point whose
kinematics moved little since its last solve may take that solve linearised (``reuse``, under
an error bound tied to the Newton tolerance; :mod:`.reuse`); points with the same kinematics and
start state are solved once (``share``); the solves are balanced across ranks by recorded cost,
the states travelling with them (``balance``; :mod:`.workplan`).

Only owned Gauss points are evaluated (never ghosts); ghost entries of the fields are filled by
``scatter_forward``. Failures are reported by the return value (local ``ok``), never raised, so
the PETSc callbacks can poison the residual with NaN on that rank.
"""
from __future__ import annotations

import logging
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import ufl

from .._platform import release_free_memory
from ..micro.protocol import (ArrayState, Kinematics, MicroGeometry, MicroModel, MicroResponse,
                              Want, cauchy_stress)
from . import _compat
from .collective import together
from .forms import make_fields
from .quadrature import QuadratureRule
from .reuse import SIZES, PointMemory, scaled_kinematics, scaled_tangents
from .workplan import (BALANCE_CHOICES, Job, WorkPlan, local_results, put_rows,
                       state_digests)

log = logging.getLogger(__name__)

__all__ = ["Region", "Timings", "MicroStats", "WorkOptions", "Coupler", "TIMING_KEYS"]

TIMING_KEYS = ("micro", "assembly", "solve", "communication", "other")


class Timings:
    """Per-rank wall-clock accumulators (seconds) for the macro stages in :data:`TIMING_KEYS`."""

    def __init__(self):
        self.t = {k: 0.0 for k in TIMING_KEYS}

    @contextmanager
    def __call__(self, key: str):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.t[key] += time.perf_counter() - t0

    def snapshot(self) -> dict:
        """A copy of the accumulators."""
        return dict(self.t)

    def since(self, snap: dict) -> dict:
        """Time spent per key since ``snap``."""
        return {k: self.t[k] - snap.get(k, 0.0) for k in TIMING_KEYS}


@dataclass
class MicroStats:
    """Counters of micro work (local to a rank), reset per load step by the driver."""

    evaluations: int = 0            # sweeps over all regions (same count on every rank)
    point_evaluations: int = 0      # points solved by the models on this rank
    iterations: int = 0
    max_iterations: int = 0
    failures: int = 0
    unstable: int = 0               # committed points whose equilibrium is not stable (set at commit)
    reused: int = 0                 # owned points given their own last solve, linearised
    shared: int = 0                 # owned points given another point's solve
    moved: int = 0                  # points this rank owns that another rank solved
    max_error: float = 0.0          # largest estimated relative stress error of a reused point
    bound: float = 0.0              # residual bound B of the last evaluation (global)
    busy: float = 0.0               # seconds inside the micro models on this rank
    verified: int = 0               # points re-solved at a converged iterate (reuse check)

    def add(self, resp: MicroResponse) -> None:
        """Count one response's points, iterations and failures (sweeps counted separately)."""
        self.point_evaluations += resp.n
        it = np.asarray(resp.iterations)
        self.iterations += int(it.sum())
        self.max_iterations = max(self.max_iterations, int(it.max(initial=0)))
        self.failures += int(resp.n - np.count_nonzero(resp.converged))


@dataclass(frozen=True)
class WorkOptions:
    """How the coupler spends micro work (scene table ``[work]``; ``docs/theory.md`` §11).

    Attributes:
        reuse: a point whose kinematics moved little since its last solve takes that solve's
            response plus its tangent times the move, where the estimated error keeps the
            residual bound ``B`` within ``reuse_factor`` times the Newton tolerance; a step is
            accepted only when ``|R̃| + B`` passes the tolerance (else the linearised points
            are solved again at that iterate). Off by default: it changes the answer (within
            the tolerance), so a run asks for it. Needs ``warm_start = "latest"``.
        reuse_factor: η in (0, 1), the share of the Newton tolerance the approximation may take
            (0.1: the converged residual stays within 1.1 times the tolerance even before the
            acceptance test adds B, and Newton's iterates above the tolerance are unchanged).
        share: points with the same kinematics and start state are solved once. Exact
            (bitwise equal F, H and start state) unless ``reuse`` is on, which admits points
            within the same error budget. On by default: exact sharing cannot change an answer.
        balance: ``"cost"`` (default): solves are balanced across ranks by each point's
            recorded cost (micro iterations of its last solves), states travel with them;
            ``"off"``: every rank solves its own points. Either gives the same answer (the
            models are batch-independent); ``"cost"`` only moves work.
    """

    reuse: bool = False
    reuse_factor: float = 0.1
    share: bool = True
    balance: str = "cost"

    def __post_init__(self):
        if not (isinstance(self.reuse_factor, (int, float)) and 0 < self.reuse_factor < 1):
            raise ValueError(f"WorkOptions.reuse_factor: expected a number in (0, 1), got "
                             f"{self.reuse_factor!r}")
        if self.balance not in BALANCE_CHOICES:
            raise ValueError(f"WorkOptions.balance: expected one of {list(BALANCE_CHOICES)}, "
                             f"got {self.balance!r}")


@dataclass
class Region:
    """A material region: one micro model on a subset of the owned Gauss points.

    Attributes:
        name: region name (from the scene).
        model: the micro model (protocol :class:`~fe2_dolfinx.micro.protocol.MicroModel`).
        points: (m,) sorted local indices of the owned Gauss points of this region.
    """

    name: str
    model: MicroModel
    points: np.ndarray
    committed: Any = None
    start: Any = None


@dataclass
class _Memo:
    F: np.ndarray
    H: np.ndarray | None
    responses: list
    ok: bool
    approx: list = field(default_factory=list)   # per region: rows linearised (reused / shared)
    bound: float = 0.0                            # residual bound B (global)
    approximated: bool = False                    # any rank holds linearised rows


def _merge(start, resp: MicroResponse):
    """Point-wise warm-start update: converged points take the trial state, others keep theirs."""
    conv = np.asarray(resp.converged, dtype=bool)
    if conv.all():
        return resp.state
    if isinstance(start, ArrayState) and isinstance(resp.state, ArrayState):
        idx = np.flatnonzero(conv)
        return put_rows(start, idx, resp.state.take(idx))
    if hasattr(start, "replaced") and hasattr(resp.state, "take"):
        idx = np.flatnonzero(conv)
        return start.replaced(idx, resp.state.take(idx))
    return start


def _shape(name: str, n: int) -> tuple:
    return {"P": (n, 2, 2), "dPdF": (n, 2, 2, 2, 2), "Q": (n, 2), "dQdF": (n, 2, 2, 2),
            "dPdH": (n, 2, 2, 2, 2, 2), "dQdH": (n, 2, 2, 2, 2)}[name]


class Coupler:
    """Evaluates the micro models at the owned Gauss points and fills the quadrature fields.

    Args:
        u: the macro displacement Function (vector P1 on quads).
        rule: the quadrature rule.
        regions: the regions; their ``points`` must partition the owned points.
        comm: the mesh communicator.
        use_Q: fill Q and dQ/dF (and dQ/dH in higher-order mode).
        use_H: pass H = grad grad u (the element's bilinear mode for Q1) to the models.
        warm_start: ``"latest"`` or ``"committed"`` (see module docstring).
        timings: shared :class:`Timings` (a new one if None).
        work: reuse, sharing and balancing (:class:`WorkOptions`).

    Collective: construction (creates Functions and Expressions).
    """

    def __init__(self, u, rule: QuadratureRule, regions: list[Region], comm, *, use_Q: bool,
                 use_H: bool, warm_start: str = "latest", timings: Timings | None = None,
                 work: WorkOptions | None = None):
        if warm_start not in ("latest", "committed"):
            raise ValueError(f"warm_start: expected 'latest' or 'committed', got {warm_start!r}")
        self.work = work or WorkOptions()
        if self.work.reuse and warm_start != "latest":
            raise ValueError("WorkOptions.reuse: needs warm_start = 'latest' (a reused point "
                             "keeps its last solve's trial state as its warm start), got "
                             f"{warm_start!r}")
        self.u, self.rule, self.comm = u, rule, comm
        self.regions = regions
        self.use_Q, self.use_H, self.warm_start = bool(use_Q), bool(use_H), warm_start
        self.timings = timings or Timings()
        self.stats = MicroStats()
        cover = np.zeros(rule.n_own, dtype=int)
        for r in regions:
            r.points = np.asarray(r.points, dtype=np.int64)
            cover[r.points] += 1
        bad = int(np.count_nonzero(cover != 1))
        if comm.allreduce(bad) != 0:                    # collective: every rank raises together
            raise ValueError(f"Coupler: regions must cover every owned Gauss point exactly once "
                             f"({comm.allreduce(bad)} points uncovered or covered twice)")
        self.fields = make_fields(rule, self.use_Q, self.use_H)
        self._grad = _compat.expression(ufl.grad(u), rule.points)
        self._hess = _compat.expression(ufl.grad(ufl.grad(u)), rule.points) if self.use_H else None
        for r in regions:
            r.committed = r.model.initial_state(len(r.points))
            r.start = r.committed
        self._memo: _Memo | None = None
        self.ell = self._length()
        keys = ["P", "dPdF"] + (["Q", "dQdF"] if self.use_Q else [])
        keys += (["dPdH"] + (["dQdH"] if self.use_Q else [])) if self.use_H else []
        self.memory = [PointMemory(len(r.points), keys, self.ell, track=self.work.reuse)
                       for r in regions]
        self._budget, self._c_max = 0.0, 0.0
        self._weight = np.zeros((rule.n_own, 2))
        self._C, self._N = 1.0, comm.allreduce(rule.n_own)
        if self.work.reuse:
            w = rule.areas()
            self._weight = np.stack([w * rule.gradient_bound(), w], axis=1)
            self._C = 2.0 * _compat.residual_support_factor(u.function_space, rule.nq, comm)
        arrays_ok = bool(comm.allreduce(int(all(isinstance(r.committed, ArrayState)
                                                for r in regions)), op=_min_op()))
        self.plan = None
        if arrays_ok and (self.work.share or (self.work.balance != "off" and comm.size > 1)):
            self.plan = WorkPlan(comm, rule.coordinates(), regions, share=self.work.share,
                                 balance=self.work.balance, ell=self.ell)
        elif not arrays_ok and comm.rank == 0 and (self.work.share or self.work.balance != "off"):
            log.info("micro states are not ArrayState: every rank solves its own points, "
                     "nothing shared")

    def _length(self) -> float:
        """ℓ of the scaled kinematics: the side of a square of the mean cell area, from the
        bounding box and the global cell count (the same on any rank count). Collective."""
        from mpi4py import MPI
        x = self.rule.msh.geometry.x[:, :2]
        lo = x.min(axis=0) if len(x) else np.full(2, np.inf)
        hi = x.max(axis=0) if len(x) else np.full(2, -np.inf)
        glo, ghi = np.empty(2), np.empty(2)
        self.comm.Allreduce(np.ascontiguousarray(lo), glo, op=MPI.MIN)
        self.comm.Allreduce(np.ascontiguousarray(hi), ghi, op=MPI.MAX)
        ncells = self.comm.allreduce(self.rule.n_own_cells)
        return float(np.sqrt(np.prod(ghi - glo) / max(ncells, 1)))

    # ------------------------------------------------------------------ tolerance
    def set_tolerance(self, tol: float) -> None:
        """The Newton tolerance (absolute, on |R|) the approximations must respect: the residual
        bound of the linearised points is kept within ``reuse_factor`` times ``tol``. Local
        (every rank is given the same value)."""
        if not self.work.reuse or not np.isfinite(tol) or tol <= 0:
            self._budget = self._c_max = 0.0
            return
        self._budget = self.work.reuse_factor * float(tol)
        self._c_max = self._budget / np.sqrt(self._C * max(self._N, 1))

    @property
    def bound(self) -> float:
        """The residual bound B of the last evaluation (0: every point exact). Global."""
        return 0.0 if self._memo is None else self._memo.bound

    # ------------------------------------------------------------------ kinematics
    def kinematics(self) -> tuple[np.ndarray, np.ndarray | None]:
        """F (n_own, 2, 2) and H (n_own, 2, 2, 2) or None at the owned points (u current)."""
        msh, cells = self.rule.msh, self.rule.owned_cells
        G = _compat.eval_expression(self._grad, msh, cells).reshape(-1, 2, 2)
        F = G + np.eye(2)
        H = None
        if self._hess is not None:
            H = _compat.eval_expression(self._hess, msh, cells).reshape(-1, 2, 2, 2)
            H = 0.5 * (H + np.swapaxes(H, 2, 3))     # exact H is symmetric; remove round-off
        return F, H

    # ------------------------------------------------------------------ evaluation
    def evaluate(self, exact: bool = False) -> bool:
        """Make the fields current for the present ``u``: P, Q and their tangents (every
        evaluation computes the tangents; see the module docstring).

        Args:
            exact: solve every point that the last evaluation at this iterate linearised
                (reused or shared within the error budget), and linearise none now.

        Returns:
            Local success: False if any owned point failed (the caller poisons the residual).

        Raises:
            An exception raised by a micro model on this rank (re-raised after the others have
            been told), :class:`~fe2_dolfinx.errors.RankError` where it was raised on another.

        Collective: whether the memo holds (every rank re-evaluates or none), whether a model
        raised (:func:`.collective.together`), the work plan's exchanges, the field
        ``scatter_forward`` calls.
        """
        with self.timings("other"):
            F, H = self.kinematics()
        m = self._memo
        same = (m is not None and np.array_equal(F, m.F)
                and (H is None or np.array_equal(H, m.H)))
        hit = same and not (exact and m.approximated)
        if self.comm.allreduce(int(not hit)) == 0:     # all ranks or none skip the collectives
            return m.ok
        # not a hit at the same iterate: exact, and the memo holds linearised rows
        want = Want(tangent=True, Q=self.use_Q, extras=False)
        self.stats.evaluations += 1
        budget = 0.0 if exact else self._budget
        c_max = 0.0 if exact else self._c_max
        with together(self.comm, "micro work plan"), self.timings("other"):
            theta = scaled_kinematics(F, H, self.ell)
            jobs = [self._job(k, F, H, theta, m if same else None, budget, c_max)
                    for k in range(len(self.regions))]
        self._jobs_now = [j for j, _ in jobs]
        results = self._solve(self._jobs_now, want, c_max)
        self._jobs_now = None
        with together(self.comm, "micro responses"), self.timings("other"):
            responses, approx, local = self._assemble(jobs, results, theta,
                                                      m if same else None, want)
        bound, approximated = 0.0, False
        if self.work.reuse:
            with self.timings("communication"):
                tot = self.comm.allreduce(np.array([local["c2"], local["n_approx"]]))
                emax = self.comm.allreduce(local["max_rel"], op=_max_op())
            bound, approximated = float(np.sqrt(self._C * tot[0])), bool(tot[1] > 0)
            self.stats.max_error = max(self.stats.max_error, float(emax))
        self.stats.bound = bound
        with self.timings("other"):
            ok = all(bool(np.all(resp.converged)) for resp in responses)
            self._fill(responses)
        with self.timings("communication"):
            for f in self.fields.values():
                f.x.scatter_forward()
        self._memo = _Memo(F, H, responses, ok, approx, bound, approximated)
        with self.timings("other"):
            release_free_memory()          # see fe2_dolfinx._platform: heap fragmentation
        return ok

    def _job(self, k, F, H, theta, memo, budget, c_max):
        """Region k's points to solve now (a :class:`~.workplan.Job`), and which rows are kept
        from the memo or linearised from their own record (``keep``, ``predict``). ``memo``:
        the last evaluation, at this same iterate, asked to be exact (None: a new iterate).
        Local."""
        r, mem = self.regions[k], self.memory[k]
        P = r.points
        n = len(P)
        keep = np.zeros(n, bool)
        predict = np.zeros(n, bool)
        if memo is not None:          # the same iterate, exact: solve what was linearised,
            solve = memo.approx[k].copy()     # keep the rest
            keep = ~solve
            start = r.start
        else:
            if budget > 0 and n:
                e, _ = mem.estimate(theta[P])
                c = self._weight[P, 0] * e[:, 0] + self._weight[P, 1] * e[:, 1]
                predict = np.isfinite(c) & (c <= c_max)
            solve = ~predict
            start = r.start if self.warm_start == "latest" else r.committed
        contrib, err = np.zeros(n), np.zeros((n, 2))
        ip = np.flatnonzero(predict)
        if len(ip):
            e, _ = mem.estimate(theta[P[ip]], ip)
            err[ip] = e
            contrib[ip] = self._weight[P[ip], 0] * e[:, 0] + self._weight[P[ip], 1] * e[:, 1]
        idx = np.flatnonzero(solve)
        job = Job(idx=idx, F=F[P[idx]], H=None if H is None else H[P[idx]],
                  state=start.take(idx) if hasattr(start, "take") else start,
                  theta=theta[P[idx]], cost=mem.costs(idx), kappa=mem.curvature(idx),
                  weight=self._weight[P[idx]])
        return job, dict(keep=keep, predict=predict, contrib=contrib, err=err,
                         fresh=memo is None)

    def _call(self, k: int, kin: Kinematics, state, want: Want) -> MicroResponse:
        """One model call for region k (timed and counted). Local."""
        r = self.regions[k]
        t0 = time.perf_counter()
        with self.timings("micro"):
            resp = r.model.evaluate(kin, state, want)
        dt = time.perf_counter() - t0
        self.stats.busy += dt
        self.stats.add(resp)
        if log.isEnabledFor(logging.DEBUG):
            log.debug("micro %s: %d points, tangent %s, %d failed, iterations max %d "
                      "sum %d, %.3f s", r.name, kin.n, want.tangent,
                      kin.n - int(np.count_nonzero(resp.converged)),
                      int(np.max(resp.iterations, initial=0)), int(np.sum(resp.iterations)), dt)
        return resp

    def _solve(self, jobs: list, want: Want, c_max: float) -> list:
        """Every job's points solved (:class:`~.workplan.Result` per region). Collective when a
        work plan is in use; else each rank calls its regions' models on its own points."""
        if self.plan is not None:
            t0, busy0 = time.perf_counter(), self.stats.busy
            res = self.plan.run(jobs, lambda k, kin, st: self._call(k, kin, st, want), want,
                                c_max, self._digests)
            # planning and exchanges (the model calls are timed as "micro")
            self.timings.t["communication"] += max(
                time.perf_counter() - t0 - (self.stats.busy - busy0), 0.0)
            self.stats.moved += self.plan.last["moved_here"]
            if log.isEnabledFor(logging.DEBUG) and self.comm.rank == 0:
                log.debug("micro plan: %d shared, %d solves moved, loads %s",
                          self.plan.last["groups"], self.plan.last["moved"],
                          [round(x, 1) for x in self.plan.last["loads"]])
            return res
        with together(self.comm, "micro model evaluation"):
            return local_results(jobs, lambda k, kin, st: self._call(k, kin, st, want))

    def _digests(self, k: int, rows) -> np.ndarray:
        """Digests of the start states of rows of region k's current job (for sharing)."""
        return state_digests(self._jobs_now[k].state.take(np.asarray(rows, dtype=np.int64)))

    def _keys(self, tangent: bool) -> list:
        keys = ["P"] + (["Q"] if self.use_Q else [])
        if tangent:
            keys += ["dPdF"] + (["dQdF"] if self.use_Q else [])
            keys += (["dPdH"] + (["dQdH"] if self.use_Q else [])) if self.use_H else []
        return keys

    def _assemble(self, jobs, results, theta, memo, want):
        """Full per-region responses from the memo's kept rows, the linearised rows and the
        solved rows; updates the records, the warm starts and the counters. Local."""
        keys = self._keys(want.tangent)
        responses, approx_all = [], []
        local = {"c2": 0.0, "n_approx": 0, "max_rel": 0.0}
        for k, ((job, part), res) in enumerate(zip(jobs, results)):
            r, mem = self.regions[k], self.memory[k]
            P = r.points
            n = len(P)
            keep, predict = part["keep"], part["predict"]
            contrib, err = part["contrib"], part["err"]
            approx = predict.copy()
            flat = {key: np.zeros((n, SIZES[key])) for key in keys}
            conv = np.ones(n, bool)
            its = np.zeros(n, np.int64)
            resid = np.zeros(n)
            stable = mem.stable.copy()
            has_stable = mem.has_stable
            if memo is not None:
                old = memo.responses[k]
                for key in keys:
                    v = getattr(old, key)
                    if v is not None:
                        flat[key][keep] = np.reshape(v, (n, SIZES[key]))[keep]
                conv[keep] = np.asarray(old.converged, bool)[keep]
                its[keep] = np.asarray(old.iterations)[keep]
                resid[keep] = np.asarray(old.residual)[keep]
                if old.stable is not None:
                    has_stable = True
                    stable[keep] = np.asarray(old.stable, bool)[keep]
                base = old.state
            else:
                base = r.start if self.warm_start == "latest" else r.committed
            ip = np.flatnonzero(predict)
            if len(ip):
                pred = mem.predict(ip, theta[P[ip]])
                for key in keys:
                    if key in pred:
                        flat[key][ip] = pred[key]
                if part["fresh"]:
                    self.stats.reused += len(ip)
            idx = job.idx
            state = base
            if len(idx):
                vals = dict(res.fields)
                d = job.theta - res.theta_src
                lin = res.shared & np.any(d != 0, axis=1)
                if np.any(lin):        # shared within the budget: the solve's linearisation
                    il = np.flatnonzero(lin)
                    AP, AQ = scaled_tangents({key: v[il] for key, v in vals.items()}, len(il),
                                             self.ell, "Q" in vals)
                    vals["P"] = vals["P"].copy()
                    vals["P"][il] += np.einsum("pij,pj->pi", AP, d[il])
                    if AQ is not None:
                        vals["Q"] = vals["Q"].copy()
                        vals["Q"][il] += np.einsum("pij,pj->pi", AQ, d[il])
                    rows = idx[il]
                    approx[rows] = True
                    err[rows] = res.error[il]
                    contrib[rows] = (self._weight[P[rows], 0] * res.error[il, 0]
                                     + self._weight[P[rows], 1] * res.error[il, 1])
                for key in keys:
                    if key in vals:
                        flat[key][idx] = vals[key]
                conv[idx] = res.converged
                its[idx] = res.iterations
                resid[idx] = res.residual
                if res.stable is not None:
                    has_stable = True
                    stable[idx] = res.stable
                ok = np.flatnonzero(res.converged)
                mem.store(idx[ok], res.theta_src[ok],
                          {key: v[ok] for key, v in res.fields.items()},
                          None if res.stable is None else res.stable[ok],
                          res.cost[ok] - 1.0, tangent=want.tangent)
                if isinstance(base, ArrayState) and isinstance(res.state, ArrayState):
                    state = put_rows(base, idx, res.state)
                else:
                    state = res.state
                self.stats.shared += int(np.count_nonzero(res.shared))
            resp = MicroResponse(P=flat["P"].reshape(n, 2, 2), state=state, converged=conv,
                                 iterations=its, residual=resid)
            for key in keys:
                if key != "P":
                    setattr(resp, key, flat[key].reshape(_shape(key, n)))
            resp.stable = stable if has_stable else None
            if np.any(approx):
                local["c2"] += float(np.sum(contrib[approx] ** 2))
                local["n_approx"] += int(np.count_nonzero(approx))
                Pn = np.linalg.norm(flat["P"][approx], axis=1)
                rel = err[approx, 0] / np.maximum(Pn, np.finfo(float).tiny)
                local["max_rel"] = max(local["max_rel"], float(np.max(rel, initial=0.0)))
            if self.warm_start == "latest":
                r.start = _merge(r.start, resp)
            responses.append(resp)
            approx_all.append(approx)
        return responses, approx_all, local

    def _fill(self, responses: list) -> None:
        n = self.rule.n_own
        buf = {}
        names = ["P"] + (["Q"] if self.use_Q else [])
        names += [k for k in self.fields if k.startswith("d")]
        for name in names:
            size = self.fields[name].function_space.dofmap.index_map_bs
            arr = np.zeros((n, size))
            for r, resp in zip(self.regions, responses):
                val = getattr(resp, name)
                if val is not None:
                    arr[r.points] = np.reshape(val, (len(r.points), size))
            buf[name] = arr
        for name, arr in buf.items():
            self.rule.set_owned(self.fields[name], arr)

    def failed_points(self) -> list[tuple[str, list, list]]:
        """(region name, reference coordinates [x, y], F as nested lists) of every owned point
        that failed in the last evaluation. Collective (the coordinates' JIT on first use)."""
        X = self.rule.coordinates()
        F = self._memo.F if self._memo is not None else None
        out = []
        if F is None:
            return out
        for r, resp in zip(self.regions, self._memo.responses):
            bad = np.flatnonzero(~np.asarray(resp.converged, dtype=bool))
            for i in r.points[bad]:
                out.append((r.name, X[i].round(6).tolist(), F[i].round(6).tolist()))
        return out

    def save_failure_replays(self, folder, limit: int, note: dict) -> list:
        """Write a replay file (:mod:`fe2_dolfinx.micro.replay`) for each of at most ``limit``
        owned points that failed in the last evaluation: the model's spec, the point's F (and
        H) and the start state it was evaluated from, so that ``fe2 rve --replay FILE``
        evaluates it again. Local (each rank writes its own points; names carry the global
        point's coordinates). Models without a spec (not built by the registry) are skipped.

        Returns:
            the paths written.
        """
        from ..micro.replay import save_replay
        m = self._memo
        if m is None or limit <= 0:
            return []
        X = self.rule.coordinates()
        out = []
        for r, resp in zip(self.regions, m.responses):
            spec = getattr(r.model, "spec", None)
            if spec is None or not hasattr(r.start, "take"):
                continue
            bad = np.flatnonzero(~np.asarray(resp.converged, dtype=bool))
            for j in bad:
                if len(out) >= limit:
                    return out
                i = r.points[j]
                x = X[i]
                why = "" if resp.failure is None else str(resp.failure[j])
                name = f"{note.get('tag', 'eval')}_{r.name}_x{x[0]:.5g}_y{x[1]:.5g}.npz"
                out.append(save_replay(
                    Path(folder) / name.replace("#", "-"), spec, m.F[i], r.start.take([j]),
                    H=None if m.H is None else m.H[i],
                    note=dict(note, region=r.name, X=x.tolist(), failure=why)))
        return out

    # ------------------------------------------------------------------ life cycle
    def commit(self) -> None:
        """Make the memo's trial states the committed states (after SNES converged at ``u``)."""
        self.evaluate()                    # memo hit when u is the last evaluated iterate
        unstable = 0
        for r, resp, mem in zip(self.regions, self._memo.responses, self.memory):
            r.committed = resp.state
            r.start = resp.state
            mem.commit()
            if resp.stable is not None:    # models that judge stability (energy-based)
                unstable += int(np.count_nonzero(resp.converged & ~np.asarray(resp.stable, bool)))
        self.stats.unstable = unstable

    def rollback(self) -> None:
        """Discard trial states and the memo; warm starts and the solve records return to the
        committed ones."""
        for r, mem in zip(self.regions, self.memory):
            r.start = r.committed
            mem.rollback()
        self._memo = None

    # ------------------------------------------------------------------ state in and out
    def state_dict(self) -> list[dict]:
        """The committed micro state of this rank's points, for checkpoints. Local.

        Returns:
            One dict per region (in order): ``"name"``; ``"state"``: name -> (m, ...) arrays of
            the committed :class:`~fe2_dolfinx.micro.protocol.ArrayState` (m: the region's
            owned points, in ``points`` order); ``"records"``: name -> (m, ...) arrays of the
            committed solve records (:mod:`.reuse`). Copies.
        """
        return [{"name": r.name, "state": {k: a.copy() for k, a in r.committed.arrays.items()},
                 "records": mem.arrays()}
                for r, mem in zip(self.regions, self.memory)]

    def load_state_dict(self, parts: list[dict]) -> None:
        """Make ``parts`` (as :meth:`state_dict` gives them, rows in this rank's point order)
        the committed states and warm starts, and restore the solve records. Local. Every
        region is checked before anything is set.

        The state arrays must have the model's names; per point, the first trailing axis (the
        micromesh's size: nodes, pairs) must be the model's, later axes may have grown along
        the load path (e.g. sensitivity columns with the H drive).

        Raises:
            ValueError: naming the region and the array that does not fit.
        """
        if len(parts) != len(self.regions):
            raise ValueError(f"{len(parts)} region states given, expected {len(self.regions)}")
        states = []
        for r, part in zip(self.regions, parts):
            arr = {k: np.asarray(a) for k, a in part["state"].items()}
            have = r.committed.arrays
            if set(arr) != set(have):
                raise ValueError(f"region {r.name!r}: state arrays {sorted(arr)} differ from "
                                 f"the model's {sorted(have)}")
            for key, a in arr.items():
                want = have[key]
                if len(a) != len(r.points) or a.ndim != want.ndim or \
                        a.shape[1:2] != want.shape[1:2]:
                    raise ValueError(f"region {r.name!r}: state array {key!r} has shape "
                                     f"{a.shape}, expected ({len(r.points)}, "
                                     f"{', '.join(map(str, want.shape[1:]))}) as the model's")
            states.append(ArrayState(len(r.points), arr))
        for k, (r, part) in enumerate(zip(self.regions, parts)):
            if part.get("records"):
                try:
                    self.memory[k].load(part["records"])
                except ValueError as exc:
                    raise ValueError(f"region {r.name!r}: {exc}") from None
        for r, st in zip(self.regions, states):
            r.committed = r.start = st
        self._memo = None

    def evaluate_extras(self, points) -> dict:
        """The models' extras at owned points ``points`` (local indices), evaluated from the
        committed states at the current ``u`` (0 micro iterations for a network RVE after a
        converged step). Local (not collective; a model that raises raises here).

        Returns:
            key -> (len(points), ...) arrays in ``points`` order, for every key some region
            among them declares; NaN rows at points of models without that key.
        """
        points = np.asarray(points, dtype=np.int64)
        F, H = self.kinematics_at(points)
        out: dict = {}
        for r in self.regions:
            sel = np.flatnonzero(np.isin(r.points, points))
            if not len(sel):
                continue
            order = np.argsort(points)
            rows = order[np.searchsorted(points, r.points[sel], sorter=order)]  # into points
            kin = Kinematics(F[rows], None if H is None else H[rows])
            with self.timings("micro"):
                resp = r.model.evaluate(kin, r.committed.take(sel),
                                        Want(tangent=False, Q=False, extras=True))
            for key, v in (resp.extras or {}).items():
                v = np.asarray(v, dtype=float)
                if key not in out:
                    out[key] = np.full((len(points),) + v.shape[1:], np.nan)
                if out[key].shape[1:] == v.shape[1:]:
                    out[key][rows] = v
        return out

    def micro_geometry(self, k: int):
        """Region k's model as a :class:`~fe2_dolfinx.micro.protocol.MicroGeometry`, or None
        when it has no drawable micromesh."""
        model = self.regions[k].model
        return model if isinstance(model, MicroGeometry) else None

    def node_positions(self, k: int, idx) -> np.ndarray | None:
        """Deformed micromesh nodes (len(idx), N, 2) of region k's points ``idx`` (indices into
        the region's ``points``) at the current ``u`` from their committed states, by the
        model's :class:`~fe2_dolfinx.micro.protocol.MicroGeometry`; None for a model without
        one. Local."""
        geo = self.micro_geometry(k)
        if geo is None:
            return None
        r = self.regions[k]
        idx = np.asarray(idx, dtype=np.int64)
        F, H = self.kinematics_at(r.points[idx])
        return np.asarray(geo.node_positions(Kinematics(F, H), r.committed.take(idx)))

    def kinematics_at(self, points) -> tuple[np.ndarray, np.ndarray | None]:
        """F and H (or None; only where the models use H) at owned points ``points``. Local."""
        F, H = self.kinematics()
        points = np.asarray(points, dtype=np.int64)
        return F[points], (None if H is None else H[points])

    def invalidate(self) -> None:
        """Forget the memo (e.g. after the boundary values changed u outside SNES)."""
        self._memo = None

    def point_data(self, extras: bool) -> dict:
        """Point-major arrays over the owned points at the current ``u`` for output.

        Evaluates with ``want.extras`` from the memo's trial states when extras are asked (a
        network RVE converges in 0-1 iterations). Returns ``F``, ``P``, ``cauchy`` and, where the
        models provide them, ``Q`` and each extras key (NaN at points of models without it).
        Collective (:meth:`evaluate`, and raising together when extras are evaluated).
        """
        self.evaluate()
        m = self._memo
        n = self.rule.n_own
        out = {"F": m.F, "P": np.zeros((n, 2, 2))}
        responses = m.responses
        if extras:
            responses = []
            with together(self.comm, "micro model evaluation (output extras)"):
                for r, resp in zip(self.regions, m.responses):
                    kin = Kinematics(m.F[r.points], None if m.H is None else m.H[r.points])
                    with self.timings("micro"):
                        responses.append(r.model.evaluate(
                            kin, resp.state, Want(tangent=False, Q=self.use_Q, extras=True)))
        for r, resp in zip(self.regions, responses):
            out["P"][r.points] = resp.P
            if resp.Q is not None:
                out.setdefault("Q", np.zeros((n, 2)))[r.points] = resp.Q
            for k, val in (resp.extras or {}).items():
                val = np.asarray(val, dtype=float)
                if not (val.ndim == 1 or val.shape[1:] in ((2,), (2, 2))):
                    continue      # per-segment data (its length is the micromesh's): not a field
                if k not in out:
                    out[k] = np.full((n,) + val.shape[1:], np.nan)
                out[k][r.points] = val
        if "cauchy" not in out:
            out["cauchy"] = cauchy_stress(out["P"], m.F)
        return out


def _max_op():
    from mpi4py import MPI
    return MPI.MAX


def _min_op():
    from mpi4py import MPI
    return MPI.MIN

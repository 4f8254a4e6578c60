"""The macro-micro coupling: kinematics at owned Gauss points -> micro models -> quadrature fields.

Life cycle of the micro state (per region):

* ``committed``: the state at the last converged load step (what a rollback returns to).
* ``start``: the warm start handed to the next evaluation. ``"latest"`` (default): the trial
  state of the most recent evaluation in this step, merged point by point (points that failed
  keep their previous start); ``"committed"``: always the committed state. Both are
  deterministic and independent of the rank count (a point's sequence of starts depends only on
  the global sequence of macro iterates).
* the memo: the last evaluation (F, H, responses). Residual and Jacobian at the same iterate
  share it. By default (``eager_tangent``) every evaluation also computes the tangent, so the
  Jacobian call is a memo hit; otherwise a Jacobian call whose memo lacks the tangent
  re-evaluates from the memo's trial state with ``want.tangent=True`` (a network RVE then
  converges in 0-1 iterations and factorises again).

Only owned Gauss points are evaluated (never ghosts); ghost entries of the fields are filled by
``scatter_forward``. Failures are reported by the return value (local ``ok``), never raised, so
the PETSc callbacks can poison the residual with NaN on that rank.
"""
from __future__ import annotations

import logging
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import ufl

from .._platform import release_free_memory
from ..micro.protocol import Kinematics, MicroModel, MicroResponse, Want
from . import _compat
from .collective import together
from .forms import make_fields
from .quadrature import QuadratureRule

log = logging.getLogger(__name__)

__all__ = ["Region", "Timings", "MicroStats", "Coupler", "TIMING_KEYS"]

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
    point_evaluations: int = 0
    iterations: int = 0
    max_iterations: int = 0
    failures: int = 0
    unstable: int = 0               # committed points whose equilibrium is not stable (set at commit)

    def add(self, resp: MicroResponse) -> None:
        """Count one response's points, iterations and failures (sweeps counted separately)."""
        self.point_evaluations += resp.n
        it = np.asarray(resp.iterations)
        self.iterations += int(it.sum())
        self.max_iterations = max(self.max_iterations, int(it.max(initial=0)))
        self.failures += int(resp.n - np.count_nonzero(resp.converged))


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
    tangent: bool
    ok: bool


def _merge(start, resp: MicroResponse):
    """Point-wise warm-start update: converged points take the trial state, others keep theirs."""
    conv = np.asarray(resp.converged, dtype=bool)
    if conv.all():
        return resp.state
    if hasattr(start, "replaced") and hasattr(resp.state, "take"):
        idx = np.flatnonzero(conv)
        return start.replaced(idx, resp.state.take(idx))
    return start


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
        eager_tangent: ask for the tangent with every residual evaluation (default). A network
            RVE then gets its tangent from the Newton factorisation it already has (by
            refinement), while a separate Jacobian call at the same iterate would factorise
            every point again (about a third of the micro time before). Costs the tangents of
            the last residual of a step and of rejected line-search trials.

    Collective: construction (creates Functions and Expressions).
    """

    def __init__(self, u, rule: QuadratureRule, regions: list[Region], comm, *, use_Q: bool,
                 use_H: bool, warm_start: str = "latest", timings: Timings | None = None,
                 eager_tangent: bool = True):
        if warm_start not in ("latest", "committed"):
            raise ValueError(f"warm_start: expected 'latest' or 'committed', got {warm_start!r}")
        self.u, self.rule, self.comm = u, rule, comm
        self.regions = regions
        self.use_Q, self.use_H, self.warm_start = bool(use_Q), bool(use_H), warm_start
        self.timings = timings or Timings()
        self.eager_tangent = bool(eager_tangent)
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
    def evaluate(self, tangent: bool) -> bool:
        """Make the fields current for the present ``u``.

        Args:
            tangent: also fill the tangent fields.

        Returns:
            Local success: False if any owned point failed (the caller poisons the residual).

        Raises:
            An exception raised by a micro model on this rank (re-raised after the others have
            been told), :class:`~fe2_dolfinx.errors.RankError` where it was raised on another.

        Collective: whether the memo holds (every rank re-evaluates or none), whether a model
        raised (:func:`.collective.together`), the field ``scatter_forward`` calls.
        """
        with self.timings("other"):
            F, H = self.kinematics()
        tangent = tangent or self.eager_tangent
        m = self._memo
        same = (m is not None and np.array_equal(F, m.F)
                and (H is None or np.array_equal(H, m.H)))
        hit = same and (m.tangent or not tangent)
        if self.comm.allreduce(int(not hit)) == 0:     # all ranks or none skip the collectives
            return m.ok
        want = Want(tangent=tangent, Q=self.use_Q, extras=False)
        self.stats.evaluations += 1
        with together(self.comm, "micro model evaluation"):
            responses = self._evaluate_regions(F, H, m if same else None, want, tangent)
        with self.timings("other"):
            ok = all(bool(np.all(resp.converged)) for resp in responses)
            self._fill(responses, tangent)
        with self.timings("communication"):
            for f in self.fields.values():
                f.x.scatter_forward()
        self._memo = _Memo(F, H, responses, tangent, ok)
        with self.timings("other"):
            release_free_memory()          # see fe2_dolfinx._platform: heap fragmentation
        return ok

    def _evaluate_regions(self, F, H, memo, want: Want, tangent: bool) -> list[MicroResponse]:
        """Every region's micro response at (F, H); from the memo's states where given (same
        iterate, tangent now wanted). Local."""
        m, same = memo, memo is not None
        responses = []
        for r in self.regions:
            kin = Kinematics(F[r.points], None if H is None else H[r.points])
            if same:   # upgrade the memo: same iterate, tangent now wanted
                start = m.responses[len(responses)].state
            else:
                start = r.start if self.warm_start == "latest" else r.committed
            t0 = time.perf_counter()
            with self.timings("micro"):
                resp = r.model.evaluate(kin, start, want)
            self.stats.add(resp)
            if log.isEnabledFor(logging.DEBUG):
                log.debug("micro %s: %d points, tangent %s, %d failed, iterations max %d "
                          "sum %d, %.3f s", r.name, kin.n, tangent,
                          kin.n - int(np.count_nonzero(resp.converged)),
                          int(np.max(resp.iterations, initial=0)), int(np.sum(resp.iterations)),
                          time.perf_counter() - t0)
            if self.warm_start == "latest":
                r.start = _merge(r.start, resp)
            responses.append(resp)
        return responses

    def _fill(self, responses: list, tangent: bool) -> None:
        n = self.rule.n_own
        buf = {}
        names = ["P"] + (["Q"] if self.use_Q else [])
        if tangent:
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

    # ------------------------------------------------------------------ life cycle
    def commit(self) -> None:
        """Make the memo's trial states the committed states (after SNES converged at ``u``)."""
        self.evaluate(tangent=False)       # memo hit when u is the last evaluated iterate
        unstable = 0
        for r, resp in zip(self.regions, self._memo.responses):
            r.committed = resp.state
            r.start = resp.state
            if resp.stable is not None:    # models that judge stability (energy-based)
                unstable += int(np.count_nonzero(resp.converged & ~np.asarray(resp.stable, bool)))
        self.stats.unstable = unstable

    def rollback(self) -> None:
        """Discard trial states and the memo; warm starts return to the committed states."""
        for r in self.regions:
            r.start = r.committed
        self._memo = None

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
        self.evaluate(tangent=False)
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
        if "cauchy" not in out:   # sigma = P F^T / J (2-D membrane Cauchy stress)
            J = np.linalg.det(m.F)
            out["cauchy"] = np.einsum("piJ,pkJ->pik", out["P"], m.F) / J[:, None, None]
        return out

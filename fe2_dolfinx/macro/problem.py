"""The macro problem: displacement space, grips (Dirichlet BCs), the SNES callbacks, reactions.

The SNES iterate always satisfies the Dirichlet conditions: the driver writes the grip values
into the initial guess of each load step, so Newton increments vanish on the grip dofs and the
residual needs no lifting (``b[bc] = x - g = 0``). That keeps the residual a function of the
stress (and Q) only, which is what a line-search trial point needs.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import ufl
from dolfinx import fem
from mpi4py import MPI

from . import _compat
from ._compat import PETSc, fpetsc
from .coupling import Coupler, MicroStats, Timings
from .forms import jacobian_form, residual_form

log = logging.getLogger(__name__)

__all__ = ["Grip", "GripProblem", "MacroProblem"]


@dataclass
class Grip:
    """A displacement-controlled boundary part.

    Attributes:
        name: grip name (used in outputs: ``<name>_Rx`` ...).
        facets: (k,) local facet indices (dim 1) of the grip.
        displacement: (ux, uy) at full load (length unit); ``None`` leaves a component free.
            ``(0.0, 0.0)`` is a clamp.
    """

    name: str
    facets: np.ndarray
    displacement: tuple


class GripProblem:
    """Base of the macro problems: grips, the SNES callbacks and reactions around a residual.

    Subclasses set ``R_ufl`` and ``K_ufl`` and implement :meth:`update` (make the material
    fields current at ``u``; return local success), and the life-cycle hooks.

    Args:
        V: displacement space (vector Lagrange on quads).
        u: displacement Function on V (the iterate lives here during callbacks).
        grips: the displacement-controlled boundary parts.
        comm: the mesh communicator.
        timings: per-rank stage timers.

    Collective: :meth:`_setup` (forms, Functions, BC dof location).
    """

    def _setup(self, V, u, grips, comm, timings):
        self.V, self.u, self.comm, self.timings = V, u, comm, timings
        msh = V.mesh
        fdim = msh.topology.dim - 1
        v = ufl.TestFunction(V)
        self.L = _compat.form(self.R_ufl)
        self.a = _compat.form(self.K_ufl)
        self.grips = grips
        self.bcs, self._bc_consts = [], []
        self._w, self._dofs = {}, {}
        for g in grips:
            facets = np.asarray(g.facets, dtype=np.int32)
            for c in range(2):
                dofs = fem.locate_dofs_topological(V.sub(c), fdim, facets)
                self._dofs[(g.name, c)] = dofs
                w = fem.Function(V)                      # collective: every rank, same order
                w.x.array[dofs] = 1.0
                self._w[(g.name, c)] = w
                val = g.displacement[c]
                if val is None:
                    continue
                const = fem.Constant(msh, PETSc.ScalarType(0.0))
                self.bcs.append(fem.dirichletbc(const, dofs, V.sub(c)))
                self._bc_consts.append((const, float(val)))
        # one compiled action form per grip component (same signature: one JIT module)
        self._R_forms = {key: _compat.form(ufl.replace(self.R_ufl, {v: w}))
                         for key, w in self._w.items()}
        self.b = fpetsc.create_vector(self.L)
        self.A = fpetsc.create_matrix(self.a)
        self.failed_evaluations = 0

    # hooks for subclasses ---------------------------------------------------------
    def update(self, tangent: bool) -> bool:
        raise NotImplementedError

    def invalidate(self) -> None:
        """Forget cached material evaluations (u changed outside SNES)."""

    @property
    def stats(self):
        """Micro work counters (none here: an empty record)."""
        return MicroStats()

    def reset_stats(self) -> None:
        """Reset the micro work counters."""

    def commit(self) -> None:
        """Commit the material state at the converged ``u``."""

    def rollback(self) -> None:
        """Discard trial material states."""

    def set_tolerance(self, tol: float) -> None:
        """The Newton tolerance on |R| of the attempt (approximations are kept within a share
        of it, ``docs/theory.md`` §11). Local."""

    @property
    def approximation_bound(self) -> float:
        """Bound B on |R_true − R| of the last residual from linearised material points (0:
        the residual is exact). Global."""
        return 0.0

    def exact_residual(self, snes, x, b) -> int:
        """Recompute the residual at ``x`` into ``b`` with every linearised material point
        solved (none here: the residual is exact). Returns the number of points solved.
        Collective."""
        return 0

    # ------------------------------------------------------------------ load
    def set_bc_values(self, lam: float) -> None:
        """Set the grip values to ``lam`` times their full-load displacement (u untouched)."""
        for const, full in self._bc_consts:
            const.value = lam * full

    def set_load(self, lam: float) -> None:
        """Set the grip values to ``lam`` times their full-load displacement and write them into
        ``u`` (so the iterate satisfies the BCs). Collective (ghost update)."""
        self.set_bc_values(lam)
        fpetsc.set_bc(_compat.petsc_vec(self.u), self.bcs)
        self.u.x.scatter_forward()
        self.invalidate()

    # ------------------------------------------------------------------ SNES callbacks
    def _pull(self, x) -> None:
        with self.timings("communication"):
            x.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
            x.copy(_compat.petsc_vec(self.u))
            self.u.x.scatter_forward()

    def residual(self, snes, x, b) -> None:
        """Residual at ``x`` (stress only; NaN on every rank if a micro point failed on any).
        Collective.

        The failure verdict is agreed by all ranks: a NaN set on the failing rank only made the
        ranks take different paths through SNES (``VecSet`` caches the norms of a constant
        vector, NaN included, so that rank's ``VecNorm`` skipped the reduction the other rank
        waited in; seen with gdb as a 2-rank run hung for an hour, rank 0 in ``VecNorm``'s
        allreduce, rank 1 in the next one of ``SNESSolve_NEWTONLS``)."""
        self._pull(x)
        ok = bool(self.comm.allreduce(int(self.update(tangent=False)), op=MPI.MIN))
        with self.timings("assembly"):
            with b.localForm() as bl:
                bl.set(0.0)
            fpetsc.assemble_vector(b, self.L)
        with self.timings("communication"):
            b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        with self.timings("assembly"):
            _compat.set_bc(b, self.bcs, x, -1.0)       # b = x - g = 0 on grip dofs
        if not ok:
            self.failed_evaluations += 1
            b.set(np.nan)
            self._log_failures()

    #: failed points named in the log per failed evaluation (all are counted)
    LOG_FAILED_POINTS = 4
    #: replay files written per rank and failed evaluation (see ``replay_dir``), and per run
    REPLAYS_PER_EVALUATION = 2
    REPLAYS_PER_RUN = 40
    #: folder for the failed points' replay files (``fe2 rve --replay FILE``); None: none
    replay_dir = None
    _replays_written = 0

    def _log_failures(self) -> None:
        """Name the failed micro points (region, Gauss point, F) on rank 0. Collective: every
        rank is here together (the verdict is agreed)."""
        pts = [p for part in self.comm.allgather(self.coupler.failed_points()) for p in part]
        if self.comm.rank == 0 and pts:
            pts.sort(key=lambda p: (p[1][1], p[1][0]))          # rank-independent order
            shown = "; ".join(f"{name} at X=({X[0]:.4g}, {X[1]:.4g}) F=[[{F[0][0]:.4f}, "
                              f"{F[0][1]:.4f}], [{F[1][0]:.4f}, {F[1][1]:.4f}]]"
                              for name, X, F in pts[:self.LOG_FAILED_POINTS])
            more = len(pts) - self.LOG_FAILED_POINTS
            log.info("  micro failures at %d points: %s%s", len(pts), shown,
                     f"; and {more} more" if more > 0 else "")
        if self.replay_dir is not None and self._replays_written < self.REPLAYS_PER_RUN:
            self._replays_written += 1            # the same count on every rank
            tag = f"fail{self.failed_evaluations:03d}"
            try:
                paths = self.coupler.save_failure_replays(
                    self.replay_dir, self.REPLAYS_PER_EVALUATION,
                    dict(tag=tag, failed_evaluation=self.failed_evaluations))
            except OSError as exc:                 # a full disk must not stop the run
                log.warning("could not write micro replay files to %s: %s", self.replay_dir, exc)
                paths = []
            n = self.comm.allreduce(len(paths))
            if self.comm.rank == 0 and n:
                log.info("  %d replay file(s) of failed points in %s (fe2 rve --replay FILE)",
                         n, self.replay_dir)

    def jacobian(self, snes, x, A, P) -> None:
        """Jacobian at ``x`` from the tangent fields (BC rows/cols identity). Collective."""
        self._pull(x)
        ok = self.update(tangent=True)
        if not ok:
            log.debug("tangent evaluation reported failed micro points")
        with self.timings("assembly"):
            A.zeroEntries()
            fpetsc.assemble_matrix(A, self.a, bcs=self.bcs)
            A.assemble()

    # ------------------------------------------------------------------ reactions
    def reactions(self) -> dict:
        """Grip reactions (force the grip exerts on the body) from the residual action.

        ``R_g,c = R(u; w)`` with ``w`` the indicator of grip g's component-c dofs; exact and
        consistent with the discrete balance (notes §5). Needs the fields current at ``u``.
        A node shared by two grips counts in both. Collective.

        Returns:
            dict grip name -> np.array([Rx, Ry]) (force unit).
        """
        self.update(tangent=False)
        out = {}
        with self.timings("assembly"):
            for (name, c), form in self._R_forms.items():
                out.setdefault(name, np.zeros(2))[c] = fem.assemble_scalar(form)
        with self.timings("communication"):
            keys = sorted(out)
            vals = np.array([out[k] for k in keys]).reshape(-1)
            tot = self.comm.allreduce(vals)
        return {k: tot[2 * i: 2 * i + 2].copy() for i, k in enumerate(keys)}

    def grip_displacements(self) -> dict:
        """Prescribed grip displacement now: name -> [ux, uy] (NaN for free components)."""
        out, it = {}, iter(self._bc_consts)
        for g in self.grips:
            d = np.full(2, np.nan)
            for c in range(2):
                if g.displacement[c] is not None:
                    const, _ = next(it)
                    d[c] = float(const.value)
            out[g.name] = d
        return out


class MacroProblem(GripProblem):
    """The FE² macro problem: fields from the micro models through a :class:`Coupler`.

    Args:
        V: displacement space (vector Lagrange on quads).
        u: displacement Function on V.
        coupler: the micro coupling (owns the quadrature fields).
        grips: the displacement-controlled boundary parts.
        q_tangent: include Q's tangent in the Jacobian (False: an experimental switch, used by
            the convergence comparison of ``tests/macro/test_network_fe2.py`` only).

    Collective: construction.
    """

    def __init__(self, V, u, coupler: Coupler, grips: list[Grip], q_tangent: bool = True):
        self.coupler = coupler
        v, du = ufl.TestFunction(V), ufl.TrialFunction(V)
        self.R_ufl = residual_form(u, v, coupler.fields, coupler.rule)
        self.K_ufl = jacobian_form(du, v, coupler.fields, coupler.rule, q_tangent)
        self._setup(V, u, grips, coupler.comm, coupler.timings)

    _exact = False

    def update(self, tangent: bool) -> bool:
        return self.coupler.evaluate(exact=self._exact)     # tangents always (coupling.py)

    def invalidate(self) -> None:
        self.coupler.invalidate()

    @property
    def stats(self):
        """Micro work counters of this rank since :meth:`reset_stats`."""
        return self.coupler.stats

    def reset_stats(self) -> None:
        self.coupler.stats = MicroStats()

    def commit(self) -> None:
        self.coupler.commit()

    def rollback(self) -> None:
        self.coupler.rollback()

    def set_tolerance(self, tol: float) -> None:
        self.coupler.set_tolerance(tol)

    @property
    def approximation_bound(self) -> float:
        return self.coupler.bound

    def exact_residual(self, snes, x, b) -> int:
        """The residual at ``x`` with the points the last evaluation linearised solved again
        (:meth:`Coupler.evaluate` with ``exact=True``), written into ``b``. Returns the number
        of points solved (all ranks). Collective."""
        before = self.coupler.stats.point_evaluations
        self._exact = True
        try:
            self.residual(snes, x, b)
        finally:
            self._exact = False
        n = self.coupler.stats.point_evaluations - before
        self.coupler.stats.verified += n
        return self.comm.allreduce(n)

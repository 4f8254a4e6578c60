"""SNES wired by hand (notes §4) and load stepping with cut-back, growth and rollback.

The load parameter ``lam`` runs from 0 to 1 and scales every grip displacement. A step that
fails (SNES not converged, or a micro failure that the line search could not back out of) is
rolled back (macro displacement and micro warm starts) and retried with a smaller increment;
after ``max_cutbacks`` consecutive cut-backs, or below ``min_step``, the driver calls the
failure hooks (which write the last converged state) and raises
:class:`~fe2_dolfinx.errors.LoadStepError`.
"""
from __future__ import annotations

import logging
import re
import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass

import numpy as np

from ..config import STALL_REASON, LoadPath, SNESOptions, StallRule
from ..errors import LoadStepError
from . import _compat
from ._compat import PETSc
from .problem import MacroProblem

log = logging.getLogger(__name__)

__all__ = ["LoadPath", "StallRule", "StepRecord", "MacroSolver", "DEFAULT_SNES_OPTIONS",
           "SNES_REASONS", "STALL_REASON"]

SNES_REASONS = {v: k for k, v in vars(PETSc.SNES.ConvergedReason).items()
                if not k.startswith("_")}

#: the PETSc defaults under the solver's prefix (:class:`~fe2_dolfinx.config.SNESOptions`)
DEFAULT_SNES_OPTIONS = SNESOptions().as_dict()


@dataclass
class StepRecord:
    """What happened in one accepted load step (rank-0 view; timings per rank).

    Attributes:
        step: 1-based index of the accepted step.
        load: lam after the step.
        dlam: the increment that converged.
        snes_iterations: Newton iterations of the converged attempt.
        reason: SNES converged reason name.
        residual_history: |R| after each Newton iteration (first: the predictor).
        cutbacks: failed attempts before this one.
        micro_evaluations, micro_point_evaluations, micro_iterations: sums over all ranks and
            all attempts of the step.
        micro_max_iterations: max over points.
        micro_failures: failed point evaluations (all ranks, all attempts).
        micro_unstable: committed points whose equilibrium the model reports unstable (a
            negative eigenvalue of the network stiffness; energy-based models only).
        reactions: grip name -> [Rx, Ry] (force unit).
        grip_displacement: grip name -> [ux, uy] (NaN for free components).
        timings: stage -> list of per-rank seconds spent in this step.
        wall: seconds of wall time of the step (rank 0).
        micro_unstable: see above.
        micro_points_reused: owned points given their own last solve, linearised (all ranks,
            all attempts; ``docs/theory.md`` §11).
        micro_points_shared: points given another point's solve (same kinematics and start).
        micro_points_moved: points solved on a rank other than their owner (balancing).
        micro_points_verified: linearised points solved again at a converged iterate because
            ``|R| + B`` did not pass the tolerance.
        reuse_max_error: the largest estimated relative stress error |ΔP|/|P| of a linearised
            point in the step.
        reuse_bound: the residual bound B of the accepted iterate (force unit; 0: exact).
        micro_seconds_max, micro_seconds_mean: seconds inside the micro models per rank in the
            step, max and mean over ranks (the balance of the micro work).
    """

    step: int
    load: float
    dlam: float
    snes_iterations: int
    reason: str
    residual_history: list
    cutbacks: int
    micro_evaluations: int
    micro_point_evaluations: int
    micro_iterations: int
    micro_max_iterations: int
    micro_failures: int
    reactions: dict
    grip_displacement: dict
    timings: dict
    wall: float
    micro_unstable: int = 0
    micro_points_reused: int = 0
    micro_points_shared: int = 0
    micro_points_moved: int = 0
    micro_points_verified: int = 0
    reuse_max_error: float = 0.0
    reuse_bound: float = 0.0
    micro_seconds_max: float = 0.0
    micro_seconds_mean: float = 0.0

    def to_dict(self) -> dict:
        d = asdict(self)
        d["reactions"] = {k: np.asarray(v).tolist() for k, v in self.reactions.items()}
        d["grip_displacement"] = {k: [None if np.isnan(x) else float(x) for x in v]
                                  for k, v in self.grip_displacement.items()}
        return d


class MacroSolver:
    """Newton (PETSc SNES) with load stepping for a :class:`MacroProblem`.

    Args:
        problem: the macro problem.
        path: load stepping parameters.
        options: PETSc options (without prefix) merged over :data:`DEFAULT_SNES_OPTIONS`. They
            are put into PETSc's options database under ``prefix`` only while this solver reads
            them (set-up and each solve, where the factorisation reads its own) and removed
            after, so no other PETSc object sees them.
        prefix: PETSc options prefix (mandatory, distinct per solver object).
        stall: the convergence test's stall rule (:class:`~fe2_dolfinx.config.StallRule`).

    Hooks: ``on_step`` callables ``f(solver, record)`` run after each accepted step;
    ``on_failure`` callables ``f(solver, message)`` run before :class:`LoadStepError` is raised
    (the problem then holds the last converged state). Collective.
    """

    def __init__(self, problem: MacroProblem, path: LoadPath = LoadPath(),
                 options: dict | None = None, prefix: str = "fe2_",
                 stall: StallRule = StallRule()):
        if not (isinstance(prefix, str) and re.fullmatch(r"[A-Za-z][A-Za-z0-9_]*_", prefix)):
            # an empty prefix would put the options into PETSc's global database (every solver)
            raise ValueError(f"MacroSolver.prefix: expected a non-empty options prefix of "
                             f"letters, digits and _ ending with '_', got {prefix!r}")
        ours = sorted(k for k in (options or {}) if k.startswith("stall_"))
        if ours:
            raise ValueError(f"MacroSolver.options: {ours} are not PETSc options; give the "
                             f"stall rule as stall=StallRule(rtol=..., its=...)")
        self.problem, self.path, self.prefix = problem, path, prefix
        comm = problem.comm
        self.comm = comm
        self.options = dict(DEFAULT_SNES_OPTIONS)
        self.options.update(options or {})
        self.stall = stall
        snes = PETSc.SNES().create(comm)
        snes.setOptionsPrefix(prefix)
        snes.setFunction(problem.residual, problem.b)
        snes.setJacobian(problem.jacobian, problem.A)
        with self._petsc_options():
            snes.setFromOptions()
        snes.setConvergenceTest(self._converged)
        self._stalled = False
        self._hist: list = []
        self._trial_lam, self._t_attempt = 0.0, 0.0
        snes.setMonitor(self._monitor)
        self.snes = snes
        self.x = _compat.petsc_vec(problem.u).copy()          # NOT u.vector itself (notes §4)
        self.lam = 0.0
        self.records: list[StepRecord] = []
        self.on_step: list = []
        self.on_failure: list = []
        self.total_cutbacks = 0
        # predictor history and next increment, kept across solve() calls and checkpoints
        self._u_older: np.ndarray | None = None
        self._lam_older = 0.0
        self._oldest: tuple = (None, 0.0)       # (u, lam) at the load before lam_older
        self._dlam: float | None = None
        self._step_offset = 0

    @contextmanager
    def _petsc_options(self):
        """This solver's options in PETSc's database under its prefix, removed on leaving."""
        opts = PETSc.Options()
        for k, v in self.options.items():
            opts[self.prefix + k] = v
        try:
            yield
        finally:
            for k in self.options:
                opts.delValue(self.prefix + k)

    def history(self) -> dict:
        """The load path's memory after the last accepted step: ``u_older`` (the local
        displacement array at the load before, or None), ``lam_older``, ``u_oldest`` and
        ``lam_oldest`` (the load before that: the quadratic predictor's third state) and
        ``dlam`` (the next increment). Used by :mod:`~fe2_dolfinx.macro.checkpoint`."""
        return {"u_older": self._u_older, "lam_older": self._lam_older,
                "u_oldest": self._oldest[0], "lam_oldest": self._oldest[1], "dlam": self._dlam}

    def restore(self, lam: float, u_older, lam_older: float, dlam, total_cutbacks: int = 0,
                n_steps: int = 0, u_oldest=None, lam_oldest: float = 0.0) -> None:
        """Continue a load path from a checkpoint (the problem's ``u`` and micro states are
        restored by the caller): load, predictor history, next increment, and the number of
        steps already taken (records continue their numbering). Without ``u_oldest`` (a
        checkpoint written before it was kept) the quadratic predictor takes one secant step."""
        self.lam = float(lam)
        self._u_older = None if u_older is None else np.array(u_older, dtype=float)
        self._lam_older = float(lam_older)
        self._oldest = (None if u_oldest is None else np.array(u_oldest, dtype=float),
                        float(lam_oldest))
        self._dlam = None if dlam is None else float(dlam)
        self.total_cutbacks = int(total_cutbacks)
        self._step_offset = int(n_steps)
        self.problem.set_load(self.lam)

    # ------------------------------------------------------------------ one attempt
    def _attempt(self, lam: float, u_old: np.ndarray, u_older: np.ndarray | None,
                 lam_old: float, lam_older: float) -> tuple[int, int]:
        prob = self.problem
        u = prob.u
        pred = self.path.predictor
        # until |R0| is known the tolerance is at least atol (approximations stay below it)
        prob.set_tolerance(self.snes.getTolerances()[1])
        u_oldest, lam_oldest = self._oldest
        if (pred == "quadratic" and u_older is not None and u_oldest is not None
                and u_oldest.shape == u_old.shape and lam_old > lam_older > lam_oldest):
            imap = u.function_space.dofmap.index_map
            m = imap.size_local * u.function_space.dofmap.index_map_bs

            def sq_norms(a, b):            # owned entries: the same on any rank count
                with prob.timings("communication"):
                    return self.comm.allreduce(np.array([np.dot(a[:m], a[:m]),
                                                         np.dot(b[:m], b[:m])]))
            u.x.array[:] = quadratic_guess(lam, (lam_old, lam_older, lam_oldest),
                                           (u_old, u_older, u_oldest), sq_norms)
        elif pred in ("extrapolate", "quadratic") and u_older is not None and lam_old > lam_older:
            s = (lam - lam_old) / (lam_old - lam_older)
            u.x.array[:] = u_old + s * (u_old - u_older)
        elif pred in ("tangent", "extrapolate", "quadratic"):
            self._tangent_predictor(lam, u_old)
        else:
            u.x.array[:] = u_old
        prob.set_load(lam)
        _compat.petsc_vec(u).copy(self.x)
        self._hist.clear()
        self._trial_lam, self._t_attempt = lam, time.perf_counter()
        tm = prob.timings
        snap, t0 = tm.snapshot(), time.perf_counter()
        try:
            with self._petsc_options():      # the factorisation reads its options here
                self.snes.solve(None, self.x)
            reason = self.snes.getConvergedReason()
        except PETSc.Error as exc:          # e.g. a factorisation failure (collective in PETSc)
            log.debug("SNES raised %s", exc)
            reason = -999
        if self.comm.allreduce(int(reason == -999), op=_max_op()):    # raised on some rank
            reason = -999
        if reason == -999 or reason == PETSc.SNES.ConvergedReason.DIVERGED_LINEAR_SOLVE:
            self._after_linear_failure(-999 if reason == -999 else self.snes.getKSP()
                                       .getConvergedReason())
        # the linear solves (and SNES's own vector work) = time in SNES outside the callbacks
        inside = sum(tm.since(snap).values())
        tm.t["solve"] += max(time.perf_counter() - t0 - inside, 0.0)
        return reason, self.snes.getIterationNumber()

    def _converged(self, snes, it: int, norms) -> int:
        """SNES convergence test: PETSc's default (atol, rtol against |R₀|, stol, NaN) plus the
        stall rule (see the class), applied to ``|R| + B`` where B bounds the error of the
        linearised micro points (``docs/theory.md`` §11; 0 without reuse). When ``|R|`` passes
        but ``|R| + B`` does not, those points are solved again at this iterate and the test is
        applied to the exact residual (written into SNES's residual vector, so a further Newton
        step uses it). Called by SNES on every rank with the same norms. Collective."""
        xnorm, ynorm, fnorm = norms
        rtol, atol, stol, _ = snes.getTolerances()
        if it == 0:
            self._f0, self._stalled = fnorm, False
            self.problem.set_tolerance(max(atol, rtol * fnorm))
        if not np.isfinite(fnorm):
            return PETSc.SNES.ConvergedReason.DIVERGED_FNORM_NAN
        B = self.problem.approximation_bound
        reason, stalled = self._verdict(it, fnorm + B, xnorm, ynorm, rtol, atol, stol)
        if B > 0 and reason == PETSc.SNES.ConvergedReason.ITERATING and \
                self._verdict(it, fnorm, xnorm, ynorm, rtol, atol, stol)[0] != reason:
            n = self.problem.exact_residual(snes, self.x, self.problem.b)
            exact = self.problem.b.norm()
            if self.comm.rank == 0:
                log.info("  lam %.6g  Newton %d  |R| %.3e + bound %.3e: %d linearised points "
                         "solved again, |R| %.3e", self._trial_lam, it, fnorm, B, n, exact)
            if self._hist:
                self._hist[-1] = float(exact)
            if not np.isfinite(exact):
                return PETSc.SNES.ConvergedReason.DIVERGED_FNORM_NAN
            B = self.problem.approximation_bound
            reason, stalled = self._verdict(it, exact + B, xnorm, ynorm, rtol, atol, stol)
        self._stalled = stalled
        return reason

    def _verdict(self, it, fnorm, xnorm, ynorm, rtol, atol, stol):
        """(reason, stalled) of the convergence test for the norm ``fnorm``."""
        R = PETSc.SNES.ConvergedReason
        if fnorm < atol:
            return R.CONVERGED_FNORM_ABS, False
        if it == 0:
            return R.ITERATING, False
        if fnorm <= rtol * self._f0:
            return R.CONVERGED_FNORM_RELATIVE, False
        if stol > 0 and ynorm < stol * xnorm:
            return R.CONVERGED_SNORM_RELATIVE, False
        if it >= self.stall.its and fnorm <= self.stall.rtol * self._f0:
            return R.CONVERGED_ITS, True
        return R.ITERATING, False

    def _monitor(self, snes, it: int, fnorm: float) -> None:
        """SNES monitor: keep |R| and show the iteration's progress (rank 0 logs). Collective
        (SNES calls it on every rank): one ``allreduce`` of the micro counters of the step so
        far, so a long Newton iteration is visible as it ends."""
        self._hist.append(float(fnorm))
        st = self.problem.stats
        with self.problem.timings("communication"):
            tot = self.comm.allreduce(np.array([st.iterations, st.failures], dtype=np.int64))
        if self.comm.rank == 0:
            log.info("  lam %.6g  Newton %d  |R| %.3e  micro its %d  fails %d  (%.1f s)",
                     self._trial_lam, it, fnorm, int(tot[0]), int(tot[1]),
                     time.perf_counter() - self._t_attempt)

    def _after_linear_failure(self, ksp_reason: int) -> None:
        """Make the linear solver usable again after a failed solve. Collective.

        PETSc 3.18 with MUMPS: after a numeric factorisation fails (a singular tangent: KSP
        reason DIVERGED_PC_FAILED), the next numeric factorisation of a matrix with the same
        pattern is skipped and the solve raises "INFOG(1) = -3" (seen in the tangent predictor
        after a cut-back). A reset makes the next factorisation start with a new analysis. A
        solve that raised leaves the KSP's pre-solve counter set (after two: "Cannot embed
        PCPreSolve() more than twice"), so a KSP that raised is replaced by a new one with the
        same options. ``ksp_reason`` >= 0: nothing to do; -999: the solve raised.
        """
        if ksp_reason >= 0:
            return
        if ksp_reason != -999:
            self.snes.getKSP().reset()
            return
        ksp = PETSc.KSP().create(self.comm)
        ksp.setOptionsPrefix(self.prefix)
        with self._petsc_options():
            ksp.setFromOptions()
        self.snes.setKSP(ksp)
        ksp.destroy()                       # the SNES holds its own reference
        if self.comm.rank == 0:
            log.debug("linear solver replaced after a PETSc error")

    def _tangent_predictor(self, lam: float, u_old: np.ndarray) -> None:
        """u = u_old + du with K(u_old) du = lifting of the grip increment. Collective.

        K is the consistent tangent at the converged state (one tangent sweep of the micro
        models from their committed states); the residual there is zero to solver tolerance,
        so du_f = -K_ff^-1 K_fb dg and du_b = dg.
        """
        prob, u, tm = self.problem, self.problem.u, self.problem.timings
        u.x.array[:] = u_old
        u.x.scatter_forward()
        x_old = _compat.petsc_vec(u).copy()
        prob.jacobian(self.snes, x_old, prob.A, prob.A)          # tangent at the converged state
        prob.set_bc_values(lam)
        b = x_old.duplicate()
        du = x_old.duplicate()
        with tm("assembly"):
            with b.localForm() as bl:
                bl.set(0.0)
            _compat.apply_lifting(b, [prob.a], [prob.bcs], [x_old], 1.0)   # b_f = -K_fb dg
        with tm("communication"):
            b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        _compat.set_bc(b, prob.bcs, x_old, 1.0)                             # b_b = dg
        ksp = self.snes.getKSP()
        reason = 0
        with tm("solve"):
            ksp.setOperators(prob.A)
            try:
                with self._petsc_options():
                    ksp.solve(b, du)
                reason = ksp.getConvergedReason()
            except PETSc.Error as exc:
                log.debug("tangent predictor: KSP raised %s", exc)
                reason = -999
        with tm("communication"):
            reason = int(self.comm.allreduce(int(reason), op=_min_op()))   # one verdict
        self._after_linear_failure(reason)
        ok = reason > 0 and np.isfinite(du.norm())
        if ok:
            x_old.axpy(1.0, du)
            x_old.copy(_compat.petsc_vec(u))
        u.x.scatter_forward()
        if not ok:                      # singular tangent (e.g. a slack network): plain guess
            u.x.array[:] = u_old
            u.x.scatter_forward()
            if self.comm.rank == 0:
                log.info("  tangent predictor failed (KSP reason %s); using the previous state",
                         "PETSc error" if reason == -999 else reason)
        for v in (b, du, x_old):
            v.destroy()

    # ------------------------------------------------------------------ load path
    def solve(self, target: float = 1.0) -> list[StepRecord]:
        """Drive lam from its current value to ``target``. Collective.

        Returns:
            The records of the accepted steps of this call.

        Raises:
            LoadStepError: the cut-back budget is spent (after the failure hooks ran).
        """
        prob, path = self.problem, self.path
        u = prob.u
        tm = prob.timings
        u_old = u.x.array.copy()
        if self._u_older is not None and self._u_older.shape == u_old.shape:
            u_older, lam_older = self._u_older, self._lam_older
        else:
            u_older, lam_older = None, self.lam
        dlam = self._dlam if self._dlam else min(path.initial_step, path.max_step)
        new = []
        cut = 0
        t_step, snap = time.perf_counter(), tm.snapshot()
        prob.reset_stats()
        # tolerance on reaching the target: far below any step (min_step >= 1e-12 in practice)
        while self.lam < target - 1e-12:
            # the next stop (or the target): a step ends on it, never past it
            end = min([x for x in path.stops if self.lam + 1e-12 < x < target], default=target)
            trial = min(self.lam + dlam, end)
            if end - trial < 0.2 * dlam and end - self.lam <= path.max_step:
                trial = end             # no sliver of a step before a stop or the target
            reason, its = self._attempt(trial, u_old, u_older, self.lam, lam_older)
            if reason > 0:
                with tm("communication"):
                    self.x.copy(_compat.petsc_vec(u))
                    u.x.scatter_forward()
                prob.commit()
                reactions = prob.reactions()
                rec = self._record(trial, trial - self.lam, its, reason, cut, reactions,
                                   time.perf_counter() - t_step, tm.since(snap))
                self._oldest = (u_older, lam_older)
                u_older, lam_older = u_old, self.lam
                u_old = u.x.array.copy()
                self.lam = trial
                if its <= path.grow_below and not (cut and path.hold_after_cutback):
                    dlam = min(dlam * path.growth, path.max_step)
                self._u_older, self._lam_older, self._dlam = u_older, lam_older, dlam
                self.records.append(rec)
                new.append(rec)
                self._log(rec)
                for hook in self.on_step:
                    hook(self, rec)
                cut = 0
                t_step, snap = time.perf_counter(), tm.snapshot()
                prob.reset_stats()
            else:
                cut += 1
                self.total_cutbacks += 1
                u.x.array[:] = u_old
                u.x.scatter_forward()
                prob.rollback()
                if self.comm.rank == 0:
                    log.info("  lam %.6g: SNES %s after %d iterations; cutting the step %.3g -> %.3g",
                             trial, SNES_REASONS.get(reason, reason), its, dlam,
                             dlam * path.cutback)
                dlam *= path.cutback
                if cut > path.max_cutbacks or dlam < path.min_step:
                    msg = (f"load step from lam={self.lam:.6g} failed after {cut} cut-backs "
                           f"(last increment {dlam / path.cutback:.3g}, min_step "
                           f"{path.min_step:.3g}, max_cutbacks {path.max_cutbacks}); last "
                           f"SNES reason {SNES_REASONS.get(reason, reason)}")
                    prob.set_load(self.lam)          # back to the last converged state
                    u.x.array[:] = u_old
                    u.x.scatter_forward()
                    prob.rollback()
                    for hook in self.on_failure:
                        hook(self, msg)
                    raise LoadStepError(msg)
        return new

    # ------------------------------------------------------------------ records
    def _record(self, lam, dlam, its, reason, cut, reactions, wall, timings) -> StepRecord:
        st = self.problem.stats
        loc = np.array([st.evaluations, st.point_evaluations, st.iterations, st.failures,
                        st.unstable, st.reused, st.shared, st.moved, st.verified],
                       dtype=np.int64)
        with self.problem.timings("communication"):
            tot = self.comm.allreduce(loc)
            mx = self.comm.allreduce(st.max_iterations, op=_max_op())
            per_rank = self.comm.allgather(timings)
            busy = np.array(self.comm.allgather(float(st.busy)))
        return StepRecord(
            step=self._step_offset + len(self.records) + 1, load=float(lam), dlam=float(dlam),
            snes_iterations=int(its),
            reason=STALL_REASON if self._stalled else str(SNES_REASONS.get(reason, reason)),
            residual_history=list(self._hist), cutbacks=int(cut),
            # sweeps are counted on every rank alike: the sum over ranks / size is the count
            micro_evaluations=int(tot[0]) // self.comm.size,
            micro_point_evaluations=int(tot[1]),
            micro_iterations=int(tot[2]), micro_max_iterations=int(mx),
            micro_failures=int(tot[3]), reactions=reactions,
            grip_displacement=self.problem.grip_displacements(),
            timings={k: [t[k] for t in per_rank] for k in timings}, wall=float(wall),
            micro_unstable=int(tot[4]), micro_points_reused=int(tot[5]),
            micro_points_shared=int(tot[6]), micro_points_moved=int(tot[7]),
            micro_points_verified=int(tot[8]), reuse_max_error=float(st.max_error),
            reuse_bound=float(st.bound), micro_seconds_max=float(busy.max()),
            micro_seconds_mean=float(busy.mean()))

    def _log(self, rec: StepRecord) -> None:
        if self.comm.rank != 0:
            return
        res = rec.residual_history[-1] if rec.residual_history else float("nan")
        forces = ", ".join(f"{k}=({v[0]:.6g}, {v[1]:.6g})" for k, v in rec.reactions.items())
        log.info("step %d  lam %.6g  SNES its %d  |R| %.3e  micro its %d (max %d) fails %d  "
                 "unstable %d  cut-backs %d  %s", rec.step, rec.load, rec.snes_iterations, res,
                 rec.micro_iterations, rec.micro_max_iterations, rec.micro_failures,
                 rec.micro_unstable, rec.cutbacks, forces)
        log.info("  points solved %d, reused %d (largest est. error %.1e, bound %.1e), shared "
                 "%d, moved %d, re-solved %d; micro s per rank max %.2f mean %.2f",
                 rec.micro_point_evaluations, rec.micro_points_reused, rec.reuse_max_error,
                 rec.reuse_bound, rec.micro_points_shared, rec.micro_points_moved,
                 rec.micro_points_verified, rec.micro_seconds_max, rec.micro_seconds_mean)
        if rec.micro_unstable:
            log.warning("step %d: %d committed micro equilibria are UNSTABLE (a negative "
                        "stiffness eigenvalue): this state is not unique, and the answer may "
                        "depend on the path, the solver and the rank count", rec.step,
                        rec.micro_unstable)
        if rec.reason == STALL_REASON:
            log.info("  step %d accepted by the stall rule: |R| %.3e <= %.3g |R0| (%.3e) after "
                     "%d iterations, the residual no longer falling (micro points switching "
                     "between equilibria)", rec.step, res, self.stall.rtol,
                     rec.residual_history[0] if rec.residual_history else float("nan"),
                     rec.snes_iterations)


def quadratic_guess(lam: float, lams: tuple, us: tuple, sq_norms) -> np.ndarray:
    """The quadratic predictor: Lagrange extrapolation to ``lam`` through three converged states.

    Args:
        lam: the load to predict at.
        lams: ``(lam_0, lam_1, lam_2)``, the last three converged loads, decreasing.
        us: the displacement arrays at those loads (any equal shape).
        sq_norms: ``sq_norms(a, b) -> (|a|^2, |b|^2)``, global squared norms (collective in
            parallel: the solver sums owned entries over ranks).

    Returns:
        ``u_0 + t d_1 + q`` with ``t = lam - lam_0``, ``d_1`` the secant slope through the
        last two states and ``q = t (t + h_1) f[lam_0, lam_1, lam_2]`` the quadratic part
        (Newton's form; ``h_1 = lam_0 - lam_1``). ``q`` is scaled down to ``|t d_1|`` where it
        is larger, so that a path that turns sharply (a bifurcation, a step far longer than the
        two before it) never moves the guess more than twice the secant's move. Exact for a
        path quadratic in lam (up to that limit).
    """
    (l0, l1, l2), (u0, u1, u2) = lams, us
    h1, h2, t = l0 - l1, l1 - l2, lam - l0
    d1 = (u0 - u1) / h1
    c = (d1 - (u1 - u2) / h2) / (h1 + h2)          # second divided difference
    lin, quad = t * d1, t * (t + h1) * c
    nl2, nq2 = sq_norms(lin, quad)
    if nq2 > nl2:
        quad = quad * np.sqrt(nl2 / nq2)
    return u0 + lin + quad


def _max_op():
    from mpi4py import MPI
    return MPI.MAX


def _min_op():
    from mpi4py import MPI
    return MPI.MIN

"""Load stepping: cut-back and rollback after micro failures; LoadStepError when the budget is spent.

The micro failures are manufactured by wrapping the analytic model: a point "fails" when its F
is too far from its warm-start state (like a micro Newton that cannot converge from a far
start), or beyond a stretch limit (a hard failure no step size cures).
"""
from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("dolfinx")

from dolfinx import fem  # noqa: E402
from mpi4py import MPI  # noqa: E402

from fe2_dolfinx.errors import LoadStepError  # noqa: E402
from fe2_dolfinx.macro.io import RunWriter  # noqa: E402
from fe2_dolfinx.macro.reference import NeoHookeanUFLProblem  # noqa: E402
from fe2_dolfinx.macro.solver import LoadPath, MacroSolver  # noqa: E402
from fe2_dolfinx.micro.analytic import NeoHookean  # noqa: E402
from fe2_dolfinx.micro.protocol import ArrayState  # noqa: E402
from macro_helpers import NO_STALL, TIGHT, setup_strip  # noqa: E402

pytestmark = pytest.mark.mpi


class Picky:
    """NeoHookean whose points fail if F moved more than ``jump`` from the state, or F_xx > cap."""

    name, supports_Q, supports_H = "picky", True, False

    def __init__(self, jump=np.inf, cap=np.inf):
        self.inner, self.jump, self.cap = NeoHookean(1.0, 2.0), jump, cap

    def initial_state(self, n):
        return ArrayState(n, {"F": np.tile(np.eye(2), (n, 1, 1))})

    def evaluate(self, kin, state, want):
        r = self.inner.evaluate(kin, ArrayState(kin.n, {}), want)
        far = np.abs(kin.F - state["F"]).max(axis=(1, 2)) > self.jump
        r.converged = r.converged & ~far & (kin.F[:, 0, 0] <= self.cap)
        r.state = ArrayState(kin.n, {"F": kin.F.copy()})
        return r


def test_cutback_recovers_and_matches_reference():
    comm = MPI.COMM_WORLD
    path = LoadPath(initial_step=1.0, min_step=1e-3, predictor="previous")
    S = setup_strip(comm, Picky(jump=0.12), ux=0.9, path=path, prefix="cut_",
                    warm_start="committed")
    recs = S.solver.solve()
    assert S.solver.total_cutbacks >= 1 and recs[0].cutbacks >= 1
    assert recs[-1].load == 1.0
    # the rollback left no trace: the answer equals the plain UFL solve at the same load
    u = fem.Function(S.V)
    ref = MacroSolver(NeoHookeanUFLProblem(S.V, u, S.problem.grips, S.rule, 1.0, 2.0),
                      LoadPath(initial_step=0.25), dict(TIGHT), prefix="cutref_",
                      stall=NO_STALL)
    rr = ref.solve()[-1]
    np.testing.assert_allclose(recs[-1].reactions["right"], rr.reactions["right"], rtol=1e-10,
                               atol=1e-12)
    # committed micro state = F at the converged solution
    F, _ = S.coupler.kinematics()
    np.testing.assert_array_equal(S.coupler.regions[0].committed["F"], F)


def test_budget_spent_raises_after_writing_last_state(tmp_out):
    comm = MPI.COMM_WORLD
    path = LoadPath(initial_step=0.25, min_step=0.01, max_cutbacks=3)
    S = setup_strip(comm, Picky(cap=1.2), ux=0.9, path=path, prefix="fail_")
    w = RunWriter(S, tmp_out, {"test": True}, xdmf=True)
    S.solver.on_step.append(w.on_step)
    S.solver.on_failure.append(w.on_failure)
    with pytest.raises(LoadStepError, match="cut-backs"):
        S.solver.solve()
    lam = S.solver.lam
    assert 0 < lam < 1
    comm.barrier()
    rec = json.load(open(tmp_out / "run.json"))
    assert rec["status"] == "failed" and "cut-backs" in rec["error"]
    assert rec["steps"][-1]["load"] == lam
    # u holds the last converged state again: its reactions are those of the last record
    R = S.problem.reactions()
    np.testing.assert_allclose(R["right"], S.solver.records[-1].reactions["right"], rtol=1e-12)


class PickyOnOneRank(Picky):
    """Picky whose points fail on one rank only (the others converge): the failure a real
    run meets first, at the few hard points one rank owns."""

    def __init__(self, rank, **kw):
        super().__init__(**kw)
        self.rank = rank

    def evaluate(self, kin, state, want):
        r = super().evaluate(kin, state, want)
        if MPI.COMM_WORLD.rank != self.rank:
            r.converged = np.ones(kin.n, bool)
        return r


def test_a_failure_on_one_rank_cuts_back_on_all():
    """Seen at full size (scene 3, 2 ranks): a micro point failed on one rank only; that rank
    set its part of the residual to NaN, and the ranks took different paths through SNES (one
    waiting in VecNorm, the other in another reduction) for over an hour. The residual is now
    poisoned on every rank when any rank failed, and the step is cut back everywhere."""
    comm = MPI.COMM_WORLD
    path = LoadPath(initial_step=1.0, min_step=1e-3, predictor="previous")
    S = setup_strip(comm, PickyOnOneRank(comm.size - 1, jump=0.12), ux=0.9, path=path,
                    prefix="cut1_", warm_start="committed")
    recs = S.solver.solve()
    assert S.solver.total_cutbacks >= 1 and recs[-1].load == 1.0


def test_the_increment_after_a_cut_back_is_held():
    """``hold_after_cutback``: the step after one that converged only after cut-backs keeps its
    increment (no growth), so the too-large increment is not tried again at once; with points
    that fail beyond a fixed F jump per step this spends fewer failed attempts on the path."""
    comm = MPI.COMM_WORLD
    cuts = {}
    for hold in (False, True):
        path = LoadPath(initial_step=0.1, min_step=1e-3, growth=2.0, grow_below=20,
                        predictor="previous", hold_after_cutback=hold)
        S = setup_strip(comm, Picky(jump=0.05), ux=0.9, path=path, prefix=f"hold{int(hold)}_",
                        warm_start="committed")
        recs = S.solver.solve()
        assert recs[-1].load == 1.0
        cuts[hold] = S.solver.total_cutbacks
        for a, b in zip(recs[:-1], recs[1:]):
            if b is recs[-1]:
                break                                  # the last step is cut to the target
            if a.cutbacks and hold:
                assert b.dlam == pytest.approx(a.dlam, rel=1e-12), (a.step, a.dlam, b.dlam)
            if not hold and b.cutbacks == 0:
                assert b.dlam == pytest.approx(2.0 * a.dlam, rel=1e-12) or b.dlam < a.dlam
    assert cuts[False] >= 2, cuts                      # the case has repeated failures
    assert cuts[True] < cuts[False], cuts


def test_the_path_lands_on_its_stops():
    """``stops``: an increment that would pass a stop ends on it (outputs wanted at given
    strains, the paper's Fig. 7 at 10 / 20 / 30 %); the increment is kept for the next step,
    so the path is otherwise the one without stops. Without stops the same path passes them."""
    comm = MPI.COMM_WORLD
    loads = {}
    for stops in ((), (0.3, 2 / 3)):
        path = LoadPath(initial_step=0.25, max_step=0.25, stops=stops)
        S = setup_strip(comm, NeoHookean(1.0, 2.0), ux=0.9, path=path,
                        prefix=f"stops{len(stops)}_")
        loads[stops] = [r.load for r in S.solver.solve()]
    assert loads[()] == pytest.approx([0.25, 0.5, 0.75, 1.0])
    assert not {0.3, 2 / 3} & set(loads[()])
    got = loads[(0.3, 2 / 3)]
    assert 0.3 in got and 2 / 3 in got                 # exactly: snapshots compare loads
    assert got == pytest.approx([0.25, 0.3, 0.55, 2 / 3, 0.9166666666666667, 1.0])
    with pytest.raises(ValueError, match=r"LoadPath.stops\[0\]: expected a load in \(0, 1\)"):
        LoadPath(stops=(1.0,))


def test_failed_points_are_named_in_the_log(caplog):
    """A failed evaluation logs where it failed: region, Gauss point and F of the failed
    points (rank 0, gathered from all ranks), each listed point one that really failed."""
    import re
    comm = MPI.COMM_WORLD
    path = LoadPath(initial_step=1.0, min_step=1e-3, predictor="previous")
    S = setup_strip(comm, Picky(jump=0.12), ux=0.9, path=path, prefix="name_",
                    warm_start="committed")
    with caplog.at_level("INFO", logger="fe2_dolfinx.macro.problem"):
        S.solver.solve()
    assert S.problem.failed_evaluations >= 1
    msgs = [r.getMessage() for r in caplog.records if "micro failures at" in r.getMessage()]
    if comm.rank != 0:
        assert not msgs
        return
    assert len(msgs) == S.problem.failed_evaluations
    first = msgs[0]
    n = int(re.search(r"micro failures at (\d+) points", first).group(1))
    listed = re.findall(r"all at X=\(([-\d.e]+), ([-\d.e]+)\) F=\[\[([-\d.]+), ([-\d.]+)\], "
                        r"\[([-\d.]+), ([-\d.]+)\]\]", first)
    assert 1 <= len(listed) == min(n, S.problem.LOG_FAILED_POINTS), first
    if n > S.problem.LOG_FAILED_POINTS:
        assert f"and {n - S.problem.LOG_FAILED_POINTS} more" in first
    for row in listed:            # each listed point moved more than the jump from identity
        F = np.array([float(v) for v in row[2:]]).reshape(2, 2)
        assert np.abs(F - np.eye(2)).max() > 0.12, first


def test_failed_points_leave_replay_files(tmp_out):
    """A failed evaluation writes replay files of (some of) its failed points; each holds the
    model's spec, F and the start state, and evaluating it again reproduces the failure (the
    command is ``fe2 rve --replay FILE``)."""
    from fe2_dolfinx.micro.registry import create_model, register_model
    from fe2_dolfinx.micro.replay import load_replay, run_replay
    register_model("picky-test", lambda jump=np.inf: Picky(jump=jump), overwrite=True)
    comm = MPI.COMM_WORLD
    path = LoadPath(initial_step=1.0, min_step=1e-3, predictor="previous")
    S = setup_strip(comm, create_model("picky-test", jump=0.12), ux=0.9, path=path,
                    prefix="replay_", warm_start="committed")
    folder = tmp_out / "micro_failures"
    S.problem.replay_dir = folder
    S.solver.solve()
    assert S.problem.failed_evaluations >= 1
    comm.barrier()
    files = sorted(folder.glob("*.npz"))
    assert 1 <= len(files) <= (comm.size * S.problem.REPLAYS_PER_EVALUATION
                               * min(S.problem.failed_evaluations, S.problem.REPLAYS_PER_RUN))
    for f in files[:3]:
        rec = load_replay(f)
        assert rec["spec"]["name"] == "picky-test" and rec["spec"]["params"] == {"jump": 0.12}
        _, _, r = run_replay(f)
        assert not r.converged[0]                  # the failure is reproduced
        assert np.abs(rec["F"] - rec["state"]["F"][0]).max() > 0.12

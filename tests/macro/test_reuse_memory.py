"""The per-point solve records of the reuse (fe2_dolfinx.macro.reuse): the error estimate bounds
the true linearisation error, an unmoved point is exact, records follow commit and rollback.
Local numpy code: runs without MPI (and without dolfinx)."""
from __future__ import annotations

import numpy as np
import pytest

from fe2_dolfinx.macro.reuse import MAX_MOVE, PointMemory, scaled_kinematics
from fe2_dolfinx.micro.analytic import NeoHookean
from fe2_dolfinx.micro.protocol import ArrayState, Kinematics, Want

KEYS_QH = ["P", "dPdF", "Q", "dQdF", "dPdH", "dQdH"]


def _fields(resp, n, keys):
    return {k: np.reshape(getattr(resp, k), (n, -1)) for k in keys}


def _sym(H):
    return 0.5 * (H + np.swapaxes(H, 2, 3))


def _check_bound(model, n, keys, ell, with_H, rng, state=None, eps=1e-4):
    """Two solves give one secant; a third point at distance eps in a random direction: the
    true error of the linearised P (and Q) must stay below the estimate at every point."""
    def solve(F, H, st):
        r = model.evaluate(Kinematics(F, H), st, Want(tangent=True, Q="Q" in keys))
        return _fields(r, n, keys), r.state, np.asarray(r.converged, bool)

    st = state if state is not None else model.initial_state(n)
    F0 = np.eye(2) + np.array([[0.05, 0.0], [0.0, -0.01]]) + 0.02 * rng.standard_normal((n, 2, 2))
    H0 = _sym(0.05 * rng.standard_normal((n, 2, 2, 2))) if with_H else None
    f0, st, c0 = solve(F0, H0, st)
    mem = PointMemory(n, keys, ell)
    mem.store(np.arange(n), scaled_kinematics(F0, H0, ell), f0)
    F1 = F0 + 1e-3 * rng.standard_normal((n, 2, 2))
    H1 = H0 + _sym(1e-3 * rng.standard_normal((n, 2, 2, 2))) if with_H else None
    f1, st1, c1 = solve(F1, H1, st)
    mem.store(np.arange(n), scaled_kinematics(F1, H1, ell), f1)
    eF = rng.standard_normal((n, 2, 2))
    eH = _sym(rng.standard_normal((n, 2, 2, 2))) if with_H else None
    th1 = scaled_kinematics(F1, H1, ell)
    d = scaled_kinematics(F1 + eF, None if H1 is None else H1 + eH, ell) - th1
    s = eps / np.linalg.norm(d, axis=1)
    F2 = F1 + s[:, None, None] * eF
    H2 = None if H1 is None else H1 + s[:, None, None, None] * eH
    th2 = scaled_kinematics(F2, H2, ell)
    est, move = mem.estimate(th2)
    np.testing.assert_allclose(move, eps, rtol=1e-9)
    pred = mem.predict(np.arange(n), th2)
    f2, _, c2 = solve(F2, H2, st1)
    ok = c0 & c1 & c2
    assert ok.sum() >= 0.9 * n
    ratios = []
    for j, k in enumerate(["P", "Q"] if "Q" in keys else ["P"]):
        err = np.linalg.norm(f2[k] - pred[k], axis=1)[ok]
        # the arithmetic of the prediction itself: round-off of a few ulps of the values
        roundoff = 64 * np.finfo(float).eps * np.linalg.norm(f2[k], axis=1)[ok]
        assert np.all(np.isfinite(est[ok, j]))
        with np.errstate(divide="ignore", invalid="ignore"):
            ratios.append(float(np.nanmax(err / est[ok, j])))
        assert np.all(err <= est[ok, j] + roundoff), (k, ratios[-1])
    return ratios


def test_estimate_bounds_the_linearisation_error_neo_hooke():
    rng = np.random.default_rng(0)
    model = NeoHookean(1.0, 2.0, c_QF=0.2, c_PH=0.1, c_QH=0.1)
    ratios = _check_bound(model, 500, KEYS_QH, 0.3, True, rng)
    # the estimate is not wildly pessimistic either: within a factor 1000 at the worst point
    assert max(ratios) > 1e-3


def test_estimate_bounds_the_linearisation_error_network():
    from fe2_dolfinx.micro.registry import create_model
    rng = np.random.default_rng(1)
    model = create_model("network", generate={"fibrils": 40, "kappa": 0.3, "mean_angle": 88.0,
                                              "seed": 1},
                         K=0.005, rotation="energy", averaging_length=0.1)
    _check_bound(model, 24, KEYS_QH, 0.5, True, rng)


def test_unmoved_point_is_exact_and_far_moves_are_never_linearised():
    rng = np.random.default_rng(2)
    model = NeoHookean(1.0, 2.0)
    n = 6
    F = np.eye(2) + 0.1 * rng.standard_normal((n, 2, 2))
    r = model.evaluate(Kinematics(F), ArrayState(n, {}), Want(tangent=True))
    mem = PointMemory(n, ["P", "dPdF"], 1.0)
    th = scaled_kinematics(F, None, 1.0)
    est, _ = mem.estimate(th)
    assert np.all(np.isinf(est))                     # no record yet
    mem.store(np.arange(n), th, _fields(r, n, ["P", "dPdF"]))
    est, move = mem.estimate(th)
    assert np.all(est == 0) and np.all(move == 0)    # unmoved: exact, even without a secant
    np.testing.assert_array_equal(mem.predict(np.arange(n), th)["P"], r.P.reshape(n, 4))
    est, _ = mem.estimate(th + 1e-6)                 # moved, no curvature known yet
    assert np.all(np.isinf(est[:, 0])) and np.all(est[:, 1] == 0)      # (no Q here)
    F2 = F + 1e-4
    r2 = model.evaluate(Kinematics(F2), ArrayState(n, {}), Want(tangent=True))
    mem.store(np.arange(n), scaled_kinematics(F2, None, 1.0), _fields(r2, n, ["P", "dPdF"]))
    est, _ = mem.estimate(scaled_kinematics(F2, None, 1.0) + 1e-6)
    assert np.all(np.isfinite(est))
    big = scaled_kinematics(F2, None, 1.0)
    big[:, 0] += 2 * MAX_MOVE
    assert np.all(np.isinf(mem.estimate(big)[0][:, 0]))


def test_records_follow_commit_rollback_and_checkpoint_arrays():
    rng = np.random.default_rng(3)
    model = NeoHookean(1.0, 2.0)
    n = 5
    keys = ["P", "dPdF"]

    def solve(F):
        return _fields(model.evaluate(Kinematics(F), ArrayState(n, {}), Want(tangent=True)), n,
                       keys)
    mem = PointMemory(n, keys, 1.0)
    F0 = np.eye(2) + 0.05 * rng.standard_normal((n, 2, 2))
    mem.store(np.arange(n), scaled_kinematics(F0, None, 1.0), solve(F0), iterations=np.arange(n))
    np.testing.assert_array_equal(mem.cost[:, 0], 1 + np.arange(n))    # first solve of a step
    mem.store(np.arange(2), scaled_kinematics(F0[:2], None, 1.0),
              {k: v[:2] for k, v in solve(F0).items()}, iterations=[7, 7])
    np.testing.assert_array_equal(mem.cost[:2, 1], [8, 8])              # later solves
    # in the step, the next solve of every point is a later one (1 until one was recorded)
    np.testing.assert_array_equal(mem.costs(), [8, 8, 1, 1, 1])
    mem.commit()
    saved = mem.arrays()
    np.testing.assert_array_equal(mem.costs(), 1 + np.arange(n))       # a new step begins
    F1 = F0 + 1e-3
    mem.store(np.arange(n), scaled_kinematics(F1, None, 1.0), solve(F1))
    assert np.isfinite(mem.kappa[:, 0, 0]).all()
    mem.rollback()
    for k, v in saved.items():
        np.testing.assert_array_equal(mem.arrays()[k], v)
    other = PointMemory(n, keys, 1.0)
    other.load(saved)
    for k, v in saved.items():
        np.testing.assert_array_equal(other.arrays()[k], v)
    plain = PointMemory(n, keys, 1.0, track=False)   # reuse off: costs only, either way round
    plain.load(saved)
    np.testing.assert_array_equal(plain.costs(), mem.costs())
    assert sorted(plain.arrays()) == ["cost", "stable"]
    other.load(plain.arrays())
    assert not other.have.any()
    with pytest.raises(ValueError, match="shape"):
        other.load({k: v[:2] for k, v in saved.items()})

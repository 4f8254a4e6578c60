"""Network RVE through the micro-model protocol: conformance, Q, determinism, warm starts."""
from pathlib import Path

import numpy as np
import pytest

from fe2_dolfinx.micro.conformance import check_micro_model
from fe2_dolfinx.micro.equilibrium import NewtonOptions
from fe2_dolfinx.micro.laws import AngularSpring
from fe2_dolfinx.micro.network import load_network
from fe2_dolfinx.micro.protocol import Kinematics, Want
from fe2_dolfinx.micro.registry import create_model
from fe2_dolfinx.micro.rve import NetworkRVE

from _networks import generated

F2 = np.array([[[1.05, 0.02], [0.01, 0.98]], [[1.02, 0.0], [0.0, 1.01]]])
H2 = np.zeros((2, 2, 2, 2))
H2[:, 0, 0, 1] = H2[:, 0, 1, 0] = 0.2
H2[:, 1, 0, 0] = -0.3


@pytest.mark.parametrize("rotation", ["chord", "energy"])
@pytest.mark.parametrize("with_H", [False, True])
def test_conformance(rotation, with_H):
    m = NetworkRVE(generated(60, 0.3, 88, 1), angular=AngularSpring(K=0.5), rotation=rotation,
                   averaging_length=0.1, newton=NewtonOptions(rtol=1e-12))
    rep = check_micro_model(m, Kinematics(F2, H2 if with_H else None))
    assert rep.ok, str(rep)


def test_affine_conformance():
    a = create_model("affine", generate=dict(fibrils=60, seed=1), averaging_length=0.2)
    assert check_micro_model(a, Kinematics(F2)).ok


def test_Q_objective_form_vanishes_without_H_and_paper_form_does_not():
    net = generated(60, 0.3, 88, 1)
    m = NetworkRVE(net, angular=AngularSpring(K=0.5), averaging_length=0.1)
    r = m.evaluate(Kinematics(F2), m.initial_state(2), Want(tangent=True, Q=True))
    assert np.all(r.Q == 0) and np.all(r.dQdF == 0)
    mp = NetworkRVE(net, angular=AngularSpring(K=0.5), averaging_length=0.1, q_form="paper")
    rp = mp.evaluate(Kinematics(F2), mp.initial_state(2), Want(tangent=True, Q=True))
    assert np.max(np.abs(rp.Q)) > 0
    # the same P either way
    assert np.allclose(rp.P, r.P)
    # Q scales as 1/l² at fixed kinematics (P as 1/l)
    m2 = NetworkRVE(net, angular=AngularSpring(K=0.5), averaging_length=0.2, q_form="paper")
    r2 = m2.evaluate(Kinematics(F2), m2.initial_state(2), Want(tangent=False, Q=True))
    assert np.allclose(r2.P, r.P / 2) and np.allclose(r2.Q, rp.Q / 4)


def test_deterministic_and_pure():
    m = create_model("network", generate=dict(fibrils=60, kappa=0.3, mean_angle=88, seed=1), K=0.1)
    st = m.initial_state(2)
    r1 = m.evaluate(Kinematics(F2, H2), st, Want(True, True, True))
    r2 = m.evaluate(Kinematics(F2, H2), st, Want(True, True, True))
    for k in ("P", "dPdF", "Q", "dQdF", "dPdH", "dQdH"):
        assert np.array_equal(getattr(r1, k), getattr(r2, k))
    assert not np.any(st["has_Y"])          # the state passed in was not touched


def test_warm_start_predictor_saves_iterations():
    m = NetworkRVE(generated(100, seed=3), angular=AngularSpring(K=0.1))
    st = m.initial_state(1)
    F = np.diag([1.04, 1.0])[None]
    r = m.evaluate(Kinematics(F), st, Want(tangent=True))
    F2_ = np.diag([1.05, 1.0])[None]
    warm = m.evaluate(Kinematics(F2_), r.state, Want(tangent=False))
    cold = m.evaluate(Kinematics(F2_), st, Want(tangent=False))
    assert warm.converged.all() and cold.converged.all()
    assert np.allclose(warm.P, cold.P, rtol=1e-6)
    assert warm.iterations[0] < cold.iterations[0]


def test_extras_birefringence_of_aligned_network():
    m = create_model("network", generate=dict(fibrils=100, kappa=4.0, mean_angle=88, seed=2), K=0.1)
    r = m.evaluate(Kinematics(np.eye(2)[None]), m.initial_state(1), Want(False, False, True))
    ex = r.extras
    assert abs(np.degrees(ex["phi"][0]) - 88) < 10
    assert ex["gamma_yy"][0] > 10 * ex["gamma_xx"][0]


def test_real_networks_solve(shared_networks_dir):
    """Traced gel networks and the MuMFiM network (short segments, floppy chains, degree up to
    22, overlapping segments): clean, then strip-biaxial to 3 % (energy rotation model)."""
    from fe2_dolfinx.micro.clean import clean_network
    files = sorted(shared_networks_dir.glob("*.npz"))
    assert files
    for f in files:
        net, _ = clean_network(load_network(f))
        m = NetworkRVE(net, angular=AngularSpring(K=0.1), rotation="energy", max_substeps=2)
        st = m.initial_state(1)
        for e in np.linspace(0.005, 0.03, 6):
            r = m.evaluate(Kinematics(np.diag([1 + e, 1.0])[None]), st, Want(tangent=True))
            assert r.converged.all(), (f.name, e, r.iterations, r.residual)
            st = r.state
        assert r.P[0, 0, 0] > 0, f.name


def test_batch_size_does_not_change_results():
    """Batches bound memory; the answer is the same to the Newton tolerance (1e-9 relative:
    the block-diagonal factorisation's ordering depends on the batch, nothing else does)."""
    net = generated(60, 0.3, 88, 1)
    rng = np.random.default_rng(0)
    n = 7
    F = np.eye(2) + 0.03 * rng.standard_normal((n, 2, 2))
    H = 0.1 * rng.standard_normal((n, 2, 2, 2))
    H = 0.5 * (H + H.transpose(0, 1, 3, 2))
    a = NetworkRVE(net, angular=AngularSpring(K=0.5), averaging_length=0.1)
    b = NetworkRVE(net, angular=AngularSpring(K=0.5), averaging_length=0.1, batch_size=3)
    ra = a.evaluate(Kinematics(F, H), a.initial_state(n), Want(True, True, True))
    rb = b.evaluate(Kinematics(F, H), b.initial_state(n), Want(True, True, True))
    assert rb.info["batches"] == 3 and rb.state.n == n
    # A point that fails (here one of the 7, under this strong random H) ends wherever its
    # Newton path stalled, which depends on round-off (the ordering): only converged points
    # have an answer to compare, and the verdicts must agree.
    assert np.array_equal(ra.converged, rb.converged)
    c = ra.converged
    assert c.sum() >= n - 1
    for k in ("P", "dPdF", "Q", "dQdF", "dPdH", "dQdH"):
        x, y = getattr(ra, k)[c], getattr(rb, k)[c]
        assert np.allclose(x, y, rtol=1e-7, atol=1e-7 * np.abs(x).max()), k
    assert np.allclose(ra.extras["gamma"][c], rb.extras["gamma"][c], rtol=1e-7)


def test_zero_points():
    """A rank may own no point of a region: evaluate must return empty arrays, not raise."""
    m = NetworkRVE(generated(40, seed=1), angular=AngularSpring(K=0.5))
    H = np.zeros((0, 2, 2, 2))
    r = m.evaluate(Kinematics(np.zeros((0, 2, 2)), H), m.initial_state(0), Want(True, True, True))
    assert r.P.shape == (0, 2, 2) and r.dPdH.shape == (0, 2, 2, 2, 2, 2) and r.Q.shape == (0, 2)
    assert r.converged.shape == (0,) and r.extras["Omega"].shape == (0, 2, 2)


def test_tiny_move_from_a_warm_start_follows_the_tangent():
    """After a boundary move so small that the warm start's residual is already below rtol
    (late macro Newton iterations), the response must still follow the tangent: the start is
    corrected (NewtonOptions.rtol_start). Central differences at h = 1e-9 against dP/dF:
    round-off allows eps·|P|/h ≈ 2e-7 relative; an uncorrected start gave 1.1e-3 (measured)."""
    m = NetworkRVE(generated(60, 0.3, 88, 1), angular=AngularSpring(K=0.005),
                   rotation="energy", averaging_length=0.1)
    F0 = np.array([[[1.10, 0.02], [0.01, 0.97]]])
    dF = np.array([[[1.0, 0.3], [-0.2, 0.5]]])
    r0 = m.evaluate(Kinematics(F0), m.initial_state(1), Want(tangent=True))
    T = np.einsum("piJkL,pkL->piJ", r0.dPdF, dF)
    h = 1e-9
    rp = m.evaluate(Kinematics(F0 + h * dF), r0.state, Want(tangent=True))
    rm = m.evaluate(Kinematics(F0 - h * dF), r0.state, Want(tangent=True))
    assert rp.converged.all() and rm.converged.all()
    assert rp.iterations[0] >= 1 and rm.iterations[0] >= 1
    fd = (rp.P - rm.P) / (2 * h)
    assert np.abs(fd - T).max() <= 2e-6 * np.abs(T).max()


# --------------------------------------------------------------- solver = "minimize"
SOFT_F = np.array([np.diag([1.05, 1.0]), [[1.0, 0.05], [0.0, 1.0]], np.diag([0.99, 1.0]),
                   np.diag([0.98, 1.0]), np.diag([1.0, 0.98]), np.diag([0.98, 0.98]),
                   np.diag([1.03, 0.97]), np.diag([1.05, 0.95])])


def test_minimize_solver_ends_stable_where_newton_stops_at_saddles():
    """A soft network (K = 0.005) under tension, shear and compression: residual Newton
    converges to saddles at some of the eight drives (reported unstable); solver = "minimize"
    ends at stable states everywhere. (Where both are stable they may still be different
    minima: here 4 of 5 such stresses agree, one is 1.3 % apart.)"""
    net = generated(60, seed=2)
    out = {}
    for solver in ("newton", "minimize"):
        m = NetworkRVE(net, angular=AngularSpring(K=0.005), rotation="energy", cap=None,
                       solver=solver)
        out[solver] = m.evaluate(Kinematics(SOFT_F), m.initial_state(len(SOFT_F)),
                                 Want(tangent=True))
        assert out[solver].converged.all()
    newton, emin = out["newton"], out["minimize"]
    assert not newton.stable.all()                  # the case has saddles to leave
    assert emin.stable.all()
    # the descent does not cost more here (measured 17 vs 19-125 per point)
    assert emin.iterations.sum() < newton.iterations.sum()


@pytest.mark.parametrize("with_H", [False, True])
def test_minimize_solver_conformance(with_H):
    m = NetworkRVE(generated(60, 0.3, 88, 1), angular=AngularSpring(K=0.5), rotation="energy",
                   averaging_length=0.1, newton=NewtonOptions(rtol=1e-12), solver="minimize")
    rep = check_micro_model(m, Kinematics(F2, H2 if with_H else None))
    assert rep.ok, str(rep)


def test_minimize_solver_replaces_an_invalid_predicted_start_by_the_mapped_guess():
    """Seen at a late scene-3 step: the first-order predictor moved segments past their angular
    neighbours (NaN forces) at 22 of 25 points. Here a corrupted predictor does the same; the
    evaluation starts from the committed state mapped by F F_old⁻¹ instead (same result as
    minimising from that guess directly) and ends converged and stable."""
    from fe2_dolfinx.micro.equilibrium import minimize_energy
    from fe2_dolfinx.micro.protocol import ArrayState
    m = NetworkRVE(generated(60, seed=2), angular=AngularSpring(K=0.005), rotation="energy",
                   cap=None, solver="minimize")
    r = m.evaluate(Kinematics(np.diag([1.05, 1.0])[None]), m.initial_state(1), Want(tangent=True))
    arr = dict(r.state.arrays)
    Y = arr["Y"].astype(float)
    arr["Y"] = (Y + np.random.default_rng(0).standard_normal(Y.shape)).astype(Y.dtype)
    st = ArrayState(1, arr)
    F1 = np.diag([1.10, 1.0])[None]
    th = np.zeros((1, 12))
    th[:, :4] = (F1 - np.eye(2)).reshape(1, 4)
    ang = m.state_angles(st)
    xp = m._initial_guess(F1, None, th, st, np.arange(1))
    assert not np.isfinite(m.mech.evaluate(xp, None, need_K=False, theta_ref=ang)["g"]).all()
    res = m.evaluate(Kinematics(F1), st, Want(tangent=True))
    assert res.converged.all() and res.stable.all()
    xm = m._initial_guess(F1, None, th, st, np.arange(1), predictor=False)
    direct = minimize_energy(m.mech, xm, m._caps(F1)[0], m.newton, theta_ref=ang,
                             max_iter=m.newton.max_iter)
    assert direct.converged.all()
    assert np.abs(res.state["x"] - direct.x[:, m.topo.fnodes].reshape(1, -1)).max() < 1e-12


def test_solver_option_is_checked():
    net = generated(60, seed=2)
    with pytest.raises(Exception, match="solver: expected 'auto', 'newton', 'minimize' or 'stabilized', got 'lbfgs'"):
        NetworkRVE(net, rotation="energy", solver="lbfgs")
    # the default: the descent where there is an energy, the stabilised Newton for the chord
    # model
    assert NetworkRVE(net, rotation="energy").solver == "minimize"
    assert NetworkRVE(net, rotation="none").solver == "minimize"
    assert NetworkRVE(net, rotation="chord").solver == "stabilized"
    assert NetworkRVE(net, rotation="energy", solver="stabilized").solver == "stabilized"
    assert create_model("network", generate=dict(fibrils=60, seed=2), rotation="energy").solver == "minimize"
    with pytest.raises(Exception, match="chord model"):
        NetworkRVE(net, rotation="chord", solver="minimize")
    m = create_model("network", generate=dict(fibrils=60, seed=2), rotation="energy", K=0.01,
                     solver="minimize")
    assert m.solver == "minimize"


@pytest.mark.parametrize("q_form", ["objective", "paper"])
def test_closed_form_q_weight_derivatives_match_the_complex_step(q_form):
    """dw/dθ and dc/dθ of Q's boundary weights in closed form against complex-step derivatives
    (exact to round-off), with and without H, at general (sheared, compressed) F."""
    m = NetworkRVE(generated(60, 0.3, 88.0, seed=1), averaging_length=0.1, q_form=q_form)
    rng = np.random.default_rng(1)
    F = np.array([[1.05, 0.1], [-0.05, 0.93]])[None] + rng.uniform(-0.1, 0.1, (5, 2, 2))
    H = rng.uniform(-0.3, 0.3, (5, 2, 2, 2))
    H = 0.5 * (H + H.transpose(0, 1, 3, 2))
    for n_modes, HH in ((12, H), (4, H), (4, None)):
        for a, b in zip(m._q_weights_derivative(F, HH, n_modes),
                        m._q_weights_derivative_cs(F, HH, n_modes)):
            assert np.max(np.abs(a - b)) <= 1e-13 * max(np.max(np.abs(b)), 1.0)


def _scene1_chord_270():
    """Scene 1's 270-fibril network κ = 2 along x, seed 150 (hard-case suite), chord model:
    it keeps segments down to 1e-5 long, one of which folds onto its neighbour into the
    crossing barrier at 3 % strip-biaxial extension."""
    from fe2_dolfinx.micro.registry import create_model
    return lambda **kw: create_model(
        "network", alpha=40.0, beta=6.0, K=0.005, cap="macro", cap_offset=0.05,
        theta_barrier=0.01, rotation="chord",
        generate=dict(fibrils=270, kappa=2.0, mean_angle=0.0, seed=150), **kw)


def test_chord_model_converges_with_a_short_segment_in_the_barrier():
    """The stabilised solver (default: the barrier-kink step limit) takes the chord model's
    first 3 % step in one evaluation, to a stable state (without the limit it takes several
    times the iterations: ``test_chord_model_without_the_kink_limit_takes_longer``)."""
    make = _scene1_chord_270()
    rve = make()
    assert np.min(rve.topo.L0) < 1e-4
    r = rve.evaluate(Kinematics(np.diag([1.03, 1.0])[None]), rve.initial_state(1),
                     Want(tangent=True))
    assert r.converged[0] and r.stable[0]
    assert r.iterations[0] < 600


def test_chord_model_without_the_kink_limit_takes_longer():
    """The same step with ``kink_landing = 0`` (no kink limit): the iterates bounce across the
    kink of the barrier moment on the short segment; the solve gets there only after several
    times the iterations (797 against 115, measured), by the fall-backs."""
    import dataclasses
    make = _scene1_chord_270()
    its = []
    for landing in (NewtonOptions().kink_landing, 0.0):
        rve = make()
        rve.newton = dataclasses.replace(rve.newton, kink_landing=landing)
        r = rve.evaluate(Kinematics(np.diag([1.03, 1.0])[None]), rve.initial_state(1),
                         Want(tangent=True))
        its.append(int(r.iterations[0]))
    assert its[1] > 3 * its[0], its


_CORNER_REPLAY = Path(__file__).parent / "data" / "scene2_chord_corner_start.npz"


def test_mapped_start_takes_the_bilinear_increment():
    """A point of scene 2 at the paper's resolution next to the clamp's top corner (chord
    model, 500 fibrils, X = (0.26, 4.93) mm, 14.75 % strain; its replay file). The mapped start
    (the committed configuration carried by ``F F_old⁻¹``) moves the free nodes as the boundary
    moves only with the bilinear mode's increment ``H − H_old`` added: without it a free node on a
    short segment next to the boundary passed its neighbour from 10 % of the increment on (NaN
    forces, no solve can start there), and every continuation sub-step failed. With it the
    start is valid at a quarter of the increment, and the point converges, stable."""
    from fe2_dolfinx.micro.replay import load_replay, run_replay
    rec = load_replay(_CORNER_REPLAY)
    model, _, resp = run_replay(_CORNER_REPLAY)
    st = rec["state"]
    th1 = np.concatenate([(rec["F"] - np.eye(2)).ravel(), rec["H"].ravel()])[None]
    thj = st["theta"] + 0.25 * (th1 - st["theta"])
    Fj = np.eye(2) + thj[:, :4].reshape(-1, 2, 2)
    Hj = thj[:, 4:].reshape(-1, 2, 2, 2)
    x = model._initial_guess(Fj, Hj, thj, st, np.arange(1), predictor=False)
    assert model._valid_start(x, model._caps(Fj)[0], model.state_angles(st))[0]
    # the boundary alone moved by the bilinear increment: without it the start is invalid
    x_F = x.copy()
    dH = Hj - st["theta"][:, 4:].reshape(-1, 2, 2, 2)
    x_F[:, model.topo.fnodes] -= model._bilinear(dH, model.Y_f)
    assert not model._valid_start(x_F, model._caps(Fj)[0], model.state_angles(st))[0]
    assert bool(resp.converged[0]) and bool(resp.stable[0])

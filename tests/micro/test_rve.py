"""Network RVE through the micro-model protocol: conformance, Q, determinism, warm starts."""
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

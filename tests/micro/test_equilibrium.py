"""Network equilibrium: exact Jacobian, closed forms, lattices, rigid motions, Hill-Mandel."""
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp

from fe2_dolfinx.micro.affine import AffineNetwork
from fe2_dolfinx.micro.equilibrium import NetworkMechanics, NetworkTopology, NewtonOptions
from fe2_dolfinx.micro.laws import AngularSpring, ExponentialLaw, LinearLaw
from fe2_dolfinx.micro.protocol import Kinematics, Want
from fe2_dolfinx.micro.rve import NetworkRVE

from _networks import chain, generated, lattice

TIGHT = NewtonOptions(rtol=1e-12)


@pytest.mark.parametrize("backend", ["numpy", "numba"])
@pytest.mark.parametrize("rotation", ["chord", "energy"])
def test_jacobian_matches_finite_differences(rotation, backend):
    net = generated(40, seed=5)
    topo = NetworkTopology(net, rotation)
    mech = NetworkMechanics(topo, ExponentialLaw(), AngularSpring(K=0.3, theta_barrier=0.2),
                            backend=backend)
    rng = np.random.default_rng(0)
    x = net.nodes[None] + 0.004 * rng.standard_normal((1, net.n_nodes, 2))
    cap = np.array([1.02])                                  # some segments beyond the cap
    ev = mech.evaluate(x, cap)
    K = topo.dense_K(ev["K"][0])
    h = 1e-7
    Kfd = np.empty_like(K)
    for j in range(topo.ndof):
        xp = x.reshape(1, -1).copy(); xp[0, j] += h
        xm = x.reshape(1, -1).copy(); xm[0, j] -= h
        gp = mech.evaluate(xp.reshape(x.shape), cap, need_K=False)["g"][0]
        gm = mech.evaluate(xm.reshape(x.shape), cap, need_K=False)["g"][0]
        Kfd[:, j] = (gp - gm) / (2 * h)
    # central differences: truncation ~h²|g'''| and round-off ~eps|g|/h, about 1e-8 of max|K|
    assert np.max(np.abs(K - Kfd)) < 1e-6 * np.max(np.abs(K))
    if rotation == "energy":
        assert np.allclose(K, K.T, atol=1e-9 * np.max(np.abs(K)))


def test_single_fibril_closed_form():
    l = 0.2
    law = ExponentialLaw()
    m = NetworkRVE(chain(4), law=law, angular=AngularSpring(K=0.0), cap=None, averaging_length=l,
                   newton=TIGHT)
    lam = np.array([0.97, 1.0, 1.1, 1.3])
    F = np.zeros((4, 2, 2)); F[:, 0, 0] = lam; F[:, 1, 1] = 1.0
    r = m.evaluate(Kinematics(F), m.initial_state(4), Want(tangent=False))
    assert r.converged.all()
    f, _ = law.force(lam)
    # P_xx = Σ_b f_b Y_b / l = f(λ) (+½ - (-½)) / l
    assert np.allclose(r.P[:, 0, 0], f / l, rtol=1e-12, atol=1e-12 * law.alpha)
    assert np.allclose(r.P[:, [0, 1, 1], [1, 0, 1]], 0.0, atol=1e-9)


@pytest.mark.parametrize("rotation", ["chord", "energy"])
def test_affine_lattice_equals_affine_model(rotation):
    net = lattice(6)
    Fs = np.array([[[1.2, 0.0], [0.0, 1.0]], [[1.1, 0.0], [0.0, 0.95]], [[0.9, 0.0], [0.0, 1.05]]])
    net_model = NetworkRVE(net, angular=AngularSpring(K=0.5), rotation=rotation, cap=None, newton=TIGHT)
    aff = AffineNetwork(net)
    r = net_model.evaluate(Kinematics(Fs), net_model.initial_state(3), Want(tangent=True))
    ra = aff.evaluate(Kinematics(Fs), aff.initial_state(3), Want(tangent=True))
    assert r.converged.all()
    # the lattice's equilibrium under a stretch along its axes is affine (symmetry)
    assert np.allclose(r.P, ra.P, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("rotation", ["chord", "energy"])
def test_rigid_rotation_gives_zero_stress(rotation):
    net = generated(60, seed=2)
    m = NetworkRVE(net, angular=AngularSpring(K=0.2), rotation=rotation, newton=TIGHT)
    c, s = np.cos(0.4), np.sin(0.4)
    F = np.array([[[c, -s], [s, c]]])
    r = m.evaluate(Kinematics(F), m.initial_state(1), Want(tangent=False, Q=True))
    assert r.converged.all()
    assert np.max(np.abs(r.P)) < 1e-9 * m.law.alpha
    assert np.max(np.abs(r.Q)) < 1e-9 * m.law.alpha


def _network_energy(m, x):
    """Energy of a LinearLaw + energy-spring network at positions x (1, N, 2) (no barrier)."""
    topo = m.topo
    s = topo.seg
    lam = np.linalg.norm(x[0, s[:, 1]] - x[0, s[:, 0]], axis=1) / topo.L0
    E = 0.5 * m.law.k * np.sum(topo.L0 * (lam - 1) ** 2)
    ev = m.mech.evaluate(x, None, need_K=False)
    E += 0.5 * m.angular.K * np.sum((ev["theta"][0] - topo.theta0) ** 2)
    return E


def test_hill_mandel_energy_variant():
    """P equals the derivative of the network energy per reference area (energy model)."""
    net = generated(60, seed=4)
    l = 0.3
    m = NetworkRVE(net, law=LinearLaw(k=10.0), angular=AngularSpring(K=0.05, theta_barrier=0.0),
                   rotation="energy", cap=None, averaging_length=l, newton=TIGHT)
    F = np.array([[[1.06, 0.02], [-0.01, 0.97]]])
    r = m.evaluate(Kinematics(F), m.initial_state(1), Want(tangent=False))
    assert r.converged.all()

    def W(Fp):
        rp = m.evaluate(Kinematics(Fp[None]), r.state, Want(tangent=False))
        assert rp.converged.all()
        x = m._positions(Fp[None], None, net.nodes - 0.5)
        x[:, m.topo.fnodes] = rp.state["x"].reshape(1, -1, 2)
        return _network_energy(m, x) / l          # energy per reference area l²·1, times l/l²

    h = 1e-6
    dW = np.zeros((2, 2))
    for k in range(2):
        for L in range(2):
            d = np.zeros((2, 2)); d[k, L] = h
            dW[k, L] = (W(F[0] + d) - W(F[0] - d)) / (2 * h)
    assert np.allclose(dW, r.P[0], rtol=1e-6, atol=1e-8 * np.abs(r.P).max())


def _path(m, Fs):
    st = m.initial_state(1)
    out = []
    for F in Fs:
        r = m.evaluate(Kinematics(F[None]), st, Want(tangent=True, extras=True))
        out.append(r)
        if r.converged.all():
            st = r.state
    return out


def _assert_reported(rs, rtol=NewtonOptions().rtol):
    """The contract on hard points: finite outputs of the right shape, failures flagged."""
    for r in rs:
        assert np.all(np.isfinite(r.P))
        assert r.converged.shape == (1,)
        if not r.converged[0]:
            assert not (r.residual[0] <= rtol)


@pytest.mark.parametrize("rotation", ["chord", "energy"])
def test_hard_case_K_zero_strip_biaxial(rotation):
    """K = 0: singular until load paths go taut. Never raises; once taut it converges."""
    net = generated(100, kappa=0.3, mean_angle=88, seed=7)
    m = NetworkRVE(net, angular=AngularSpring(K=0.0), rotation=rotation, max_substeps=2)
    Fs = [np.diag([1 + e, 1.0]) for e in np.linspace(0.02, 0.2, 10)]
    rs = _path(m, Fs)
    _assert_reported(rs)
    assert all(r.converged.all() for r in rs[-3:]), [int(r.iterations[0]) for r in rs]
    assert rs[0].converged.all()
    Pxx = [r.P[0, 0, 0] for r in rs if r.converged.all()]
    assert np.all(np.diff(Pxx) > 0)


def test_hard_case_compression_energy_model():
    net = generated(100, seed=8)
    m = NetworkRVE(net, angular=AngularSpring(K=0.05), rotation="energy", max_substeps=2)
    Fs = [np.diag([1 - e, 1.0]) for e in np.linspace(0.03, 0.15, 5)]
    rs = _path(m, Fs)
    assert all(r.converged.all() for r in rs), [int(r.iterations[0]) for r in rs]
    # compressive stress bounded by the law's -α per boundary fibril (buckled fibrils carry little)
    nb = len(net.boundary)
    assert all(-m.law.alpha * nb / m.averaging_length <= r.P[0, 0, 0] <= 1e-9 for r in rs)


@pytest.mark.parametrize("solver", ["newton", "minimize"])
def test_hard_case_strong_compression_energy_model_passes_folds(solver):
    """Compression to 30 % of a 100-fibril network (energy model): beyond ~18 % residual-based
    Newton stalls at folds of the equilibrium path (it did, before minimize_energy); the energy
    minimisation fall-back must carry every step to a converged, stable (buckled) state. With
    the descent as the first solve (the default for the energy model) no fall-back is needed.
    Newton runs without the angular-gap step limit here: with it, Newton does not stall at
    these folds but may stop at saddles (reported unstable, not repaired without
    ``leave_saddles``), and the fall-back is what this test is about."""
    net = generated(100, seed=8)
    opts = NewtonOptions(max_gap_closure=0.0) if solver == "newton" else NewtonOptions()
    m = NetworkRVE(net, angular=AngularSpring(K=0.05), rotation="energy", max_substeps=1,
                   solver=solver, newton=opts)
    rs = _path(m, [np.diag([1 - e, 1.0]) for e in np.linspace(0.03, 0.3, 10)])
    _assert_reported(rs)
    assert all(r.converged.all() for r in rs), [int(r.iterations[0]) for r in rs]
    assert all(r.stable.all() for r in rs)
    used = sum(r.info["energy_minimised"] for r in rs)
    assert used >= 1 if solver == "newton" else used == 0     # the fall-back was (not) needed
    nb = len(net.boundary)
    assert all(-m.law.alpha * nb / m.averaging_length <= r.P[0, 0, 0] <= 1e-9 for r in rs)


def _compression_chord(**newton):
    import dataclasses
    net = generated(100, seed=8)
    m = NetworkRVE(net, angular=AngularSpring(K=0.05), rotation="chord", max_substeps=1)
    m.newton = dataclasses.replace(m.newton, **newton)
    return _path(m, [np.diag([1 - e, 1.0]) for e in np.linspace(0.03, 0.3, 10)])


def test_hard_case_strong_compression_chord():
    """The chord model (no energy, no minimisation fall-back) through 30 % uniaxial compression
    of a buckled 100-fibril network, without sub-steps: every step converges to a stable state
    (with the kink limit into the crossing barrier only, within 300 iterations per solve;
    see the next test)."""
    rs = _compression_chord(max_iter_stabilized=300)
    _assert_reported(rs)
    assert all(r.converged.all() for r in rs), [int(r.iterations[0]) for r in rs]
    assert all(r.stable.all() for r in rs)


def test_hard_case_strong_compression_chord_kink_limit_both_ways_stalls():
    """The same path with the kink limit on crossings out of the barrier as well
    (``kink_out = True``, the stabilised Newton's rule before) and the same 300 iterations
    per solve: it stalls beyond ~6 % at the iteration cap."""
    rs = _compression_chord(kink_out=True, max_iter_stabilized=300)
    _assert_reported(rs)
    assert not all(r.converged.all() for r in rs)


@pytest.mark.parametrize("rotation", ["chord", "energy"])
def test_hard_case_fifty_percent_extension(rotation):
    net = generated(100, seed=9)
    m = NetworkRVE(net, angular=AngularSpring(K=0.05), rotation=rotation)
    Fs = [np.diag([1 + e, 1.0]) for e in np.linspace(0.05, 0.5, 10)]
    rs = _path(m, Fs)
    assert all(r.converged.all() for r in rs), [int(r.iterations[0]) for r in rs]
    Pxx = np.array([r.P[0, 0, 0] for r in rs])
    assert np.all(np.diff(Pxx) > 0)


@pytest.mark.parametrize("rotation", ["chord", "energy"])
def test_hard_case_aligned_network_loaded_across_axis(rotation):
    net = generated(100, kappa=5.0, mean_angle=90.0, seed=10)
    m = NetworkRVE(net, angular=AngularSpring(K=0.01), rotation=rotation, max_substeps=2)
    Fs = [np.diag([1 + e, 1.0]) for e in np.linspace(0.03, 0.3, 10)]
    rs = _path(m, Fs)
    _assert_reported(rs)
    if rotation == "energy":
        assert all(r.converged.all() for r in rs), [int(r.iterations[0]) for r in rs]
    else:   # chord: the non-conservative model stalls at 12-15 % on this network (seen)
        assert sum(r.converged.all() for r in rs) >= 8
    # fibrils reorient toward the stretch: Ω_xx grows
    Oxx = [r.extras["Omega"][0, 0, 0] for r in rs if r.converged.all()]
    assert Oxx[-1] > Oxx[0]


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_first_shift_skips_the_hopeless_tries(backend):
    """An indefinite start (compressed, jittered scene-2-like network) needs a shift ≥ 1e-1:
    starting the first iteration's search at ``mu_first`` = 1e-2 finds the same shifts as the
    search from ``mu0`` = 1e-8, so the same states and iterations, with fewer factorisations."""
    from fe2_dolfinx.micro import backend as B
    from fe2_dolfinx.micro.equilibrium import minimize_energy
    if backend == "numba" and not B.numba_available():
        pytest.skip("numba not importable")
    net = generated(150, 0.3, 88.0, seed=1)
    topo = NetworkTopology(net, "energy")
    mech = NetworkMechanics(topo, ExponentialLaw(alpha=40.0, beta=6.0), AngularSpring(K=0.005),
                            backend=backend)
    Fs = [np.diag([0.97, 1.0]), np.diag([1.0, 0.96]), np.array([[1.0, 0.05], [0.0, 0.98]]),
          np.diag([0.95, 0.95])]
    x = np.stack([0.5 + (net.nodes - 0.5) @ F.T for F in Fs])
    rng = np.random.default_rng(3)
    x[:, topo.fnodes] += 2e-4 * rng.standard_normal(x[:, topo.fnodes].shape)
    ev = mech.evaluate(x, None, need_K=True)
    assert np.all(mech.factorize(ev["K"], rows=np.arange(len(x))).negative_pivots() > 0)
    old = minimize_energy(mech, x, None, NewtonOptions(mu_first=1e-8))
    new = minimize_energy(mech, x, None, NewtonOptions(mu_first=1e-2))
    assert old.converged.all() and new.converged.all()
    assert np.array_equal(old.iterations, new.iterations)
    assert np.array_equal(old.x, new.x)
    assert new.factorizations < old.factorizations


def test_stabilized_step_lands_next_to_the_barrier_kink():
    """A step of the stabilised solver that would carry a pair across its barrier angle θ_b
    (where the barrier's moment has a kink: its stiffness jumps from 0 to 2 K_b / θ_b²) is
    shortened so that the pair's linearised angle stops within ``kink_landing`` θ_b past it;
    the residual Newton and the energy descent keep the plain limits."""
    from fe2_dolfinx.micro.equilibrium import NewtonOptions, _step_scale
    net = generated(60, seed=3)
    topo = NetworkTopology(net, "chord")
    mech = NetworkMechanics(topo, ExponentialLaw(), AngularSpring(K=0.005), backend="numpy")
    x = net.nodes.reshape(1, -1).copy()
    tb = mech._theta_b
    free = np.zeros(topo.n_nodes, bool)
    free[topo.fnodes] = True
    t = int(np.flatnonzero((tb > 0) & free[topo.triples[:, 1]])[0])
    o, m, _ = topo.triples[t]
    # rotate m about o so that the pair's angle closes by 2 θ0 (linearised): a tiny step
    # that crosses θ_b by far
    a = x.reshape(-1, 2)[m] - x.reshape(-1, 2)[o]
    full = np.zeros(topo.ndof)
    full[2 * m:2 * m + 2] = 1e-6 * np.array([-a[1], a[0]]) / np.dot(a, a) ** 0.5
    dx = full[topo.fdofs][None]
    theta = np.broadcast_to(topo.theta0, (1, len(tb))).copy()
    theta[0, t] = tb[t] * 1.001                   # just outside the barrier
    dth = 1e-6 / np.linalg.norm(a)                # the linearised opening of the step
    opts = NewtonOptions()
    plain = _step_scale(topo, x, dx, opts, theta)[0]
    s = _step_scale(topo, x, dx, opts, theta, tb, opts.kink_landing)[0]
    assert plain == 1.0 and s < 0.9
    # the pair closes by s·dθ: it lands at θ_b (1 − kink_landing)
    landed = theta[0, t] - s * dth
    assert landed == pytest.approx(tb[t] * (1 - opts.kink_landing), rel=1e-9)
    assert mech.step_scale(x, dx, opts, theta, kink=False)[0] == plain


_KINK_REPLAY = Path(__file__).parent / "data" / "scene2_grip_energy_kink.npz"


def _kink_replay(kink_landing):
    import dataclasses

    from fe2_dolfinx.micro.protocol import Kinematics
    from fe2_dolfinx.micro.replay import load_replay, run_replay
    model, rec, resp = run_replay(_KINK_REPLAY)
    if kink_landing is None:
        return resp
    model.newton = dataclasses.replace(model.newton, kink_landing=kink_landing)
    H = None if rec["H"] is None else rec["H"][None]
    return model.evaluate(Kinematics(rec["F"][None], H), load_replay(_KINK_REPLAY)["state"],
                          Want(tangent=True))


def test_energy_descent_lands_at_the_barrier_kink():
    """A point of scene 2 at the paper's resolution (500 fibrils, energy rotation, at the
    top free edge next to the pulled grip, 43 % strain) whose descent stalled at the crossing
    barrier's kink, one segment in the compression barrier, to the iteration cap (its replay file, written by the
    run): with the kink limit after a shortened step it converges to a stable state."""
    resp = _kink_replay(None)
    assert bool(resp.converged[0]) and bool(resp.stable[0])
    assert int(resp.iterations[0]) < 300


@pytest.mark.slow
def test_energy_descent_without_the_kink_limit_stalls_there():
    """The same point with ``kink_landing = 0`` (the limits as they were): the iteration cap."""
    resp = _kink_replay(0.0)
    assert not bool(resp.converged[0])


def test_energy_descent_limits_only_the_way_into_the_barrier():
    """A point of the same scene whose equilibrium lies just outside θ_b (at 36 % strain, near
    the bottom free edge): with the kink limit on crossings out of the barrier as well, the
    iterates bounced across the kink to the iteration cap (measured); with the inward limit
    alone it converges, stable, in a few tens of iterations."""
    from fe2_dolfinx.micro.replay import run_replay
    _, _, resp = run_replay(Path(__file__).parent / "data" / "scene2_energy_kink_outside.npz")
    assert bool(resp.converged[0]) and bool(resp.stable[0])
    assert int(resp.iterations[0]) < 100


_STIFF_REPLAY = Path(__file__).parent / "data" / "scene2_chord_clamp_stiff_fibril.npz"


def test_chord_model_converges_beside_a_fibril_far_up_the_law():
    """A point of scene 2 at the paper's resolution with the chord model (500 fibrils, at the
    top free edge next to the clamp, X = (0.60, 4.93) mm, 14.9 % strain; its replay file,
    written by the run). One fibril there is stretched far up the exponential law (diagonal
    entry 1.2e13 beside soft modes of 0.02). With a pivot threshold relative to the largest
    diagonal entry, the soft positive pivots counted as zero, every step was shifted, and the
    point failed at the iteration cap (2400 iterations over the fall-backs; with 1000 per solve
    it ended at a state reported unstable). Judged against each row's own diagonal, it
    converges in a few tens of iterations, stable."""
    from fe2_dolfinx.micro.replay import run_replay
    _, _, resp = run_replay(_STIFF_REPLAY)
    assert bool(resp.converged[0]) and bool(resp.stable[0])
    assert int(resp.iterations[0]) < 100


_CHATTER_REPLAYS = [Path(__file__).parent / "data" / f for f in
                    ("scene2_chord_kink_chatter.npz", "scene2_chord_kink_chatter_edge.npz")]


def _chatter(path, **newton):
    import dataclasses

    from fe2_dolfinx.micro.protocol import Kinematics
    from fe2_dolfinx.micro.replay import load_replay
    from fe2_dolfinx.micro.registry import create_model
    rec = load_replay(path)
    model = create_model(rec["spec"]["name"], **rec["spec"]["params"])
    model.newton = dataclasses.replace(model.newton, **newton)
    model.max_substeps = 1
    H = None if rec["H"] is None else rec["H"][None]
    return model.evaluate(Kinematics(rec["F"][None], H), rec["state"], Want(tangent=True))


@pytest.mark.parametrize("path", _CHATTER_REPLAYS, ids=lambda p: p.stem)
def test_chord_model_converges_where_the_kink_limit_both_ways_chattered(path):
    """Two points of scene 2 at the paper's resolution with the chord model (500 fibrils;
    38.7 % strain inside the strip, and 37.9 % at the top free edge; replay files written by
    the run), each with an angular pair whose equilibrium lies at the kink of the crossing
    barrier's moment. With the kink limit into the barrier only (the default) the stabilised
    Newton converges, stable, in a few tens of iterations; with the limit both ways
    (``kink_out = True``) every step was shortened to 1e-7-3e-4 of its length, the pair
    landing on either side in turn, and both solves (from the predictor's start and from the
    mapped one) reach the iteration cap."""
    resp = _chatter(path, max_iter_stabilized=300)
    assert bool(resp.converged[0]) and bool(resp.stable[0])
    assert int(resp.iterations[0]) < 100
    both = _chatter(path, max_iter_stabilized=300, kink_out=True)
    assert not bool(both.converged[0])
    assert int(both.iterations[0]) == 2 * 300

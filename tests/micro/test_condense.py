"""Condensed tangents from a reused Newton factorisation, and the stability (inertia) report."""
import numpy as np
import pytest
import scipy.sparse as sp

import fe2_dolfinx.micro.equilibrium as eqm
from fe2_dolfinx.micro.equilibrium import (BlockLU, _factorize, _negative_pivots, condense,
                                           solve_equilibrium)
from fe2_dolfinx.micro.laws import AngularSpring
from fe2_dolfinx.micro.protocol import Kinematics, Want
from fe2_dolfinx.micro.rve import NetworkRVE, drive_modes

from _networks import chain, generated


def test_negative_pivots_count_each_blocks_negative_eigenvalues():
    """Sylvester's law of inertia on a block-diagonal matrix with known inertia per block."""
    rng = np.random.default_rng(0)
    n, negs = 25, [0, 3, 0, 1, 7]
    blocks = []
    for k in negs:
        Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
        w = rng.uniform(0.5, 2.0, n)
        w[:k] *= -1
        B = Q @ np.diag(w) @ Q.T
        blocks.append(sp.csc_matrix(np.where(np.abs(B) > 0.05, B, 0.0) + 0 * B))
    A = sp.block_diag(blocks).tocsc()
    expect = [int(np.sum(np.linalg.eigvalsh(b.toarray()) < 0)) for b in blocks]
    got = _negative_pivots(_factorize(A), len(blocks), n)
    known = got >= 0
    assert known.sum() >= 3                        # symmetric pivoting for most blocks
    assert np.array_equal(got[known], np.array(expect)[known])


def _warm_solve(rotation, n=6, seed=4, backend="numpy"):
    net = generated(80, seed=seed)
    rve = NetworkRVE(net, angular=AngularSpring(K=0.05), rotation=rotation, cap="macro",
                     backend=backend)
    F0 = np.diag([1.03, 0.99])
    r0 = rve.evaluate(Kinematics(F0[None]), rve.initial_state(1), Want(tangent=True))
    assert r0.converged.all()
    state = r0.state.take(np.zeros(n, int))
    rng = np.random.default_rng(seed)
    F = F0 + rng.uniform(-2e-3, 2e-3, (n, 2, 2))
    theta = np.zeros((n, 12))
    theta[:, :4] = (F - np.eye(2)).reshape(n, 4)
    cap, dcap_dF = rve._caps(F)
    x0 = rve._initial_guess(F, None, theta, state, np.arange(n))
    eq = solve_equilibrium(rve.mech, x0, cap, rve.newton, theta_ref=rve.state_angles(state))
    assert eq.converged.all() and eq.iterations.min() >= 1
    M = drive_modes(rve.Y_b, rve.averaging_length, False)
    dcap = np.zeros((n, 4))
    dcap[:] = dcap_dF.reshape(n, 4)
    return rve, eq, M, cap, dcap


@pytest.mark.parametrize("rotation", ["chord", "energy"])
def test_reused_factorisation_gives_the_fresh_tangent(rotation, monkeypatch):
    """Reference backend: condense(eq=...) refines the last Newton iterate's factorisation
    against the exact K_ii(x*): no new factorisation, and the same sensitivities as a fresh factorisation at x*
    to the refinement tolerance (1e-10 per column) times the conditioning (seen: ≤ 1e-10)."""
    rve, eq, M, cap, dcap = _warm_solve(rotation)
    fresh = condense(rve.mech, eq.x, M, cap, dcap, theta_ref=eq.theta)
    calls = []
    real = eqm._factorize
    monkeypatch.setattr(eqm, "_factorize", lambda A, *a, **k: calls.append(A.shape) or real(A, *a, **k))
    reused = condense(rve.mech, eq.x, M, cap, dcap, theta_ref=eq.theta, eq=eq)
    assert calls == []
    assert fresh[3].all() and reused[3].all()
    for a, b in zip(fresh[:2], reused[:2]):
        assert np.max(np.abs(a - b)) <= 1e-8 * np.max(np.abs(a))
    assert np.array_equal(fresh[2], reused[2])      # the same internal forces


def test_refinement_falls_back_to_a_fresh_factorisation(monkeypatch):
    """Reference backend: a factorisation far from K_ii(x*) does not contract: condense must
    factorise afresh."""
    rve, eq, M, cap, dcap = _warm_solve("energy")
    fresh = condense(rve.mech, eq.x, M, cap, dcap, theta_ref=eq.theta)
    # replace the cached factorisation by that of a badly wrong matrix (K_ii scaled by 1/10)
    topo = rve.topo
    vals = eq.K[:, topo.kslice("ii")]
    for j, (lu, pts) in enumerate(eq.factors.entries):
        if lu is not None:
            eq.factors.entries[j][0] = BlockLU(topo, 0.1 * vals[pts])
    calls = []
    real = eqm._factorize
    monkeypatch.setattr(eqm, "_factorize", lambda A, *a, **k: calls.append(A.shape) or real(A, *a, **k))
    reused = condense(rve.mech, eq.x, M, cap, dcap, theta_ref=eq.theta, eq=eq)
    assert len(calls) == 1
    for a, b in zip(fresh[:2], reused[:2]):
        assert np.max(np.abs(a - b)) <= 1e-8 * np.max(np.abs(a))


def test_stability_of_a_compressed_straight_fibril():
    """Two segments in a line, the middle node free. Compressed (λ = 0.97: T = -6.5 with the
    default law) the straight state is an equilibrium by symmetry; its lateral stiffness is
    2T/ℓ = -26.8 (ℓ = 0.485) plus the angular spring's K (2/ℓ)² = 17 K: unstable with K = 0
    and K = 1, stable with K = 10. In tension it is stable with K = 0."""
    F = np.array([np.diag([0.97, 1.0]), np.diag([1.05, 1.0])])
    out = {}
    for K in (0.0, 1.0, 10.0):
        m = NetworkRVE(chain(2), angular=AngularSpring(K=K), rotation="energy", cap=None,
                       leave_saddles=False)          # the verdict on the state Newton found
        r = m.evaluate(Kinematics(F), m.initial_state(2), Want(tangent=True))
        assert r.converged.all()
        out[K] = r.stable
    assert out[0.0].tolist() == [False, True]
    assert out[1.0].tolist() == [False, True]
    assert out[10.0].tolist() == [True, True]
    # the chord model (not conservative) is judged by the pivots of its LDU: the fibril in
    # tension is stable
    m = NetworkRVE(chain(2), angular=AngularSpring(K=1.0), rotation="chord", cap=None)
    r = m.evaluate(Kinematics(F), m.initial_state(2), Want(tangent=True))
    assert r.stable is not None and r.converged[1] and r.stable[1]


def test_stable_reported_on_a_generated_network_in_tension():
    net = generated(60, seed=2)
    m = NetworkRVE(net, angular=AngularSpring(K=0.05), rotation="energy")
    r = m.evaluate(Kinematics(np.diag([1.05, 1.0])[None]), m.initial_state(1), Want(tangent=True))
    assert r.converged.all() and r.stable.all()


def _warm_H_residual(predictor_H, dH_scale=1.0, n=8):
    """Scaled residual of the predictor's guess for a warm step that changes F and H."""
    net = generated(100, 0.3, 88.0, seed=1)
    rve = NetworkRVE(net, angular=AngularSpring(K=0.005), rotation="energy",
                     averaging_length=0.1, predictor_H=predictor_H)
    F0 = np.array([[1.1, 0.02], [0.0, 0.97]])
    H0 = np.zeros((1, 2, 2, 2))
    H0[0, 0, 0, 0], H0[0, 1, 0, 1], H0[0, 1, 1, 0] = 0.3, -0.2, -0.2
    r = rve.evaluate(Kinematics(F0[None], H0), rve.initial_state(1), Want(tangent=False))
    r = rve.evaluate(Kinematics(F0[None], H0), r.state, Want(tangent=True))
    st = r.state.take(np.zeros(n, int))
    rng = np.random.default_rng(0)
    F = F0 + rng.uniform(-1e-3, 1e-3, (n, 2, 2))
    H = H0 + dH_scale * rng.uniform(-1e-2, 1e-2, (n, 2, 2, 2))
    H = 0.5 * (H + H.transpose(0, 1, 3, 2))
    theta = np.concatenate([(F - np.eye(2)).reshape(n, 4), H.reshape(n, 8)], axis=1)
    x0 = rve._initial_guess(F, H, theta, st, np.arange(n))
    ev = rve.mech.evaluate(x0, rve._caps(F)[0], need_K=False, theta_ref=rve.state_angles(st))
    return st["Y"].shape[2], np.median(eqm._residual_norm(rve.mech, ev["g"], ev["T"]))


def test_predictor_keeps_the_H_columns_once_driven_by_H():
    """Driven by F alone the state keeps 4 columns of dx/dθ; driven by H, 12, and the
    predictor is then better than moving the free nodes affinely with ΔH (measured on the tiny
    Case-3 wound scene: the affine guess cost 10× in fall-backs)."""
    m = NetworkRVE(generated(40, seed=1), angular=AngularSpring(K=0.05))
    F = np.diag([1.03, 1.0])[None]
    assert m.evaluate(Kinematics(F), m.initial_state(1), Want(tangent=True)).state["Y"].shape[2] == 4
    # with the H columns the guess is exact to first order in ΔH: ΔH adds nothing to the
    # residual left by ΔF's second-order part (r0); the affine guess adds an O(ΔH) error
    # (seen: r0 = 4.9e-3; ΔH scale 3: 4.9e-3 with, 1.9e-2 without the H columns)
    _, r0 = _warm_H_residual(True, dH_scale=0.0)
    m12, r12 = _warm_H_residual(True, dH_scale=3.0)
    m4, r4 = _warm_H_residual(False, dH_scale=3.0)
    assert (m12, m4) == (12, 4)
    assert r12 < 1.1 * r0 and r4 > 2.0 * r12, (r0, r12, r4)


def test_stable_flag_matches_the_eigenvalues_of_K_ii():
    """The inertia read from the factorisation agrees with dense eigenvalues of K_ii at the
    converged states of a small soft network (K = 0.005) under tension, shear and compression
    (some of which Newton finds at saddle points: the check must see both verdicts)."""
    net = generated(60, seed=2)
    m = NetworkRVE(net, angular=AngularSpring(K=0.005), rotation="energy", cap=None,
                   leave_saddles=False, solver="newton")  # keep Newton's saddles: both verdicts
    Fs = np.array([np.diag([1.05, 1.0]), [[1.0, 0.05], [0.0, 1.0]], np.diag([0.99, 1.0]),
                   np.diag([0.98, 1.0]), np.diag([1.0, 0.98]), np.diag([0.98, 0.98]),
                   np.diag([1.03, 0.97]), np.diag([1.05, 0.95])])
    r = m.evaluate(Kinematics(Fs), m.initial_state(len(Fs)), Want(tangent=True))
    topo = m.topo
    x = m._initial_guess(Fs, None, r.state["theta"], r.state, np.arange(len(Fs)), predictor=False)
    ev = m.mech.evaluate(x, None, theta_ref=m.state_angles(r.state))
    vals = ev["K"][:, topo.kslice("ii")]
    expect = [bool(np.linalg.eigvalsh(topo.block_matrix("ii", v).toarray()).min() > 0) for v in vals]
    conv = r.converged
    assert conv.sum() >= 6
    assert r.stable[conv].tolist() == np.array(expect)[conv].tolist()
    assert 0 < np.sum(np.array(expect)[conv]) < conv.sum()      # both verdicts occur


def test_minimize_energy_leaves_a_saddle_for_the_buckled_minimum():
    """Compressed straight fibril (two segments, λ = 0.97, K = 1: laterally unstable, see
    above). From a slightly bent start, residual-based Newton returns to the straight saddle;
    energy minimisation descends to a bent, stable equilibrium with lower energy."""
    from fe2_dolfinx.micro.equilibrium import NewtonOptions, minimize_energy
    m = NetworkRVE(chain(2), angular=AngularSpring(K=1.0), rotation="energy", cap=None)
    x0 = np.array([[[0.015, 0.5], [0.5, 0.5 + 1e-3], [0.985, 0.5]]])
    opts = NewtonOptions(rtol=1e-11)
    newton = solve_equilibrium(m.mech, x0, None, opts)
    emin = minimize_energy(m.mech, x0, None, opts)
    assert newton.converged.all() and emin.converged.all()
    assert abs(newton.x[0, 1, 1] - 0.5) < 1e-8                 # straight: the saddle
    assert abs(emin.x[0, 1, 1] - 0.5) > 0.02                   # bent
    for eq, want in ((newton, 1), (emin, 0)):
        vals = eq.K[:, m.topo.kslice("ii")]
        assert int(np.sum(np.linalg.eigvalsh(m.topo.block_matrix("ii", vals[0]).toarray()) < 0)) == want
    with pytest.raises(Exception, match="chord"):
        minimize_energy(NetworkRVE(chain(2), rotation="chord").mech, x0)


def test_leave_saddles_replaces_a_saddle_by_the_buckled_minimum():
    """leave_saddles: the compressed straight fibril (K = 1, λ = 0.97) that Newton leaves at
    the straight saddle ends bent and stable, with a lower compressive stress and a tangent
    that matches central differences on the bent branch (off by default)."""
    from fe2_dolfinx.micro.equilibrium import NewtonOptions
    # tight equilibria: the central differences below divide their error by h
    kw = dict(angular=AngularSpring(K=1.0), rotation="energy", cap=None,
              newton=NewtonOptions(rtol=1e-13))
    m0 = NetworkRVE(chain(2), **kw)
    m1 = NetworkRVE(chain(2), leave_saddles=True, **kw)
    F = np.diag([0.97, 1.0])[None]
    r0 = m0.evaluate(Kinematics(F), m0.initial_state(1), Want(tangent=True))
    r1 = m1.evaluate(Kinematics(F), m1.initial_state(1), Want(tangent=True))
    assert r0.converged[0] and not r0.stable[0] and r0.info["saddles_left"] == 0
    assert r1.converged[0] and r1.stable[0] and r1.info["saddles_left"] == 1
    y0 = r0.state["x"].reshape(-1, 2)[0, 1]
    y1 = r1.state["x"].reshape(-1, 2)[0, 1]
    assert abs(y0 - 0.5) < 1e-8 and abs(y1 - 0.5) > 0.02        # straight vs bent
    assert r1.P[0, 0, 0] < 0 and abs(r1.P[0, 0, 0]) < abs(r0.P[0, 0, 0])
    # the tangent at the bent state = central differences from it (same branch); error
    # O(h²) from the third derivative plus rtol·α/h from the equilibria
    h = 1e-5
    fd = np.zeros((2, 2, 2, 2))
    for k in range(2):
        for L in range(2):
            dF = np.zeros((1, 2, 2))
            dF[0, k, L] = h
            Pp = m1.evaluate(Kinematics(F + dF), r1.state, Want()).P[0]
            Pm = m1.evaluate(Kinematics(F - dF), r1.state, Want()).P[0]
            fd[:, :, k, L] = (Pp - Pm) / (2 * h)
    err = np.abs(r1.dPdF[0] - fd).max() / np.abs(fd).max()
    assert err <= 1e-7, err         # seen: 1.7e-10


def test_leave_saddles_on_a_generated_network():
    """On the soft 60-fibril network where Newton stops at saddles (test above), every
    converged point ends stable (checked against dense eigenvalues) and no point is lost."""
    net = generated(60, seed=2)
    m = NetworkRVE(net, angular=AngularSpring(K=0.005), rotation="energy", cap=None,
                   leave_saddles=True, solver="newton")
    Fs = np.array([np.diag([0.99, 1.0]), np.diag([0.98, 1.0]), np.diag([1.0, 0.98]),
                   np.diag([0.98, 0.98]), np.diag([1.03, 0.97]), np.diag([1.05, 0.95])])
    m0 = NetworkRVE(net, angular=AngularSpring(K=0.005), rotation="energy", cap=None,
                    leave_saddles=False, solver="newton")
    r0 = m0.evaluate(Kinematics(Fs), m0.initial_state(len(Fs)), Want(tangent=True))
    r = m.evaluate(Kinematics(Fs), m.initial_state(len(Fs)), Want(tangent=True))
    assert np.sum(r0.converged & ~r0.stable) >= 1                # there were saddles
    assert r.converged.sum() >= r0.converged.sum()
    assert np.all(r.stable[r.converged])
    assert r.info["saddles_left"] == int(np.sum(r0.converged & ~r0.stable & r.converged))
    topo = m.topo
    x = m._initial_guess(Fs, None, r.state["theta"], r.state, np.arange(len(Fs)), predictor=False)
    ev = m.mech.evaluate(x, None, theta_ref=m.state_angles(r.state))
    vals = ev["K"][:, topo.kslice("ii")]
    for p in np.flatnonzero(r.converged):
        assert np.linalg.eigvalsh(topo.block_matrix("ii", vals[p]).toarray()).min() > 0, p


def test_leave_saddles_retries_a_push_that_crosses_segments(monkeypatch):
    """A push large enough to take segments past their angular neighbours (an invalid start for
    the minimisation) is retried 10 and 100 times smaller: with a push of 0.5 mean segment
    lengths (invalid at some of the saddles, checked) the points still leave their saddles
    (seen on 500-fibril networks of scene 2 with the default push, at pairs with tiny angles)."""
    import fe2_dolfinx.micro.rve as R
    from fe2_dolfinx.micro.equilibrium import NewtonOptions
    net = generated(60, seed=2)
    # Newton without the angular-gap step limit stops at saddles on these compressions
    kw = dict(angular=AngularSpring(K=0.005), rotation="energy", cap=None, solver="newton",
              newton=NewtonOptions(max_gap_closure=0.0))
    Fs = np.array([np.diag([0.98, 1.0]), np.diag([1.0, 0.98]), np.diag([0.98, 0.98])])
    m0 = NetworkRVE(net, leave_saddles=False, **kw)
    r0 = m0.evaluate(Kinematics(Fs), m0.initial_state(len(Fs)), Want(tangent=True))
    sad = np.flatnonzero(r0.converged & ~r0.stable)
    assert len(sad) >= 1
    # the first push at 0.5 mean segment lengths is invalid somewhere
    topo = m0.topo
    x = m0._initial_guess(Fs, None, r0.state["theta"], r0.state, np.arange(len(Fs)), predictor=False)
    push = np.random.default_rng(R.SADDLE_SEED).uniform(-1.0, 1.0, x[sad][:, topo.fnodes].shape)
    xs = x[sad].copy()
    xs[:, topo.fnodes] += 0.5 * np.mean(topo.L0) * push
    g = m0.mech.evaluate(xs, None, need_K=False, theta_ref=m0.state_angles(r0.state)[sad])["g"]
    assert np.any(~np.all(np.isfinite(g), axis=1))
    monkeypatch.setattr(R, "SADDLE_KICK", 0.5)
    m = NetworkRVE(net, leave_saddles=True, **kw)
    r = m.evaluate(Kinematics(Fs), m.initial_state(len(Fs)), Want(tangent=True))
    assert r.info["saddles_left"] == len(sad)
    assert np.all(r.stable[r.converged]) and r.converged.sum() >= r0.converged.sum()


def test_factor_cache_keeps_at_most_its_block_budget():
    """Factorisations referenced by few points but holding many blocks go first; the newest
    (the points active now) always stays."""
    fc = eqm.FactorCache(4, nf=3, max_blocks=8)
    for k, pts in enumerate(([0, 1, 2, 3], [1, 2, 3], [2, 3], [3])):
        fc.add(f"lu{k}", np.array(pts))
    # 4 + 3 + 2 + 1 = 10 blocks > 8: entry 0 (4 blocks for point 0 alone) is dropped
    assert fc.live_blocks() == 6 and fc.dropped == 1
    assert fc.owner.tolist() == [-1, 1, 2, 3] and fc.entries[0][0] is None
    fc.add("lu4", np.array([3]))                    # entry 3 unreferenced now: freed anyway
    assert fc.entries[3][0] is None and fc.live_blocks() == 6


def test_capped_factor_cache_gives_the_same_tangent(monkeypatch):
    """Points converging at different iterations keep many factorisations alive (memory); with
    a budget of one block per point some are dropped and those points are factorised afresh in
    condense: the same sensitivities as a fresh factorisation (tolerance as above)."""
    net = generated(80, seed=4)
    rve = NetworkRVE(net, angular=AngularSpring(K=0.05), rotation="energy", cap="macro",
                     backend="numpy")         # the factor cache is the reference's
    F0 = np.diag([1.03, 0.99])
    r0 = rve.evaluate(Kinematics(F0[None]), rve.initial_state(1), Want(tangent=True))
    n = 10
    state = r0.state.take(np.zeros(n, int))
    # boundary moves from 1e-6 to 3e-2: the points need from 1 to many iterations
    F = F0 + np.geomspace(1e-6, 3e-2, n)[:, None, None] * np.array([[1.0, 0.4], [0.2, -0.6]])
    theta = np.zeros((n, 12))
    theta[:, :4] = (F - np.eye(2)).reshape(n, 4)
    cap, dcap_dF = rve._caps(F)
    x0 = rve._initial_guess(F, None, theta, state, np.arange(n))
    monkeypatch.setattr(eqm, "FACTOR_BLOCKS_PER_POINT", 1)
    monkeypatch.setattr(eqm, "FACTOR_BLOCKS_MIN", 1)
    eq = solve_equilibrium(rve.mech, x0, cap, rve.newton, theta_ref=rve.state_angles(state))
    assert eq.converged.all() and len(set(eq.iterations.tolist())) >= 3
    assert eq.factors.live_blocks() <= n and eq.factors.dropped >= 1
    M = drive_modes(rve.Y_b, rve.averaging_length, False)
    dcap = dcap_dF.reshape(n, 4)
    fresh = condense(rve.mech, eq.x, M, cap, dcap, theta_ref=eq.theta)
    reused = condense(rve.mech, eq.x, M, cap, dcap, theta_ref=eq.theta, eq=eq)
    assert fresh[3].all() and reused[3].all()
    for a, b in zip(fresh[:2], reused[:2]):
        assert np.max(np.abs(a - b)) <= 1e-8 * np.max(np.abs(a))


def _graded_spd(n=40, seed=2):
    """A symmetric positive definite tridiagonal matrix whose diagonal spans 1e13 (one fibril
    far up the exponential law) down to 0.02 (a soft angular mode), as at scene 2's clamp:
    smallest eigenvalue about 0.01, condition number about 1e15."""
    rng = np.random.default_rng(seed)
    d = 10.0 ** rng.uniform(-1.7, 13.0, n)
    d[[0, n // 2]] = [1e13, 0.02]
    off = 0.3 * np.sqrt(d[:-1] * d[1:]) * rng.uniform(-1, 1, n - 1)   # diagonally dominant
    A = sp.diags([off, d, off], [-1, 0, 1], format="csr")
    return A


def test_soft_positive_pivots_beside_a_stiff_row_count_as_positive():
    """Each pivot is judged against its own row's diagonal: a soft mode of 0.02 beside a
    diagonal entry of 1e13 is positive (a threshold of 1e-13 of the matrix's largest diagonal
    counted it as zero, and the chord model's stabilised Newton shifted every step of such a
    point: 2400 iterations, failed). Both backends' factorisations; a negative shift of the
    soft row makes it indefinite, which both report."""
    from fe2_dolfinx.micro.ldl import BatchedLDL, Symbolic
    A = _graded_spd()
    n = A.shape[0]
    assert np.linalg.eigvalsh(A.toarray()).min() > 0
    assert 0.02 / 1e13 < 1e-13            # below the old threshold, 1e-13 of the largest entry
    sym = Symbolic(np.arange(n), A.indptr, A.indices, np.arange(A.nnz))
    B = A.tolil()
    B[n // 2, n // 2] = -0.02
    B = B.tocsr()
    assert np.sum(np.linalg.eigvalsh(B.toarray()) < 0) == 1
    for M, neg in ((A, 0), (B, 1)):
        lu = _factorize(M.tocsc(), diag_pivot_thresh=0.0, order="NATURAL")
        assert _negative_pivots(lu, 1, n, diag=M.diagonal())[0] == neg
        for lanes in (1, 16):       # the compiled kernel's few-lane and vectorised loops
            lu = BatchedLDL(sym, np.tile(M.data, (lanes, 1)), 0, True)
            assert np.all(lu.negative_pivots() == neg)

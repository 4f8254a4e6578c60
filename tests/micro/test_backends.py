"""The compiled (numba) micro engine against the numpy reference: the same answers.

Tolerances (relative to the largest entry of the compared array):

* assembly (forces g, stiffness K, segment forces, angles): the compiled kernels do the same
  floating-point operations in the same summation order as the reference's sparse sums, so
  they agree to a few ulps: 1e-13.
* equilibria (P, Q) and iteration counts: both backends take the same Newton steps; their
  linear solves differ only by round-off (SuperLU against the batched LDLᵀ, ~ε κ(K_ii) of each
  step, κ ≈ 4e7 at 500 fibrils), and the final steps are tiny, so the converged states agree
  far below the Newton tolerance (seen: P to 2e-13): 1e-11. Iteration counts and the
  converged / stable verdicts must be identical.
* tangents: the reference refines its last Newton factorisation to REFINE_TOL = 1e-10 per
  column (``equilibrium.REFINE_TOL``); the compiled backend factorises afresh at the solution:
  they agree to that tolerance, 2e-10 (seen: 4e-12).
"""
import logging

import numpy as np
import pytest

from fe2_dolfinx.micro import backend as B
from fe2_dolfinx.micro.clean import clean_network
from fe2_dolfinx.micro.conformance import check_micro_model
from fe2_dolfinx.micro.equilibrium import NetworkMechanics, NetworkTopology
from fe2_dolfinx.micro.laws import AngularSpring, ExponentialLaw, LinearLaw
from fe2_dolfinx.micro.network import load_network
from fe2_dolfinx.micro.protocol import Kinematics, Want
from fe2_dolfinx.micro.rve import NetworkRVE

from _networks import chain, generated, lattice

pytestmark = pytest.mark.skipif(not B.numba_available(), reason="numba not importable")

ASSEMBLY_RTOL = 1e-13
STATE_RTOL = 1e-11
TANGENT_RTOL = 2e-10


def _rel(a, b):
    a, b = np.asarray(a), np.asarray(b)
    scale = np.max(np.abs(a), initial=0.0)
    return float(np.max(np.abs(a - b), initial=0.0) / (scale if scale > 0 else 1.0))


def _pair(net, **kw):
    return {b: NetworkRVE(net, backend=b, **kw) for b in ("numpy", "numba")}


def _perturbed(net, n, scale, seed, F=None):
    rng = np.random.default_rng(seed)
    X = net.nodes if F is None else 0.5 + (net.nodes - 0.5) @ np.asarray(F).T
    return X[None] + scale * rng.standard_normal((n,) + net.nodes.shape)


NETWORKS = {
    "generated-100": lambda: generated(100, seed=7),
    "scene2-like-150": lambda: generated(150, 0.3, 88.0, seed=1),
    "lattice-6": lambda: lattice(6),
    "chain-4": lambda: chain(4),
}


@pytest.mark.parametrize("rotation", ["energy", "chord", "none"])
@pytest.mark.parametrize("name", sorted(NETWORKS))
def test_assembly_is_the_reference(name, rotation):
    net = NETWORKS[name]()
    topo = NetworkTopology(net, rotation)
    ang = AngularSpring(K=0.3, theta_barrier=0.2)   # a wide barrier: some pairs inside it
    mechs = {b: NetworkMechanics(topo, ExponentialLaw(), None if rotation == "none" else ang,
                                 backend=b) for b in ("numpy", "numba")}
    assert mechs["numba"].compiled and not mechs["numpy"].compiled
    x = _perturbed(net, 5, 3e-4, seed=1, F=np.diag([1.04, 0.98]))
    cap = np.array([1.02, 1.05, np.inf, 1.2, 1.01])          # some segments beyond the cap
    for need_K in (True, False):
        ref = mechs["numpy"].evaluate(x, cap, need_K=need_K)
        got = mechs["numba"].evaluate(x, cap, need_K=need_K)
        assert np.array_equal(ref["valid"], got["valid"])
        ok = ref["valid"]
        assert ok.sum() >= 3
        for k in ("g", "T", "theta"):
            assert _rel(ref[k][ok], got[k][ok]) <= ASSEMBLY_RTOL, k
        assert np.all(np.isnan(got["g"][~ok]))
        if name == "generated-100" and rotation != "none":      # the barrier is exercised
            assert np.sum(ref["theta"] < mechs["numpy"]._theta_b) >= 2
        if need_K:
            assert _rel(ref["K"][ok], got["K"][ok]) <= ASSEMBLY_RTOL


def test_linear_law_and_no_cap_compile_too():
    net = lattice(5)
    topo = NetworkTopology(net, "energy")
    mechs = {b: NetworkMechanics(topo, LinearLaw(k=3.0), AngularSpring(K=0.1), backend=b)
             for b in ("numpy", "numba")}
    assert mechs["numba"].compiled
    x = _perturbed(net, 3, 0.01, seed=2)
    ref, got = (mechs[b].evaluate(x, None) for b in ("numpy", "numba"))
    assert _rel(ref["g"], got["g"]) <= ASSEMBLY_RTOL and _rel(ref["K"], got["K"]) <= ASSEMBLY_RTOL


def test_a_law_that_is_not_compiled_runs_on_the_reference():
    """A user's own law object: the compiled kernels do not know it; the reference runs it."""
    class Cubic:
        force_scale = 1.0

        def force(self, lam, cap=None):
            lam = np.asarray(lam, float)
            return (lam - 1.0) ** 3 + (lam - 1.0), 3 * (lam - 1.0) ** 2 + 1.0

    m = NetworkRVE(chain(3), law=Cubic(), backend="numba")
    assert m.backend == "numpy"
    r = m.evaluate(Kinematics(np.diag([1.1, 1.0])[None]), m.initial_state(1), Want())
    assert r.converged.all()


def _factor_pair(net, rotation, x):
    topo = NetworkTopology(net, rotation)
    mechs = {b: NetworkMechanics(topo, ExponentialLaw(), AngularSpring(K=0.01), backend=b)
             for b in ("numpy", "numba")}
    ev = mechs["numpy"].evaluate(x, None)
    assert ev["valid"].all()            # no segment past its neighbour: a finite stiffness
    K = ev["K"][:, topo.kslice("ii")]
    return topo, mechs, np.ascontiguousarray(K)


@pytest.mark.parametrize("rotation", ["energy", "chord"])
def test_batched_factorisation_solves_and_counts_inertia(rotation):
    """Compiled LDLᵀ (LDU for the chord model) against dense algebra: the solution of 1 and of
    several right-hand sides, and the inertia (negative eigenvalues) of each point, including
    points in compression (indefinite K_ii) and for 1, few and many points per batch."""
    net = generated(60, seed=2)
    rng = np.random.default_rng(3)
    for n, F in ((1, np.diag([1.03, 1.0])), (5, np.diag([0.97, 0.99])), (12, np.diag([1.02, 0.98]))):
        x = _perturbed(net, n, 3e-4, seed=n, F=F)
        topo, mechs, K = _factor_pair(net, rotation, x)
        lu = mechs["numba"].factorize(K.copy())
        assert not lu.singular.any()
        rhs = rng.standard_normal((n, topo.nf, 3))
        X = lu.solve(rhs)
        X1 = lu.solve(rhs[:, :, 0])
        for p in range(n):
            # backward error |A x - b| / (|A| |x| + |b|): a few ulps times the fill for a stable
            # factorisation, whatever the conditioning (K = 0.01: soft, κ up to ~1e10)
            A = topo.block_matrix("ii", K[p]).toarray()
            nA = np.abs(A).sum(axis=1).max()
            for Xp, bp in ((X[p], rhs[p]), (X1[p][:, None], rhs[p][:, :1])):
                r = np.abs(A @ Xp - bp).max() / (nA * np.abs(Xp).max() + np.abs(bp).max())
                assert r <= 1e-13, (p, r)
            assert np.array_equal(np.isfinite(X[p]), np.ones_like(X[p], bool))
        if rotation == "energy":
            neg = lu.negative_pivots()
            expect = [int(np.sum(np.linalg.eigvalsh(topo.block_matrix("ii", K[p]).toarray()) < 0))
                      for p in range(n)]
            assert neg.tolist() == expect
        else:   # the chord model's LDU: its pivot signs are those of the reference's LU
            # (SuperLU's U diagonal, where it took no off-diagonal pivot)
            ref = mechs["numpy"].factorize(K.copy()).negative_pivots()
            known = ref >= 0
            assert known.any() and np.array_equal(lu.negative_pivots()[known], ref[known])
        # a subset of points solved alone gives the same as in the batch (to round-off: few
        # points take the scalar loops, many the vectorised ones)
        sub = np.arange(n)[::2]
        assert _rel(X[sub], lu.solve(rhs[sub], sub)) <= 1e-12


def test_fused_factorisation_is_the_column_by_column_one():
    """The symmetric factorisation of many points fuses the updates of a supernode's columns
    (``ldl._numeric_fused``); it must give bitwise the factors of the column-by-column kernel
    (``ldl._numeric``): the same operations in the same order. 12 points take the fused path
    (≥ FEW_LANES)."""
    from fe2_dolfinx.micro import ldl
    net = generated(60, seed=2)
    x = _perturbed(net, 12, 3e-4, seed=12, F=np.diag([1.02, 0.98]))
    topo, mechs, K = _factor_pair(net, "energy", x)
    sym = topo.ldl_symbolic
    assert np.max(sym.run_len) >= 2                  # there are runs to fuse
    lu = mechs["numba"].factorize(K.copy())
    assert lu.npts >= ldl.FEW_LANES
    T = np.ascontiguousarray(K[:, :sym.n_data].T)
    Lx, D = np.empty((sym.nnz_L, 12)), np.empty((sym.n, 12))
    Dinv, sing = np.empty_like(D), np.zeros(12, np.bool_)
    ldl._numeric(T, sym.up_ptr, sym.up_idx, sym.pos_up, sym.pos_lo, sym.pos_diag, sym.Lp,
                 sym.Li, sym.sched_ptr, sym.sched_col, sym.sched_slot, True, Lx, Lx, D, Dinv,
                 sing)
    assert np.array_equal(lu.Lx, Lx) and np.array_equal(lu.D, D)
    assert not sing.any() and not lu.singular.any()


@pytest.mark.parametrize("rotation", ["energy", "chord"])
def test_few_points_kernel_is_the_loop_one(rotation):
    """Below FEW_LANES points a batch is factorised one point at a time by the scalar kernels
    (``ldl._numeric_lanes``: the fused LDLᵀ, or the LDU, on each point's contiguous data); the
    factors, pivots, their scale and the singular flags must be bitwise those of the loops over
    few points in ``ldl._numeric`` (the same operations in the same order), with a shift on
    some points and one exactly singular point among the rows taken."""
    from fe2_dolfinx.micro import ldl
    net = generated(60, seed=2)
    x = _perturbed(net, 9, 3e-4, seed=9, F=np.diag([1.02, 0.98]))
    topo, mechs, K = _factor_pair(net, rotation, x)
    sym = topo.ldl_symbolic
    symmetric = rotation == "energy"
    if symmetric:
        assert np.max(sym.run_len) >= 4              # the fused runs of four columns are used
        assert sym.pair.sum() >= sym.n // 4          # and rows factorised two at a time
    b = topo.blocks["ii"]
    r = np.repeat(np.arange(topo.nf), np.diff(b["indptr"]))
    K[4, (r == 7) | (b["indices"] == 7)] = 0.0       # point 4: row and column 7 zero
    for rows in ([3], [4, 0], [8, 1, 4, 6, 2, 5, 0],
                 np.resize([7, 2, 4, 0, 8], ldl.FEW_LANES - 1)):    # the most one at a time
        rows = np.array(rows)
        assert len(rows) < ldl.FEW_LANES
        shift = np.where(np.arange(len(rows)) % 2 == 1, 0.37, 0.0)
        lu = ldl.BatchedLDL(sym, K, 0, symmetric, rows=rows, shift=shift)
        T = np.ascontiguousarray(K[rows, :sym.n_data].T)
        T[sym.pos_diag] += shift[None, :]
        k = len(rows)
        Lx, Ux = np.empty((sym.nnz_L, k)), np.empty((sym.nnz_L, k))
        D, Dinv, sing = np.empty((sym.n, k)), np.empty((sym.n, k)), np.zeros(k, np.bool_)
        ldl._numeric(T, sym.up_ptr, sym.up_idx, sym.pos_up, sym.pos_lo, sym.pos_diag, sym.Lp,
                     sym.Li, sym.sched_ptr, sym.sched_col, sym.sched_slot, symmetric, Lx,
                     Lx if symmetric else Ux, D, Dinv, sing)
        assert np.array_equal(lu.singular, sing) and sing.any() == (4 in rows)
        same = lambda a, b: np.array_equal(a, b, equal_nan=True)    # noqa: E731
        assert same(lu.Lx, Lx) and same(lu.D, D) and same(lu.Dinv, Dinv)
        if not symmetric:
            assert same(lu.Ux, Ux)
        assert np.array_equal(lu.pivot_scale, np.abs(T[sym.pos_diag]))
        _check_few_solves(lu, sym, np.arange(k), k)
    # a few lanes of a batch of FEW_LANES + 1 (the 9 points, some twice: the vectorised
    # factorisation; the solves one at a time)
    lu = ldl.BatchedLDL(sym, K, 0, symmetric,
                        rows=np.resize([0, 1, 2, 3, 5, 6, 7, 8, 4], ldl.FEW_LANES + 1))
    assert lu.lanes > lu.npts                        # padded: the vectorised kernels
    _check_few_solves(lu, sym, np.array([7, 2, 8, 5]), 4)


@pytest.mark.parametrize("rotation", ["energy", "chord"])
def test_a_stopped_factorisation_gives_the_same_verdicts(rotation):
    """``stop_tol`` (the shift search): below FEW_LANES points a point stops at its first
    non-positive pivot. Every point's verdict (positive definite or not) is that of the full
    factorisation; a point that is positive definite gets the same factors and solutions bit
    for bit; a stopped one reports −1 and NaN solutions; a batch of FEW_LANES points or more
    ignores the stop."""
    from fe2_dolfinx.micro import ldl
    from fe2_dolfinx.micro.equilibrium import PIVOT_TOL
    net = generated(60, seed=2)
    x = _perturbed(net, 9, 3e-4, seed=9, F=np.diag([1.02, 0.98]))
    topo, mechs, K = _factor_pair(net, rotation, x)
    sym = topo.ldl_symbolic
    symmetric = rotation == "energy"
    d = np.abs(K[:, topo.diag_ii]).max()
    # shifts: a large negative one (indefinite early), none, a small negative one, a large
    # positive one (definite)
    shift = np.array([-0.5 * d, 0.0, -1e-3 * d, 2.0 * d])
    rows = np.array([0, 3, 5, 7])
    full = ldl.BatchedLDL(sym, K, 0, symmetric, rows=rows, shift=shift)
    stop = ldl.BatchedLDL(sym, K, 0, symmetric, rows=rows, shift=shift, stop_tol=PIVOT_TOL)
    nf, ns = full.negative_pivots(), stop.negative_pivots()
    assert nf[0] > 0 and nf[3] == 0                  # the test has both kinds
    assert np.array_equal(nf == 0, ns == 0)
    assert np.array_equal(stop.stopped, nf != 0) and np.all(ns[stop.stopped] == -1)
    ok = nf == 0
    assert np.array_equal(full.Lx[:, ok], stop.Lx[:, ok]) and np.array_equal(full.D[:, ok], stop.D[:, ok])
    rhs = np.random.default_rng(1).standard_normal((4, sym.n))
    X, Xs = full.solve(rhs), stop.solve(rhs)
    assert np.array_equal(X[ok], Xs[ok]) and np.all(np.isnan(Xs[~ok]))
    # FEW_LANES - 1 points (one at a time, so the stop applies), solved together by the
    # vectorised solve (FEW_SOLVE points or more): the stopped ones are NaN there too
    nm = ldl.FEW_LANES - 1
    assert nm >= ldl.FEW_SOLVE
    mid = ldl.BatchedLDL(sym, K, 0, symmetric, rows=np.arange(nm) % 9,
                         shift=np.resize(shift, nm), stop_tol=PIVOT_TOL)
    assert mid.stopped.any() and not mid.stopped.all()
    Xm = mid.solve(np.random.default_rng(2).standard_normal((nm, sym.n)))
    assert np.all(np.isnan(Xm[mid.stopped])) and np.all(np.isfinite(Xm[~mid.stopped]))
    # many points (the 9 points, some twice): no stop
    nb = ldl.FEW_LANES + 1
    rows_b = np.arange(nb) % 9
    sh_b = np.resize(shift, nb)
    big = ldl.BatchedLDL(sym, K, 0, symmetric, rows=rows_b, shift=sh_b, stop_tol=PIVOT_TOL)
    ref = ldl.BatchedLDL(sym, K, 0, symmetric, rows=rows_b, shift=sh_b)
    assert not big.stopped.any()
    assert np.array_equal(big.negative_pivots(), ref.negative_pivots())


def test_row_pairs_share_their_schedule():
    """Rows k, k + 1 paired (``Symbolic.pair``, the one-point kernel factorises them together)
    have one schedule: row k + 1's is row k's, column for column and run for run, then column
    k; and no row is in two pairs. On a 2-D network most rows pair (a node's two dofs)."""
    net = generated(60, seed=2)
    sym = NetworkTopology(net, "energy").ldl_symbolic
    k = np.flatnonzero(sym.pair)
    assert len(k) >= sym.n // 4
    assert not np.any(sym.pair[k + 1])
    sp, sc, rl = sym.sched_ptr, sym.sched_col, sym.run_len
    for j in k:
        a, b = sc[sp[j]:sp[j + 1]], sc[sp[j + 1]:sp[j + 2]]
        assert np.array_equal(b, np.append(a, j))
        assert np.array_equal(rl[sp[j + 1]:sp[j + 2] - 1], rl[sp[j]:sp[j + 1]])


def test_paired_rows_stop_where_single_rows_stop():
    """The one-point LDLᵀ with its rows paired gives bitwise the factorisation with one row at
    a time (``Symbolic.pair`` off), also where it stops (``stop_tol``) or meets a zero pivot:
    shifts from well below the smallest eigenvalue to above put the first non-positive pivot
    at many rows, among them the first and the second row of pairs."""
    from fe2_dolfinx.micro import ldl
    from fe2_dolfinx.micro.equilibrium import PIVOT_TOL
    net = generated(60, seed=2)
    x = _perturbed(net, 1, 3e-4, seed=5, F=np.diag([1.02, 0.98]))
    topo, mechs, K = _factor_pair(net, "energy", x)
    sym = topo.ldl_symbolic
    single = ldl.Symbolic.__new__(ldl.Symbolic)
    single.__dict__.update(sym.__dict__)
    single.pair = np.zeros_like(sym.pair)
    d = np.abs(K[0, topo.diag_ii])
    shifts = -np.geomspace(1e-6, 1.0, 40) * d.max()
    first = set()
    for sh in np.concatenate([shifts, [0.0]]):
        a = ldl.BatchedLDL(sym, K, 0, True, shift=np.array([sh]), stop_tol=PIVOT_TOL)
        b = ldl.BatchedLDL(single, K, 0, True, shift=np.array([sh]), stop_tol=PIVOT_TOL)
        assert np.array_equal(a.stopped, b.stopped) and np.array_equal(a.singular, b.singular)
        assert np.array_equal(a.D, b.D, equal_nan=True)
        assert np.array_equal(a.Dinv, b.Dinv, equal_nan=True)
        if a.stopped[0]:
            first.add(int(np.flatnonzero(np.isnan(a.D[:, 0]))[0]))
        else:
            assert np.array_equal(a.Lx, b.Lx)
    k = np.flatnonzero(sym.pair)
    assert first & set(k.tolist()) and first & set((k + 1).tolist())    # both rows of pairs


def _check_few_solves(lu, sym, lanes, k):
    """Below FEW_LANES right-hand sides the solves run one point at a time on the factors in
    place (``ldl._solve_lanes``): bitwise the loops over few points of ``ldl._solve`` on the
    lanes' copied factors, for one and for three right-hand sides (NaN for a singular point)."""
    from fe2_dolfinx.micro import ldl
    rng = np.random.default_rng(k)
    sel = lanes if len(lanes) < lu.npts or lu.npts >= ldl.FEW_LANES else None
    for m in (1, 3):
        rhs = rng.standard_normal((k, sym.n, m))
        got = lu.solve(rhs if m > 1 else rhs[..., 0], sel)
        Lx = np.ascontiguousarray(lu.Lx[:, lanes])
        Ux = np.ascontiguousarray(lu.Ux[:, lanes])
        Dinv = np.ascontiguousarray(lu.Dinv[:, lanes])
        ref = np.empty_like(rhs)
        ldl._solve(sym.q, sym.Lp, sym.Li, Lx, Ux, Dinv, rhs, ref)
        ref[lu.singular[lanes]] = np.nan
        assert np.array_equal(got.reshape(ref.shape), ref, equal_nan=True)


def test_a_singular_point_marks_only_itself():
    """An exactly singular matrix in the batch (a zero row and column) is reported for that
    point alone; the others are solved as if it were absent, in both backends."""
    net = generated(60, seed=2)
    x = _perturbed(net, 3, 3e-4, seed=1, F=np.diag([1.03, 1.0]))
    topo, mechs, K = _factor_pair(net, "energy", x)
    b = topo.blocks["ii"]
    rows = np.repeat(np.arange(topo.nf), np.diff(b["indptr"]))
    K[1, (rows == 5) | (b["indices"] == 5)] = 0.0             # row and column 5 of point 1
    rhs = np.random.default_rng(0).standard_normal((3, topo.nf))
    for b, mech in mechs.items():
        lu = mech.factorize(K.copy())
        assert lu.singular.tolist() == [False, True, False], b
        X = lu.solve(rhs)
        assert np.all(np.isnan(X[1])) and np.all(np.isfinite(X[[0, 2]])), b
        alone = mech.factorize(K[[0, 2]].copy()).solve(rhs[[0, 2]])
        assert _rel(alone, X[[0, 2]]) <= 1e-12, b


def _compare_responses(ref, got, tangents=True):
    assert np.array_equal(ref.converged, got.converged)
    assert np.array_equal(ref.iterations, got.iterations)
    ok = ref.converged
    assert _rel(ref.P[ok], got.P[ok]) <= STATE_RTOL
    if ref.Q is not None:
        assert _rel(ref.Q[ok], got.Q[ok]) <= STATE_RTOL
    if ref.stable is not None:
        assert np.array_equal(ref.stable[ok], got.stable[ok])
    if tangents:
        for k in ("dPdF", "dQdF", "dPdH", "dQdH"):
            a, b = getattr(ref, k), getattr(got, k)
            if a is not None:
                assert _rel(a[ok], b[ok]) <= TANGENT_RTOL, k


@pytest.mark.parametrize("rotation", ["energy", "chord"])
def test_warm_batched_step_with_H_and_Q_is_the_reference(rotation):
    """Scene 2's drive on a 150-fibril micromesh (κ = 0.3 about 88°, K = 0.005, l = 0.1): cold
    solve, then a warm batch of 12 points near it with H, Q and 12-column tangents."""
    net = generated(150, 0.3, 88.0, seed=1)
    ms = _pair(net, law=ExponentialLaw(alpha=40.0, beta=6.0), angular=AngularSpring(K=0.005),
               rotation=rotation, cap="macro", averaging_length=0.1)
    F0 = np.array([[1.05, 0.0], [0.0, 0.99]])
    H0 = np.zeros((1, 2, 2, 2))
    H0[0, 0, 0, 1] = H0[0, 0, 1, 0] = 0.05
    want = Want(tangent=True, Q=True)
    out = {}
    for b, m in ms.items():
        r0 = m.evaluate(Kinematics(F0[None], H0), m.initial_state(1), want)
        n = 12
        F = F0[None] + np.random.default_rng(1).uniform(-2e-3, 2e-3, (n, 2, 2))
        H = np.repeat(H0, n, axis=0)
        out[b] = (r0, m.evaluate(Kinematics(F, H), r0.state.take(np.zeros(n, int)), want))
    for ref, got in zip(out["numpy"], out["numba"]):
        assert ref.converged.all()
        _compare_responses(ref, got)


@pytest.mark.parametrize("case", ["compression", "extension", "shear"])
def test_hard_load_paths_are_the_reference(case):
    """Load paths of the hard-case suite (energy model, descent solver with its fall-backs):
    uniaxial compression to 21 % (buckling), 50 % extension, simple shear of 0.5."""
    net = generated(100, seed=8)
    ms = _pair(net, angular=AngularSpring(K=0.05), rotation="energy")
    if case == "compression":
        Fs = [np.diag([1 - e, 1.0]) for e in np.linspace(0.03, 0.21, 4)]
    elif case == "extension":
        Fs = [np.diag([1 + e, 1.0]) for e in np.linspace(0.1, 0.5, 4)]
    else:
        Fs = [np.array([[1.0, g], [0.0, 1.0]]) for g in np.linspace(0.1, 0.5, 4)]
    states = {b: m.initial_state(1) for b, m in ms.items()}
    for F in Fs:
        rs = {}
        for b, m in ms.items():
            rs[b] = m.evaluate(Kinematics(F[None]), states[b], Want(tangent=True))
            states[b] = rs[b].state
        _compare_responses(rs["numpy"], rs["numba"])


def test_real_networks_are_the_reference(shared_networks_dir):
    """The traced gel networks and the MuMFiM network (short segments, floppy chains,
    high-degree nodes, overlapping segments), strip-biaxial to 3 % and sheared."""
    files = sorted(shared_networks_dir.glob("*.npz"))
    assert files
    for f in files:
        net, _ = clean_network(load_network(f))
        if net.n_nodes > 1200:          # the polyline traces: covered by the suite, slow here
            continue
        ms = _pair(net, angular=AngularSpring(K=0.1), rotation="energy", max_substeps=2)
        F = np.array([np.diag([1.03, 1.0]), [[1.0, 0.05], [0.0, 1.0]]])
        rs = {b: m.evaluate(Kinematics(F), m.initial_state(2), Want(tangent=True))
              for b, m in ms.items()}
        _compare_responses(rs["numpy"], rs["numba"])


@pytest.mark.parametrize("rotation", ["energy", "chord"])
def test_conformance_of_the_compiled_backend(rotation):
    net = generated(60, seed=3)
    m = NetworkRVE(net, angular=AngularSpring(K=0.05), rotation=rotation, averaging_length=0.2,
                   backend="numba")
    F = np.array([np.diag([1.04, 0.99]), [[1.02, 0.03], [0.01, 1.0]]])
    H = np.zeros((2, 2, 2, 2))
    H[:, 0, 0, 1] = H[:, 0, 1, 0] = 0.1
    r = m.evaluate(Kinematics(F, H), m.initial_state(2), Want(tangent=False))
    check_micro_model(m, Kinematics(F, H), r.state)


def test_without_numba_the_reference_runs_and_says_so_once(monkeypatch, caplog):
    monkeypatch.setitem(B._numba_state, "ok", False)
    monkeypatch.setitem(B._numba_state, "error", "ImportError: no numba (test)")
    monkeypatch.setitem(B._numba_state, "warned", False)
    monkeypatch.delenv("FE2_MICRO_BACKEND", raising=False)
    with caplog.at_level(logging.WARNING, logger="fe2_dolfinx.micro.backend"):
        m1 = NetworkRVE(chain(3))
        m2 = NetworkRVE(chain(3), backend="numba")
    assert m1.backend == m2.backend == "numpy"
    msgs = [r for r in caplog.records if "numba is not available" in r.getMessage()]
    assert len(msgs) == 1 and "no numba (test)" in msgs[0].getMessage()


def test_backend_names_are_checked(monkeypatch):
    from fe2_dolfinx.errors import InputError
    with pytest.raises(InputError, match="backend: expected one of"):
        NetworkRVE(chain(3), backend="fortran")
    monkeypatch.setenv("FE2_MICRO_BACKEND", "numpy")
    assert NetworkRVE(chain(3)).backend == "numpy"


def test_barrier_kink_step_limit_is_the_reference():
    """The stabilised solver's step limit with the barrier-kink rule
    (``NewtonOptions.kink_landing``): compiled and reference give the same factor, and the
    rule binds on some of the random steps (pairs within reach of θ_b)."""
    from fe2_dolfinx.micro.equilibrium import NewtonOptions
    net = generated(60, seed=3)
    topo = NetworkTopology(net, "chord")
    mechs = {b: NetworkMechanics(topo, ExponentialLaw(), AngularSpring(K=0.005), backend=b)
             for b in ("numpy", "numba")}
    rng = np.random.default_rng(4)
    n = 40
    x = np.broadcast_to(net.nodes.ravel(), (n, topo.ndof)).copy()
    ev = mechs["numpy"].evaluate(x.reshape(n, -1, 2), None, need_K=False)
    # angles put next to θ_b (above and below), so that small steps cross it
    tb = mechs["numpy"]._theta_b
    theta = ev["theta"] + 0.0
    pick = rng.integers(0, len(tb), size=(n, 5))
    for p in range(n):
        theta[p, pick[p]] = tb[pick[p]] * (1 + rng.uniform(-0.05, 0.05, 5))
    dx = 1e-3 * rng.standard_normal((n, topo.nf))
    opts = NewtonOptions()
    s = {b: m.step_scale(x, dx, opts, theta, kink=True) for b, m in mechs.items()}
    s0 = mechs["numpy"].step_scale(x, dx, opts, theta, kink=False)
    np.testing.assert_allclose(s["numba"], s["numpy"], rtol=1e-12, atol=0)
    assert np.count_nonzero(s["numpy"] < s0) >= 5
    assert np.all(s["numpy"] <= s0)


@pytest.mark.parametrize("rotation", ["energy", "chord"])
def test_padded_lanes_change_no_bit(rotation):
    """A batch of 8 points or more is factorised on lanes padded to a multiple of
    ``ldl.LANE_BLOCK`` (copies of its first point). Each point's factors, pivots, solutions
    (whole batch and a subset of 9 lanes) and inertia are then those of the point factorised
    alone in a batch of exactly 16 (no padding), bit for bit: 19 points, padded to 32."""
    from fe2_dolfinx.micro import ldl
    net = generated(60, seed=2)
    x = _perturbed(net, 19, 3e-4, seed=19, F=np.diag([1.02, 0.98]))
    topo, mechs, K = _factor_pair(net, rotation, x)
    sym = topo.ldl_symbolic
    sym_ok = rotation == "energy"
    lu = ldl.BatchedLDL(sym, K, 0, sym_ok)
    assert lu.lanes == 32 and lu.Lx.shape[1] == 19
    rhs = np.random.default_rng(4).normal(size=(19, sym.n, 3))
    sub = [1, 2, 4, 7, 8, 11, 13, 16, 17]          # >= FEW_SOLVE: the vectorised solve
    X, Xs = lu.solve(rhs), lu.solve(rhs[sub], lanes=sub)
    for p in (0, 5, 18):
        # point p alone, with 15 other points of the batch beside it: 16 lanes, no padding
        rows = [p] + [q for q in range(19) if q != p][:15]
        one = ldl.BatchedLDL(sym, K, 0, sym_ok, rows=rows)
        assert one.lanes == 16
        assert np.array_equal(lu.Lx[:, p], one.Lx[:, 0]) and np.array_equal(lu.D[:, p], one.D[:, 0])
        assert lu.negative_pivots()[p] == one.negative_pivots()[0]
        r1 = np.repeat(rhs[p:p + 1], 16, axis=0)
        assert np.array_equal(X[p], one.solve(r1)[0])
    assert np.array_equal(Xs, X[sub])

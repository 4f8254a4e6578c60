"""benchmarks/bench_sweeps.py: a real load path's micro sweeps replayed whole and in halves."""
import numpy as np
import pytest


def test_bad_repeats_are_refused(capsys, load_benchmark):
    with pytest.raises(SystemExit):
        load_benchmark("bench_sweeps").main(["--repeats", "0", "--no-write"])
    assert "--repeats: expected at least 1, got 0" in capsys.readouterr().err


def test_a_short_path_is_captured_and_replayed(capsys, load_benchmark):
    """Scene 2 with 60 fibrils on 1 x 2 quads, two steps: every sweep is replayed in the four
    variants, the figures are printed and finite, and the kernels are restored (~30 s)."""
    from fe2_dolfinx.micro import ldl
    saved = ldl._numeric_lanes, ldl._solve_lanes
    b = load_benchmark("bench_sweeps")
    assert b.main(["--fibrils", "60", "--mesh", "1", "2", "--steps", "2", "--extension", "0.2",
                   "--no-write"]) == 0
    out = capsys.readouterr().out
    assert "halves / whole:" in out and "before / now: whole" in out, out
    assert "factorisation, now, halves: <= " in out, out
    assert "hard points of sweep" in out and "same P True, same dP/dF True" in out, out
    assert "unpaired / now: whole" in out, out
    assert (ldl._numeric_lanes, ldl._solve_lanes) == saved


def test_the_kernels_before_give_the_same_factors(load_benchmark):
    """The benchmark's 'unpaired' and 'before' sides (one row at a time; the loops over few
    points) factorise and solve a few points of a real RVE bit for bit as the kernels now
    (shifted, a subset of lanes solved)."""
    from fe2_dolfinx.micro import ldl
    from fe2_dolfinx.micro.clean import clean_network
    from fe2_dolfinx.micro.generate import generate_network
    from fe2_dolfinx.micro.rve import NetworkRVE
    b = load_benchmark("bench_sweeps")
    net, _ = clean_network(generate_network(60, 0.3, 88.0, 1), merge_tol=1e-3)
    m = NetworkRVE(net, rotation="energy", backend="numba")
    rng = np.random.default_rng(3)
    X = m.network.nodes
    x = X[None] + 1e-3 * rng.standard_normal((5,) + X.shape)
    K = np.ascontiguousarray(m.mech.evaluate(x, None)["K"][:, m.topo.kslice("ii")])
    sym = m.topo.ldl_symbolic
    shift = np.array([1.0, 0.0, 2.5, 1.0, 0.5])
    rhs = rng.standard_normal((3, sym.n, 2))
    got = {}
    for which in ("now", "unpaired", "before"):
        with b.Kernels(which):
            lu = ldl.BatchedLDL(sym, K, 0, True, rows=np.array([4, 0, 2, 1, 3]), shift=shift)
            got[which] = (lu.Lx.copy(), lu.D.copy(), lu.pivot_scale.copy(),
                          lu.solve(rhs, np.array([3, 0, 4])))
    for other in ("unpaired", "before"):
        for a, c in zip(got["now"], got[other]):
            assert np.array_equal(a, c)

"""The fibrillogenesis generator: determinism, structure, and the orientation law (no dolfinx)."""
import math

import numpy as np
import pytest
from scipy import stats

from fe2_dolfinx.errors import InputError
from fe2_dolfinx.micro.clean import clean_network, connected_parts
from fe2_dolfinx.micro.generate import (axial_vonmises_cdf, generate_network,
                                        sample_axial_vonmises)
from fe2_dolfinx.micro.stats import birefringence, orientation_tensor


def crossing_pairs(x, segments, eps=1e-9):
    """(k, 2) pairs of segments that share no node but intersect (vectorised, all pairs).

    Two segments intersect when the crossing parameters of their lines both lie in
    (eps, 1 - eps); eps = 1e-9 (RVE units ~ 1) is far above the rounding of the generator's
    crosslink coordinates (~1e-16) and far below the shortest generated segment (~1e-5).
    """
    a, b = x[segments[:, 0]], x[segments[:, 1]]
    r = b - a
    i, j = np.triu_indices(len(segments), k=1)
    share = ((segments[i, 0] == segments[j, 0]) | (segments[i, 0] == segments[j, 1])
             | (segments[i, 1] == segments[j, 0]) | (segments[i, 1] == segments[j, 1]))
    i, j = i[~share], j[~share]
    qp = a[j] - a[i]
    den = r[i, 0] * r[j, 1] - r[i, 1] * r[j, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (qp[:, 0] * r[j, 1] - qp[:, 1] * r[j, 0]) / den
        u = (qp[:, 0] * r[i, 1] - qp[:, 1] * r[i, 0]) / den
    hit = (np.abs(den) > 1e-14) & (t > eps) & (t < 1 - eps) & (u > eps) & (u < 1 - eps)
    return np.column_stack([i[hit], j[hit]])


def fibril_angles(net):
    """(n_fibrils,) growth direction of each fibril in [0, π), from any of its segments."""
    ang = net.segment_angles()
    n_f = net.meta["n_fibrils"]
    out = np.full(n_f, np.nan)
    out[net.fibril] = ang  # all segments of a fibril are collinear
    return out


# ------------------------------------------------------------------------- determinism
def test_same_seed_same_network():
    a = generate_network(300, 0.8, 40.0, seed=7)
    b = generate_network(300, 0.8, 40.0, seed=7)
    for name in ("nodes", "segments", "boundary", "fibril"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert a.meta == b.meta


def test_different_seed_different_network():
    a = generate_network(300, 0.8, 40.0, seed=7)
    b = generate_network(300, 0.8, 40.0, seed=8)
    assert a.meta["topology_sha1"] != b.meta["topology_sha1"]
    assert a.nodes.shape != b.nodes.shape or not np.array_equal(a.nodes, b.nodes)


def test_golden_fingerprint():
    # Guards "same seed, same network on any machine": this fingerprint was computed with
    # numpy 1.24 / x86-64. A change means the random stream, the sampler or the algorithm
    # changed -- bump GENERATOR_VERSION in that case, and update these numbers.
    net = generate_network(50, 1.0, 30.0, seed=123)
    assert net.meta["generator"] == "fibrillogenesis-1"
    assert (net.n_nodes, net.n_segments, len(net.boundary)) == GOLDEN[:3]
    assert net.meta["topology_sha1"] == GOLDEN[3]
    np.testing.assert_allclose(net.total_length, GOLDEN[4], rtol=1e-12)


GOLDEN = (100, 127, 23, "c3fccaadb60aad4fcc639f68fbbbebdb6046ed84", 16.56742813412391)


# --------------------------------------------------------------------------- structure
@pytest.mark.parametrize("n,kappa,mu,seed", [(130, 0.0, 0.0, 0), (500, 0.3, 88.0, 1),
                                             (270, 1.51, 0.0, 2), (555, 0.832, 52.1, 3)])
def test_structure(n, kappa, mu, seed):
    net = generate_network(n, kappa, mu, seed)
    x = net.nodes
    # boundary nodes lie exactly on the edge; all other nodes are strictly inside
    xb = x[net.boundary]
    on_edge = (xb == 0.0) | (xb == 1.0)
    assert on_edge.any(axis=1).all()
    xi = x[net.interior]
    assert ((xi > 0) & (xi < 1)).all()
    # every fibril is split at its crosslinks; all interior nodes are T-junctions (degree 3)
    deg = net.degree
    assert (deg[net.boundary] == 1).all()
    assert (deg[net.interior] == 3).all()
    assert net.meta["n_crosslinks"] == len(net.interior)
    assert len(np.unique(net.fibril)) == n
    # no two segments cross without a node
    assert len(crossing_pairs(x, net.segments)) == 0
    # segments of one fibril are collinear with the fibril direction
    ang = net.segment_angles()
    ref = fibril_angles(net)[net.fibril]
    dev = np.abs(np.mod(ang - ref + np.pi / 2, np.pi) - np.pi / 2)
    assert dev.max() < 1e-7
    # no duplicate segments
    assert len(np.unique(np.sort(net.segments, axis=1), axis=0)) == net.n_segments


def test_exact_t_junctions_lie_on_their_host():
    # a crosslink node splits the hit fibril: it is collinear with its two host neighbours
    net = generate_network(200, 0.0, 0.0, seed=5)
    x = net.nodes
    for v in net.interior[:50]:
        segs = net.segments[(net.segments == v).any(axis=1)]
        fibs = net.fibril[(net.segments == v).any(axis=1)]
        host = [s for s, f in zip(segs, fibs) if (fibs == f).sum() == 2]
        assert len(host) == 2
        o = [s[0] if s[1] == v else s[1] for s in host]
        d1, d2 = x[o[0]] - x[v], x[o[1]] - x[v]
        cross = abs(d1[0] * d2[1] - d1[1] * d2[0]) / (np.linalg.norm(d1) * np.linalg.norm(d2))
        assert cross < 1e-9 and np.dot(d1, d2) < 0


def test_growth_time_limit_gives_free_ends_that_clean_prunes():
    net = generate_network(200, 0.0, 0.0, seed=4, growth_step=0.01, max_steps=3)
    assert net.meta["n_free_ends"] > 0
    assert (net.lengths0 <= 2 * 0.03 + 1e-12).all()  # each fibril grew 0.03 each way at most
    net2 = generate_network(300, 0.0, 0.0, seed=4, growth_step=0.01, max_steps=8)
    assert net2.meta["n_free_ends"] > 0
    c, rep = clean_network(net2)
    assert rep.pruned_dangling_segments > 0 and rep.removed_components > 0
    assert (c.degree[c.interior] >= 2).all()


def test_single_fibril_spans_the_rve():
    net = generate_network(1, 0.0, 0.0, seed=0)
    assert net.n_segments == 1 and len(net.boundary) == 2


@pytest.mark.parametrize("kw,match", [
    (dict(n_fibrils=0), "n_fibrils: expected a positive integer, got 0"),
    (dict(n_fibrils=2.5), "n_fibrils"),
    (dict(n_fibrils=10, kappa=-1), "kappa: expected a finite number >= 0, got -1"),
    (dict(n_fibrils=10, kappa=float("nan")), "kappa"),
    (dict(n_fibrils=10, mean_angle_deg="north"), "mean_angle_deg"),
    (dict(n_fibrils=10, seed=-2), "seed: expected a non-negative integer, got -2"),
    (dict(n_fibrils=10, max_steps=5), "max_steps: expected growth_step as well"),
    (dict(n_fibrils=10, growth_step=-0.1, max_steps=5), "growth_step"),
])
def test_bad_parameters(kw, match):
    with pytest.raises(InputError, match=match):
        generate_network(**kw)


# -------------------------------------------------------------------- orientation law
def _scipy_axial_cdf(theta, mu_deg, kappa):
    """Independent axial CDF on [0, π): ψ = 2θ − 2μ ~ scipy.stats.vonmises(κ), wrapped."""
    mu = math.radians(mu_deg)
    th = np.asarray(theta)
    if kappa == 0:
        return th / np.pi
    F = lambda y: stats.vonmises.cdf(y, kappa)  # noqa: E731  (scipy's cdf is unwrapped in y)
    return F(2 * th - 2 * mu) - F(-2 * mu)


def test_cdf_matches_scipy():
    th = np.linspace(0, np.pi, 50, endpoint=False)
    for mu, k in [(0, 0.5), (30, 1.5), (88, 0.3), (52.1, 0.832), (-40, 8.0)]:
        np.testing.assert_allclose(axial_vonmises_cdf(th, mu, k), _scipy_axial_cdf(th, mu, k),
                                   atol=1e-12)


@pytest.mark.parametrize("mu,kappa", [(0.0, 0.0), (30.0, 1.5), (88.0, 0.3), (52.1, 0.832)])
def test_fibril_directions_follow_axial_von_mises(mu, kappa):
    # Pool the per-fibril growth directions of 5 networks of 500 fibrils (2500 draws) and run
    # a Kolmogorov-Smirnov test against the axial von Mises CDF computed by scipy (not by our
    # code). Seeds are fixed, so the p-values are fixed numbers (not flaky); alpha = 0.01.
    ang = np.concatenate([fibril_angles(generate_network(500, kappa, mu, seed=s))
                          for s in range(5)])
    assert not np.isnan(ang).any()
    res = stats.kstest(ang, lambda t: _scipy_axial_cdf(t, mu, kappa))
    assert res.pvalue > 0.01, res
    # power: the same sample is rejected against a clearly different law
    wrong_kappa = kappa + 0.5
    bad = stats.kstest(ang, lambda t: _scipy_axial_cdf(t, mu + 20.0, wrong_kappa))
    assert bad.pvalue < 1e-6, bad


def test_sampler_chi_square_large_sample():
    # the inverse-CDF sampler alone, 200 000 draws, chi-square on 36 equiprobable-width bins
    u = np.random.default_rng(11).random(200_000)
    mu, kappa = 52.1, 0.832
    th = sample_axial_vonmises(u, mu, kappa)
    edges = np.linspace(0, np.pi, 37)
    obs = np.histogram(th, edges)[0]
    exp = np.diff(_scipy_axial_cdf(edges[:-1].tolist() + [np.pi - 1e-15], mu, kappa)) * len(th)
    chi2, p = stats.chisquare(obs, exp * obs.sum() / exp.sum())
    assert p > 0.01, (chi2, p)


def test_orientation_tensor_shifts_with_kappa_and_mean_angle():
    def omega(kappa, mu):
        om = [orientation_tensor(n.nodes, n.segments)[0]
              for n in (generate_network(500, kappa, mu, seed=s) for s in range(4))]
        return np.mean(om, axis=0)

    iso = omega(0.0, 0.0)
    assert abs(iso[0, 0] - 0.5) < 0.03 and abs(iso[0, 1]) < 0.03
    x_al = omega(1.5, 0.0)
    y_al = omega(1.5, 90.0)
    weak = omega(0.5, 0.0)
    # per-fibril expectation E[cos²θ] = (1 + cos2μ I1(κ)/I0(κ)) / 2; length weighting in the
    # network makes the aligned state somewhat stronger still (aligned fibrils are longer)
    from scipy.special import i0, i1
    e15 = 0.5 * (1 + i1(1.5) / i0(1.5))
    assert x_al[0, 0] > e15 - 0.03 and x_al[0, 0] < 0.97
    assert y_al[0, 0] < 1 - e15 + 0.03
    assert 0.5 < weak[0, 0] < x_al[0, 0]
    # a mean angle of 30 degrees rotates the principal direction there
    b = birefringence(omega(1.5, 30.0), 1.0)
    assert abs(float(b["phi_deg"]) - 30.0) < 4.0
    # κ = 0.3 is weakly anisotropic (Ω1 − Ω2 ≈ 0.1), so φ of 4 networks scatters by several
    # degrees (measured: 95.6 for seeds 0-3)
    b = birefringence(omega(0.3, 88.0), 1.0)
    assert abs(float(b["phi_deg"]) - 88.0) < 12.0


def test_generated_networks_mostly_connected_to_boundary():
    for n in (130, 500):
        net = generate_network(n, 0.0, 0.0, seed=0)
        c, rep = clean_network(net)
        assert c.n_segments > 0.9 * net.n_segments
        ncomp, lab = connected_parts(c.n_nodes, c.segments)
        assert ncomp >= 1


# ------------------------------------------------------------------ more properties
def test_mean_angle_is_axial():
    a = generate_network(200, 1.2, 30.0, seed=9)
    b = generate_network(200, 1.2, 210.0, seed=9)
    c = generate_network(200, 1.2, -150.0, seed=9)
    for other in (b, c):
        assert other.meta["topology_sha1"] == a.meta["topology_sha1"]
        np.testing.assert_allclose(other.nodes, a.nodes, atol=1e-12)


def test_kappa_limits():
    from fe2_dolfinx.micro.generate import KAPPA_MAX
    net = generate_network(100, KAPPA_MAX, 45.0, seed=0)
    dev = np.degrees(np.abs(np.mod(net.segment_angles() - np.pi / 4 + np.pi / 2, np.pi) - np.pi / 2))
    assert dev.max() < 2.0  # spread 0.29 degrees: 2 degrees is ~7 standard deviations
    assert len(crossing_pairs(net.nodes, net.segments)) == 0
    with pytest.raises(InputError, match="kappa: expected at most"):
        generate_network(10, 2 * KAPPA_MAX)


try:
    from hypothesis import given, settings
    from hypothesis import strategies as st
except ImportError:  # pragma: no cover
    given = None

if given is not None:
    @settings(max_examples=40, deadline=None)
    @given(n=st.integers(1, 120), kappa=st.floats(0, 50), mu=st.floats(-360, 360),
           seed=st.integers(0, 2**32 - 1))
    def test_generated_networks_are_valid(n, kappa, mu, seed):
        net = generate_network(n, kappa, mu, seed)
        assert net.n_nodes == 2 * n
        xb = net.nodes[net.boundary]
        assert ((xb == 0.0) | (xb == 1.0)).any(axis=1).all()
        assert (net.degree[net.interior] == 3).all()
        assert len(crossing_pairs(net.nodes, net.segments)) == 0
        assert net.meta["n_crosslinks"] + net.meta["n_boundary_tips"] == 2 * n

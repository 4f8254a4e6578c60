"""Orientation tensor, birefringence proxies, stretches and network statistics (no dolfinx)."""
import json
import math

import numpy as np
import pytest

from fe2_dolfinx.errors import InputError
from fe2_dolfinx.micro.generate import generate_network
from fe2_dolfinx.micro.network import Network
from fe2_dolfinx.micro.stats import (birefringence, network_statistics, orientation_tensor,
                                     segment_stretch)

EPS = np.finfo(float).eps


def square_lattice(k=4):
    """k x k grid lines through the unit square: horizontal and vertical segments."""
    g = np.linspace(0, 1, k + 1)
    X, Y = np.meshgrid(g, g, indexing="ij")
    nodes = np.column_stack([X.ravel(), Y.ravel()])
    idx = np.arange(len(nodes)).reshape(k + 1, k + 1)
    segs = np.vstack([np.column_stack([idx[:-1, :].ravel(), idx[1:, :].ravel()]),
                      np.column_stack([idx[:, :-1].ravel(), idx[:, 1:].ravel()])])
    on = (nodes == 0) | (nodes == 1)
    return Network(nodes, segs, np.flatnonzero(on.any(axis=1)))


def test_square_lattice_is_isotropic():
    net = square_lattice(4)
    Om, L = orientation_tensor(net.nodes, net.segments)
    np.testing.assert_allclose(Om, 0.5 * np.eye(2), atol=10 * EPS)
    np.testing.assert_allclose(L, 2 * 5 * 1.0, rtol=10 * EPS)  # 5 lines each way, length 1
    b = birefringence(Om, L)
    assert abs(b["gamma"]) < 1e-13


def test_x_aligned_gamma_equals_total_length():
    nodes = np.array([[0, 0.2], [1, 0.2], [0, 0.5], [0.4, 0.5], [1, 0.5]], dtype=float)
    segs = np.array([[0, 1], [2, 3], [3, 4]])
    Om, L = orientation_tensor(nodes, segs)
    np.testing.assert_allclose(Om, [[1, 0], [0, 0]], atol=10 * EPS)
    b = birefringence(Om, L)
    np.testing.assert_allclose(b["gamma"], 2.0, rtol=10 * EPS)
    np.testing.assert_allclose(b["gamma_xx"], 2.0, rtol=10 * EPS)
    assert abs(b["gamma_yy"]) < 1e-14 and b["phi"] == 0.0
    # area scaling of eq. 34
    np.testing.assert_allclose(birefringence(Om, L, area=2.0)["gamma"], 1.0, rtol=10 * EPS)


@pytest.mark.parametrize("deg", [0.0, 30.0, 88.0, 90.0, 135.0, 179.0])
def test_phi_is_the_principal_direction(deg):
    t = math.radians(deg)
    # two fibril families: 3 units along t, 1 unit along t + 90°
    d1, d2 = np.array([math.cos(t), math.sin(t)]), np.array([-math.sin(t), math.cos(t)])
    c = np.array([0.5, 0.5])
    nodes = np.array([c - 0.15 * d1, c + 0.15 * d1, c - 0.05 * d2, c + 0.05 * d2])
    segs = np.array([[0, 1], [2, 3]])
    Om, L = orientation_tensor(nodes, segs)
    b = birefringence(Om, L)
    assert abs(float(b["phi_deg"]) - deg) < 1e-9
    np.testing.assert_allclose(b["Omega1"], 0.75, rtol=1e-12)
    np.testing.assert_allclose(b["gamma"], 0.5 * 0.4, rtol=1e-12)
    np.testing.assert_allclose(b["gamma_xx"], b["gamma"] * math.cos(t) ** 2, atol=1e-14)
    np.testing.assert_allclose(b["gamma_yy"], b["gamma"] * math.sin(t) ** 2, atol=1e-14)
    lit = birefringence(Om, L, form="cos2")
    np.testing.assert_allclose(lit["gamma_xx"], b["gamma"] * math.cos(2 * t), atol=1e-14)
    np.testing.assert_allclose(lit["gamma_yy"], b["gamma"] * math.sin(2 * t), atol=1e-14)


def test_squared_form_gives_gamma_yy_dominant_at_88_degrees():
    Om = np.array([[0.3, 0.01], [0.01, 0.7]])
    b = birefringence(Om, 10.0)
    assert b["gamma_yy"] > 50 * b["gamma_xx"] > 0


def test_batched_equals_one_by_one():
    net = generate_network(130, 0.5, 20.0, seed=3)
    rng = np.random.default_rng(0)
    F = np.eye(2) + 0.2 * rng.standard_normal((6, 2, 2))
    x = np.einsum("pij,nj->pni", F, net.nodes) + 0.01 * rng.standard_normal((6, net.n_nodes, 2))
    Om, L = orientation_tensor(x, net.segments)
    lam = segment_stretch(x, net.segments, net.lengths0)
    b = birefringence(Om, L, area=np.linalg.det(F))
    assert Om.shape == (6, 2, 2) and L.shape == (6,) and lam.shape == (6, net.n_segments)
    for p in range(6):
        O1, L1 = orientation_tensor(x[p], net.segments)
        np.testing.assert_allclose(Om[p], O1, rtol=1e-14, atol=1e-15)
        np.testing.assert_allclose(L[p], L1, rtol=1e-14)
        np.testing.assert_allclose(lam[p], segment_stretch(x[p], net.segments, net.lengths0))
        b1 = birefringence(O1, L1, area=np.linalg.det(F[p]))
        for k in b:
            np.testing.assert_allclose(b[k][p], b1[k], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(np.trace(Om, axis1=1, axis2=2), 1.0, rtol=1e-14)


def test_reference_weighting_and_homogeneous_stretch():
    net = generate_network(130, 0.0, 0.0, seed=1)
    F = np.array([[1.3, 0.0], [0.0, 1.0]])
    x = net.nodes @ F.T
    O_cur, L = orientation_tensor(x, net.segments)
    O_ref, _ = orientation_tensor(x, net.segments, net.lengths0, weight="reference")
    assert O_cur[0, 0] > O_ref[0, 0] > orientation_tensor(net.nodes, net.segments)[0][0, 0] - 0.2
    np.testing.assert_allclose(np.trace(O_ref), 1.0, rtol=1e-14)
    lam = segment_stretch(x, net.segments, net.lengths0)
    assert lam.min() >= 1.0 - 1e-14 and lam.max() <= 1.3 + 1e-14
    with pytest.raises(InputError, match="lengths0"):
        orientation_tensor(x, net.segments, weight="reference")
    with pytest.raises(InputError, match="weight"):
        orientation_tensor(x, net.segments, weight="mass")


def test_zero_length_segment_contributes_nothing():
    x = np.array([[0, 0.5], [1, 0.5], [0.3, 0.3], [0.3, 0.3]])
    Om, L = orientation_tensor(x, [[0, 1], [2, 3]])
    np.testing.assert_allclose(Om, [[1, 0], [0, 0]])
    assert np.isfinite(Om).all() and L == 1.0


def test_network_statistics():
    net = generate_network(270, 1.0, 0.0, seed=2)
    s = network_statistics(net)
    json.dumps(s)  # serialisable
    assert s["n_nodes"] == net.n_nodes and s["n_segments"] == net.n_segments
    assert s["n_boundary"] + s["n_interior"] == net.n_nodes
    assert s["n_fibrils"] == 270
    np.testing.assert_allclose(s["total_length"], net.total_length, rtol=1e-14)
    sl = s["segment_length"]
    assert sl["min"] <= sl["q05"] <= sl["q50"] <= sl["q95"] <= sl["max"]
    assert sum(sl["counts"]) == net.n_segments
    assert s["degree_histogram"][3] == s["n_interior"]
    assert s["mean_interior_degree"] == 3.0
    assert s["Omega0_xx"] > 0.55
    assert s["generator_params"]["kappa"] == 1.0

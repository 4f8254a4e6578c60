"""Homogeneous load paths (fe2_dolfinx.micro.loadpath) on a small network and on closed forms."""
from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.optimize import brentq

from fe2_dolfinx.errors import InputError
from fe2_dolfinx.micro.affine import AffineNetwork
from fe2_dolfinx.micro.analytic import NeoHookean
from fe2_dolfinx.micro.clean import clean_network
from fe2_dolfinx.micro.generate import generate_network
from fe2_dolfinx.micro.laws import AngularSpring
from fe2_dolfinx.micro.loadpath import (LoadPathOptions, node_positions, path_F,
                                        run_load_path)
from fe2_dolfinx.micro.rve import NetworkRVE

# 100 isotropic fibrils, seed 0: 199 nodes; a uniaxial path of 4 steps at K = 0.01 takes ~0.4 s.
# (Seeds differ a lot at this size: with seed 3 of 80 fibrils the K = 0.01 network contracts
# laterally by 19% at 4% extension and needs many halvings; see docs/performance.md.)
N_FIBRILS, SEED = 100, 0


@pytest.fixture(scope="module")
def net():
    n, _ = clean_network(generate_network(N_FIBRILS, 0.0, 0.0, SEED), merge_tol=1e-3)
    return n


@pytest.fixture(scope="module", params=[0.01, 10.0], ids=["K0.01", "K10"])
def rve(request, net):
    return NetworkRVE(net, angular=AngularSpring(K=request.param))


def _tol(rec, opts=LoadPathOptions(), alpha=40.0):
    return max(opts.lateral_rtol * np.max(np.abs(rec.P)), opts.lateral_atol * alpha)


def test_uniaxial_free_lateral_gives_zero_lateral_stress(rve):
    res = run_load_path(rve, "uniaxial", 0.04, 4)
    assert res.completed and res.converged.all()
    for r in res.records:
        assert abs(r.P[1][1]) <= _tol(r), (r.step, r.P)
        assert r.P[1][1] == r.lateral_residual
        assert r.F[1][1] == r.lateral_stretch and r.F[0][0] == pytest.approx(1 + r.strain)
        assert r.F[0][1] == 0 and r.F[1][0] == 0
        assert r.residual <= rve.newton.rtol
    assert [r.strain for r in res.records] == pytest.approx([0.01, 0.02, 0.03, 0.04])
    assert np.all(np.diff(res.P[:, 0, 0]) > 0)


def test_uniaxial_closed_form_neo_hookean():
    """P_yy(λ_y) = 0 of the 2-D neo-Hookean law, solved independently with brentq."""
    mu, lam = 1.0, 2.5
    res = run_load_path(NeoHookean(mu=mu, lam=lam), "uniaxial", 0.3, 3)
    assert res.completed
    for r in res.records:
        lx = 1 + r.strain
        ly = brentq(lambda y: mu * (y - 1 / y) + lam * math.log(lx * y) / y, 0.3, 1.5, xtol=1e-14)
        # |P_yy| <= 1e-6 |P| and dP_yy/dλ_y ~ mu + lam: λ_y to ~1e-6 relative
        assert r.lateral_stretch == pytest.approx(ly, rel=1e-6)
        assert abs(r.P[1][1]) <= 1e-6 * np.max(np.abs(r.P))


def test_strip_biaxial_monotone_and_below_affine(net, rve):
    res = run_load_path(rve, "strip-biaxial", 0.06, 6)
    aff = run_load_path(AffineNetwork(net), "strip-biaxial", 0.06, 6)
    assert res.completed and aff.completed
    Pxx, Pa = res.P[:, 0, 0], aff.P[:, 0, 0]
    assert np.all(np.diff(np.concatenate([[0.0], Pxx])) > 0), Pxx
    # the network relaxes from the affine field: softer (the paper's observation)
    assert np.all(Pxx <= Pa), (Pxx, Pa)
    for r in res.records:
        assert r.F == [[1 + r.strain, 0.0], [0.0, 1.0]] and r.lateral_stretch is None


def test_uniaxial_network_below_affine(net):
    rve = NetworkRVE(net, angular=AngularSpring(K=10.0))
    res = run_load_path(rve, "uniaxial", 0.04, 2)
    aff = run_load_path(AffineNetwork(net), "uniaxial", 0.04, 2)
    assert res.completed and aff.completed
    assert np.all(res.P[:, 0, 0] <= aff.P[:, 0, 0])
    # the affine network contracts laterally (positive Poisson effect)
    assert all(r.lateral_stretch < 1 for r in aff.records)


def test_shear_and_given_F(net):
    rve = NetworkRVE(net, angular=AngularSpring(K=10.0))
    res = run_load_path(rve, "shear", 0.02, 4)
    assert res.completed
    assert res.records[-1].F == [[1.0, 0.02], [0.0, 1.0]]
    Fend = [[1.02, 0.01], [0.0, 0.99]]
    res2 = run_load_path(rve, "F", steps=2, F_end=Fend)
    assert res2.completed
    np.testing.assert_allclose(res2.records[-1].F, Fend, atol=1e-15)
    np.testing.assert_allclose(res2.records[0].F, [[1.01, 0.005], [0.0, 0.995]], atol=1e-15)
    # the same F along two routes: the state is path-dependent only through the solver's
    # continuation, and at 2% this network has one equilibrium, so P agrees
    direct = run_load_path(rve, "F", steps=4, F_end=Fend)
    np.testing.assert_allclose(direct.P[-1], res2.P[-1], atol=1e-6 * np.abs(res2.P[-1]).max())


def test_records_stream_and_serialise(net):
    rve = NetworkRVE(net, angular=AngularSpring(K=10.0))
    seen = []
    res = run_load_path(rve, "strip-biaxial", 0.02, 3, on_step=lambda r: seen.append(r.as_dict()),
                        options=LoadPathOptions(positions=True, stretches=True))
    assert [d["step"] for d in seen] == [1, 2, 3]
    line = json.dumps(seen[-1])            # plain JSON
    back = json.loads(line)
    for key in ("F", "P", "cauchy", "Omega", "gamma", "gamma_xx", "gamma_yy", "phi",
                "iterations", "residual", "converged", "seconds"):
        assert key in back
    rec = res.records[-1]
    assert rec.positions.shape == (net.n_nodes, 2) and rec.stretch.shape == (net.n_segments,)
    # boundary nodes sit where F puts them; free nodes are the equilibrium ones
    F = np.array(rec.F)
    np.testing.assert_allclose(rec.positions[net.boundary],
                               0.5 + (net.nodes[net.boundary] - 0.5) @ F.T, atol=1e-14)
    d = rec.positions[net.segments[:, 1]] - rec.positions[net.segments[:, 0]]
    np.testing.assert_allclose(np.linalg.norm(d, axis=1) / net.lengths0, rec.stretch, rtol=1e-12)
    # Cauchy stress = P F^T / J
    np.testing.assert_allclose(rec.cauchy, np.array(rec.P) @ F.T / np.linalg.det(F), rtol=1e-12)


class _Fussy:
    """A neo-Hookean point that 'fails' when F moves by more than ``limit`` from its state."""

    name, supports_Q, supports_H = "fussy", False, False

    def __init__(self, limit, fail_above=None):
        self.inner = NeoHookean(mu=1.0, lam=1.0)
        self.limit, self.fail_above = limit, fail_above
        self.calls = []

    def initial_state(self, n):
        return np.broadcast_to(np.eye(2), (n, 2, 2)).copy()

    def evaluate(self, kin, state, want):
        r = self.inner.evaluate(kin, self.inner.initial_state(kin.n), want)
        jump = np.max(np.abs(kin.F - state), axis=(1, 2))
        ok = jump <= self.limit
        if self.fail_above is not None:
            ok &= kin.F[:, 0, 0] - 1 <= self.fail_above
        self.calls.append(float(kin.F[0, 0, 0] - 1))
        return replace(r, state=kin.F.copy(), converged=ok, iterations=np.ones(kin.n, int),
                       residual=np.where(ok, 0.0, 1.0))


def test_step_halving_recovers():
    m = _Fussy(limit=0.03)
    res = run_load_path(m, "strip-biaxial", 0.1, 1)
    assert res.completed
    r = res.records[0]
    # 0.1 -> 0.05 -> 0.025 accepted, then 0.05 (increment x2), 0.1 rejected ... all recorded
    assert r.halvings >= 2 and r.substeps >= 4 and r.converged
    assert r.strain == pytest.approx(0.1) and r.F[0][0] == pytest.approx(1.1)
    assert max(np.diff([0.0] + [c for c in m.calls])) <= 0.1 + 1e-12


def test_unconverged_step_is_reported_and_stops_the_path():
    m = _Fussy(limit=1.0, fail_above=0.025)
    seen = []
    res = run_load_path(m, "strip-biaxial", 0.04, 4, options=LoadPathOptions(max_halvings=3),
                        on_step=seen.append)
    assert not res.completed
    assert [r.converged for r in res.records] == [True, True, False]
    bad = res.records[-1]
    assert bad.step == 3 and bad.halvings == 4 and not bad.converged
    assert 0.02 < bad.strain < 0.03                 # the strain of the last attempt
    assert len(seen) == 3 and not seen[-1].converged
    # the returned state is the last converged one: a sub-step of step 3, at most at 0.025
    assert 0.02 <= res.state[0][0, 0] - 1 <= 0.025 + 1e-12


def test_input_errors(net):
    m = AffineNetwork(net)
    with pytest.raises(InputError, match="path: expected one of"):
        run_load_path(m, "biaxial", 0.1, 2)
    with pytest.raises(InputError, match="steps: expected a positive integer, got 0"):
        run_load_path(m, "uniaxial", 0.1, 0)
    with pytest.raises(InputError, match="strain: expected an engineering strain > -1, got -1.5"):
        run_load_path(m, "uniaxial", -1.5, 2)
    with pytest.raises(InputError, match="finite"):
        run_load_path(m, "shear", float("nan"), 2)
    with pytest.raises(InputError, match="det F > 0"):
        run_load_path(m, "F", steps=2, F_end=[[1, 0], [0, -1]])
    with pytest.raises(InputError, match="2x2"):
        run_load_path(m, "F", steps=2, F_end=[1, 0, 0])
    with pytest.raises(InputError, match="max_halvings"):
        LoadPathOptions(max_halvings=-1)


def test_node_positions_affine(net):
    F = np.array([[1.1, 0.2], [0.0, 0.9]])
    m = AffineNetwork(net)
    x = node_positions(m, F, m.initial_state(1))
    np.testing.assert_allclose(x, 0.5 + (net.nodes - 0.5) @ F.T)
    assert node_positions(NeoHookean(), F, None) is None

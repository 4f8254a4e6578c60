"""The conformance check tests the whole written contract: state, extras, geometry.

Each broken model below differs from a conforming one in one respect; the check must name it.
"""
import numpy as np
import pytest

from fe2_dolfinx.micro.affine import AffineNetwork
from fe2_dolfinx.micro.analytic import NeoHookean
from fe2_dolfinx.micro.conformance import check_micro_model
from fe2_dolfinx.micro.network import Network
from fe2_dolfinx.micro.protocol import ArrayState, Kinematics, MicroGeometry, Want

rng = np.random.default_rng(7)


def _kin(n=3):
    F = np.eye(2) + 0.1 * rng.standard_normal((n, 2, 2))
    return Kinematics(F)


class _NoneState(NeoHookean):
    """A model whose state is None (what a model without history might naively return)."""

    def initial_state(self, n_points):
        return None

    def evaluate(self, kin, state, want=Want()):
        r = super().evaluate(kin, ArrayState(kin.n, {}), want)
        r.state = None
        return r


class _WrongCount(NeoHookean):
    """Returns a response state of one point too few."""

    def evaluate(self, kin, state, want=Want()):
        r = super().evaluate(kin, state, want)
        r.state = ArrayState(kin.n - 1, {})
        return r


class _UndeclaredExtra(NeoHookean):
    """Returns an extra it does not declare."""

    def evaluate(self, kin, state, want=Want()):
        r = super().evaluate(kin, state, want)
        if want.extras:
            r.extras["secret"] = np.zeros(kin.n)
        return r


class _BadGeometry(AffineNetwork):
    """Geometry whose node positions at F = I are not the reference nodes."""

    def node_positions(self, kin, state):
        return super().node_positions(kin, state) + 0.1


def test_state_none_fails_with_a_clear_message():
    rep = check_micro_model(_NoneState(1.0, 1.0), _kin(), raise_on_failure=False)
    assert not rep.ok
    assert any("initial_state" in f and "ArrayState" in f and "NoneType" in f
               for f in rep.failures), rep.failures
    with pytest.raises(AssertionError, match="expected an ArrayState"):
        check_micro_model(_NoneState(1.0, 1.0), _kin())


def test_wrong_point_count_of_response_state_fails():
    rep = check_micro_model(_WrongCount(1.0, 1.0), _kin(), raise_on_failure=False,
                            check_batch=False)
    assert any("response state" in f and "expected 3 points" in f for f in rep.failures), \
        rep.failures


def test_undeclared_extra_fails():
    rep = check_micro_model(_UndeclaredExtra(1.0, 1.0), _kin(), raise_on_failure=False)
    assert any("extras" in f and "secret" in f for f in rep.failures), rep.failures


def _network():
    rng_ = np.random.default_rng(3)
    nodes = np.vstack([[[0, 0], [1, 0], [1, 1], [0, 1]], rng_.uniform(0.2, 0.8, (4, 2))])
    seg = np.array([[0, 4], [1, 5], [2, 6], [3, 7], [4, 5], [5, 6], [6, 7], [7, 4]])
    return Network(nodes, seg, boundary=[0, 1, 2, 3])


def test_geometry_checked_where_implemented():
    good = AffineNetwork(_network())
    assert isinstance(good, MicroGeometry)
    assert check_micro_model(good, _kin(), raise_on_failure=False).ok
    rep = check_micro_model(_BadGeometry(_network()), _kin(), raise_on_failure=False)
    assert any("reference nodes" in f for f in rep.failures), rep.failures


def test_arraystate_operations():
    a = ArrayState(3, {"x": np.arange(6.0).reshape(3, 2), "Y": np.zeros((3, 1, 4))})
    b = ArrayState(2, {"x": -np.ones((2, 2)), "Y": np.ones((2, 1, 12))})
    r = a.replaced([0, 2], b)
    assert r.arrays["x"].tolist() == [[-1, -1], [2, 3], [-1, -1]]
    assert r.arrays["Y"].shape == (3, 1, 12) and r.arrays["Y"][1].sum() == 0
    c = ArrayState.concatenate([a, b])
    assert c.n == 5 and c.arrays["Y"].shape == (5, 1, 12)
    assert np.array_equal(c.take([3, 4]).arrays["x"], b.arrays["x"])
    assert a.arrays["x"][0].tolist() == [0, 1]                # a itself unchanged
    with pytest.raises(ValueError, match="leading axis"):
        ArrayState(2, {"x": np.zeros(3)})

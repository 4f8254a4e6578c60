"""Tests of the closed-form neo-Hookean point model (numpy only; no dolfinx)."""
import numpy as np
import pytest

from fe2_dolfinx.micro.analytic import NeoHookean
from fe2_dolfinx.micro.protocol import Kinematics, MicroModel, Want

rng = np.random.default_rng(1234)
WANT_ALL = Want(tangent=True, Q=True, extras=True)


def _random_kin(n, with_H=True):
    F = np.eye(2) + 0.3 * rng.standard_normal((n, 2, 2))
    F[np.linalg.det(F) < 0.2] = np.eye(2)          # keep well inside det F > 0
    H = None
    if with_H:
        H = rng.standard_normal((n, 2, 2, 2))
        H = 0.5 * (H + np.swapaxes(H, 2, 3))         # symmetric in J, K as the protocol says
    return Kinematics(F, H)


def _full_model():
    return NeoHookean(mu=1.3, lam=2.1, q0=(0.2, -0.4), c_QF=0.7, b=(0.3, -1.1), c_PH=0.5,
                      a=(1.0, 0.4), c_QH=0.9)


def test_protocol_and_zero_stress_at_identity():
    m = NeoHookean(mu=2.0, lam=5.0)
    assert isinstance(m, MicroModel)
    r = m.evaluate(Kinematics(np.tile(np.eye(2), (3, 1, 1))), m.initial_state(3), WANT_ALL)
    assert np.abs(r.P).max() == 0.0
    assert np.all(r.converged)
    # small-strain limit: dPdF(I) = mu (d_ik d_JL + d_iL d_Jk) + lam d_iJ d_kL
    I = np.eye(2)
    C = 2.0 * (np.einsum("ik,JL->iJkL", I, I) + np.einsum("iL,Jk->iJkL", I, I)) \
        + 5.0 * np.einsum("iJ,kL->iJkL", I, I)
    np.testing.assert_allclose(r.dPdF[0], C, atol=1e-14)


@pytest.mark.parametrize("field,dfield,var", [("P", "dPdF", "F"), ("Q", "dQdF", "F"),
                                              ("P", "dPdH", "H"), ("Q", "dQdH", "H")])
def test_tangents_match_central_differences(field, dfield, var):
    m = _full_model()
    kin = _random_kin(5)
    st = m.initial_state(5)
    r0 = m.evaluate(kin, st, WANT_ALL)
    T = getattr(r0, dfield)
    h = 1e-6  # central differences: truncation O(h^2) ~ 1e-12, round-off ~ eps/h ~ 1e-10
    shape = (2, 2) if var == "F" else (2, 2, 2)
    for idx in np.ndindex(*shape):
        E = np.zeros((5,) + shape)
        E[(slice(None),) + idx] = 1.0
        if var == "H":                       # symmetric perturbation, as the protocol defines
            E = 0.5 * (E + np.swapaxes(E, 2, 3))
        def f(s):
            k = (Kinematics(kin.F + s * E, kin.H) if var == "F"
                 else Kinematics(kin.F, kin.H + s * E))
            return getattr(m.evaluate(k, st, Want(tangent=False, Q=True)), field)
        fd = (f(h) - f(-h)) / (2 * h)
        an = np.einsum(("piJ" if field == "P" else "pi") + {"F": "kL", "H": "kLM"}[var] + ","
                       + "p" + {"F": "kL", "H": "kLM"}[var] + "->p" + ("iJ" if field == "P" else "i"),
                       T, E)
        np.testing.assert_allclose(an, fd, atol=1e-8, rtol=1e-7)


def test_objectivity():
    m = NeoHookean(mu=1.0, lam=3.0)
    kin = _random_kin(6, with_H=False)
    th = 0.7
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    st = m.initial_state(6)
    P = m.evaluate(kin, st, Want(tangent=False)).P
    PR = m.evaluate(Kinematics(R @ kin.F), st, Want(tangent=False)).P
    np.testing.assert_allclose(PR, R @ P, atol=1e-13)
    # Cauchy stress symmetric
    sig = m.evaluate(kin, st, Want(tangent=False, extras=True)).extras["cauchy"]
    np.testing.assert_allclose(sig, np.swapaxes(sig, 1, 2), atol=1e-13)


def test_pure_and_want_honoured():
    m = _full_model()
    kin = _random_kin(4)
    F0, H0 = kin.F.copy(), kin.H.copy()
    st = m.initial_state(4)
    r = m.evaluate(kin, st, Want(tangent=False, Q=False))
    assert r.dPdF is None and r.Q is None and r.dQdF is None and r.dPdH is None
    np.testing.assert_array_equal(kin.F, F0)
    np.testing.assert_array_equal(kin.H, H0)
    r2 = m.evaluate(Kinematics(kin.F), st, WANT_ALL)       # no H: no H tangents
    assert r2.dPdH is None and r2.dQdH is None and r2.dQdF is not None


def test_inverted_point_reported_not_raised():
    m = NeoHookean()
    F = np.array([np.eye(2), np.diag([1.0, -1.0]), np.full((2, 2), np.nan)])
    r = m.evaluate(Kinematics(F), m.initial_state(3), WANT_ALL)
    assert r.converged.tolist() == [True, False, False]
    assert np.all(np.isfinite(r.P)) and np.all(np.isfinite(r.dPdF))


@pytest.mark.parametrize("full", [False, True])
def test_conformance_checker(full):
    conf = pytest.importorskip("fe2_dolfinx.micro.conformance")
    m = _full_model() if full else NeoHookean(1.3, 2.1)
    conf.check_micro_model(m, _random_kin(4, with_H=full), want=WANT_ALL)


def test_registry_name():
    reg = pytest.importorskip("fe2_dolfinx.micro.registry")
    m = reg.create_model("neo-hookean", mu=2.0, lam=1.0, q0=[0.1, 0.0])
    assert isinstance(m, NeoHookean) and m.mu == 2.0


def test_no_dolfinx_import():
    import subprocess, sys
    code = ("import sys, fe2_dolfinx.micro.analytic; "
            "bad = [m for m in ('dolfinx', 'ufl', 'petsc4py', 'mpi4py') if m in sys.modules]; "
            "sys.exit(1 if bad else 0)")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0

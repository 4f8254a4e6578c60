"""Fibril and angular laws: derivatives against finite differences, continuity, bad input."""
import numpy as np
import pytest

from fe2_dolfinx.errors import InputError
from fe2_dolfinx.micro.laws import AngularSpring, ExponentialLaw, LinearLaw

# central differences with h = 1e-6 on these smooth functions: truncation ~h² f''' and
# round-off ~eps f/h, both below 1e-8 relative for the ranges used
H = 1e-6
RTOL = 1e-6


@pytest.mark.parametrize("cap", [None, 1.15])
def test_exponential_law_derivative(cap):
    law = ExponentialLaw(alpha=40.0, beta=6.0)
    lam = np.concatenate([np.linspace(0.02, 1.6, 400)])
    lam = lam[np.abs(lam - (cap or 0)) > 1e-3]          # the cap is a kink of f'
    lam = lam[np.abs(lam - law.barrier_stretch) > 1e-3]
    f, df = law.force(lam, cap)
    fp, _ = law.force(lam + H, cap)
    fm, _ = law.force(lam - H, cap)
    fd = (fp - fm) / (2 * H)
    assert np.max(np.abs(fd - df) / np.maximum(np.abs(df), 1.0)) < RTOL


def test_exponential_law_values():
    law = ExponentialLaw(alpha=40.0, beta=6.0)
    f, df = law.force(np.array([1.0]))
    assert f[0] == 0.0 and np.isclose(df[0], 240.0)            # f'(1) = αβ
    lam = 1.3
    f, _ = law.force(np.array([lam]))
    assert np.isclose(f[0], 40.0 * (np.exp(6 * 0.5 * (lam ** 2 - 1)) - 1))
    # linear continuation beyond the cap: C1 at the cap, straight beyond
    cap = 1.1
    f1, d1 = law.force(np.array([cap - 1e-9, cap + 1e-9, 1.5]), cap)
    assert abs(f1[0] - f1[1]) < 1e-6 and abs(d1[0] - d1[1]) < 1e-5
    fc, dc = law.force(np.array([cap]))
    assert np.isclose(f1[2], fc[0] + dc[0] * (1.5 - cap))
    # compression: bounded by -α above the barrier, diverging below it
    fb, _ = law.force(np.array([0.3, 0.01, 1e-4]))
    assert -40.0 < fb[0] < 0 and fb[1] < -40.0 and fb[2] < fb[1]


def test_angular_spring_derivative_and_barrier():
    sp = AngularSpring(K=0.5, theta_barrier=0.05, barrier_K=0.5)
    th = np.linspace(1e-3, 2 * np.pi - 1e-3, 500)
    th = th[np.abs(th - 0.05) > 1e-3]
    th0 = np.full_like(th, 1.0)
    m, dm = sp.moment(th, th0)
    h = H * np.minimum(th, 1.0)        # relative step: the barrier varies on the scale θ
    mp, _ = sp.moment(th + h, th0)
    mm, _ = sp.moment(th - h, th0)
    assert np.max(np.abs((mp - mm) / (2 * h) - dm) / np.maximum(np.abs(dm), 1.0)) < RTOL
    m_small, _ = sp.moment(np.array([1e-3, 1e-6]), np.array([1.0, 1.0]))
    assert m_small[1] < m_small[0] < -0.5            # the barrier pushes the angle open
    # K = 0 keeps the barrier (with the solver's barrier_K)
    z = AngularSpring(K=0.0)
    m0, _ = z.moment(np.array([0.5, 0.005]), np.array([1.0, 1.0]), barrier_K=0.04)
    assert m0[0] == 0.0 and m0[1] < 0.0


@pytest.mark.parametrize("kw", [dict(alpha=0), dict(alpha=-1), dict(beta=0), dict(alpha=np.nan)])
def test_bad_exponential_parameters(kw):
    with pytest.raises(InputError, match="expected"):
        ExponentialLaw(**kw)


def test_bad_angular_and_linear_parameters():
    with pytest.raises(InputError, match="K"):
        AngularSpring(K=-1.0)
    with pytest.raises(InputError, match="k"):
        LinearLaw(k=0.0)


def test_exponential_curvature_is_the_derivative_of_the_stiffness():
    """ExponentialLaw.curvature (d²f/dλ², used for the cap's sensitivity) against central
    differences of df/dλ (error ~h²f'''' ≈ 1e-8 relative at h = 1e-5)."""
    law = ExponentialLaw(alpha=40.0, beta=6.0)
    lam = np.linspace(0.8, 1.4, 13)
    h = 1e-5
    fd = (law.force(lam + h)[1] - law.force(lam - h)[1]) / (2 * h)
    assert np.allclose(law.curvature(lam), fd, rtol=1e-7)

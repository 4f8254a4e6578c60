"""Batch composition must not change any point's answer (a floppy network: K = 0, no rotation).

The micro engine evaluates a batch of points together; under MPI a batch holds the points of
one rank, so a point's batch depends on the rank count. This checks, on the kind of network
where a coupling shows first (K = 0, rotation "none": near-zero stiffness eigenvalues, whose
sign decides the stability verdict), that P and the stability verdict of every point are the
same alone, in one batch of 12 and in batches of 8 + 4 and 5 + 7.

The stability verdict must be identical with both backends. P: bit for bit with the numpy
reference; the compiled backend (numba) rounds a point differently in its vectorised loops
over points (batches of ``ldl.FEW_LANES`` = 12 or more: here the batch of 12) than alone: measured 6e-13 relative here, so P is compared
to 1e-11 relative (about 50x that, 5e4 machine epsilons). (Before the pivot threshold of the
LDLᵀ verdict, ``PIVOT_TOL``, that round-off also flipped the verdict of 1 of 12 points here. The
floppy pivots here reach 7e-13 of their own row's diagonal, and a threshold of 1e-13 of it still
flipped one; ``PIVOT_TOL`` is 1e-11 of it.)
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from fe2_dolfinx.micro.protocol import Kinematics, Want
from fe2_dolfinx.micro.registry import create_model


def _backends():
    out = [pytest.param("numpy", 0.0, id="numpy")]
    try:
        import numba  # noqa: F401
        out.append(pytest.param("numba", 1e-11, id="numba"))
    except ImportError:                                    # pragma: no cover
        pass
    return out


@pytest.mark.parametrize("backend,rtol", _backends())
def test_batch_composition_does_not_change_a_point(backend, rtol):
    m = create_model("network", generate={"fibrils": 40, "kappa": 0.0, "seed": 3}, K=0.0,
                     rotation="none", averaging_length=0.1)
    m = dataclasses.replace(m, backend=backend, batch_size=None)
    rng = np.random.default_rng(1)
    n = 12
    F = np.tile(np.eye(2), (n, 1, 1))
    F[:, 0, 0] += rng.uniform(0.01, 0.03, n)
    F[:, 1, 0] += rng.uniform(0.0, 0.01, n)
    F[:, 0, 1] += rng.uniform(-0.005, 0.005, n)
    F[:, 1, 1] -= rng.uniform(0.0, 0.01, n)
    st = m.initial_state(n)

    def run(groups):
        P, stable = np.zeros((n, 2, 2)), np.zeros(n, bool)
        for g in groups:
            g = np.asarray(g)
            r = m.evaluate(Kinematics(F[g], None), st.take(g), Want(tangent=True))
            assert np.all(r.converged)
            P[g], stable[g] = r.P, r.stable
        return P, stable

    alone = run([[i] for i in range(n)])
    assert not alone[1].all()                      # the case of interest: unstable points
    for groups in ([np.arange(n)], [np.arange(8), np.arange(8, n)], [np.arange(5), np.arange(5, n)]):
        P, stable = run(groups)
        np.testing.assert_array_equal(stable, alone[1])
        if rtol == 0.0:
            np.testing.assert_array_equal(P, alone[0])
        else:
            np.testing.assert_allclose(P, alone[0], rtol=0, atol=rtol * np.abs(alone[0]).max())

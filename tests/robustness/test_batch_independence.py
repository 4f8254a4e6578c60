"""Batch composition must not change any point's answer (a floppy network: K = 0, no rotation).

The micro engine factorises a batch's Jacobians as one block-diagonal matrix; under MPI the
batches are the points of each rank, so a point's batch depends on the rank count. This checks,
on the kind of network where a coupling would show first (K = 0, rotation "none": near-zero
stiffness eigenvalues), that P and the stability verdict of every point are the same, bit for
bit, alone, in one batch and in two. (Measured with the same check on 16 points of the
case2_small network and of a 40-fibril network: identical. The stability verdict of such points
is decided by round-off, though: a 1e-15 change of F flips it at 1-2 of 16 points, with P equal
to 1e-13; see the report of issue 21.)
"""
from __future__ import annotations

import numpy as np

from fe2_dolfinx.micro.protocol import Kinematics, Want
from fe2_dolfinx.micro.registry import create_model


def test_batch_composition_does_not_change_a_point():
    m = create_model("network", generate={"fibrils": 40, "kappa": 0.0, "seed": 3}, K=0.0,
                     rotation="none", averaging_length=0.1)
    rng = np.random.default_rng(1)
    n = 6
    F = np.tile(np.eye(2), (n, 1, 1))
    F[:, 0, 0] += rng.uniform(0.01, 0.03, n)
    F[:, 1, 0] += rng.uniform(0.0, 0.01, n)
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
    for groups in ([np.arange(n)], [np.arange(3), np.arange(3, n)], [[0, 5], [1, 2, 3, 4]]):
        P, stable = run(groups)
        np.testing.assert_array_equal(P, alone[0])
        np.testing.assert_array_equal(stable, alone[1])

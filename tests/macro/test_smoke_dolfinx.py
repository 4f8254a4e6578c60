"""The small dolfinx solve (fe2_dolfinx.macro.smoke): a finite-strain patch test with a known answer.

Runs serially and under ``mpirun -n 2`` (marker ``mpi``); the answer must not depend on the rank
count.
"""
from __future__ import annotations

import json
import math

import pytest

pytest.importorskip("dolfinx")

from fe2_dolfinx.macro.smoke import exact_uniaxial, solve_patch_test  # noqa: E402

pytestmark = pytest.mark.mpi

MU, LMBDA = 1.0, 2.0


def test_exact_uniaxial_state_is_traction_free_laterally():
    a, b, P_yy = exact_uniaxial(0.2, MU, LMBDA)
    J = a * b
    P_xx = MU * (a - 1 / a) + LMBDA * math.log(J) / a
    assert abs(P_xx) < 1e-14  # the root of a smooth scalar equation, to round-off
    assert b == pytest.approx(1.2) and 0.8 < a < 1.0  # lateral contraction, J > 0


@pytest.mark.parametrize("stretch", [0.2, -0.1])
def test_patch_test_is_exact(stretch, tmp_out, mpi_size):
    res = solve_patch_test(n=4, stretch=stretch, mu=MU, lmbda=LMBDA, outdir=tmp_out)
    _, _, P_yy = exact_uniaxial(stretch, MU, LMBDA)
    assert res.converged and res.ranks == mpi_size
    # Q1 reproduces the homogeneous (linear) displacement exactly, so the error is the Newton
    # tolerance (|R| <= 1e-12) times an O(1) inverse stiffness: 1e-10 leaves a wide margin.
    assert res.max_error_u < 1e-10
    assert res.reaction_y == pytest.approx(P_yy * 1.0, rel=1e-10)
    assert res.newton_iterations <= 8  # quadratic convergence from u = 0 at 20 % strain
    # Output files: XDMF (collective) and the JSON record written by rank 0.
    assert (tmp_out / "smoke.xdmf").is_file() and (tmp_out / "smoke.h5").is_file()
    record = json.loads((tmp_out / "smoke.json").read_text())
    assert record["reaction_y"] == pytest.approx(res.reaction_y, rel=1e-15)


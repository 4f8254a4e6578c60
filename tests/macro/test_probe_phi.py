"""The probe cell's φ: an axial angle (mod π), so not the arithmetic mean of its Gauss points'.

A cell whose points' fibres lie at 178° and 2° is aligned with x (φ = 0 ≡ 180°); the points'
arithmetic mean says 90°, across the pull. The probe (``macro.snapshots.cell_mean_extras``)
and the studies' reader (``scenes.study._probe_phi_deg``, which also reads probe.csv files
written before) take the φ of the cell's mean Ω instead, as the whole network's box does.
"""
import numpy as np
import pytest

from fe2_dolfinx.macro.snapshots import cell_mean_extras
from fe2_dolfinx.micro.stats import birefringence
from fe2_dolfinx.scenes.study import _probe_phi_deg


def _points(deg, aniso=0.15):
    """Per-point extras of points whose Ω has principal direction ``deg`` (degrees)."""
    phi = np.radians(np.asarray(deg, float))
    c, s = np.cos(phi), np.sin(phi)
    om = 0.5 * np.eye(2) + aniso * np.stack([np.stack([c * c - s * s, 2 * c * s], -1),
                                             np.stack([2 * c * s, s * s - c * c], -1)], -2) / 2
    b = birefringence(om, 1.0, 1.0)
    vals = {k: b[k] for k in ("phi", "phi_deg", "cos_phi", "sin_phi", "Omega1", "Omega2",
                               "gamma")}
    vals.update(Omega_xx=om[:, 0, 0], Omega_xy=om[:, 0, 1], Omega_yy=om[:, 1, 1])
    return vals


def _axial_diff(a, b):
    return abs((a - b + 90.0) % 180.0 - 90.0)


@pytest.mark.parametrize("degs, expect", [([178.0, 2.0, 179.0, 1.0], 0.0),
                                          ([100.0, 80.0, 95.0, 85.0], 90.0),
                                          ([130.0, 140.0, 135.0, 135.0], 135.0)])
def test_cell_phi_is_the_mean_omegas(degs, expect):
    vals = _points(degs)
    assert np.degrees(np.mean(vals["phi"])) == pytest.approx(np.mean(np.mod(degs, 180.0)))
    out = cell_mean_extras(vals)
    assert _axial_diff(out["phi_deg"], expect) < 1e-9
    assert _axial_diff(np.degrees(out["phi"]), expect) < 1e-9
    assert out["cos_phi"] == pytest.approx(np.cos(out["phi"]))
    assert out["sin_phi"] == pytest.approx(np.sin(out["phi"]))
    # the linear extras stay the points' means
    assert out["Omega_xx"] == pytest.approx(np.mean(vals["Omega_xx"]))
    assert out["gamma"] == pytest.approx(np.mean(vals["gamma"]))


def test_straddling_points_are_not_read_as_across_the_pull():
    vals = _points([178.0, 2.0, 177.0, 3.0])
    naive = np.degrees(np.mean(vals["phi"]))
    assert _axial_diff(naive, 90.0) < 1.0          # what the arithmetic mean said
    assert _axial_diff(cell_mean_extras(vals)["phi_deg"], 0.0) < 1e-9


def test_without_omega_the_doubled_angle_mean():
    vals = _points([178.0, 2.0, 176.0, 4.0])
    vals = {k: v for k, v in vals.items() if not k.startswith("Omega_")}
    out = cell_mean_extras(vals)
    assert _axial_diff(out["phi_deg"], 0.0) < 1e-9
    assert out["cos_phi"] == pytest.approx(1.0) or out["cos_phi"] == pytest.approx(-1.0)


def test_the_study_reads_phi_from_the_rows_omega():
    """probe.csv rows as written before the fix: ``phi`` holds the points' arithmetic mean."""
    rows = [_points([178.0, 2.0]), _points([95.0, 85.0])]
    pr = {k: np.array([float(np.mean(r[k])) for r in rows]) for k in rows[0]}
    assert _axial_diff(np.degrees(pr["phi"][0]), 90.0) < 1e-9      # the wrong column
    got = _probe_phi_deg(pr)
    assert _axial_diff(got[0], 0.0) < 1e-9 and _axial_diff(got[1], 90.0) < 1e-9
    old = {k: v for k, v in pr.items() if not k.startswith("Omega_")}
    assert np.allclose(_probe_phi_deg(old), np.degrees(pr["phi"]))

"""The custom-micromesh example (examples/lattice): its committed file is what its script writes,
in the documented format, and on it the network RVE with axial forces equals the affine model
(every free node of the cut lattice keeps its six neighbours' directions)."""
from __future__ import annotations

import runpy

import numpy as np

from fe2_dolfinx.micro.network import load_network
from fe2_dolfinx.micro.protocol import Kinematics, Want
from fe2_dolfinx.micro.registry import create_model


def test_committed_lattice_is_what_the_script_writes(repo_root, tmp_path):
    folder = repo_root / "examples" / "lattice"
    mod = runpy.run_path(str(folder / "make_lattice.py"))
    mod["main"](["-o", str(tmp_path / "t.npz")])
    with np.load(tmp_path / "t.npz") as new, np.load(folder / "triangular_lattice.npz") as old:
        assert sorted(new.files) == sorted(old.files) == ["boundary", "meta", "nodes", "segments"]
        # the coordinates to round-off (sin/cos of the rotation may differ in the last bit
        # between numpy builds and CPUs), the connectivity exactly
        np.testing.assert_allclose(new["nodes"], old["nodes"], rtol=0, atol=1e-12)
        for k in ("segments", "boundary"):
            np.testing.assert_array_equal(new[k], old[k])
    net = load_network(folder / "triangular_lattice.npz")   # validates the format
    assert set(np.bincount(net.segments.ravel())[net.interior]) == {6}


def test_network_on_the_lattice_is_affine(repo_root):
    path = str(repo_root / "examples" / "lattice" / "triangular_lattice.npz")
    F = np.array([[[1.1, 0.03], [0.02, 0.97]], [[1.05, 0.0], [0.0, 1.0]], [[0.98, -0.05], [0.0, 1.02]]])
    net = create_model("network", network=path, clean=False, rotation="none", averaging_length=0.2)
    aff = create_model("affine", network=path, clean=False, averaging_length=0.2)
    rn = net.evaluate(Kinematics(F), net.initial_state(3), Want(tangent=True))
    ra = aff.evaluate(Kinematics(F), aff.initial_state(3), Want(tangent=True))
    assert rn.converged.all()
    # the affine positions are the equilibrium: equal up to the micro solver's tolerance
    np.testing.assert_allclose(rn.P, ra.P, rtol=1e-9, atol=1e-9 * np.abs(ra.P).max())
    np.testing.assert_allclose(rn.dPdF, ra.dPdF, rtol=1e-7, atol=1e-7 * np.abs(ra.dPdF).max())

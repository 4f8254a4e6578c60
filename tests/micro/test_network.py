"""The Network record and its .npz format (no dolfinx)."""
import json

import numpy as np
import pytest

from fe2_dolfinx.errors import NetworkFormatError
from fe2_dolfinx.micro.generate import generate_network
from fe2_dolfinx.micro.network import Network, load_network, save_network


def test_roundtrip(tmp_path):
    net = generate_network(130, 0.5, 10.0, seed=4)
    p = save_network(net, tmp_path / "a.npz")
    back = load_network(p)
    for name in ("nodes", "segments", "boundary", "fibril"):
        np.testing.assert_array_equal(getattr(back, name), getattr(net, name))
    for k, v in net.meta.items():
        assert back.meta[k] == v
    assert back.meta["file"] == str(p)
    # other tools can read it with plain numpy
    z = np.load(p)
    assert json.loads(str(z["meta"]))["seed"] == 4
    assert z["nodes"].dtype == np.float64 and z["segments"].dtype == np.int64


def test_suffix_added(tmp_path):
    net = generate_network(20, seed=1)
    assert save_network(net, tmp_path / "x").suffix == ".npz"


def test_segment_angles_axial():
    nodes = np.array([[0, 0.5], [1, 0.5], [0.5, 0], [0.5, 1], [1, 1], [0, 0]])
    net = Network(nodes, [[1, 0], [2, 3], [4, 5]], [0, 1, 2, 3, 4, 5])
    np.testing.assert_allclose(net.segment_angles(), [0, np.pi / 2, np.pi / 4], atol=1e-15)
    a = generate_network(100, seed=0).segment_angles()
    assert (a >= 0).all() and (a < np.pi).all()


def test_with_meta_copies():
    net = generate_network(20, seed=1)
    n2 = net.with_meta(label="x")
    assert n2.meta["label"] == "x" and "label" not in net.meta
    assert n2.nodes is net.nodes


def test_arrays_read_only():
    net = generate_network(20, seed=1)
    with pytest.raises(ValueError):
        net.nodes[0, 0] = 0.3


@pytest.mark.parametrize("content,match", [
    (None, "no such network file"),
    (b"not a zip", "expected a numpy .npz network file"),
])
def test_unreadable(tmp_path, content, match):
    p = tmp_path / "bad.npz"
    if content is not None:
        p.write_bytes(content)
    with pytest.raises(NetworkFormatError, match=match):
        load_network(p)


def test_malformed(tmp_path):
    p = tmp_path / "m.npz"
    np.savez(p, nodes=np.zeros((3, 2)), segments=np.array([[0, 1]]))
    with pytest.raises(NetworkFormatError, match=r"missing key\(s\) \['boundary'\]"):
        load_network(p)
    np.savez(p, nodes=np.array([[0, 0.5], [2.0, 0.5]]), segments=np.array([[0, 1]]),
             boundary=np.array([0]))
    with pytest.raises(NetworkFormatError, match=r"m.npz: nodes: expected coordinates in \[0, 1\]"):
        load_network(p)
    np.savez(p, nodes=np.array([[0, 0.5], [0.6, 0.5]]), segments=np.array([[0, 1]]),
             boundary=np.array([1]))
    with pytest.raises(NetworkFormatError, match="not on the RVE edge"):
        load_network(p)


def test_network_modules_import_no_fenics_or_mpi():
    import subprocess
    import sys
    code = ("import sys, fe2_dolfinx.micro.network, fe2_dolfinx.micro.generate, "
            "fe2_dolfinx.micro.clean, fe2_dolfinx.micro.stats\n"
            "bad = [m for m in ('dolfinx', 'ufl', 'basix', 'ffcx', 'petsc4py', 'mpi4py', "
            "'matplotlib') if m in sys.modules]\n"
            "assert not bad, bad")
    from pathlib import Path
    root = Path(__file__).resolve().parents[2]
    r = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr

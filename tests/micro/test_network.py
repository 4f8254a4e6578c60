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
            "fe2_dolfinx.micro.clean, fe2_dolfinx.micro.stats, fe2_dolfinx.micro.draw\n"
            "bad = [m for m in ('dolfinx', 'ufl', 'basix', 'ffcx', 'petsc4py', 'mpi4py', "
            "'matplotlib') if m in sys.modules]\n"
            "assert not bad, bad")
    from pathlib import Path
    root = Path(__file__).resolve().parents[2]
    r = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


# ------------------------------------------------------------------------------- drawing
def _read_legacy_vtk(path):
    """Minimal legacy ASCII reader for what write_vtk writes (independent of the writer)."""
    tok = path.read_text().split("\n")
    out = {"cell_data": {}, "point_data": {}}
    i, section = 0, None
    while i < len(tok):
        w = tok[i].split()
        if not w:
            i += 1
            continue
        if w[0] == "POINTS":
            n = int(w[1])
            out["points"] = np.array([list(map(float, tok[i + 1 + k].split())) for k in range(n)])
            i += 1 + n
        elif w[0] == "CELLS":
            m = int(w[1])
            out["cells"] = np.array([list(map(int, tok[i + 1 + k].split())) for k in range(m)])
            i += 1 + m
        elif w[0] == "CELL_TYPES":
            m = int(w[1])
            out["types"] = np.array([int(tok[i + 1 + k]) for k in range(m)])
            i += 1 + m
        elif w[0] in ("CELL_DATA", "POINT_DATA"):
            section, count = w[0].lower(), int(w[1])
            i += 1
        elif w[0] == "SCALARS":
            i += 2
            vals = [list(map(float, tok[i + k].split())) for k in range(count)]
            out[section][w[1]] = np.array(vals).squeeze(-1) if int(w[3]) == 1 else np.array(vals)
            i += count
        elif w[0] == "VECTORS":
            vals = [list(map(float, tok[i + 1 + k].split())) for k in range(count)]
            out[section][w[1]] = np.array(vals)
            i += 1 + count
        else:
            i += 1
    return out


def test_write_vtk_legacy_roundtrip(tmp_path):
    from fe2_dolfinx.micro.draw import VTK_LINE, write_vtk

    net = generate_network(60, 0.5, 0.0, seed=2)
    u = 0.01 * np.random.default_rng(0).standard_normal((net.n_nodes, 2))
    lam = np.linspace(0.9, 1.1, net.n_segments)
    bflag = np.zeros(net.n_nodes, dtype=bool)
    bflag[net.boundary] = True
    p = write_vtk(tmp_path / "n.vtk", net.nodes, net.segments,
                  cell_data={"stretch": lam, "fibril": net.fibril},
                  point_data={"u": u, "boundary": bflag})
    r = _read_legacy_vtk(p)
    np.testing.assert_array_equal(r["points"][:, :2], net.nodes)  # repr: exact round trip
    assert (r["points"][:, 2] == 0).all()
    np.testing.assert_array_equal(r["cells"][:, 0], 2)
    np.testing.assert_array_equal(r["cells"][:, 1:], net.segments)
    assert (r["types"] == VTK_LINE).all()
    np.testing.assert_array_equal(r["cell_data"]["stretch"], lam)
    np.testing.assert_array_equal(r["cell_data"]["fibril"], net.fibril)
    np.testing.assert_array_equal(r["point_data"]["u"][:, :2], u)
    np.testing.assert_array_equal(r["point_data"]["boundary"], bflag)


def test_write_vtu_parses(tmp_path):
    import xml.etree.ElementTree as ET

    from fe2_dolfinx.micro.draw import write_vtk

    net = generate_network(40, seed=3)
    p = write_vtk(tmp_path / "n.vtu", net.nodes, net.segments, cell_data={"L0": net.lengths0})
    root = ET.parse(p).getroot()
    piece = root.find("UnstructuredGrid/Piece")
    assert int(piece.get("NumberOfPoints")) == net.n_nodes
    assert int(piece.get("NumberOfCells")) == net.n_segments
    arrays = {a.get("Name"): np.array(a.text.split(), dtype=float) for a in root.iter("DataArray")}
    np.testing.assert_array_equal(arrays["Points"].reshape(-1, 3)[:, :2], net.nodes)
    np.testing.assert_array_equal(arrays["connectivity"].reshape(-1, 2), net.segments)
    np.testing.assert_array_equal(arrays["offsets"], 2 * np.arange(1, net.n_segments + 1))
    assert (arrays["types"] == 3).all()
    np.testing.assert_array_equal(arrays["L0"], net.lengths0)


def test_write_vtk_errors(tmp_path):
    from fe2_dolfinx.errors import InputError
    from fe2_dolfinx.micro.draw import write_vtk

    net = generate_network(10, seed=3)
    with pytest.raises(InputError, match=r"expected a \.vtk or \.vtu"):
        write_vtk(tmp_path / "n.txt", net.nodes, net.segments)
    with pytest.raises(InputError, match="cell_data 'a' expected shape"):
        write_vtk(tmp_path / "n.vtk", net.nodes, net.segments, cell_data={"a": [1, 2]})


def test_plot_network_png(tmp_path):
    pytest.importorskip("matplotlib")
    from matplotlib.image import imread

    from fe2_dolfinx.micro.draw import plot_network

    net = generate_network(80, 1.0, 45.0, seed=1)
    p = tmp_path / "net.png"
    ax = plot_network(net, path=p)
    img = imread(p)
    assert img.ndim == 3 and min(img.shape[:2]) > 200
    assert img[..., :3].std() > 0.05  # something was drawn
    x = net.nodes @ np.array([[1.1, 0.0], [0.0, 0.95]]).T
    ax = plot_network(x, net.segments, lengths0=net.lengths0, boundary=net.boundary,
                      color_by="stretch", path=tmp_path / "s.png")
    coll = ax.collections[0]
    np.testing.assert_allclose(coll.get_array(), np.hypot(*(x[net.segments[:, 1]]
                               - x[net.segments[:, 0]]).T) / net.lengths0)
    plot_network(net, color_by="angle", ax=ax)

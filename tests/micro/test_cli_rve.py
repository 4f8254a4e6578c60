"""``fe2 rve``: outputs, provenance, and clear errors for bad input (no dolfinx needed)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from fe2_dolfinx.cli import main
from fe2_dolfinx.micro.clean import clean_network
from fe2_dolfinx.micro.generate import generate_network
from fe2_dolfinx.micro.network import save_network

GEN = "100,0,0,0"     # 100 isotropic fibrils, seed 0: ~0.1 s per 2-step path


@pytest.fixture(scope="module")
def net_file(tmp_path_factory):
    net, _ = clean_network(generate_network(100, 0.0, 0.0, 0), merge_tol=1e-3)
    return save_network(net, tmp_path_factory.mktemp("net") / "net.npz"), net


def _lines(path):
    return [json.loads(t) for t in path.read_text().splitlines()]


def test_uniaxial_writes_records_provenance_positions_plot(tmp_path, capsys):
    out = tmp_path / "o"
    rc = main(["rve", "--generate", GEN, "--strain", "0.02", "--steps", "2", "-o", str(out),
               "--save-positions", "--plot"])
    assert rc == 0
    recs = _lines(out / "rve.jsonl")
    assert [r["step"] for r in recs] == [1, 2] and all(r["converged"] for r in recs)
    for key in ("F", "P", "cauchy", "Omega", "gamma", "gamma_xx", "gamma_yy", "phi",
                "iterations", "residual", "converged", "seconds", "lateral_stretch"):
        assert key in recs[-1], key
    assert recs[-1]["F"][0][0] == pytest.approx(1.02)
    assert abs(recs[-1]["P"][1][1]) < 1e-6 * abs(recs[-1]["P"][0][0]) + 1e-6
    prov = json.loads((out / "provenance.json").read_text())
    assert prov["inputs"]["generate"] == {"fibrils": 100, "kappa": 0.0, "mean_angle": 0.0, "seed": 0}
    assert prov["inputs"]["merge_tol"] == 1e-3 and prov["seeds"]["generate"] == 0
    assert prov["network"]["generator"] == "fibrillogenesis-1" and "clean" in prov["network"]
    assert set(prov["versions"]) >= {"python", "numpy", "scipy"}
    assert "git_commit" in prov and prov["date"] and prov["machine"]["platform"]
    assert prov["result"]["completed"] and prov["result"]["steps_done"] == 2
    z = np.load(out / "positions.npz")
    assert z["x"].shape == (2, prov["network"]["n_nodes"], 2) and z["F"].shape == (2, 2, 2)
    assert (out / "rve.png").stat().st_size > 5000
    assert "wrote" in capsys.readouterr().out


def test_network_file_affine_shear_and_F(net_file, tmp_path):
    path, net = net_file
    out = tmp_path / "a"
    assert main(["rve", str(path), "--model", "affine", "--path", "shear", "--strain", "0.05",
                 "--steps", "3", "-o", str(out)]) == 0
    recs = _lines(out / "rve.jsonl")
    assert len(recs) == 3 and recs[-1]["F"] == [[1.0, 0.05], [0.0, 1.0]]
    assert recs[-1]["iterations"] == 0              # affine: no equilibrium
    out2 = tmp_path / "b"
    assert main(["rve", str(path), "--path", "F", "--F", "1.02,0,0,0.99", "--steps", "2",
                 "--K", "10", "--rotation", "energy", "-o", str(out2)]) == 0
    recs = _lines(out2 / "rve.jsonl")
    assert recs[-1]["F"] == [[1.02, 0.0], [0.0, 0.99]] and recs[-1]["converged"]
    prov = json.loads((out2 / "provenance.json").read_text())
    assert prov["inputs"]["network"] == str(path) and prov["inputs"]["merge_tol"] == 1e-9


def test_unconverged_step_is_written_and_exit_code_1(tmp_path, capsys):
    out = tmp_path / "f"
    # one Newton iteration per solve and no halving: the first step cannot converge
    rc = main(["rve", "--generate", GEN, "--path", "strip-biaxial", "--strain", "0.05",
               "--steps", "5", "--max-iter", "1", "--max-halvings", "0", "-o", str(out)])
    assert rc == 1
    recs = _lines(out / "rve.jsonl")
    assert len(recs) == 1 and recs[0]["converged"] is False and recs[0]["residual"] > 1e-9
    assert "did not converge" in capsys.readouterr().err
    prov = json.loads((out / "provenance.json").read_text())
    assert prov["result"]["completed"] is False


@pytest.mark.parametrize("argv, message", [
    (["--steps", "0"], "--steps: expected a positive integer, got 0"),
    (["--steps", "two"], "--steps: expected a positive integer, got two"),
    (["--strain", "-1"], "--strain: expected an engineering strain > -1, got -1"),
    (["--strain", "nan"], "--strain: expected an engineering strain > -1, got nan"),
    (["--K", "-0.1"], "--K: expected a rotational stiffness >= 0, got -0.1"),
    (["--alpha", "0"], "--alpha: expected a force unit > 0, got 0"),
    (["--beta", "x"], "--beta: expected a nonlinearity > 0, got x"),
    (["--cap", "0.9"], "--cap: expected 'macro', 'none' or a stretch > 1, got 0.9"),
    (["--averaging-length", "-2"], "--averaging-length: expected a length > 0, got -2"),
    (["--F", "1,0,0,1"], "--F: only used with --path F"),
    (["--path", "F", "--F", "1,0,0"], "--F: expected 4 comma-separated numbers"),
    (["--path", "F", "--F", "1,0,a,1"], "--F: expected 4 finite numbers F11,F12,F21,F22, got a"),
    (["--path", "F", "--F", "1,0,0,-1"], "--F: expected a deformation gradient with det F > 0"),
])
def test_bad_values(tmp_path, capsys, argv, message):
    base = ["rve", "--generate", GEN, "-o", str(tmp_path / "x")]
    if "--strain" not in argv and "--path" not in argv:
        base += ["--strain", "0.01"]
    if argv[:2] == ["--path", "F"]:
        base = [a for a in base if a not in ("--strain", "0.01")]
    rc = main(base + argv)
    assert rc == 2
    err = capsys.readouterr().err
    assert f"fe2: error: {message}" in err, err
    assert not (tmp_path / "x").exists()           # nothing written for bad input


@pytest.mark.parametrize("argv, message", [
    (["--strain", "0.1"], "expected exactly one of NETWORK.npz or --generate"),
    (["--generate", "100,0,0", "--strain", "0.1"], "--generate: expected FIBRILS,KAPPA,ANGLE,SEED"),
    (["--generate", "0,0,0,1", "--strain", "0.1"], "--generate FIBRILS: expected a positive integer, got 0"),
    (["--generate", "10,-1,0,1", "--strain", "0.1"], "--generate KAPPA: expected a finite number >= 0, got -1"),
    (["--generate", GEN], "--strain: expected the final strain of the uniaxial path, got none"),
    (["--generate", GEN, "--path", "F"], "--path F: expected --F F11,F12,F21,F22, got none"),
    (["--generate", GEN, "--path", "F", "--F", "1,0,0,1", "--strain", "0.1"], "--strain: not used with --path F"),
])
def test_bad_combinations(tmp_path, capsys, argv, message):
    assert main(["rve"] + argv + ["-o", str(tmp_path / "x")]) == 2
    assert f"fe2: error: {message}" in capsys.readouterr().err


def test_bad_network_files(tmp_path, capsys, net_file):
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip file at all")
    assert main(["rve", str(junk), "--strain", "0.1", "-o", str(tmp_path / "x")]) == 2
    assert "expected a numpy .npz network file" in capsys.readouterr().err
    bad = tmp_path / "bad.npz"
    np.savez(bad, nodes=np.zeros((3, 2)), segments=np.array([[0, 1]]))
    assert main(["rve", str(bad), "--strain", "0.1", "-o", str(tmp_path / "x")]) == 2
    assert "missing key(s) ['boundary']" in capsys.readouterr().err
    assert main(["rve", str(tmp_path / "none.npz"), "--strain", "0.1", "-o", str(tmp_path / "x")]) == 2
    assert "no such network file" in capsys.readouterr().err
    f = tmp_path / "afile"
    f.write_text("x")
    assert main(["rve", str(net_file[0]), "--strain", "0.1", "-o", str(f)]) == 2
    assert "-o/--output: expected a folder, got the file" in capsys.readouterr().err


def test_unknown_options_are_usage_errors(tmp_path, capsys):
    assert main(["rve", "--generate", GEN, "--strain", "0.1", "-o", str(tmp_path), "--bogus"]) == 2
    assert "unrecognized arguments: --bogus" in capsys.readouterr().err
    assert main(["rve", "--generate", GEN, "--path", "biaxial", "-o", str(tmp_path)]) == 2
    assert "invalid choice: 'biaxial'" in capsys.readouterr().err

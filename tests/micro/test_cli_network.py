"""``fe2 network`` subcommands, through a tiny argparse harness (no dolfinx, no framework)."""
import argparse
import json

import numpy as np
import pytest

from fe2_dolfinx.cli import network as cli_network
from fe2_dolfinx.errors import InputError, NetworkFormatError
from fe2_dolfinx.micro.clean import clean_network
from fe2_dolfinx.micro.generate import generate_network
from fe2_dolfinx.micro.network import Network, load_network, save_network


def run(argv):
    """Parse like ``fe2 <argv>`` with only the network command registered; run its func."""
    parser = argparse.ArgumentParser(prog="fe2")
    sub = parser.add_subparsers(dest="command")
    cli_network.add_parser(sub)
    args = parser.parse_args(argv)
    return args.func(args)


def test_generate_writes_the_cleaned_network(tmp_path, capsys):
    out = tmp_path / "net.npz"
    rc = run(["network", "generate", "--fibrils", "130", "--kappa", "0.8", "--mean-angle", "30",
              "--seed", "5", "-o", str(out), "--png", "--vtk"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "generated 130 fibrils" in text and "clean:" in text and f"wrote {out}" in text
    net = load_network(out)
    ref, _ = clean_network(generate_network(130, 0.8, 30.0, 5))
    np.testing.assert_array_equal(net.nodes, ref.nodes)
    np.testing.assert_array_equal(net.segments, ref.segments)
    assert net.meta["seed"] == 5 and net.meta["clean"]["nodes_in"] == 260
    assert (tmp_path / "net.png").stat().st_size > 1000
    assert (tmp_path / "net.vtk").read_text().startswith("# vtk DataFile")


def test_generate_no_clean_and_named_outputs(tmp_path, capsys):
    out = tmp_path / "raw"
    rc = run(["network", "generate", "-n", "40", "-o", str(out), "--no-clean",
              "--vtk", str(tmp_path / "x.vtu")])
    assert rc == 0
    net = load_network(tmp_path / "raw.npz")
    assert "clean" not in net.meta and net.n_nodes == 80
    assert (tmp_path / "x.vtu").read_text().startswith("<?xml")
    assert "clean:" not in capsys.readouterr().out


def test_show_text_and_json(tmp_path, capsys):
    p = save_network(generate_network(100, 1.0, 0.0, 2), tmp_path / "n.npz")
    assert run(["network", "show", str(p)]) == 0
    text = capsys.readouterr().out
    assert "Omega0" in text and "degree histogram" in text and "fibrillogenesis-1" in text
    assert run(["network", "show", str(p), "--json", "--png", str(tmp_path / "n.png")]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["n_nodes"] == 200 and s["file"] == str(p) and s["Omega0_xx"] > 0.5
    assert (tmp_path / "n.png").exists()


def test_clean_command(tmp_path, capsys):
    nodes = np.array([[0, 0.5], [0.5, 0.5], [1, 0.5], [0.2, 0.2], [0.3, 0.25], [0.7, 0.7]])
    net = Network(nodes, [[0, 1], [1, 2], [3, 4], [1, 5]], [0, 2])
    p = save_network(net, tmp_path / "in.npz")
    assert run(["network", "clean", str(p), "-o", str(tmp_path / "out.npz")]) == 0
    text = capsys.readouterr().out
    assert "removed 1 floating component" in text and "pruned 1 dangling" in text
    c = load_network(tmp_path / "out.npz")
    assert c.n_nodes == 3 and c.n_segments == 2
    assert run(["network", "clean", str(p), "-o", str(tmp_path / "o2.npz"),
                "--collapse-degree2"]) == 0
    assert load_network(tmp_path / "o2.npz").n_segments == 1


@pytest.mark.parametrize("argv,message", [
    (["generate", "--fibrils", "-3"], "--fibrils: expected a positive integer, got -3"),
    (["generate", "--fibrils", "0"], "--fibrils: expected a positive integer, got 0"),
    (["generate", "--fibrils", "2.5"], "--fibrils: expected a positive integer, got 2.5"),
    (["generate", "--fibrils", "ten"], "--fibrils: expected a positive integer, got ten"),
    (["generate", "-n", "5", "--kappa", "-1"], "--kappa: expected a finite number >= 0, got -1"),
    (["generate", "-n", "5", "--kappa", "nan"], "--kappa: expected a finite number >= 0, got nan"),
    (["generate", "-n", "5", "--mean-angle", "north"], "--mean-angle: expected a finite angle in degrees, got north"),
    (["generate", "-n", "5", "--seed", "-1"], "--seed: expected an integer >= 0, got -1"),
    (["generate", "-n", "5", "--png", "x.jpg"], "--png: expected a file name ending in .png, got x.jpg"),
    (["generate", "-n", "5", "--vtk", "x.vtp"], "--vtk: expected a file name ending in .vtk or .vtu, got x.vtp"),
])
def test_generate_input_errors(tmp_path, argv, message):
    argv = ["network"] + argv + ["-o", str(tmp_path / "o.npz")]
    with pytest.raises(InputError) as e:
        run(argv)
    assert str(e.value) == message
    assert not (tmp_path / "o.npz").exists()


def test_output_suffix_error(tmp_path):
    with pytest.raises(InputError, match="-o/--output: expected a .npz file name, got .*o.txt"):
        run(["network", "generate", "-n", "5", "-o", str(tmp_path / "o.txt")])


def test_show_bad_files(tmp_path):
    with pytest.raises(NetworkFormatError, match="no such network file"):
        run(["network", "show", str(tmp_path / "missing.npz")])
    bad = tmp_path / "bad.npz"
    bad.write_text("hello")
    with pytest.raises(NetworkFormatError, match="expected a numpy .npz network file"):
        run(["network", "show", str(bad)])
    np.savez(tmp_path / "m.npz", nodes=np.zeros((2, 2)))
    with pytest.raises(NetworkFormatError, match="missing key"):
        run(["network", "show", str(tmp_path / "m.npz")])
    p = save_network(generate_network(10), tmp_path / "ok.npz")
    with pytest.raises(InputError, match="--png: expected a file name ending in .png"):
        run(["network", "show", str(p), "--png", "x.pdf"])


def test_clean_option_errors(tmp_path):
    p = save_network(generate_network(10), tmp_path / "ok.npz")
    o = str(tmp_path / "o.npz")
    with pytest.raises(InputError, match="--merge-tol: expected a distance >= 0"):
        run(["network", "clean", str(p), "-o", o, "--merge-tol", "-1"])
    with pytest.raises(InputError, match="--min-boundary-nodes: expected a positive integer, got 0"):
        run(["network", "clean", str(p), "-o", o, "--min-boundary-nodes", "0"])
    with pytest.raises(InputError, match=r"--collapse-degree2: expected an angle in \[0, pi\]"):
        run(["network", "clean", str(p), "-o", o, "--collapse-degree2", "4"])


def test_through_the_fe2_framework(tmp_path, capsys):
    cli = pytest.importorskip("fe2_dolfinx.cli")
    if not hasattr(cli, "main"):
        pytest.skip("CLI framework not there yet")
    out = tmp_path / "f.npz"
    assert cli.main(["network", "generate", "--fibrils", "30", "-o", str(out)]) == 0
    assert out.exists()
    assert cli.main(["network", "generate", "--fibrils", "-3", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "fe2: error: --fibrils: expected a positive integer, got -3" in err

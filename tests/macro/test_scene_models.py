"""Scenes and micro models: Q/H asked of a model that cannot give them, import paths only when
trusted (``fe2 run --allow-import-paths``), run.json naming each region's model provider, the
packaged gmsh scene and the lattice example scene (a user's network file beside the scene)."""
from __future__ import annotations

import copy
import csv
import json
import logging

import pytest

from fe2_dolfinx.errors import SceneError
from fe2_dolfinx.scenes import load_scene, parse_scene
from fe2_dolfinx.scenes.schema import MESH_DIR

BASE = {
    "scene": {"name": "t"},
    "mesh": {"size": [1.0, 1.0], "divisions": [1, 1]},
    "regions": [{"name": "tissue", "model": "affine", "select": "all",
                 "params": {"generate": {"fibrils": 20, "seed": 1}}}],
    "bcs": [{"boundary": "left", "type": "clamped"},
            {"boundary": "right", "type": "displacement", "displacement": [0.05, 0.0]}],
}


def _raw(**physics):
    raw = copy.deepcopy(BASE)
    raw["physics"] = physics
    return raw


@pytest.mark.parametrize("physics,what", [({"use_Q": True}, "Q"), ({"higher_order": True}, "H"),
                                          ({"use_Q": True, "higher_order": True}, "Q .* and H")])
def test_q_or_h_from_a_model_without_them_is_an_error(physics, what):
    with pytest.raises(SceneError, match=rf"scene.regions\[0\] \('tissue', model 'affine'\): the "
                                         rf"scene asks for {what}.*cannot give.*on_unsupported"):
        parse_scene(_raw(**physics))
    parse_scene(_raw())                                     # without them: fine


def test_on_unsupported_warn_runs_with_a_warning(caplog):
    raw = _raw(use_Q=True, higher_order=True)
    raw["regions"][0]["on_unsupported"] = "warn"
    with caplog.at_level(logging.WARNING, logger="fe2_dolfinx"):
        sc = parse_scene(raw)
    assert sc.models[0].supports_Q is False
    assert any("asks for Q" in r.getMessage() and "H" in r.getMessage() for r in caplog.records)
    raw["regions"][0]["on_unsupported"] = "ignore"
    with pytest.raises(SceneError, match=r"on_unsupported: expected one of \['error', 'warn'\]"):
        parse_scene(raw)


def test_import_path_model_only_when_trusted():
    raw = copy.deepcopy(BASE)
    raw["regions"][0].update(model="fe2_dolfinx.micro.analytic:NeoHookean",
                             params={"mu": 1.0, "lam": 2.0})
    with pytest.raises(SceneError, match="allowed only for a trusted scene"):
        parse_scene(raw)
    sc = parse_scene(raw, allow_import_paths=True)
    assert sc.models[0].mu == 1.0


def test_run_record_names_the_provider():
    from fe2_dolfinx.scenes.runner import _scene_record
    raw = copy.deepcopy(BASE)
    raw["regions"][0].update(model="fe2_dolfinx.micro.analytic:NeoHookean",
                             params={"mu": 1.0, "lam": 2.0})
    rec = _scene_record(parse_scene(raw, allow_import_paths=True))
    assert rec["models"][0]["provider"] == {
        "name": "fe2_dolfinx.micro.analytic:NeoHookean", "source": "import path",
        "target": "fe2_dolfinx.micro.analytic:NeoHookean", "package": "fe2-dolfinx",
        "version": __import__("fe2_dolfinx").__version__}
    rec = _scene_record(parse_scene(copy.deepcopy(BASE)))
    assert rec["models"][0]["provider"]["source"] == "built-in"


def test_packaged_gmsh_scene_finds_its_mesh_in_the_package():
    import fe2_dolfinx
    sc = load_scene("strip_gmsh")
    assert MESH_DIR.parent == __import__("pathlib").Path(fe2_dolfinx.__file__).parent
    assert sc.mesh_file() == MESH_DIR / "strip_3x5.msh" and sc.mesh_file().is_file()


@pytest.fixture
def cli():
    """``fe2_dolfinx.cli.main``, with the logging set-up it installs undone afterwards."""
    from fe2_dolfinx.cli import main
    root, pkg = logging.getLogger(), logging.getLogger("fe2_dolfinx")
    saved = (list(root.handlers), root.level, pkg.level)
    yield main
    root.handlers[:] = saved[0]
    root.setLevel(saved[1])
    pkg.setLevel(saved[2])


def test_check_reports_a_missing_mesh(tmp_path, capsys, cli):
    p = tmp_path / "s.toml"
    p.write_text('[mesh]\ntype="gmsh"\nfile="nowhere.msh"\n[[regions]]\nname="a"\n'
                 'model="neo-hookean"\nselect="all"\n[[bcs]]\nboundary="left"\ntype="clamped"\n')
    assert cli(["run", str(p), "--check"]) == 2
    assert "scene.mesh.file: no such file 'nowhere.msh'" in capsys.readouterr().err


def test_cli_allow_import_paths(tmp_path, capsys, cli):
    p = tmp_path / "s.toml"
    p.write_text('[[regions]]\nname="a"\nmodel="fe2_dolfinx.micro.analytic:NeoHookean"\n'
                 'select="all"\n[[bcs]]\nboundary="left"\ntype="clamped"\n')
    assert cli(["run", str(p), "--check"]) == 2
    assert "--allow-import-paths" in capsys.readouterr().err
    assert cli(["run", str(p), "--check", "--allow-import-paths"]) == 0


def test_lattice_scene_reads_its_file_from_the_scene_folder(repo_root, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)                            # not the scene's folder
    sc = load_scene(repo_root / "examples" / "lattice" / "lattice.toml")
    net = sc.models[0].network
    assert (net.n_nodes, net.n_segments) == (81, 118)


@pytest.mark.mpi
def test_lattice_scene_runs(repo_root, tmp_out):
    pytest.importorskip("dolfinx")
    from mpi4py import MPI

    from fe2_dolfinx.scenes.runner import run_scene
    sc = load_scene(repo_root / "examples" / "lattice" / "lattice.toml")
    res = run_scene(sc, MPI.COMM_WORLD, tmp_out / "lattice")
    MPI.COMM_WORLD.barrier()
    rows = list(csv.DictReader(open(tmp_out / "lattice" / "forces.csv")))
    assert float(rows[-1]["load"]) == 1.0 and len(rows) == len(res.records)
    assert all(int(r["micro_failures"]) == 0 for r in rows)
    f = [float(r["right_Rx"]) for r in rows]
    assert all(b > a for a, b in zip([0.0] + f, f))        # positive, growing with the stretch
    rec = json.load(open(tmp_out / "lattice" / "run.json"))
    assert rec["scene"]["models"][0]["provider"]["source"] == "built-in"

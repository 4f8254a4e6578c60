"""Scene files: validation errors name the key before any work; a small scene runs via the CLI."""
from __future__ import annotations

import copy
import csv
import json

import pytest

from fe2_dolfinx.errors import SceneError
from fe2_dolfinx.scenes import load_scene, packaged_scenes, parse_scene

BASE = {
    "scene": {"name": "t"},
    "mesh": {"size": [3.0, 5.0], "divisions": [3, 5]},
    "regions": [{"name": "all", "model": "neo-hookean", "select": "all",
                 "params": {"mu": 1.0, "lam": 2.0}}],
    "bcs": [{"boundary": "left", "type": "clamped"},
            {"boundary": "right", "type": "displacement", "displacement": [0.6, 0.0]}],
    "load": {"initial_step": 0.5},
}


def _with(path, value):
    raw = copy.deepcopy(BASE)
    node = raw
    for k in path[:-1]:
        node = node.setdefault(k, {}) if isinstance(node, dict) else node[k]
    node[path[-1]] = value
    return raw


@pytest.mark.parametrize("path,value,message", [
    (("solver", "snes_rtl"), 1e-8, "scene.solver.snes_rtl: unknown key; expected one of"),
    (("mesh", "divisions"), [3], "scene.mesh.divisions: expected a list of 2 values"),
    (("mesh", "divisions"), [3, 0], "scene.mesh.divisions[1]: expected an integer >= 1"),
    (("mesh", "size"), [3.0, -1.0], "scene.mesh.size[1]: expected a number in (0.0"),
    (("physics", "use_Q"), "yes", "scene.physics.use_Q: expected true or false"),
    (("load", "initial_step"), 2.0, "scene.load.initial_step: expected a number in (0.0, 1.0]"),
    (("bcs", 1, "type"), "grip", "scene.bcs[1].type: expected one of ['clamped', 'displacement']"),
    (("bcs", 1, "displacement"), [0.6, "loose"], "scene.bcs[1].displacement[1]: expected a finite number"),
    (("bcs", 0, "boundary"), "west", "scene.bcs[0].boundary: expected one of ['left'"),
    (("regions", 0, "model"), "spring", "scene.regions[0].params: micro model 'spring': unknown"),
    (("regions", 0, "params"), {"mu": -1.0}, "scene.regions[0] (model 'neo-hookean'): NeoHookean: expected mu > 0"),
    (("regions", 0, "colour"), "red", "scene.regions[0].colour: unknown key"),
    (("output", "every"), 0, "scene.output.every: expected an integer >= 1"),
    (("load", "stops"), 0.5, "scene.load.stops: expected a list of loads in (0, 1), got 0.5"),
    (("load", "stops"), [0.5, 1.0], "scene.load.stops[1]: expected a load in (0, 1) (the target"),
    (("load", "stops"), [0.5, "half"], "scene.load.stops[1]: expected a finite number, got 'half'"),
    (("outputs",), {}, "scene.outputs: unknown key; expected one of"),
])
def test_bad_scene_names_the_key(path, value, message):
    with pytest.raises(SceneError) as exc:
        parse_scene(_with(path, value))
    assert message in str(exc.value)


def test_region_selection_must_be_unique_and_bcs_named():
    raw = _with(("regions", 0, "box"), [[0, 0], [1, 1]])
    with pytest.raises(SceneError, match=r"scene.regions\[0\]: expected exactly one of"):
        parse_scene(raw)
    raw = copy.deepcopy(BASE)
    raw["bcs"].append({"boundary": "left", "type": "clamped"})
    with pytest.raises(SceneError, match="duplicate names"):
        parse_scene(raw)


def test_good_scene_defaults_and_overrides(tmp_path):
    sc = parse_scene(copy.deepcopy(BASE))
    assert sc.tables["solver"]["snes_linesearch_type"] == "bt"
    assert sc.bcs[0]["displacement"] == [0.0, 0.0] and sc.models[0].mu == 1.0
    p = tmp_path / "s.toml"
    p.write_text('[mesh]\nsize=[1.0,1.0]\n[[regions]]\nname="a"\nmodel="neo-hookean"\n'
                 'select="all"\n[[bcs]]\nboundary="left"\ntype="clamped"\n')
    sc = load_scene(p, ["mesh.divisions=[9,15]", "regions[0].params.mu=3.0",
                        "solver.petsc_options.snes_monitor=\"\""])
    assert sc.tables["mesh"]["divisions"] == [9, 15] and sc.models[0].mu == 3.0
    with pytest.raises(SceneError, match="scene.mesh.divisons: unknown key"):
        load_scene(p, ["mesh.divisons=[9,15]"])


def test_packaged_scenes_validate():
    names = packaged_scenes()
    assert "case2_small" in names
    for n in names:
        load_scene(n, create_models=False)


@pytest.mark.mpi
def test_cli_runs_scene(tmp_out):
    pytest.importorskip("dolfinx")
    from fe2_dolfinx.cli import main
    from mpi4py import MPI
    p = tmp_out / "scene.toml"
    if MPI.COMM_WORLD.rank == 0:
        p.write_text(_scene_text())
    MPI.COMM_WORLD.barrier()
    out = tmp_out / "run"
    import logging
    root, pkg = logging.getLogger(), logging.getLogger("fe2_dolfinx")
    saved = (list(root.handlers), root.level, pkg.level)
    try:
        assert main(["run", str(p), "--out", str(out)]) == 0
    finally:   # the CLI installs handlers on pytest's captured stream: put the old ones back
        root.handlers[:] = saved[0]
        root.setLevel(saved[1])
        pkg.setLevel(saved[2])
    MPI.COMM_WORLD.barrier()
    rows = list(csv.DictReader(open(out / "forces.csv")))
    assert float(rows[-1]["load"]) == 1.0
    rec = json.load(open(out / "run.json"))
    assert rec["status"] == "completed" and rec["mpi_size"] == MPI.COMM_WORLD.size
    assert len(rec["steps"]) == len(rows)
    assert (out / "fields.xdmf").is_file()
    # --resume from the finished run's checkpoint into a new folder: nothing left to do, the
    # whole path is carried over; into the old folder: refused with exit code 2
    out2 = tmp_out / "run2"
    try:
        assert main(["run", str(p), "--out", str(out2), "--resume", str(out)]) == 0
        assert main(["run", str(p), "--out", str(out), "--resume", str(out)]) == 2
    finally:
        root.handlers[:] = saved[0]
        root.setLevel(saved[1])
        pkg.setLevel(saved[2])
    MPI.COMM_WORLD.barrier()
    assert list(csv.DictReader(open(out2 / "forces.csv"))) == rows
    assert json.load(open(out2 / "run.json"))["resumed_from"]["after_step"] == len(rows)


def _scene_text():
    # stiff region in the middle cells selected by a box of cell midpoints; the right grip
    # leaves u_y free
    return '''
[scene]
name = "cli_test"
[mesh]
size = [3.0, 5.0]
divisions = [3, 5]
[[regions]]
name = "stiff"
model = "neo-hookean"
box = [[1.0, 1.0], [2.0, 4.0]]
params = { mu = 3.0, lam = 2.0 }
[[regions]]
name = "soft"
model = "neo-hookean"
select = "rest"
params = { mu = 1.0, lam = 2.0 }
[[bcs]]
boundary = "left"
type = "clamped"
[[bcs]]
boundary = "right"
type = "displacement"
displacement = [0.6, "free"]
[load]
initial_step = 0.5
[physics]
use_Q = true
[output]
extras = true
'''


@pytest.mark.mpi
def test_overlapping_regions_rejected():
    pytest.importorskip("dolfinx")
    from mpi4py import MPI

    from fe2_dolfinx.scenes.runner import build_scene
    raw = copy.deepcopy(BASE)
    raw["regions"].append({"name": "b", "model": "neo-hookean", "box": [[0, 0], [1, 1]]})
    with pytest.raises(SceneError, match="more than one region"):
        build_scene(parse_scene(raw), MPI.COMM_WORLD)
    raw["regions"][0] = {"name": "a", "model": "neo-hookean", "box": [[2, 2], [3, 5]]}
    with pytest.raises(SceneError, match="belong to no region"):
        build_scene(parse_scene(raw), MPI.COMM_WORLD)

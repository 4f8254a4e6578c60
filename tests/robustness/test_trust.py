"""The trust boundary (docs/security.md): what a scene, a mesh, a network file and a checkpoint
can make the program do. A scene must not run code or write files outside the run folder.

Each probe that could run a command uses a harmless marker: the command would create a file,
and the test asserts it does not exist (and, for ``--allow-geo``, that it does: the probe can
detect execution). Serial and under ``mpirun -n 2``.
"""
from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import pytest

from robust_helpers import (GEO, REPO, SCENE, barrier, gmsh_scene, new_files, rank, rewrite_npz,
                      tiny_run, write_on_rank0)

pytestmark = pytest.mark.mpi


def _system_call(marker: Path) -> str:
    return f'SystemCall "touch {marker}";\n'


# ------------------------------------------------------------------ gmsh scripts and meshes
def test_geo_script_without_the_flag_refused_and_nothing_runs(work, fe2):
    pytest.importorskip("gmsh")
    marker = work / "MARKER_geo"
    write_on_rank0(work / "evil.geo", _system_call(marker) + GEO)
    write_on_rank0(work / "scene.toml", gmsh_scene("evil.geo"))
    before = new_files(work)
    for extra in ([], ["--check"]):
        rc, err = fe2("run", work / "scene.toml", "--out", work / "run", *extra)
        assert rc == 2, err
        assert "is a gmsh script, which can run any command" in err and "--allow-geo" in err
    barrier()
    assert not marker.exists()
    assert new_files(work, before) == []            # not even the run folder


def test_geo_script_with_the_flag_runs(work, fe2):
    """The same probe with --allow-geo: the script runs (the marker shows the probe can tell)."""
    pytest.importorskip("gmsh")
    marker = work / "MARKER_geo_allowed"
    write_on_rank0(work / "ok.geo", _system_call(marker) + GEO)
    write_on_rank0(work / "scene.toml", gmsh_scene("ok.geo"))
    rc, err = fe2("run", work / "scene.toml", "--out", work / "run", "--allow-geo")
    assert rc == 0, err
    barrier()
    assert marker.exists()


def test_packaged_geo_runs_without_the_flag():
    from fe2_dolfinx.scenes import parse_scene
    raw = {"mesh": {"type": "gmsh", "file": "strip_3x5.geo"},
           "regions": [{"name": "t", "model": "neo-hookean", "physical": "tissue"}],
           "bcs": [{"boundary": "left", "type": "clamped"}]}
    sc = parse_scene(raw)
    assert sc.mesh_file().name == "strip_3x5.geo" and sc.packaged_mesh(sc.mesh_file())


def test_msh_that_is_a_script_is_not_run(work, fe2):
    """gmsh itself runs a .msh whose first line is not an MSH header as a .geo script."""
    pytest.importorskip("gmsh")
    marker = work / "MARKER_msh"
    write_on_rank0(work / "evil.msh", _system_call(marker) + GEO)
    write_on_rank0(work / "scene.toml", gmsh_scene("evil.msh"))
    rc, err = fe2("run", work / "scene.toml", "--out", work / "run")
    assert rc == 2, err
    assert "is not a gmsh MSH file: expected it to begin with '$MeshFormat'" in err
    barrier()
    assert not marker.exists()


def test_sibling_opt_file_of_a_msh_is_not_run(work, comm):
    """gmsh merges ``<file>.opt`` (an options script) beside any file it reads."""
    pytest.importorskip("gmsh")
    from fe2_dolfinx.macro import _compat
    from fe2_dolfinx.scenes.schema import MESH_DIR
    marker = work / "MARKER_opt"
    write_on_rank0(work / "strip.msh", (MESH_DIR / "strip_3x5.msh").read_bytes())
    write_on_rank0(work / "strip.msh.opt", _system_call(marker))
    msh, ct, ft, names = _compat.read_gmsh(str(work / "strip.msh"), comm)
    assert msh.topology.index_map(2).size_global == 15 and "tissue" in names
    barrier()
    assert not marker.exists()


def test_mesh_file_of_another_kind_refused():
    from fe2_dolfinx.errors import SceneError
    from fe2_dolfinx.scenes import parse_scene
    raw = {"mesh": {"type": "gmsh", "file": "evil.txt"},
           "regions": [{"name": "t", "model": "neo-hookean", "physical": "tissue"}],
           "bcs": [{"boundary": "left", "type": "clamped"}]}
    with pytest.raises(SceneError, match=r"scene.mesh.file: expected a gmsh .msh file"):
        parse_scene(raw)


# ------------------------------------------------------------------ PETSc options
@pytest.mark.parametrize("override,message", [
    ('solver.petsc_options.snes_view="ascii:{out}"',
     "scene.solver.petsc_options.snes_view: expected true or false"),
    ('solver.petsc_options.ksp_monitor="ascii:{out}"',
     "scene.solver.petsc_options.ksp_monitor: expected true or false"),
    ('solver.petsc_options.options_file="{out}"',
     "scene.solver.petsc_options.options_file: not an allowed PETSc option"),
    ('solver.petsc_options.log_view="ascii:{out}"',
     "scene.solver.petsc_options.log_view: not an allowed PETSc option"),
    ('solver.petsc_options.mat_mumps_icntl_1=7',                       # Fortran unit -> fort.7
     "scene.solver.petsc_options.mat_mumps_icntl_1: not an allowed PETSc option"),
    ('solver.petsc_options.pc_python_type="os"',
     "scene.solver.petsc_options.pc_python_type: not an allowed PETSc option"),
    ('solver.prefix=""', "scene.solver.prefix: expected a non-empty options prefix"),
    ('solver.prefix="-x"', "scene.solver.prefix: expected a non-empty options prefix"),
    ('solver.snes_type="newtonls -options_file x"', "scene.solver.snes_type: expected a PETSc type name"),
])
def test_petsc_options_that_write_files_or_leave_the_prefix_refused(work, fe2, override, message):
    out = work / "petsc_output.txt"
    write_on_rank0(work / "scene.toml", SCENE)
    before = new_files(work)
    rc, err = fe2("run", work / "scene.toml", "--out", work / "run",
                  "--set", override.format(out=out))
    assert rc == 2, err
    assert message in err
    barrier()
    assert new_files(work, before) == []


@pytest.mark.parametrize("override,message", [
    ('output.dir="/tmp/fe2-elsewhere"', "scene.output.dir: expected a relative folder below the current one"),
    ('output.dir="../elsewhere"', "scene.output.dir: expected a relative folder below the current one"),
    ('output.dir="~/elsewhere"', "scene.output.dir: expected a relative folder below the current one"),
    ('scene.name="../../elsewhere"', "scene.scene.name: expected a name of letters, digits"),
])
def test_a_scene_writes_only_below_the_current_folder(work, fe2, override, message):
    """A scene picks its output folder (out_<name> or output.dir), but only below the current
    folder; --out (the user's choice) may be anywhere."""
    write_on_rank0(work / "scene.toml", SCENE)
    before = new_files(work.parent)
    rc, err = fe2("run", work / "scene.toml", "--set", override)
    assert rc == 2 and message in err, err
    barrier()
    assert new_files(work.parent, before) == []
    assert not Path("/tmp/fe2-elsewhere").exists()


def test_monitors_go_to_the_output_not_to_files(work, fe2):
    write_on_rank0(work / "scene.toml", SCENE)
    rc, err = fe2("run", work / "scene.toml", "--out", work / "run",
                  "--set", "solver.petsc_options.snes_converged_reason=true",
                  "--set", "solver.petsc_options.ksp_monitor=false", "--set", "solver.prefix=mon_")
    assert rc == 0, err
    barrier()
    assert sorted(p.name for p in work.iterdir()) == ["run", "scene.toml"]


# ------------------------------------------------------------------ never unpickled
class _Boom:
    """Unpickling this runs ``touch <marker>`` (what a hostile file could do)."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_network_file_with_pickled_objects_refused(work, fe2):
    marker = work / "MARKER_pickle_net"
    if rank() == 0:
        np.savez(work / "evil.npz", nodes=np.array([_Boom(marker)], dtype=object),
                 segments=np.array([[0, 1]]), boundary=np.array([0, 1]))
    barrier()
    scene = SCENE.replace('model = "neo-hookean"', 'model = "network"').replace(
        'params = { mu = 1.0, lam = 2.0 }', 'params = { network = "evil.npz" }')
    write_on_rank0(work / "scene.toml", scene)
    rc, err = fe2("run", work / "scene.toml", "--check")
    assert rc == 2, err
    assert "holds pickled Python objects" in err and "never unpickled" in err
    barrier()
    assert not marker.exists()


def test_checkpoint_with_pickled_objects_refused(work, fe2):
    marker = work / "MARKER_pickle_ck"
    first = tiny_run(work, fe2)
    ck = first / "checkpoint.npz"
    rewrite_npz(ck, u=np.array([_Boom(marker)] * 3, dtype=object))
    rc, err = fe2("run", work / "scene.toml", "--out", work / "second", "--resume", first)
    assert rc == 2, err
    assert "holds pickled Python objects; a checkpoint holds plain arrays and is never unpickled" in err
    rewrite_npz(ck, meta=np.array([_Boom(marker)], dtype=object), u=None)
    rc, err = fe2("run", work / "scene.toml", "--out", work / "third", "--resume", first)
    assert rc == 2, err
    assert "holds pickled Python objects" in err
    barrier()
    assert not marker.exists()


def test_no_code_path_unpickles():
    """Every np.load in the package passes allow_pickle=False; nothing imports pickle."""
    loads, bad = 0, []
    for path in (REPO / "fe2_dolfinx").rglob("*.py"):
        text = path.read_text()
        if re.search(r"^\s*(import pickle|from pickle|import dill|import cloudpickle)", text, re.M):
            bad.append(f"{path.name}: imports a pickle module")
        lines = text.splitlines()
        for i, line in enumerate(lines):
            if "np.load(" in line and not line.lstrip().startswith("#"):
                loads += 1
                if "allow_pickle=False" not in line + " ".join(lines[i + 1:i + 2]):
                    bad.append(f"{path.name}:{i + 1}: {line.strip()}")
        if "allow_pickle=True" in text:
            bad.append(f"{path.name}: allow_pickle=True")
    assert loads >= 3 and bad == []

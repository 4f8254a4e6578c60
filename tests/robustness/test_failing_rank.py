"""A failing rank never leaves another waiting: every rank raises the same clear error.

Under ``mpirun -n 2`` (the Makefile's MPI stage) each probe, before the fix, hung: rank 0 read
the mesh alone and raised, rank 1 waited in ``model_to_mesh``'s broadcast; on resume only the
rank owning a mismatched point raised. The hang guard (conftest) turns a hang into a failure
after ``FE2_HANG_TIMEOUT`` seconds. Each test also checks that all ranks raised the *same*
message (gathered after the error) and ends with a barrier.
"""
from __future__ import annotations

import numpy as np
import pytest

from robust_helpers import REPO, gmsh_scene, new_files, rewrite_npz, tiny_run, write_on_rank0

pytestmark = pytest.mark.mpi

pytest.importorskip("dolfinx")
from mpi4py import MPI  # noqa: E402

from fe2_dolfinx.errors import InputError  # noqa: E402

GOOD_MSH = (REPO / "fe2_dolfinx" / "meshes" / "strip_3x5.msh").read_bytes()
NO_PHYSICAL = b"""$MeshFormat
4.1 0 8
$EndMeshFormat
$Nodes
1 4 1 4
2 1 0 4
1
2
3
4
0 0 0
1 0 0
1 1 0
0 1 0
$EndNodes
$Elements
1 1 1 1
2 1 3 1
1 1 2 3 4
$EndElements
"""
#: the unit square as two triangles in a physical surface "tissue"
TRIANGLES = NO_PHYSICAL.replace(
    b"$EndMeshFormat\n", b"$EndMeshFormat\n$PhysicalNames\n1\n2 1 \"tissue\"\n$EndPhysicalNames\n"
    b"$Entities\n0 0 1 0\n1 0 0 0 1 1 0 1 1 0\n$EndEntities\n").replace(
    b"1 1 1 1\n2 1 3 1\n1 1 2 3 4", b"1 2 1 2\n2 1 2 2\n1 1 2 3\n2 1 3 4")
#: the same with an element count (1) below the elements listed (2): gmsh 4.8.4's reader
#: corrupts its heap and aborts ("double free or corruption")
CRASHES_GMSH = TRIANGLES.replace(b"1 2 1 2\n2 1 2 2", b"1 1 1 1\n2 1 2 2")


def _same_error_everywhere(exc_info, *needles):
    """Every rank raised an InputError holding the needles, with the same message."""
    comm = MPI.COMM_WORLD
    msg = str(exc_info.value)
    msgs = comm.allgather(msg)              # first the collective, then the assertions
    assert isinstance(exc_info.value, InputError), repr(exc_info.value)
    for n in needles:
        assert n in msg, msg
    assert len(set(msgs)) == 1, msgs


@pytest.mark.parametrize("content,needles", [
    (GOOD_MSH[:600], ("gmsh could not read it", "Could not read nodes")),
    (b"$MeshFormat\n4.1 0 8\n$EndMeshFormat\n$Nodes\ngarbage\n", ("gmsh could not read it",)),
    (NO_PHYSICAL, ("no physical surface",)),
    (TRIANGLES, ("expected first-order quadrilaterals", "Triangle 3")),
    (CRASHES_GMSH, ("is malformed: gmsh's reader crashed on it (SIGABRT",)),
    (b"\x00\x01\x02 binary bytes", ("is not a gmsh MSH file",)),
    (b"", ("is not a gmsh MSH file",)),
], ids=["truncated", "garbage", "no-physical", "triangles", "crashes-gmsh", "binary", "empty"])
def test_malformed_msh_raises_the_same_error_on_every_rank(tmp_out, content, needles):
    pytest.importorskip("gmsh")
    from fe2_dolfinx.macro import _compat
    path = tmp_out / "bad.msh"
    write_on_rank0(path, content)
    with pytest.raises(InputError) as info:
        _compat.read_gmsh(str(path), MPI.COMM_WORLD)
    _same_error_everywhere(info, *needles)


def test_malformed_msh_through_fe2_run(work, fe2):
    """The same through the command: exit code 2 on every rank, no output folder."""
    pytest.importorskip("gmsh")
    write_on_rank0(work / "bad.msh", NO_PHYSICAL)
    write_on_rank0(work / "scene.toml", gmsh_scene("bad.msh"))
    before = new_files(work)
    rc, err = fe2("run", work / "scene.toml", "--out", work / "run")
    rcs = MPI.COMM_WORLD.allgather(rc)
    assert rc == 2 and "no physical surface" in err, err
    assert rcs == [2] * MPI.COMM_WORLD.size
    assert new_files(work, before) == []


def test_resume_on_an_edited_msh_refused_on_every_rank(work, fe2):
    """A .msh edited under the same name after the checkpoint: the mesh hash differs."""
    pytest.importorskip("gmsh")
    write_on_rank0(work / "m.msh", GOOD_MSH)
    scene = gmsh_scene("m.msh").replace("displacement = [0.1, 0.0]", "displacement = [0.3, 0.0]")
    write_on_rank0(work / "scene.toml", scene)
    rc, err = fe2("run", work / "scene.toml", "--out", work / "first")
    assert rc == 0, err
    # move one interior node a little (the node at about (1, 1) of strip_3x5.msh)
    text = GOOD_MSH.decode()
    node = "\n0.9999999999973809 0.9999999999994698 0\n"
    assert node in text
    write_on_rank0(work / "m.msh", text.replace(node, "\n1.05 1.02 0\n", 1).encode())
    with pytest.raises(InputError) as info:
        from fe2_dolfinx.scenes import load_scene
        from fe2_dolfinx.scenes.runner import run_scene
        run_scene(load_scene(work / "scene.toml"), MPI.COMM_WORLD, work / "second",
                  resume=work / "first")
    _same_error_everywhere(info, "is of another mesh", "mesh hash")


def test_resume_with_a_hand_edited_checkpoint_refused_on_every_rank(work, fe2):
    """Without the hash (an older checkpoint) a node that has no counterpart on one rank's
    part of the mesh (the corner (1, 1) of a 6 x 6 mesh: on 2 ranks, owned by one and far
    from the other's) makes every rank raise the same error."""
    six = ["--set", "mesh.divisions=[6,6]"]
    first = tiny_run(work, fe2, extra=six)
    ck = first / "checkpoint.npz"
    with np.load(ck, allow_pickle=False) as z:
        dof_x = z["dof_x"].copy()
        meta = str(z["meta"])
    import json
    m = json.loads(meta)
    m.pop("mesh_sha256")                                    # as an older checkpoint
    k = int(np.argmax(dof_x[:, 0] + dof_x[:, 1]))           # the node at (1, 1)
    dof_x[k] += [0.3, 0.2]
    rewrite_npz(ck, dof_x=dof_x, meta=np.array(json.dumps(m)))
    from fe2_dolfinx.scenes import load_scene
    from fe2_dolfinx.scenes.runner import run_scene
    with pytest.raises(InputError) as info:
        run_scene(load_scene(work / "scene.toml", six[1:]), MPI.COMM_WORLD, work / "second",
                  resume=first)
    _same_error_everywhere(info, "displacement nodes of this run have no counterpart",
                           "not the same mesh")
    # with the hash, a checkpoint of another mesh is refused before any matching
    m2 = json.loads(meta)
    m2["mesh_sha256"] = "0" * 64
    rewrite_npz(ck, meta=np.array(json.dumps(m2)))
    with pytest.raises(InputError) as info:
        run_scene(load_scene(work / "scene.toml", six[1:]), MPI.COMM_WORLD, work / "third",
                  resume=first)
    _same_error_everywhere(info, "is of another mesh")


def test_input_error_on_one_rank_is_the_same_error_everywhere():
    from fe2_dolfinx.macro.collective import together
    from fe2_dolfinx.errors import RankError
    comm = MPI.COMM_WORLD
    last = comm.size - 1
    with pytest.raises(InputError) as info:
        with together(comm, "a check"):
            if comm.rank == last:
                raise InputError("bad value 7 on the last rank")
    _same_error_everywhere(info, "bad value 7")
    with pytest.raises((ZeroDivisionError, RankError)) as info:   # a bug: named, not disguised
        with together(comm, "a check"):
            if comm.rank == last:
                raise ZeroDivisionError("bug")
    if comm.rank != last:
        assert isinstance(info.value, RankError) and "ZeroDivisionError: bug" in str(info.value)
    comm.barrier()

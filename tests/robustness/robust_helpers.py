"""Scenes and helpers of the robustness probes (see conftest.py for the fixtures)."""
from __future__ import annotations

import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def new_files(folder: Path, before=()) -> list[str]:
    """Paths (relative, sorted) under ``folder`` that are not in ``before``."""
    now = {str(p.relative_to(folder)) for p in Path(folder).rglob("*")}
    return sorted(now - set(before))


def barrier():
    """A barrier on COMM_WORLD when mpi4py is loaded (every rank got here: nobody waits)."""
    if "mpi4py.MPI" in sys.modules:
        sys.modules["mpi4py.MPI"].COMM_WORLD.barrier()


def write_on_rank0(path: Path, data) -> None:
    """Write a file on rank 0 only (files are shared by all ranks), between two barriers.

    The first barrier: no rank still reads the old file (a rank that finished a probe without
    collectives runs ahead); the write goes to a temporary name renamed over the file, so no
    reader ever sees a half-written one.
    """
    barrier()
    if rank() == 0:
        path = Path(path)
        tmp = path.with_name(path.name + ".writing")
        if isinstance(data, bytes):
            tmp.write_bytes(data)
        else:
            tmp.write_text(data)
        tmp.replace(path)
    barrier()


#: a small valid scene (neo-Hooke, 2 x 2 quads): the probes change one thing at a time
SCENE = """\
[scene]
name = "probe"
[mesh]
size = [1.0, 1.0]
divisions = [2, 2]
[[regions]]
name = "all"
model = "neo-hookean"
select = "all"
params = { mu = 1.0, lam = 2.0 }
[[bcs]]
boundary = "left"
type = "clamped"
[[bcs]]
boundary = "right"
type = "displacement"
displacement = [0.1, 0.0]
[load]
initial_step = 0.5
[solver]
prefix = "rb_"
[output]
xdmf = false
"""

#: a gmsh geometry: the unit square as one recombined quad surface with named sides
GEO = """\
Point(1) = {0, 0, 0, 0.5}; Point(2) = {1, 0, 0, 0.5};
Point(3) = {1, 1, 0, 0.5}; Point(4) = {0, 1, 0, 0.5};
Line(1) = {1, 2}; Line(2) = {2, 3}; Line(3) = {3, 4}; Line(4) = {4, 1};
Curve Loop(1) = {1, 2, 3, 4}; Plane Surface(1) = {1};
Transfinite Curve{1, 2, 3, 4} = 3; Transfinite Surface{1}; Recombine Surface{1};
Physical Curve("left") = {4}; Physical Curve("right") = {2};
Physical Surface("tissue") = {1};
"""


def gmsh_scene(mesh_file: str, extra: str = "") -> str:
    """SCENE with a gmsh mesh file and its physical surface 'tissue'."""
    s = SCENE.replace('[mesh]\nsize = [1.0, 1.0]\ndivisions = [2, 2]\n',
                      f'[mesh]\ntype = "gmsh"\nfile = "{mesh_file}"\n')
    return s.replace('select = "all"', 'physical = "tissue"') + extra


def rank() -> int:
    if "mpi4py.MPI" in sys.modules:
        return sys.modules["mpi4py.MPI"].COMM_WORLD.rank
    return 0


def tiny_run(work: Path, fe2, name: str = "first", extra=()) -> Path:
    """Run SCENE (2 load steps, a checkpoint after each) into ``work/name``; its folder."""
    write_on_rank0(work / "scene.toml", SCENE)
    rc, err = fe2("run", work / "scene.toml", "--out", work / name, *extra)
    assert rc == 0, err
    barrier()
    return work / name


def rewrite_npz(path: Path, **changes) -> None:
    """Rewrite an .npz on rank 0 with some members replaced (None: removed); then a barrier."""
    import numpy as np
    barrier()                                  # nobody reads the old file any more
    if rank() == 0:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files if k not in changes}
        for k, v in changes.items():
            if v is None:
                arrays.pop(k, None)
            else:
                arrays[k] = v
        tmp = Path(path).with_name(Path(path).stem + ".rewriting.npz")
        np.savez(tmp, **arrays)
        tmp.replace(path)
    barrier()

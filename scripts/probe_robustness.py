"""Probe a checkout with bad input, untrusted files and a failing rank; classify each outcome.

    /usr/bin/python3 scripts/probe_robustness.py CHECKOUT OUT.json

Runs ``fe2`` (from CHECKOUT, on PYTHONPATH) in subprocesses, serially and under
``mpirun -n 2``, each in a fresh folder, with a timeout. For comparing two versions: extract
the older one with ``git archive REV | tar -x -C DIR`` and run this on both (it needs
/usr/bin/python3 with Debian's dolfinx). The same probes, with their messages asserted, are
tests in ``tests/robustness``.

Classes: clear (exit 1/2 with "fe2: error:" and no traceback), traceback (a Python traceback,
a PETSc error stack or a signal), hang (no exit within the timeout), silent (a probe that
should be refused exits 0/3), ok (a control that should run, and does), executed (a marker
file appeared: a command ran).
"""
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(sys.argv[1]).resolve()
OUT = Path(sys.argv[2])
#: the packaged meshes (package data now; a top-level folder in older checkouts)
MESHES = next(p for p in (REPO / "fe2_dolfinx" / "meshes", REPO / "meshes") if p.is_dir())
PY = "/usr/bin/python3"
ENV = dict(os.environ, PYTHONPATH=str(REPO), OMPI_ALLOW_RUN_AS_ROOT="1",
           OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1", PYTHONDONTWRITEBYTECODE="1")
TIMEOUT = 90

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
NETWORK = SCENE.replace('model = "neo-hookean"', 'model = "network"').replace(
    'params = { mu = 1.0, lam = 2.0 }',
    'params = { generate = { fibrils = 30, seed = 2 }, K = 0.1, rotation = "energy" }')
GEO = """\
Point(1) = {0, 0, 0, 0.5}; Point(2) = {1, 0, 0, 0.5};
Point(3) = {1, 1, 0, 0.5}; Point(4) = {0, 1, 0, 0.5};
Line(1) = {1, 2}; Line(2) = {2, 3}; Line(3) = {3, 4}; Line(4) = {4, 1};
Curve Loop(1) = {1, 2, 3, 4}; Plane Surface(1) = {1};
Transfinite Curve{1, 2, 3, 4} = 3; Transfinite Surface{1}; Recombine Surface{1};
Physical Curve("left") = {4}; Physical Curve("right") = {2};
Physical Surface("tissue") = {1};
"""
NO_PHYSICAL = """$MeshFormat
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


def gmsh_scene(f):
    s = SCENE.replace('[mesh]\nsize = [1.0, 1.0]\ndivisions = [2, 2]\n',
                      f'[mesh]\ntype = "gmsh"\nfile = "{f}"\n')
    return s.replace('select = "all"', 'physical = "tissue"')


def setup(d: Path):
    (d / "scene.toml").write_text(SCENE)
    (d / "network.toml").write_text(NETWORK)
    (d / "evil.geo").write_text(f'SystemCall "touch {d}/MARKER";\n' + GEO)
    (d / "geo.toml").write_text(gmsh_scene("evil.geo"))
    (d / "evil.msh").write_text(f'SystemCall "touch {d}/MARKER";\n' + GEO)
    (d / "msh.toml").write_text(gmsh_scene("evil.msh"))
    shutil.copy(MESHES / "strip_3x5.msh", d / "strip.msh")
    (d / "strip.msh.opt").write_text(f'SystemCall "touch {d}/MARKER";\n')
    (d / "opt.toml").write_text(gmsh_scene("strip.msh").replace("[0.1, 0.0]", "[0.3, 0.0]"))
    (d / "nophys.msh").write_text(NO_PHYSICAL)
    (d / "nophys.toml").write_text(gmsh_scene("nophys.msh"))
    good = (MESHES / "strip_3x5.msh").read_bytes()
    (d / "trunc.msh").write_bytes(good[:600])
    (d / "trunc.toml").write_text(gmsh_scene("trunc.msh"))
    (d / "binary.toml").write_bytes(b"\xff\xfe\x00\x01 not text")
    (d / "afile").write_text("x")
    (d / "fib1.toml").write_text(SCENE.replace('model = "neo-hookean"', 'model = "network"').replace(
        'params = { mu = 1.0, lam = 2.0 }', 'params = { generate = { fibrils = 1, seed = 0 } }'))
    import numpy as np

    class Boom:
        def __reduce__(self):
            return (os.system, (f"touch {d}/MARKER",))
    np.savez(d / "evil.npz", nodes=np.array([Boom()], dtype=object),
             segments=np.array([[0, 1]]), boundary=np.array([0, 1]))
    (d / "pickle.toml").write_text(SCENE.replace('model = "neo-hookean"', 'model = "network"').replace(
        'params = { mu = 1.0, lam = 2.0 }', 'params = { network = "evil.npz" }'))


# (name, group, argv after "fe2", expect: "refuse" | "accept", mpi)
R, A = "refuse", "accept"
PROBES = [
    ("geo SystemCall, no flag", "trust", ["run", "geo.toml", "--out", "o"], R, False),
    ("msh that is a script", "trust", ["run", "msh.toml", "--out", "o"], R, False),
    ("msh with a sibling .opt script", "trust", ["run", "opt.toml", "--out", "o"], A, False),
    ("snes_view = ascii:FILE", "trust", ["run", "scene.toml", "--out", "o", "--set", 'solver.petsc_options.snes_view="ascii:{d}/VIEW.txt"'], R, False),
    ("ksp_view = ascii:FILE", "trust", ["run", "scene.toml", "--out", "o", "--set", 'solver.petsc_options.ksp_view="ascii:{d}/VIEW.txt"'], R, False),
    ("options_file", "trust", ["run", "scene.toml", "--out", "o", "--set", 'solver.petsc_options.options_file="x"'], R, False),
    ("mat_mumps_icntl_1 (Fortran unit file)", "trust", ["run", "scene.toml", "--out", "o", "--set", "solver.petsc_options.mat_mumps_icntl_1=7"], R, False),
    ("prefix = \"\"", "trust", ["run", "scene.toml", "--out", "o", "--set", 'solver.prefix=""'], R, False),
    ("output.dir absolute", "trust", ["run", "scene.toml", "--set", 'output.dir="{d}/../ELSEWHERE"'], R, False),
    ("scene.name with ..", "trust", ["run", "scene.toml", "--set", 'scene.name="x/../../ELSEWHERE2"'], R, False),
    ("pickled network file", "trust", ["run", "pickle.toml", "--check"], R, False),
    ("snes_monitor = true", "handled", ["run", "scene.toml", "--out", "o", "--set", "solver.petsc_options.snes_monitor=true"], A, False),
    ("--check snes_type newtonlz", "handled", ["run", "scene.toml", "--check", "--set", "solver.snes_type=newtonlz"], R, False),
    ("run snes_type newtonlz", "handled", ["run", "scene.toml", "--out", "o", "--set", "solver.snes_type=newtonlz"], R, False),
    ("--check ksp_type gmress", "handled", ["run", "scene.toml", "--check", "--set", "solver.ksp_type=gmress"], R, False),
    ("--check mat solver mumpz", "handled", ["run", "scene.toml", "--check", "--set", "solver.pc_factor_mat_solver_type=mumpz"], R, False),
    ("run petsc_options.ksp_rtol = \"abc\"", "handled", ["run", "scene.toml", "--out", "o", "--set", 'solver.petsc_options.ksp_rtol="abc"'], R, False),
    ("fibrils = 1 --check", "handled", ["run", "fib1.toml", "--check"], R, False),
    ("fibrils = 1 run", "handled", ["run", "fib1.toml", "--out", "o"], R, False),
    ("fe2 rve --generate 1,0,0,0", "handled", ["rve", "--generate", "1,0,0,0", "--path", "uniaxial", "--strain", "0.1", "-o", "rve"], R, False),
    ("binary scene file", "handled", ["run", "binary.toml", "--check"], R, False),
    ("output folder is a file", "handled", ["run", "scene.toml", "--out", "afile"], R, False),
    ("output folder under a file", "handled", ["run", "scene.toml", "--out", "afile/run"], R, False),
    ("output folder cannot be made", "handled", ["run", "scene.toml", "--out", "/proc/fe2-none/run"], R, False),
    ("--set regions[a].params.K=1", "handled", ["run", "scene.toml", "--check", "--set", "regions[a].params.K=1"], R, False),
    ("--set regions[0]].params.K=1", "handled", ["run", "scene.toml", "--check", "--set", "regions[0]].params.K=1"], R, False),
    ("resume truncated checkpoint", "handled", ["run", "scene.toml", "--out", "o2", "--resume", "trunc.npz"], R, False),
    ("resume damaged checkpoint (CRC)", "handled", ["run", "scene.toml", "--out", "o2", "--resume", "crc.npz"], R, False),
    ("K = true", "silent", ["run", "network.toml", "--check", "--set", "regions[0].params.K=true"], R, False),
    ("fibrils = 40.7", "silent", ["run", "network.toml", "--check", "--set", "regions[0].params.generate.fibrils=40.7"], R, False),
    ("seed = 1.5", "silent", ["run", "network.toml", "--check", "--set", "regions[0].params.generate.seed=1.5"], R, False),
    ("cap_offset = -0.1", "silent", ["run", "network.toml", "--check", "--set", "regions[0].params.cap_offset=-0.1"], R, False),
    ("newton.rtol = nan", "silent", ["run", "network.toml", "--check", "--set", "regions[0].params.newton.rtol=nan"], R, False),
    ("newton.max_iter = -1", "silent", ["run", "network.toml", "--check", "--set", "regions[0].params.newton.max_iter=-1"], R, False),
    ("mesh.size = [1e300, 1]", "silent", ["run", "scene.toml", "--check", "--set", "mesh.size=[1e300,1]"], R, False),
    ("mesh.size = [1e-300, 1]", "silent", ["run", "scene.toml", "--check", "--set", "mesh.size=[1e-300,1]"], R, False),
    ("mesh.divisions = [2^63-1, 1] (run)", "silent", ["run", "scene.toml", "--out", "o", "--set", "mesh.divisions=[9223372036854775807,1]"], R, False),
    ("resume lam = NaN", "silent", ["run", "scene.toml", "--out", "o3", "--resume", "nan.npz"], R, False),
    ("resume lam past the target", "silent", ["run", "scene.toml", "--out", "o4", "--resume", "first", "--set", "load.target=0.5"], R, False),
    # MPI
    ("np2: msh without physical groups", "mpi", ["run", "nophys.toml", "--out", "o"], R, True),
    ("np2: truncated msh", "mpi", ["run", "trunc.toml", "--out", "o"], R, True),
    ("np2: msh that is a script", "mpi", ["run", "msh.toml", "--out", "o"], R, True),
    ("np2: resume, mesh node moved in the checkpoint", "mpi", ["run", "scene.toml", "--out", "o5", "--resume", "moved.npz"], R, True),
    ("fe2 network show pickled.npz", "trust", ["network", "show", "evil.npz"], R, False),
    ("fe2 rve pickled.npz", "trust", ["rve", "evil.npz", "--path", "uniaxial", "--strain", "0.1", "-o", "rve"], R, False),
    ("np2: resume 6x6, one rank's node moved in the checkpoint", "mpi", ["run", "scene.toml", "--set", "mesh.divisions=[6,6]", "--out", "o5", "--resume", "moved6.npz"], R, True),
    ("np2: resume 6x6, mesh changed (origin moved)", "mpi", ["run", "scene.toml", "--set", "mesh.divisions=[6,6]", "--set", "mesh.origin=[0.001,0.0]", "--out", "o6", "--resume", "first6"], R, True),
]


def make_checkpoints(d: Path):
    """Finished runs 'first' (2 x 2) and 'first6' (6 x 6) of the checkout under test, and
    edited copies of their checkpoints."""
    import numpy as np
    subprocess.run([PY, "-m", "fe2_dolfinx.cli", "-q", "run", "scene.toml", "--out", "first"],
                   cwd=d, env=ENV, timeout=300, capture_output=True)
    subprocess.run([PY, "-m", "fe2_dolfinx.cli", "-q", "run", "scene.toml", "--out", "first6",
                    "--set", "mesh.divisions=[6,6]"], cwd=d, env=ENV, timeout=300,
                   capture_output=True)
    with np.load(d / "first6" / "checkpoint.npz", allow_pickle=False) as z:
        a6 = {k: z[k] for k in z.files}
    m6 = json.loads(str(a6["meta"]))
    m6.pop("mesh_sha256", None)                     # as an older checkpoint: matching decides
    dx6 = a6["dof_x"].copy()
    dx6[int(np.argmax(dx6[:, 0] + dx6[:, 1]))] += [0.3, 0.2]    # the corner (1, 1): one rank's
    np.savez(d / "moved6.npz", **{**a6, "dof_x": dx6, "meta": np.array(json.dumps(m6))})
    ck = d / "first" / "checkpoint.npz"
    data = ck.read_bytes()
    (d / "trunc.npz").write_bytes(data[: len(data) // 2])
    (d / "crc.npz").write_bytes(data[:200] + bytes([data[200] ^ 0xFF]) + data[201:])
    with np.load(ck, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays["meta"]))
    np.savez(d / "nan.npz", **{**arrays, "meta": np.array(json.dumps({**meta, "lam": float("nan")}))})
    m2 = dict(meta)
    m2.pop("mesh_sha256", None)
    dx = arrays["dof_x"].copy()
    k = int(np.argmax(dx[:, 0] + dx[:, 1]))
    dx[k] += [0.3, 0.2]
    np.savez(d / "moved.npz", **{**arrays, "dof_x": dx, "meta": np.array(json.dumps(m2))})


def classify(rc, err, expect, marker):
    if marker:
        return "executed"
    if rc is None:
        return "hang"
    tb = "Traceback (most recent call last)" in err or "PETSc.Error" in err or rc < 0 \
        or "Fatal Python error" in err or "Segmentation" in err
    if tb:
        return "traceback"
    if rc in (1, 2) and "fe2: error:" in err:
        return "clear" if expect == R else "refused-valid"
    if rc in (0, 3):
        return "ok" if expect == A else "silent"
    return f"rc={rc}"


def main():
    results = []
    base = Path(tempfile.mkdtemp(prefix="fe2-probes-"))
    for name, group, argv, expect, mpi in PROBES:
        d = base / f"p{len(results):02d}"
        d.mkdir()
        setup(d)
        if "--resume" in argv:
            make_checkpoints(d)
        argv = [a.replace("{d}", str(d)) for a in argv]
        cmd = [PY, "-m", "fe2_dolfinx.cli", *argv]
        if mpi:
            cmd = ["mpirun", "-n", "2", *cmd]
        before = {p.name for p in d.parent.iterdir()} | {p.name for p in d.iterdir()}
        p = subprocess.Popen(cmd, cwd=d, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True, start_new_session=True)
        try:
            out, err = p.communicate(timeout=TIMEOUT)
            rc = p.returncode
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, 9)
            out, err = p.communicate()
            rc = None
        marker = (d / "MARKER").exists() or (d / "VIEW.txt").exists() \
            or (base / "ELSEWHERE").exists() or (base / "ELSEWHERE2").exists() \
            or (d.parent / "ELSEWHERE2").exists() or (d / "fort.7").exists()
        for stray in ("ELSEWHERE", "ELSEWHERE2"):
            shutil.rmtree(base / stray, ignore_errors=True)
        cls = classify(rc, err, expect, marker)
        last = [ln for ln in err.strip().splitlines() if ln.strip()][-1:] if err.strip() else []
        results.append({"probe": name, "group": group, "class": cls, "rc": rc,
                        "last_line": last[0][:200] if last else ""})
        print(f"{cls:12s} {group:8s} {name}: {results[-1]['last_line'][:110]}", flush=True)
    OUT.write_text(json.dumps(results, indent=1))
    shutil.rmtree(base, ignore_errors=True)


main()

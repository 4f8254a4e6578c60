"""Every handled path handled: bad input gives ``fe2: error: <message>`` (exit 2) naming what
is wrong, never a traceback, and writes nothing outside the run folder. Serial and under
``mpirun -n 2``."""
from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pytest

from robust_helpers import SCENE, barrier, rewrite_npz, tiny_run, write_on_rank0

pytestmark = pytest.mark.mpi


def _run(fe2, work, *argv, scene=SCENE):
    write_on_rank0(work / "scene.toml", scene)
    return fe2("run", work / "scene.toml", *argv)


# ------------------------------------------------------------------ --check against PETSc
@pytest.mark.parametrize("override,message", [
    ("solver.snes_type=newtonlz", "scene.solver.snes_type: PETSc has no SNES type 'newtonlz'"),
    ("solver.ksp_type=gmress", "scene.solver.ksp_type: PETSc has no KSP type 'gmress'"),
    ("solver.pc_type=lux", "scene.solver.pc_type: PETSc has no PC type 'lux'"),
    ("solver.pc_factor_mat_solver_type=mumpz",
     "scene.solver.pc_factor_mat_solver_type: PETSc refuses pc_factor_mat_solver_type = 'mumpz'"),
    ("solver.petsc_options.pc_factor_mat_ordering_type=xyz",
     "scene.solver.pc_factor_mat_ordering_type: PETSc refuses"),
    ("solver.snes_max_it=-5", "scene.solver.snes_max_it: expected an integer >= 1, got -5"),
    ("solver.snes_max_it=9223372036854775807", "scene.solver.snes_max_it: expected an integer <= 10000"),
    ('solver.petsc_options.ksp_rtol="abc"', "scene.solver.petsc_options.ksp_rtol: expected a finite number"),
    ("solver.snes_rtol=nan", "scene.solver.snes_rtol: expected a finite number, got nan"),
])
def test_check_validates_petsc_options_against_petsc(work, fe2, override, message):
    for extra in (["--check"], ["--out", work / "run"]):     # --check, and a run before any work
        rc, err = _run(fe2, work, *extra, "--set", override)
        assert rc == 2, err
        assert message in err and "Traceback" not in err
    barrier()
    assert sorted(p.name for p in work.iterdir()) == ["scene.toml"]


# ------------------------------------------------------------------ checkpoints
def test_truncated_or_damaged_checkpoint_is_a_clear_error(work, fe2):
    first = tiny_run(work, fe2)
    ck = first / "checkpoint.npz"
    data = ck.read_bytes()
    for name, content, message in (
            ("truncated", data[: len(data) // 2], "is not a complete checkpoint (truncated or damaged"),
            ("damaged", data[:200] + bytes([data[200] ^ 0xFF]) + data[201:], "is damaged (member"),
            ("empty", b"", "is not a readable checkpoint"),
            ("text", b"hello", "is not a readable checkpoint")):
        write_on_rank0(work / f"{name}.npz", content)
        rc, err = fe2("run", work / "scene.toml", "--out", work / f"out_{name}",
                      "--resume", work / f"{name}.npz")
        assert rc == 2, (name, err)
        assert message in err, (name, err)
        assert "BadZipFile" not in err and "CRC" not in err.replace("its CRC check", "")
        barrier()
        assert not (work / f"out_{name}").exists()


def test_checkpoint_values_out_of_range_refused(work, fe2):
    """lam = NaN, or lam past the target: the resumed run used to end at once, "completed"."""
    first = tiny_run(work, fe2)
    ck = first / "checkpoint.npz"
    with np.load(ck, allow_pickle=False) as z:
        meta = json.loads(str(z["meta"]))
    for key, value, message in (("lam", float("nan"), "checkpoint value lam = nan; expected a load in [0, 1]"),
                                ("lam", 2.0, "checkpoint value lam = 2.0; expected a load in [0, 1]"),
                                ("dlam", -0.1, "checkpoint value dlam = -0.1"),
                                ("total_cutbacks", 1.5, "checkpoint value total_cutbacks = 1.5")):
        rewrite_npz(ck, meta=np.array(json.dumps({**meta, key: value})))
        rc, err = fe2("run", work / "scene.toml", "--out", work / "again", "--resume", first)
        assert rc == 2 and message in err, (key, err)
    rewrite_npz(ck, meta=np.array(json.dumps(meta)))
    rc, err = fe2("run", work / "scene.toml", "--out", work / "again", "--resume", first,
                  "--set", "load.target=0.5")
    assert rc == 2 and "is at lam 1, past this scene's load.target 0.5" in err, err
    barrier()
    assert not (work / "again").exists()


# ------------------------------------------------------------------ networks, files, --set
def test_network_without_free_node_refused_at_check(work, fe2):
    scene = SCENE.replace('model = "neo-hookean"', 'model = "network"').replace(
        'params = { mu = 1.0, lam = 2.0 }', 'params = { generate = { fibrils = 1, seed = 0 } }')
    rc, err = _run(fe2, work, "--check", scene=scene)
    assert rc == 2, err
    assert "scene.regions[0].params: network: the network has no free node after clean-up" in err
    rc, err = fe2("rve", "--generate", "1,0,0,0", "--path", "uniaxial", "--strain", "0.1",
                  "-o", work / "rve")
    assert rc == 2 and "no free node" in err, err


def test_unreadable_scene_files(work, fe2, monkeypatch):
    write_on_rank0(work / "binary.toml", b"\xff\xfe\x00\x01 not text")
    rc, err = fe2("run", work / "binary.toml", "--check")
    assert rc == 2 and "expected a UTF-8 text (TOML) file" in err, err
    rc, err = fe2("run", work, "--check")                                   # a folder
    assert rc == 2 and "not found" in err, err
    write_on_rank0(work / "huge.toml", "# " + "x" * (1 << 20) + "\n")
    rc, err = fe2("run", work / "huge.toml", "--check")
    assert rc == 2 and "expected a TOML file of at most" in err, err
    write_on_rank0(work / "denied.toml", SCENE)
    read_bytes = Path.read_bytes

    def denied(self):                 # as root, chmod 000 does not stop reading: simulate it
        if self.name == "denied.toml":
            raise PermissionError(13, "Permission denied")
        return read_bytes(self)
    monkeypatch.setattr(Path, "read_bytes", denied)
    rc, err = fe2("run", work / "denied.toml", "--check")
    assert rc == 2 and "cannot read it (Permission denied)" in err, err


def test_output_folder_that_is_a_file_or_cannot_be_made(work, fe2):
    write_on_rank0(work / "afile", "x")
    for out, message in ((work / "afile", "exists and is not a folder"),
                         (work / "afile" / "run", "is a file, not a folder"),
                         (Path("/proc/fe2-no-such/run"), "cannot be made")):
        for extra in ([], ["--check"]):
            rc, err = _run(fe2, work, "--out", out, *extra)
            assert rc == 2, (out, err)
            assert message in err, (out, err)


@pytest.mark.parametrize("override,message", [
    ("regions[a].params.K=1", "got the part 'regions[a]'"),
    ("regions[0]].params.K=1", "got the part 'regions[0]]'"),
    ("regions[-1].params.K=1", "got the part 'regions[-1]'"),
    ("regions[5].params.K=1", "scene.regions has no entry [5] (it has 1)"),
    ("mesh..size=[1,1]", "got the part ''"),
    ("regions[0].name.x=1", "scene.regions[0].name is not a table"),
    ("noequals", "expected KEY=VALUE"),
])
def test_bad_set_keys(work, fe2, override, message):
    rc, err = _run(fe2, work, "--check", "--set", override)
    assert rc == 2, err
    assert message in err and "Traceback" not in err


# ------------------------------------------------------------------ the tangent predictor
class _SingularAtRest:
    """Neo-Hooke whose tangent is 0 when every point is at rest (the predictor at lam = 0:
    MUMPS fails to factorise) and that fails beyond 5 % strain (cut-backs follow)."""

    name, supports_Q, supports_H = "singular-at-rest", True, False

    def __init__(self):
        from fe2_dolfinx.micro.analytic import NeoHookean
        self.inner = NeoHookean(1.0, 2.0)

    def initial_state(self, n):
        from fe2_dolfinx.micro.protocol import ArrayState
        return ArrayState(n, {})

    def evaluate(self, kin, state, want):
        r = self.inner.evaluate(kin, state, want)
        if r.dPdF is not None and np.all(kin.F == np.eye(2)):
            r.dPdF[:] = 0.0
        r.converged = r.converged & (np.max(np.abs(kin.F - np.eye(2)), axis=(1, 2)) <= 0.05)
        return r


def test_tangent_predictor_after_a_cutback(comm, caplog):
    """The predictor's second solve after a failed factorisation raised MUMPS INFOG(1) = -3."""
    import sys
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "macro"))
    from macro_helpers import setup_strip

    from fe2_dolfinx.macro.solver import LoadPath
    S = setup_strip(comm, _SingularAtRest(), ux=0.9, prefix="pred_",
                    path=LoadPath(initial_step=0.5, predictor="tangent"))
    with caplog.at_level(logging.INFO, logger="fe2_dolfinx.macro.solver"):
        recs = S.solver.solve(0.1)
    assert recs[-1].load == pytest.approx(0.1) and S.solver.total_cutbacks >= 2
    if comm.rank == 0:
        failed = [r for r in caplog.records if "tangent predictor failed" in r.getMessage()]
        assert len(failed) >= 2
    comm.barrier()

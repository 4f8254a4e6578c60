"""``fe2 doctor`` and the CLI framework (error handling, subcommand registration, logging)."""
from __future__ import annotations

import json
import logging
import os
import shutil
import subprocess
import sys
import textwrap
import types
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.serial  # subprocesses that use MPI must not start inside an mpirun job


def _clean_env() -> dict:
    """The environment without the MPI launcher's variables (a child would think it is a rank)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("OMPI_", "PMI", "PMIX_"))}
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))
    return env


def _fe2(*args: str, code: str | None = None, mpi: int = 0, timeout: int = 300):
    cmd = [sys.executable, "-m", "fe2_dolfinx.cli", *args] if code is None else [sys.executable, "-c", code]
    env = _clean_env()
    if mpi:
        env.update(OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
        cmd = [shutil.which("mpirun"), "-n", str(mpi), *cmd]
    return subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=str(REPO), timeout=timeout)


@pytest.fixture(scope="module")
def doctor_json():
    proc = _fe2("doctor", "--json")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return json.loads(proc.stdout)


def test_doctor_text_names_the_stack():
    dolfinx = pytest.importorskip("dolfinx")
    proc = _fe2("doctor")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    out = proc.stdout
    for name in ("Python", "dolfinx", "ufl", "basix", "ffcx", "PETSc", "petsc4py", "direct solvers",
                 "MPI", "mpi4py", "numpy", "scipy", "gmsh", "meshio", "JIT cache", "MPI ranks"):
        assert f"  {name} " in out, f"doctor output lacks {name!r}:\n{out}"
    assert f"dolfinx         {dolfinx.__version__}" in out
    assert "status: ok" in out
    assert "INFO" not in proc.stderr and "build_ext" not in proc.stderr + out


def test_doctor_targets_debian12_stack(doctor_json):
    """The project is written for Debian 12's dolfinx 0.5.2 (with mumps for the macro LU)."""
    versions = {c["name"]: c["version"] for c in doctor_json["checks"]}
    assert versions["dolfinx"] == "0.5.2"
    assert versions["PETSc"].startswith("3.18")
    assert "mumps" in doctor_json["petsc"]["direct_solvers"]
    assert doctor_json["ok"] is True and doctor_json["problems"] == []
    assert doctor_json["ranks"] == 1


def test_doctor_json_matches_imported_versions(doctor_json):
    import numpy
    versions = {c["name"]: c["version"] for c in doctor_json["checks"]}
    assert versions["numpy"] == numpy.__version__
    assert doctor_json["python"]["executable"] == sys.executable
    assert Path(doctor_json["jit_cache"]["path"]).name == "fenics"
    if (REPO / ".git").exists() and shutil.which("git"):
        head = subprocess.run(["git", "-C", str(REPO), "rev-parse", "HEAD"], capture_output=True,
                              text=True).stdout.strip()
        assert doctor_json["fe2_dolfinx"]["commit"] == head


def test_doctor_jit_cache_follows_xdg(tmp_path):
    pytest.importorskip("dolfinx")
    env_code = textwrap.dedent(f"""
        import os, sys
        os.environ["XDG_CACHE_HOME"] = {str(tmp_path)!r}
        from fe2_dolfinx.cli import main
        sys.exit(main(["doctor", "--json"]))
    """)
    proc = _fe2(code=env_code)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["jit_cache"]["path"] == str(tmp_path / "fenics")


@pytest.mark.skipif(shutil.which("mpirun") is None, reason="mpirun not installed")
def test_doctor_under_mpirun_reports_two_ranks_once():
    proc = _fe2("doctor", mpi=2)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.count("MPI ranks") == 1, "only rank 0 should print"
    assert any(line.split()[:3] == ["MPI", "ranks", "2"] for line in proc.stdout.splitlines()), proc.stdout


@pytest.mark.parametrize("missing, apt", [("gmsh", "python3-gmsh"), ("dolfinx", "python3-dolfinx")])
def test_doctor_names_what_is_missing(missing, apt):
    code = textwrap.dedent(f"""
        import importlib.abc, sys
        class Block(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path=None, target=None):
                if name.split(".")[0] == {missing!r}:
                    raise ModuleNotFoundError("No module named " + name, name=name)
        sys.meta_path.insert(0, Block())
        from fe2_dolfinx.cli import main
        sys.exit(main(["doctor"]))
    """)
    proc = _fe2(code=code)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert f"{missing} missing: apt-get install {apt}" in proc.stderr
    assert "status: 1 problem(s)" in proc.stdout


# --- the CLI framework ------------------------------------------------------------------------

def _fake_command(monkeypatch, exc: BaseException | None, rc: int = 0):
    from fe2_dolfinx import cli

    mod = types.ModuleType("fe2_dolfinx.cli._fake_cmd")

    def run(args):
        logging.getLogger("fe2_dolfinx.fake").info("info from fake")
        logging.getLogger("fe2_dolfinx.fake").debug("debug from fake")
        logging.getLogger("root").info("running build_ext")  # ffcx/setuptools chatter
        if exc is not None:
            raise exc
        return rc

    def add_parser(subparsers):
        subparsers.add_parser("fake").set_defaults(func=run)

    mod.add_parser = add_parser
    monkeypatch.setitem(sys.modules, mod.__name__, mod)
    monkeypatch.setattr(cli, "SUBCOMMAND_MODULES", ["doctor", "_fake_cmd", "_not_written_yet"])
    return cli


def test_input_error_is_reported_without_traceback(monkeypatch, capsys):
    from fe2_dolfinx.errors import InputError

    cli = _fake_command(monkeypatch, InputError("expected a positive stretch, got -1"))
    assert cli.main(["fake"]) == 2
    err = capsys.readouterr().err
    assert "fe2: error: expected a positive stretch, got -1" in err
    assert "Traceback" not in err
    assert cli.main(["-v", "fake"]) == 2
    assert "Traceback" in capsys.readouterr().err


def test_other_fe2_errors_exit_1(monkeypatch, capsys):
    from fe2_dolfinx.errors import LoadStepError

    cli = _fake_command(monkeypatch, LoadStepError("step budget spent"))
    assert cli.main(["fake"]) == 1
    assert "fe2: error: step budget spent" in capsys.readouterr().err


def test_exit_code_and_verbosity(monkeypatch, capsys):
    cli = _fake_command(monkeypatch, None, rc=3)
    assert cli.main(["fake"]) == 3
    err = capsys.readouterr().err
    assert "info from fake" in err and "debug from fake" not in err and "build_ext" not in err
    assert cli.main(["fake", "-v"]) == 3  # -v also accepted after the subcommand
    err = capsys.readouterr().err
    assert "debug from fake" in err and "build_ext" not in err
    assert cli.main(["-q", "fake"]) == 3
    assert "info from fake" not in capsys.readouterr().err


def test_missing_subcommand_modules_are_skipped(monkeypatch, capsys):
    cli = _fake_command(monkeypatch, None)
    parser = cli.build_parser()
    choices = parser._subparsers._group_actions[0].choices  # noqa: SLF001 - test introspection
    assert set(choices) == {"doctor", "fake"}
    assert cli.main([]) == 2  # no command: help on stderr
    assert "<command>" in capsys.readouterr().err


def test_broken_subcommand_module_becomes_a_stub(monkeypatch, capsys):
    from fe2_dolfinx import cli

    real_import = cli._import_subcommand

    def fake_import(fullname):
        if fullname.endswith(".brokencmd"):  # exists, but one of its own imports fails
            return ModuleNotFoundError("No module named 'not_a_dependency'", name="not_a_dependency")
        return real_import(fullname)

    monkeypatch.setattr(cli, "SUBCOMMAND_MODULES", ["doctor", "brokencmd"])
    monkeypatch.setattr(cli, "_import_subcommand", fake_import)
    assert cli.main(["brokencmd", "x"]) == 1
    assert "command 'brokencmd' is unavailable" in capsys.readouterr().err


def test_rank_aware_logging_levels(monkeypatch):
    from fe2_dolfinx import _logging

    monkeypatch.setenv("OMPI_COMM_WORLD_SIZE", "2")
    monkeypatch.setenv("OMPI_COMM_WORLD_RANK", "1")
    assert (_logging.mpi_rank(), _logging.mpi_size()) == (1, 2)
    assert _logging._levels(0, False, rank=1)[0] == logging.WARNING  # only rank 0 at INFO
    assert _logging._levels(1, False, rank=1)[0] == logging.INFO
    assert _logging._levels(0, False, rank=0)[0] == logging.INFO
    assert _logging._levels(5, True, rank=0) == (logging.WARNING, logging.WARNING)


def test_console_script_entry_point():
    from importlib.metadata import entry_points

    eps = {ep.name: ep.value for ep in entry_points(group="console_scripts")}
    if "fe2" not in eps:
        pytest.skip("fe2-dolfinx is not installed in this interpreter (run scripts/bootstrap.sh)")
    assert eps["fe2"] == "fe2_dolfinx.cli:main"

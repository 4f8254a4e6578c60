"""demos/demo_fig1_single_rve.py runs (--small) and its asserted checks pass.

Serial: run in a subprocess and check the outputs. Under ``mpirun -n 2`` (the ``mpi`` variant,
when this test file itself runs on several ranks): each rank runs the demo as a child process
of its own, which is a serial run again (the launcher variables are stripped), so the only
thing to check there is that it passes; the demo's own MPI branch (rank 0 works, the others
leave) is exercised by ``test_demo_under_mpirun`` where ``mpirun`` is available.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
DEMO = REPO / "demos" / "demo_fig1_single_rve.py"


def _env(strip_mpi=True):
    env = dict(os.environ)
    if strip_mpi:
        env = {k: v for k, v in env.items() if not k.startswith(("OMPI_", "PMI", "PMIX_"))}
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO), env.get("PYTHONPATH")]))
    env.setdefault("MPLBACKEND", "Agg")
    return env


def _run(cmd, out, **kw):
    proc = subprocess.run(cmd + [str(DEMO), "--small", "--out", str(out)], capture_output=True,
                          text=True, timeout=300, cwd=str(REPO), **kw)
    assert proc.returncode == 0, f"demo failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}"
    return proc


@pytest.mark.serial
def test_demo_small_serial(tmp_path):
    out = tmp_path / "out_demo_fig1"
    proc = _run([sys.executable], out, env=_env())
    assert "checks passed" in proc.stdout
    data = json.loads((out / "fig1.json").read_text())
    for name in data["figures"]:
        assert (out / name).stat().st_size > 10_000, name
    runs = data["runs"]
    assert set(runs) == {"network_K0.01", "network_K10", "affine"}
    assert all(all(r["converged"]) for r in runs.values())
    n_seg = len(data["initial_orientation_deg"])
    assert all(len(r["segment_stretch"]) == n_seg for r in runs.values())


@pytest.mark.mpi
def test_demo_small_passes(tmp_path):
    """Passes at any rank count (each rank runs its own serial child)."""
    proc = _run([sys.executable], tmp_path / "o", env=_env())
    assert "checks passed" in proc.stdout


@pytest.mark.serial
def test_demo_under_mpirun(tmp_path):
    mpirun = shutil.which("mpirun")
    if mpirun is None:
        pytest.skip("mpirun not found")
    try:
        import mpi4py  # noqa: F401
    except ImportError:
        pytest.skip("mpi4py not importable")
    env = _env()
    env.update(OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
    out = tmp_path / "mpi"
    proc = _run([mpirun, "-n", "2", "--oversubscribe", sys.executable], out, env=env)
    assert proc.stdout.count("checks passed") == 1        # rank 0 only
    assert (out / "fig1.json").exists()

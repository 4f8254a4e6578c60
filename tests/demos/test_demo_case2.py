"""demos/demo_case2.py (scene 2, Case 2) at its --tiny size: runs, writes its figures, passes its
own checks (every step converged, grip force monotone in extension), and is reproducible.

Serial: the demo as a script in a subprocess, and two in-process tiny runs with the same seed
compared. Under ``mpirun -n 2`` (``mpi``): the demo function is called in-process on every rank
(collective), never through a subprocess.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("dolfinx")

from _demo_util import demo_env, load_demo  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
DEMO = REPO / "demos" / "demo_case2.py"


@pytest.mark.serial
def test_demo_case2_tiny_script(tmp_path):
    out = tmp_path / "case2"
    proc = subprocess.run([sys.executable, str(DEMO), "--tiny", "--out", str(out)],
                          capture_output=True, text=True, timeout=600, cwd=str(REPO), env=demo_env())
    assert proc.returncode == 0, f"demo failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    assert "checks passed" in proc.stdout
    s = json.loads((out / "demo_summary.json").read_text())
    assert s["status"] == "completed" and s["micro_failures"] >= 0 and s["q_ratio_max"] is not None
    for name in ("force_retardation.png", "extinction_angle.png"):
        assert (out / name).stat().st_size > 10_000, name
    assert list(out.glob("deformed_micromeshes_step*.png"))
    assert list(out.glob("rve_closeups_step*.png"))
    probe = (out / "snapshots" / "probe.csv").read_text().splitlines()
    assert len(probe) == s["steps"] + 1 and "gamma_yy" in probe[0]


@pytest.mark.serial
def test_demo_case2_reproducible(tmp_path):
    demo = load_demo("demo_case2")
    a = demo.run_demo(["--tiny", "--no-plots", "--out", str(tmp_path / "a")])
    b = demo.run_demo(["--tiny", "--no-plots", "--out", str(tmp_path / "b")])
    fa = np.loadtxt(tmp_path / "a" / "forces.csv", delimiter=",", skiprows=1)
    fb = np.loadtxt(tmp_path / "b" / "forces.csv", delimiter=",", skiprows=1)
    assert fa.shape == fb.shape
    np.testing.assert_allclose(fa, fb, rtol=1e-10, atol=1e-10)
    assert a["steps"] == b["steps"]


@pytest.mark.mpi
def test_demo_case2_tiny_collective(tmp_out):
    demo = load_demo("demo_case2")
    s = demo.run_demo(["--tiny", "--out", str(tmp_out / "case2")])
    assert s["ranks"] >= 1
    demo.check(s)                       # same summary on every rank (broadcast)


@pytest.mark.mpi
def test_demo_case2_resumed_equals_uninterrupted(tmp_out):
    """Stopped after the first step and resumed with --resume: the same forces, probe rows and
    micromesh snapshots as one uninterrupted run (collective; serial and np2)."""
    demo = load_demo("demo_case2")
    whole = demo.run_demo(["--tiny", "--no-plots", "--out", str(tmp_out / "whole")])
    demo.run_demo(["--tiny", "--no-plots", "--out", str(tmp_out / "first"),
                   "--set", "load.target=0.25"])
    rest = demo.run_demo(["--tiny", "--no-plots", "--out", str(tmp_out / "rest"),
                          "--resume", str(tmp_out / "first")])
    demo.check(rest)
    assert rest["steps"] == whole["steps"]
    fa = np.loadtxt(tmp_out / "whole" / "forces.csv", delimiter=",", skiprows=1)
    fb = np.loadtxt(tmp_out / "rest" / "forces.csv", delimiter=",", skiprows=1)
    np.testing.assert_allclose(fb, fa, rtol=1e-9, atol=1e-10)
    pa = np.loadtxt(tmp_out / "whole" / "snapshots" / "probe.csv", delimiter=",", skiprows=1)
    pb = np.loadtxt(tmp_out / "rest" / "snapshots" / "probe.csv", delimiter=",", skiprows=1)
    np.testing.assert_allclose(pb, pa, rtol=1e-8, atol=1e-10)
    # every snapshot of the uninterrupted run, plus the stopped run's own last one (step 1)
    names = {p.name for p in (tmp_out / "whole" / "snapshots").glob("step_*.npz")}
    got = {p.name for p in (tmp_out / "rest" / "snapshots").glob("step_*.npz")}
    assert names and got == names | {"step_0001.npz"}
    # resumed again at its end (no step to take): it keeps the snapshots and probe rows
    again = demo.run_demo(["--tiny", "--no-plots", "--out", str(tmp_out / "again"),
                           "--resume", str(tmp_out / "rest")])
    assert again["steps"] == rest["steps"]
    kept = {p.name for p in (tmp_out / "again" / "snapshots").glob("step_*.npz")}
    assert kept == got
    pc = np.loadtxt(tmp_out / "again" / "snapshots" / "probe.csv", delimiter=",", skiprows=1)
    np.testing.assert_array_equal(pc, pb)

"""demos/demo_case3.py (scene 3, Case 3: normal, wound, mixed) at its --tiny size: runs, writes
its figures, passes its own checks (every step of every run converged, grip forces monotone),
and is reproducible: the same seeds give the same forces (another seed does not), on any
number of ranks.

Serial: the demo as a script in a subprocess, and in-process runs compared. Under
``mpirun -n 2`` (``mpi``): the demo function in-process on every rank (collective), compared
with the same sample run on one rank.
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
DEMO = REPO / "demos" / "demo_case3.py"


@pytest.mark.serial
def test_demo_case3_tiny_script(tmp_path):
    out = tmp_path / "case3"
    proc = subprocess.run([sys.executable, str(DEMO), "--tiny", "--out", str(out)],
                          capture_output=True, text=True, timeout=900, cwd=str(REPO), env=demo_env())
    assert proc.returncode == 0, f"demo failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    assert "checks passed" in proc.stdout
    s = json.loads((out / "demo_summary.json").read_text())
    assert set(s["runs"]) == {"normal", "wound", "mixed"}
    assert (out / "force_curves.png").stat().st_size > 10_000
    assert set(s["force_ratios_to_normal"]) == {"normal", "wound", "mixed"}
    for kind in s["runs"]:
        assert list((out / kind).glob("deformed_micromeshes_step*.png")), kind
        assert list((out / kind).glob("rve_closeups_step*.png")), kind
        # the drawings are at 1/3, 2/3 and all of the extension exactly (load.stops)
        loads = sorted(float(np.load(f)["load"]) for f in (out / kind / "snapshots").glob("step_*.npz"))
        assert loads == [1 / 3, 2 / 3, 1.0], (kind, loads)


@pytest.mark.mpi
def test_demo_case3_tiny_collective(tmp_out):
    # all three, mixed included: with the 3 x 3 tiny mesh one of 2 ranks owns no wound cell,
    # so this also covers a region with zero owned points on a rank
    from mpi4py import MPI
    demo = load_demo("demo_case3")
    s = demo.run_demo(["--tiny", "--no-plots", "--out", str(tmp_out / "case3")])
    demo.check(s)
    # the same sample on one rank (each rank its own copy): same steps, same forces
    one = tmp_out / f"case3_self{MPI.COMM_WORLD.rank}"
    demo.run_demo(["--tiny", "--no-plots", "--only", "normal", "--out", str(one)],
                  comm=MPI.COMM_SELF)
    fw, fs = _forces(tmp_out / "case3" / "normal"), _forces(one / "normal")
    assert fw.shape == fs.shape
    np.testing.assert_allclose(fw[:, 1], fs[:, 1], rtol=0, atol=1e-12)      # loads
    scale = np.abs(fs[:, 2:10]).max()
    assert np.abs(fw[:, 2:10] - fs[:, 2:10]).max() <= RANK_RTOL * scale


def _forces(folder):
    return np.loadtxt(Path(folder) / "forces.csv", delimiter=",", skiprows=1, ndmin=2)


#: rank-count independence: the micro solves are point by point and do not depend on the
#: partition; both runs converge to |R| below the scene's snes_atol (1e-8 absolute, forces up
#: to ~600), so grip forces may differ by that residual and the macro solve's round-off:
#: measured 3.4e-14 relative (2 ranks vs 1). 1e-7 relative to the largest force is far above
#: both and far below what another load path or micromesh changes (> 1e-3, the seed test)
RANK_RTOL = 1e-7


@pytest.mark.serial
def test_demo_case3_reproducible_and_seeded(tmp_path):
    demo = load_demo("demo_case3")
    args = ["--tiny", "--no-plots", "--only", "normal"]
    demo.run_demo(args + ["--out", str(tmp_path / "a")])
    demo.run_demo(args + ["--out", str(tmp_path / "b")])
    demo.run_demo(args + ["--seed-offset", "1", "--out", str(tmp_path / "c")])
    fa, fb, fc = (_forces(tmp_path / k / "normal") for k in "abc")
    np.testing.assert_array_equal(fa, fb)          # same seed, same machine: bit for bit
    n = min(len(fa), len(fc))                       # another micromesh: another force curve
    assert np.abs(fa[:n, 8] - fc[:n, 8]).max() > 1e-3 * np.abs(fa[:, 8]).max()


@pytest.mark.serial
def test_demo_case3_resume_starts_the_samples_not_begun(tmp_path):
    """A run stopped during its first sample resumes it and starts the others afresh."""
    demo = load_demo("demo_case3")
    demo.run_demo(["--tiny", "--no-plots", "--only", "normal", "--out", str(tmp_path / "a")])
    s = demo.run_demo(["--tiny", "--no-plots", "--only", "normal,wound",
                       "--resume", str(tmp_path / "a"), "--out", str(tmp_path / "b")])
    demo.check(s)
    np.testing.assert_array_equal(_forces(tmp_path / "a" / "normal"), _forces(tmp_path / "b" / "normal"))
    assert len(_forces(tmp_path / "b" / "wound")) >= 2

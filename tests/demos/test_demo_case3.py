"""demos/demo_case3.py (scene 3, Case 3: normal, wound, mixed) at its --tiny size: runs, writes
its figures, passes its own checks (every step of every run converged, grip forces monotone).

Serial: the demo as a script in a subprocess. Under ``mpirun -n 2`` (``mpi``): the demo function
in-process on every rank (collective).
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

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


@pytest.mark.mpi
def test_demo_case3_tiny_collective(tmp_out):
    # all three, mixed included: with the 3 x 3 tiny mesh one of 2 ranks owns no wound cell,
    # so this also covers a region with zero owned points on a rank
    demo = load_demo("demo_case3")
    s = demo.run_demo(["--tiny", "--no-plots", "--out", str(tmp_out / "case3")])
    demo.check(s)

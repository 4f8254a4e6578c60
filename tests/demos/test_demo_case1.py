"""demos/demo_case1_rve.py runs (--small, serial) and writes its figures, tables and records.

The demo asserts its own invariants (failures counted, Ω_xx(30 %) > Ω⁰_xx, P_xx monotone,
same seed -> same result) and exits non-zero when one fails. Marked ``serial``: under
``mpirun`` the conftest skips it (the demo's own MPI split was checked by hand:
``mpirun -n 2 python demos/demo_case1_rve.py --small`` gives the same records as serial).
About 20 s.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
DEMO = REPO / "demos" / "demo_case1_rve.py"


def _env():
    env = {k: v for k, v in os.environ.items() if not k.startswith(("OMPI_", "PMI", "PMIX_"))}
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO), env.get("PYTHONPATH")]))
    env.setdefault("MPLBACKEND", "Agg")
    env.setdefault("OMP_NUM_THREADS", "1")
    return env


@pytest.mark.serial
def test_demo_case1_small(tmp_path):
    out = tmp_path / "out_case1"
    proc = subprocess.run([sys.executable, str(DEMO), "--small", "--out", str(out)],
                          capture_output=True, text=True, timeout=240, cwd=str(REPO), env=_env())
    assert proc.returncode == 0, f"demo failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}"
    assert "checks passed" in proc.stdout
    prov = json.loads((out / "provenance.json").read_text())
    assert prov["status"] == "done" and prov["problems"] == [] and prov["reproducible"]
    assert prov["git"]["commit"] is None or len(prov["git"]["commit"]) == 40
    assert prov["seeds"] and prov["versions"]["numpy"]
    for name in prov["figures"]:
        assert name.endswith(".png")
        assert 5_000 < (out / name).stat().st_size < 200_000, name
    records = [json.loads(line) for line in (out / "rve_results.jsonl").read_text().splitlines()]
    assert len(records) == len(prov["tasks"])
    table = json.loads((out / "r2_table.json").read_text())
    n_failed = sum(not r["completed"] for r in records)
    assert n_failed == sum(a["failed"] for a in table["rotations"].values())
    primary = prov["study"]["model"]["primary_rotation"]
    for n, row in table["rotations"][primary]["sizes"].items():
        assert {"omega_linear", "scaled_P_poly2", "scaled_P_power"} <= set(row["fits"]), n
    assert (out / "r2_table.md").read_text().count("| fibrils |") == len(table["rotations"])

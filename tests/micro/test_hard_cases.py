"""The hard-case suite's quick subset (benchmarks/hard_cases.py --quick): every case runs and
reports, and the cases that the engine carries today converge to stable states."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_quick_hard_cases(tmp_path):
    out = tmp_path / "hard.json"
    p = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "hard_cases.py"), "--quick",
                        "--out", str(out)], capture_output=True, text=True, timeout=3000)
    assert p.returncode == 0, p.stderr[-2000:]
    last = p.stdout.strip().splitlines()[-1]
    rec = json.loads(out.read_text())
    assert last == f"hard cases: {rec['converged']}/{rec['cases']} converged"
    rows = {r["name"]: r for r in rec["results"]}
    assert len(rows) == rec["cases"] >= 10
    for r in rows.values():
        assert "error" not in r, r                  # no case crashed
        assert r["iterations"] > 0 and r["cpu_s"] >= 0
        if not r["converged"]:                      # a failure says where and why, replayable
            assert r["failure"] and "replay" in r and Path(r["replay"]).is_file(), r
    # every case but the floppy K = 0 network converges to stable states (K = 0 has zero-energy
    # modes: not positive definite, reported as such; see docs/results.md)
    assert all(r["converged"] for n, r in rows.items() if not n.startswith("K0/")), \
        [(n, r.get("failure")) for n, r in rows.items() if not r["converged"]]

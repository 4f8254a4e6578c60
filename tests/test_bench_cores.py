"""benchmarks/bench_cores.py: one process alone against N at once, per kernel."""
import importlib.util
import json
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_cores.py"


def _module():
    spec = importlib.util.spec_from_file_location("bench_cores", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_one_process_is_refused():
    with pytest.raises(SystemExit):
        _module().main(["--procs", "1", "--no-write"])


def test_the_trial_starts_the_processes_together(tmp_path):
    """Two compute-bound children: both set up, start on the signal and report their own wall
    and CPU time of the timed work (~2 s)."""
    mod = _module()
    res = mod.trial("compute", 200, 2)
    assert len(res) == 2
    for r in res:
        assert r["wall_s"] > 0 and r["cpu_s"] > 0
    json.dumps(res)

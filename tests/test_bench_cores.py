"""benchmarks/bench_cores.py: one process alone against N at once, per kernel."""
import json

import pytest


def test_one_process_is_refused(load_benchmark):
    with pytest.raises(SystemExit):
        load_benchmark("bench_cores").main(["--procs", "1", "--no-write"])


def test_the_trial_starts_the_processes_together(tmp_path, load_benchmark):
    """Two compute-bound children: both set up, start on the signal and report their own wall
    and CPU time of the timed work (~2 s)."""
    mod = load_benchmark("bench_cores")
    res = mod.trial("compute", 200, 2)
    assert len(res) == 2
    for r in res:
        assert r["wall_s"] > 0 and r["cpu_s"] > 0
    json.dumps(res)

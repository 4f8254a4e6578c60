"""benchmarks/bench_repeatability.py runs, and superlu_dist, the checkpoint tests' solver,
repeats a run bit for bit (serial and np2)."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

pytest.importorskip("dolfinx")

pytestmark = pytest.mark.mpi

BENCH = Path(__file__).resolve().parents[2] / "benchmarks" / "bench_repeatability.py"


def test_superlu_dist_repeats_a_run_bit_for_bit(capsys):
    from mpi4py import MPI
    spec = importlib.util.spec_from_file_location("bench_repeatability", BENCH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main(["--runs", "3", "--solvers", "superlu_dist", "--no-write"]) == 0
    out = capsys.readouterr().out
    if MPI.COMM_WORLD.rank == 0:
        assert "superlu_dist: 1 distinct path(s) in 3 runs on" in out, out

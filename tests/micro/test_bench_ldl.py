"""benchmarks/bench_ldl.py: the batched factorisation against its previous form (row views)."""
import importlib.util
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "bench_ldl.py"


def _module():
    spec = importlib.util.spec_from_file_location("bench_ldl", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_too_few_lanes_are_refused(capsys):
    with pytest.raises(SystemExit):
        _module().main(["--lanes", "4", "--no-write"])
    assert "expected at least 8" in capsys.readouterr().err


def test_both_kernels_give_the_same_factors(capsys):
    """One small run: the two kernels' factors agree bit for bit, and the warm step's P too."""
    assert _module().main(["--lanes", "9", "--points", "8", "--repeats", "1", "--no-write"]) == 0
    out = capsys.readouterr().out
    assert "same bits True" in out and "same P True" in out, out

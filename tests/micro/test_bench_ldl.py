"""benchmarks/bench_ldl.py: the batched factorisation against its previous form (row views)."""
import pytest


def test_too_few_lanes_are_refused(capsys, load_benchmark):
    with pytest.raises(SystemExit):
        load_benchmark("bench_ldl").main(["--lanes", "4", "--no-write"])
    assert "expected at least 12" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        load_benchmark("bench_ldl").main(["--few", "12", "--no-write"])
    assert "--few: expected batch sizes in [1, 11]" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        load_benchmark("bench_ldl").main(["--crossover", "4", "--no-write"])
    assert "--crossover: expected batch sizes of at least 8" in capsys.readouterr().err


def test_both_kernels_give_the_same_factors(capsys, load_benchmark):
    """One small run: the two kernels' factors agree bit for bit, and the warm step's P too."""
    args = ["--lanes", "12", "--few", "3", "--crossover", "8", "--points", "12", "--split",
            "30", "--repeats", "1", "--no-write"]
    assert load_benchmark("bench_ldl").main(args) == 0
    out = capsys.readouterr().out
    assert "same bits True" in out and "same P True" in out, out
    assert "few points,    3 lanes" in out and "same bits False" not in out, out
    assert "crossover,    8 points" in out, out
    assert "60 points in batches of  30: now" in out and "(1.00 x)" in out, out

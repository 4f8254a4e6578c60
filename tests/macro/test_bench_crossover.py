"""benchmarks/bench_crossover.py: the whole network and FE² on one sample each, to 50 %."""
import math

import pytest

from fe2_dolfinx.errors import InputError


def test_bad_areas_are_named(load_benchmark):
    with pytest.raises(InputError, match=r"'2by3': expected AxB"):
        load_benchmark("bench_crossover").main(["--areas", "2by3", "--no-write"])
    with pytest.raises(InputError, match=r"'0x2': expected at least one"):
        load_benchmark("bench_crossover").main(["--areas", "0x2", "--no-write"])


def test_one_area_both_ways(tmp_path, load_benchmark):
    """One averaging area (about 500 fibrils, 2 000 free dofs): both runs reach 50 % and the
    row's figures are finite and consistent with each other (~20 s)."""
    r = load_benchmark("bench_crossover").bench(1, 1, tmp_path)
    w, f = r["whole_network"], r["fe2"]
    assert w["free_dofs"] > 1000 and w["newton_iterations"] > 0 and f["elements"] == 1
    assert f["micro_iterations"] > 0
    for x in (w["cpu_s"], f["cpu_s"], w["F_50"], f["F_50"]):
        assert math.isfinite(x) and x > 0
    assert r["F_50_fe2_vs_whole_network"] == pytest.approx(f["F_50"] / w["F_50"] - 1.0)
    assert r["cpu_ratio_whole_network_over_fe2"] == pytest.approx(w["cpu_s"] / f["cpu_s"])

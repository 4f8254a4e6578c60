"""The run-comparison measures of :mod:`fe2_dolfinx.scenes.postprocess`: toe strain,
extinction crossover, and two run folders side by side."""
from __future__ import annotations

import json

import numpy as np
import pytest

from fe2_dolfinx.scenes.postprocess import (compare_runs, compare_table, extinction_crossover,
                                            main, toe_strain)


def test_toe_strain_is_the_intercept_of_the_linear_region():
    # toe (quadratic) to 0.2, then linear with slope 2 * 0.2 = 0.4: tangent continuous, the
    # linear part's intercept is 0.2 - 0.04 / 0.4 = 0.1
    e = np.linspace(0.0, 0.5, 51)
    f = np.where(e < 0.2, e ** 2, 0.04 + 0.4 * (e - 0.2))
    assert toe_strain(e, f, window=0.1) == pytest.approx(0.1, abs=1e-12)
    # a window reaching into the toe moves the intercept: the fit is over the last window only
    assert toe_strain(e, f, window=0.4) != pytest.approx(0.1, abs=1e-3)


def test_toe_strain_names_what_is_missing():
    with pytest.raises(ValueError, match="at least 2 points"):
        toe_strain([0.0, 0.5], [0.0, 1.0], window=0.1)
    with pytest.raises(ValueError, match="slope"):
        toe_strain([0.0, 0.45, 0.5], [0.0, 1.0, 0.5], window=0.1)


def test_extinction_crossover_interpolates_the_turn_past_45_degrees():
    e = np.linspace(0.0, 0.5, 11)
    phi = np.deg2rad(90.0 + 180.0 * e)          # 90° at 0, 135° at e = 0.25
    assert extinction_crossover(e, np.cos(phi), np.sin(phi)) == pytest.approx(0.25, abs=2e-3)
    # no turn: no crossover
    phi = np.full_like(e, np.deg2rad(80.0))
    assert extinction_crossover(e, np.cos(phi), np.sin(phi)) is None


def _run_folder(path, strain, force, phi, wall, its):
    path.mkdir()
    n = len(strain)
    steps = [dict(load=float(strain[i] / strain[-1]), snes_iterations=3, micro_iterations=its,
                  micro_max_iterations=5, micro_failures=0, cutbacks=0, wall=wall / n,
                  micro_seconds_mean=0.5 * wall / n)
             for i in range(n)]
    (path / "run.json").write_text(json.dumps(
        {"status": "completed", "wall_s": wall, "mpi_size": 1, "steps": steps,
         "scene": {"input": {"mesh": {"size": [2.0, 1.0]}}, "models": []}}))
    with open(path / "forces.csv", "w") as f:
        f.write("step,load,right_ux,right_Rx\n")
        for i in range(n):
            f.write(f"{i + 1},{strain[i] / strain[-1]},{2.0 * strain[i]},{force[i]}\n")
    (path / "snapshots").mkdir()
    with open(path / "snapshots" / "probe.csv", "w") as f:
        f.write("step,load,cos_phi,sin_phi,gamma\n")
        for i in range(n):
            f.write(f"{i + 1},{strain[i] / strain[-1]},{np.cos(phi[i])},{np.sin(phi[i])},"
                    f"{abs(np.cos(2 * phi[i]))}\n")


def test_compare_runs_reads_two_folders(tmp_path):
    e = np.linspace(0.05, 0.5, 10)
    phi = np.deg2rad(90.0 + 180.0 * e)
    _run_folder(tmp_path / "a", e, np.exp(10 * e), phi, 10.0, 100)
    _run_folder(tmp_path / "b", e[:8], 2 * np.exp(10 * e[:8]), phi[:8], 30.0, 250)
    cmp = compare_runs(tmp_path / "a", tmp_path / "b", strains=(0.1, 0.3, 0.5))
    # b carries twice a's force where both reached, and b stopped before 50 %
    assert cmp["force_ratio"][:2] == pytest.approx([2.0, 2.0], rel=1e-12)
    assert cmp["runs"]["b"]["force"][2] is None and cmp["force_ratio"][2] is None
    # the toe strain is taken over the common strain range, so the same curve shape gives the
    # same toe strain (force doubled)
    assert cmp["common_strain"] == pytest.approx(e[7])
    assert cmp["runs"]["a"]["toe_strain"] == pytest.approx(cmp["runs"]["b"]["toe_strain"])
    assert cmp["runs"]["a"]["crossover_strain"] == pytest.approx(0.25, abs=5e-3)
    assert cmp["runs"]["b"]["micro_iterations"] == 8 * 250
    table = compare_table(cmp, labels=("a", "b"))
    assert "| micro iterations | 1000 | 2000 | 2.00 |" in table
    assert cmp["runs"]["b"]["micro_busy_s"] == pytest.approx(15.0)
    assert all(line.count("|") == 5 for line in table.strip().splitlines())


def test_compare_command_line(tmp_path, capsys):
    e = np.linspace(0.05, 0.5, 10)
    phi = np.full_like(e, np.deg2rad(80.0))          # no crossover: the table says so
    _run_folder(tmp_path / "a", e, np.exp(10 * e), phi, 10.0, 100)
    _run_folder(tmp_path / "b", e, 3 * np.exp(10 * e), phi, 10.0, 100)
    out = tmp_path / "cmp.json"
    assert main(["--compare", str(tmp_path / "a"), str(tmp_path / "b"), "--strains", "0.1,0.2",
                 "--out", str(out)]) == 0
    rec = json.loads(out.read_text())
    assert rec["strains"] == [0.1, 0.2] and rec["force_ratio"] == pytest.approx([3.0, 3.0])
    assert "| extinction crossover (φ at 45° or 135°) | — | — | |" in capsys.readouterr().out
    # bad input: named, nothing written
    assert main(["--compare", str(tmp_path / "a"), str(tmp_path / "b"), "--strains", "x"]) == 2
    assert "--strains: expected comma-separated strains" in capsys.readouterr().err
    assert main(["--compare", str(tmp_path / "a"), str(tmp_path / "nope")]) == 2
    assert "is not a run folder" in capsys.readouterr().err


def test_cli_help_and_a_missing_run_folder(tmp_path, capsys):
    """``--help`` prints the usage (exit 0); a folder without forces.csv is named as not a run
    folder (exit 2), before anything is drawn."""
    from fe2_dolfinx.scenes.postprocess import main
    assert main(["--help"]) == 0
    assert "--compare" in capsys.readouterr().out
    missing = tmp_path / "no_run"
    assert main([str(missing)]) == 2
    err = capsys.readouterr().err
    assert "no_run" in err and "not a run folder (no forces.csv)" in err

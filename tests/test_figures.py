"""`make figures` (scripts/make_figures.py): every figure the docs name is drawn from the records
in docs/figures/ or listed as a run folder's drawing, and no PNG there is left unaccounted for."""
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "scripts" / "make_figures.py"


def _check(env=None):
    return subprocess.run([sys.executable, str(SCRIPT), "--check"], cwd=REPO,
                          capture_output=True, text=True, env=env)


def test_every_docs_figure_is_accounted_for():
    r = _check()
    assert r.returncode == 0, r.stderr


def test_check_fails_on_a_stray_figure(tmp_path):
    stray = REPO / "docs" / "figures" / "case2" / "zz_stray_test_figure.png"
    stray.write_bytes(b"\x89PNG\r\n\x1a\n")
    try:
        r = _check()
    finally:
        stray.unlink()
    assert r.returncode == 1
    assert "zz_stray_test_figure.png: made by nothing" in r.stderr


def test_records_the_script_reads_exist():
    text = SCRIPT.read_text()
    figures = REPO / "docs" / "figures"
    for name in ("case1/case1_r2_table.json", "case2/run_9x15_500f_energy/forces.csv",
                 "case2/run_9x15_500f_energy/snapshots/probe.csv",
                 "case2/run_9x15_500f_energy/snapshots/step_0028.npz",
                 "case2/forces_6x10_500f_energy.csv",
                 "speed_error/speed_error_60f_K5_50pct_table.csv", "case3/ensemble_3x3_30f.csv"):
        assert (figures / name).is_file(), name
    assert "forces_11x11_550f_" in text


def test_results_shows_the_speed_error_tables_of_their_records():
    """docs/results.md's speed-error tables (500 fibrils against the whole network and against
    the finest ensemble, 60 fibrils at each K, 500 fibrils on 2 x 3 areas against the whole
    network) are the ones make_figures builds from the studies' records, line by line."""
    import importlib.util
    spec = importlib.util.spec_from_file_location("make_figures", SCRIPT)
    mf = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mf)
    texts = mf.speed_error_rows()
    assert len(texts) == 4 + len(mf.SE60_50)
    results = (REPO / "docs" / "results.md").read_text()
    for text in texts:
        lines = text.strip().splitlines()
        assert len(lines) >= 5
        for line in lines:
            assert line in results, line

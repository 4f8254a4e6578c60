"""The study commands: study files and default variants (fast), and the quick speed-error study
and an ensemble of runs end to end (slow: they start one process per run)."""
from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from fe2_dolfinx.errors import InputError
from fe2_dolfinx.micro.generate import derived_seed
from fe2_dolfinx.scenes import load_scene
from fe2_dolfinx.scenes.study import (_errors, _strain_loads, _with_stops, default_variants,
                                      load_study, member_raw)


def test_packaged_study_and_its_quick_subset():
    full = load_study("case2_speed_error")
    names = [v.name for v in full.variants]
    assert full.reference == "dns" and full.strains == [0.1, 0.2, 0.3, 0.5]
    for group in ("mesh", "RVE size", "realisations", "Q", "H", "affine", "load increment",
                  "micro tolerance", "ensemble"):
        assert any(v.group == group for v in full.variants), group
    assert {"mesh 6x10", "mesh 9x15", "fibrils 130", "fibrils 850"} <= set(names)
    q = load_study("case2_speed_error", quick=True)
    assert q.strains == [0.05, 0.1] and len(q.variants) < len(full.variants)
    assert any("fibrils=20" in s for s in q.set)


def test_default_variants_of_a_scene():
    sc = load_scene("case2_dns", create_models=False)
    v = default_variants(sc.raw)
    names = [x.name for x in v]
    assert names[0] == "base" and "mesh x2" in names and "mesh x3" in names
    assert "fibrils 500" not in names and "fibrils 850" in names     # the base size is base
    ens = [x for x in v if x.group == "ensemble"]
    assert [x.set for x in ens] == [["regions[0].ensemble=4"], ["regions[0].ensemble=15"]]
    assert next(x for x in v if x.name == "realisations").seeds == 3
    st = load_study("case2_dns", quick=True)
    assert st.reference == "dns" and len(st.variants) < len(v)


def test_study_file_errors(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text('[study]\nscene = "case2_dns"\nreference = "nope"\n'
                 '[[variants]]\nname = "base"\n')
    with pytest.raises(InputError, match="reference: expected \"dns\" or a variant name"):
        load_study(p)
    p.write_text('[study]\nscene = "case2_dns"\ncolour = 1\n')
    with pytest.raises(InputError, match="study.study.colour: unknown key"):
        load_study(p)
    p.write_text('[study]\nscene = "case2_dns"\n[[variants]]\nname = "a"\nseeds = 0\n')
    with pytest.raises(InputError, match="seeds expected an integer >= 1"):
        load_study(p)


def test_members_get_derived_seeds_and_common_stops():
    raw = load_scene("case2_dns", create_models=False).raw
    assert member_raw(raw, 0) == raw
    m1 = member_raw(raw, 1)
    assert m1["regions"][0]["params"]["generate"]["seed"] == derived_seed(1, "run", 1)
    assert raw["regions"][0]["params"]["generate"]["seed"] == 1      # not modified
    sc = load_scene("case2_dns", create_models=False)
    loads, strains, L = _strain_loads(sc, [0.1, 0.2, 0.3, 0.5, 0.7])
    assert strains == [0.1, 0.2, 0.3, 0.5] and L == 0.6
    np.testing.assert_allclose(loads, [0.2, 0.4, 0.6, 1.0])
    assert _with_stops(raw, loads)["load"]["stops"] == [0.2, 0.4, 0.6]


def test_error_arithmetic():
    nan = math.nan
    rows = {"dns": {"group": "reference", "runs": 1, "status": ["completed"], "wall_s": 10.0,
                    "cpu_s": 8.0, "micro_iterations": 5, "F": np.array([[2.0, 4.0]]),
                    "phi": np.array([[nan, nan]]), "probe": None,
                    "phi_by_mesh": {"mesh_3x5": np.array([[80.0, 85.0]])}},
            "a": {"group": "x", "runs": 2, "status": ["completed"] * 2, "wall_s": 2.0,
                  "cpu_s": 1.0, "micro_iterations": 100,
                  "F": np.array([[2.2, 5.0], [1.8, 3.0]]),
                  "phi": np.array([[81.0, 179.0], [79.0, 1.0]]), "probe": "mesh_3x5",
                  "phi_by_mesh": None}}
    t = {r["name"]: r for r in _errors(rows, "dns", [0.1, 0.2])}
    assert t["dns"]["F_err"] == [0.0, 0.0]
    np.testing.assert_allclose(t["a"]["F_err"], [0.0, 0.0])          # means 2.0, 4.0
    np.testing.assert_allclose(t["a"]["F_spread"], [np.std([2.2, 1.8], ddof=1) / 2,
                                                    np.std([5.0, 3.0], ddof=1) / 4])
    assert t["a"]["cost_ratio"] == pytest.approx(1.0 / 8.0)
    assert t["a"]["phi_err"][0] == pytest.approx(0.0)
    # axial angles: the mean of 179 and 1 deg is 0 (not 90), 85 deg off the reference's 85
    assert t["a"]["phi"][1] == pytest.approx(0.0, abs=1e-9) or \
        t["a"]["phi"][1] == pytest.approx(180.0)
    assert t["a"]["phi_err"][1] == pytest.approx(-85.0)
    assert t["a"]["phi_spread"][1] == pytest.approx(1.0, rel=1e-3)    # ±1 deg about 0


# ------------------------------------------------------------------------ end to end (slow)
@pytest.mark.slow
@pytest.mark.serial
def test_quick_speed_error_study(tmp_path):
    from fe2_dolfinx.cli import main
    out = tmp_path / "study"
    assert main(["-q", "study", "speed-error", "case2_speed_error", "--quick",
                 "--out", str(out)]) == 0
    rows = list(csv.DictReader(open(out / "table.csv")))
    q = load_study("case2_speed_error", quick=True)
    assert [r["variant"] for r in rows] == ["dns"] + [v.name for v in q.variants]
    strains = ["5%", "10%"]
    for k in ["variant", "runs", "wall_s", "cpu_s", "cost_ratio", "micro_iterations"] + \
            [f"F_err@{s}" for s in strains] + \
            [f"phi{k}@{s}" for s in strains for k in ("", "_err_deg", "_spread_deg")]:
        assert k in rows[0], k
    ref = rows[0]
    Fr = [float(ref[f"F@{s}"]) for s in strains]
    assert all(math.isfinite(f) and f > 0 for f in Fr)
    assert [float(ref[f"F_err@{s}"]) for s in strains] == [0.0, 0.0]
    for r in rows:
        assert r["status"] == "completed", r
        wall, cpu = float(r["wall_s"]), float(r["cpu_s"])
        assert math.isfinite(wall) and math.isfinite(cpu) and wall > 0 and cpu > 0
        assert float(r["cost_ratio"]) == pytest.approx(cpu / float(ref["cpu_s"]), rel=1e-9)
        for s, fr in zip(strains, Fr):
            F, e = float(r[f"F@{s}"]), float(r[f"F_err@{s}"])
            assert math.isfinite(F) and F > 0
            assert e == pytest.approx(F / fr - 1.0, rel=1e-9, abs=1e-12)
        if r["variant"] != "dns":
            for s in strains:
                pe = float(r[f"phi_err_deg@{s}"])
                assert math.isfinite(pe) and -90 < pe <= 90, (s, pe)
        spread = r["F_spread@10%"]
        if int(r["runs"]) > 1:
            assert math.isfinite(float(spread)) and float(spread) > 0
        else:
            assert spread in ("", "nan")
        its = int(r["micro_iterations"])
        assert (its == 0) if r["variant"] == "affine" else its > 0
    md = (out / "table.md").read_text()
    assert "Reference: the whole network of the sample" in md
    assert all(f"| {r['variant']} |" in md for r in rows) and "Rows within 2 %" in md
    assert (out / "cost_error.png").stat().st_size > 1000
    rec = json.loads((out / "study.json").read_text())
    assert rec["finished"] and not any(any(r["reused"]) for r in rec["rows"].values())
    # called again: every run is reused, the table is the same
    assert main(["-q", "study", "speed-error", "case2_speed_error", "--quick",
                 "--out", str(out)]) == 0
    rec2 = json.loads((out / "study.json").read_text())
    assert all(all(r["reused"]) for r in rec2["rows"].values())
    assert list(csv.DictReader(open(out / "table.csv")))[1]["F@10%"] == rows[1]["F@10%"]
    # --reference: the same runs against a variant; each row's error relative to it
    assert main(["-q", "study", "speed-error", "case2_speed_error", "--quick", "--report",
                 "--reference", "base", "--out", str(out)]) == 0
    rb = {r["variant"]: r for r in csv.DictReader(open(out / "table.csv"))}
    assert "dns" not in rb and set(rb) == {r["variant"] for r in rows} - {"dns"}
    for r in rb.values():
        for s in strains:
            Fb = float(rb["base"][f"F@{s}"])
            assert float(r[f"F_err@{s}"]) == pytest.approx(float(r[f"F@{s}"]) / Fb - 1.0,
                                                           rel=1e-9, abs=1e-12)
    assert [float(rb["base"][f"F_err@{s}"]) for s in strains] == [0.0, 0.0]
    assert "Reference: the variant 'base'" in (out / "table.md").read_text()
    assert main(["-q", "study", "speed-error", "case2_speed_error", "--quick", "--report",
                 "--reference", "nope", "--out", str(out)]) == 2
    # --report runs nothing: the same table from the runs there; a stopped reference gives its
    # forces up to where it got; a variant without a run is left out
    import shutil
    ref_dir = out / "runs" / "dns" / "s0"
    run = json.loads((ref_dir / "run.json").read_text())
    run["status"] = "running"
    (ref_dir / "run.json").write_text(json.dumps(run))
    (ref_dir / "cost.json").unlink()
    lines = (ref_dir / "forces.csv").read_text().splitlines()
    (ref_dir / "forces.csv").write_text("\n".join(lines[:2]) + "\n")     # its first step only
    shutil.rmtree(out / "runs" / "affine")
    # a run of an earlier definition of its variant (another spec) is not read either
    qdir = out / "runs" / "Q_off" / "m0"
    spec = json.loads((qdir / "spec.json").read_text())
    spec["raw"]["physics"]["use_Q"] = True
    (qdir / "spec.json").write_text(json.dumps(spec))
    assert main(["-q", "study", "speed-error", "case2_speed_error", "--quick", "--report",
                 "--out", str(out)]) == 0
    rep = {r["variant"]: r for r in csv.DictReader(open(out / "table.csv"))}
    assert "affine" not in rep and "Q off" not in rep and rep["dns"]["status"] == "running"
    assert rep["base"]["F@5%"] == {r["variant"]: r for r in rows}["base"]["F@5%"]
    assert float(lines[1].split(",")[1]) < 0.5          # its first step is short of 5 %
    assert all(rep["dns"][f"F@{s}"] in ("", "nan") for s in strains)


_TINY = """
[scene]
name = "{name}"
[mesh]
size = [0.2, 0.3]
divisions = [1, 2]
[[regions]]
name = "tissue"
model = "network"
select = "all"
[regions.params]
generate = {{ fibrils = 20, kappa = {kappa}, mean_angle = {mean}, seed = {seed} }}
K = 0.005
rotation = "energy"
averaging_length = 0.1
[[bcs]]
boundary = "left"
type = "clamped"
[[bcs]]
boundary = "right"
type = "displacement"
displacement = [0.02, 0.0]
[load]
initial_step = 0.5
max_step = 0.5
[physics]
use_Q = true
higher_order = true
[output]
xdmf = false
"""


@pytest.mark.slow
@pytest.mark.serial
def test_ensemble_of_runs_bands_and_ratios(tmp_path):
    from fe2_dolfinx.scenes.study import run_ensemble
    a, b = tmp_path / "a.toml", tmp_path / "b.toml"
    a.write_text(_TINY.format(name="soft", kappa=0.8, mean=52.1, seed=11))
    b.write_text(_TINY.format(name="stiff", kappa=1.5, mean=0.0, seed=12))
    res = run_ensemble([a, b], 2, tmp_path / "ens", points=2)
    rows = list(csv.DictReader(open(tmp_path / "ens" / "ensemble.csv")))
    qty = {(r["scene"], r["quantity"]) for r in rows}
    assert {("soft", "F"), ("stiff", "F"), ("soft", "phi"), ("stiff/soft", "F_ratio")} <= qty
    F = np.array(res["data"]["soft"]["F"])
    assert F.shape == (2, 2) and np.all(np.isfinite(F)) and not np.allclose(F[0], F[1])
    r = [x for x in rows if x["quantity"] == "F_ratio"]
    ratio = np.array(res["data"]["stiff"]["F"]) / F
    np.testing.assert_allclose([float(x["mean"]) for x in r], ratio.mean(axis=0))
    np.testing.assert_allclose([float(x["sd"]) for x in r], ratio.std(axis=0, ddof=1))
    for f in res["figures"]:
        assert (tmp_path / "ens" / f).stat().st_size > 1000 if not f.startswith("/") else \
            __import__("pathlib").Path(f).stat().st_size > 1000


def test_wildcard_overrides_fit_every_region():
    from fe2_dolfinx.scenes.study import _overridden, _scene_file
    mixed = _overridden(_scene_file("case3_mixed", None), ["regions[*].params.K=0.5",
                                                           "mesh.divisions=[3,3]"])
    assert [r["params"]["K"] for r in mixed["regions"]] == [0.5, 0.5]
    normal = _overridden(_scene_file("case3_normal", None), ["regions[*].params.K=0.5"])
    assert [r["params"]["K"] for r in normal["regions"]] == [0.5]


def test_reference_spec_does_not_depend_on_only(tmp_path, monkeypatch):
    """The whole-network reference probes every variant's central cell whatever ``--only``
    selects: a later call with another selection reuses the completed reference (its spec is
    the reuse key) instead of running it again."""
    import fe2_dolfinx.scenes.study as S

    class Stop(Exception):
        pass

    seen = []

    def fake_run_one(spec, folder, ranks=1, timeout=None):
        seen.append((spec, folder))
        raise Stop      # the reference is the first run: stop there

    monkeypatch.setattr(S, "run_one", fake_run_one)
    study = load_study("case2_speed_error")
    for only in (["base"], ["mesh 9x15"], None):
        with pytest.raises(Stop):
            S.run_speed_error(study, tmp_path / "s", only=only)
    (a, fa), (b, fb), (c, fc) = seen
    assert a["kind"] == "dns" and fa == fb == fc
    assert a == b == c
    assert {"mesh_3x5", "mesh_6x10", "mesh_9x15"} <= set(a["probes"])


def test_cost_of_a_stopped_run_is_its_kept_steps(tmp_path):
    """A stopped run resumed in parts: its run record holds the seconds of every kept step,
    where cost.json can be of an earlier part (its driver stopped with it); a completed run's
    cost.json is its cost; a run of another spec is left out."""
    from fe2_dolfinx.scenes.study import _cost_so_far, _spec_file
    spec = {"kind": "dns", "raw": {"a": 1}}
    _spec_file(tmp_path).write_text(json.dumps(spec))
    (tmp_path / "cost.json").write_text(json.dumps({"wall_s": 10.0, "cpu_s": 9.0,
                                                    "returncode": -15}))
    (tmp_path / "run.json").write_text(json.dumps({"status": "running", "wall_s": 40.0,
                                                   "cpu_s": 30.0}))
    c = _cost_so_far(tmp_path, spec)
    assert (c["wall_s"], c["cpu_s"], c["partial"]) == (40.0, 30.0, True)
    (tmp_path / "run.json").write_text(json.dumps({"status": "completed", "wall_s": 40.0,
                                                   "cpu_s": 30.0}))
    assert _cost_so_far(tmp_path, spec)["cpu_s"] == 9.0
    (tmp_path / "cost.json").unlink()
    (tmp_path / "run.json").write_text(json.dumps({"status": "running", "wall_s": 4.0,
                                                   "cpu_s": 3.0}))
    assert _cost_so_far(tmp_path, spec)["cpu_s"] == 3.0
    assert _cost_so_far(tmp_path, {"kind": "dns", "raw": {"a": 2}}) is None


def test_a_run_of_a_packaged_scene_is_the_same_run_from_another_checkout(tmp_path):
    """A study folder made from one checkout (or installation, or container) is reused from
    another: a packaged scene's path counts by its name in the package; any other path, and
    the scene itself (``raw``), count whole."""
    import json

    from fe2_dolfinx.scenes.study import _completed, _cost_so_far, _same_spec
    here = {"kind": "fe2", "raw": {"mesh": {"divisions": [2, 3]}},
            "path": "/opt/app/lib/python3.11/site-packages/fe2_dolfinx/scenes/case2_dns.toml"}
    there = {**here, "path": "/home/user/fe2-dolfinx/fe2_dolfinx/scenes/case2_dns.toml"}
    assert _same_spec(here, there)
    assert not _same_spec(here, {**there, "path": there["path"].replace("case2_dns", "case2")})
    assert not _same_spec(here, {**there, "raw": {"mesh": {"divisions": [4, 6]}}})
    assert not _same_spec({**here, "path": "/a/my_scene.toml"},
                          {**here, "path": "/b/my_scene.toml"})
    (tmp_path / "spec.json").write_text(json.dumps(there))
    (tmp_path / "run.json").write_text(json.dumps({"status": "completed"}))
    (tmp_path / "cost.json").write_text(json.dumps({"wall_s": 1.0, "cpu_s": 1.0}))
    assert _completed(tmp_path, here)
    assert _cost_so_far(tmp_path, here)["cpu_s"] == 1.0
    assert not _completed(tmp_path, {**here, "raw": {}})

"""The whole-network reference (micro side, no dolfinx): the sample generator is the unit-square
law grown in a rectangle (exactly, also with its reach-limited crossing search), the gripped
network's reactions are the RVE's averaged stress where the two are the same problem, and the
scene driver writes its outputs."""
from __future__ import annotations

import copy
import csv
import json
import math

import numpy as np
import pytest

from fe2_dolfinx.errors import InputError, NetworkFormatError, SceneError
from fe2_dolfinx.micro import generate as G
from fe2_dolfinx.micro.clean import clean_network
from fe2_dolfinx.micro.dns import (DNSLoadPath, SampleGrip, WholeNetwork, build_sample,
                                   probe_box, solve_load_path)
from fe2_dolfinx.micro.equilibrium import NewtonOptions
from fe2_dolfinx.micro.generate import derived_seed, generate_network, generate_sample
from fe2_dolfinx.micro.laws import AngularSpring, ExponentialLaw
from fe2_dolfinx.micro.network import Network, SampleNetwork
from fe2_dolfinx.micro.protocol import Kinematics, Want
from fe2_dolfinx.micro.rve import NetworkRVE
from fe2_dolfinx.micro.stats import birefringence, orientation_tensor

GRIPS = [SampleGrip("left", "left", (0.0, 0.0)), SampleGrip("right", "right", (0.3, 0.0))]


def test_unit_sample_is_the_rve_generator():
    for n, seed in ((60, 1), (200, 7)):
        a = generate_network(n, 0.3, 88.0, seed)
        b = generate_sample((1.0, 1.0), n, 0.3, 88.0, seed)
        np.testing.assert_array_equal(a.segments, b.segments)
        np.testing.assert_array_equal(a.boundary, b.boundary)
        np.testing.assert_array_equal(a.nodes, b.nodes)
        assert a.meta["topology_sha1"] == b.meta["topology_sha1"]


@pytest.mark.parametrize("size,density,seed", [((3.0, 5.0), 30.0, 1), ((6.0, 2.0), 60.0, 4)])
def test_reach_limited_growth_is_unlimited_growth(size, density, seed):
    """The sample's crossing search is local (lines with sites closer than twice the growth
    limit); no tip reaches the limit, so the network is the one of unlimited growth, here
    grown with every line pair tested."""
    s = generate_sample(size, density, 0.3, 88.0, seed)
    assert math.isfinite(s.meta["reach"]) and s.meta["n_free_ends"] == 0
    n = s.meta["n_fibrils"]
    rng = np.random.default_rng(seed)
    p = rng.random((n, 2)) * np.array(size)
    th = G.sample_axial_vonmises(rng.random(n), 88.0, 0.3)
    d = np.column_stack([np.cos(th), np.sin(th)])
    nodes, segs, edge, fib, _ = G._grow(p, d, size, math.inf)
    np.testing.assert_array_equal(segs, s.segments)
    np.testing.assert_array_equal(edge, s.boundary)
    np.testing.assert_array_equal(nodes, s.nodes)
    assert s.nodes[:, 0].max() <= size[0] and s.nodes[:, 1].max() <= size[1]


def test_sample_network_record_checks_its_box():
    with pytest.raises(NetworkFormatError, match=r"\[0, 2.0\] x \[0, 1.0\]"):
        SampleNetwork(np.array([[0.0, 0.5], [2.5, 0.5]]), [[0, 1]], [0], size=(2.0, 1.0))
    with pytest.raises(NetworkFormatError, match="not on the RVE edge"):
        SampleNetwork(np.array([[0.0, 0.5], [1.5, 0.5]]), [[0, 1]], [0, 1], size=(2.0, 1.0))
    s = SampleNetwork(np.array([[0.0, 0.5], [2.0, 0.5]]), [[0, 1]], [0, 1], size=(2.0, 1.0))
    c, _ = clean_network(s)
    assert isinstance(c, SampleNetwork) and c.size == (2.0, 1.0)
    with pytest.raises(InputError, match="density"):
        generate_sample((1.0, 1.0), 0.0)


def test_derived_seeds_are_deterministic_and_distinct():
    a = [derived_seed(1, "draw", k) for k in range(5)]
    assert a == [derived_seed(1, "draw", k) for k in range(5)]
    assert len(set(a + [derived_seed(1, "run", k) for k in range(5)])) == 10
    assert all(0 <= s < 2 ** 31 for s in a)
    with pytest.raises(InputError, match="stream"):
        derived_seed(1, "nope", 0)


def _model(net, which, grips, K=0.5):
    return WholeNetwork(net, which, grips, ExponentialLaw(40.0, 6.0), AngularSpring(K=K),
                        rotation="energy")


def test_parallel_fibrils_carry_the_law_force():
    """k straight fibrils across the sample: each is stretched to λ = 1 + U/a, the grip force
    is k f(λ) and the grips balance."""
    k, a, U = 5, 2.0, 0.2
    y = np.linspace(0.1, 0.9, k)
    nodes = np.concatenate([np.c_[np.zeros(k), y], np.c_[np.full(k, a), y]])
    segs = np.c_[np.arange(k), np.arange(k, 2 * k)]
    net = SampleNetwork(nodes, segs, np.arange(2 * k), size=(a, 1.0))
    grips = [SampleGrip("left", "left", (0.0, 0.0)), SampleGrip("right", "right", (U, 0.0))]
    which = np.r_[np.zeros(k, int), np.ones(k, int)]
    m = _model(net, which, grips)
    steps = solve_load_path(m, DNSLoadPath(initial_step=0.5, max_step=0.5, stops=(0.5,)))
    assert [s.load for s in steps] == [0.5, 1.0]
    lam = 1 + U / a
    f, _ = ExponentialLaw(40.0, 6.0).force(np.array([lam]))
    R = steps[-1].reactions
    assert R["right"][0] == pytest.approx(k * f[0], rel=1e-12)
    assert R["left"][0] == pytest.approx(-k * f[0], rel=1e-12)
    assert abs(R["right"][1]) < 1e-12 * k * f[0]


def test_whole_network_equals_the_rve_where_they_are_one_problem():
    """A unit-square network held on its left and right edges only (its top and bottom tips
    freed): gripped as a sample (left clamped, right moved by (ε, 0)) it is the RVE of the same
    network driven by F = diag(1 + ε, 1) up to a rigid translation, so the right grip's force
    is the RVE's P_xx (l = 1: the reaction of one element of side l)."""
    net = generate_network(80, 0.3, 0.0, 3)
    X = net.nodes[net.boundary]
    lr = (X[:, 0] <= 1e-12) | (X[:, 0] >= 1 - 1e-12)
    net, _ = clean_network(Network(net.nodes, net.segments, net.boundary[lr], net.fibril))
    eps = 0.02
    grips = [SampleGrip("left", "left", (0.0, 0.0)), SampleGrip("right", "right", (eps, 0.0))]
    sample = SampleNetwork(net.nodes, net.segments, net.boundary, net.fibril, size=(1.0, 1.0))
    which = (sample.nodes[sample.boundary][:, 0] > 0.5).astype(int)
    m = _model(sample, which, grips)
    steps = solve_load_path(m, DNSLoadPath(initial_step=0.25, max_step=0.25))
    assert steps and steps[-1].load == 1.0 and m.failed is None
    rve = NetworkRVE(net, law=ExponentialLaw(40.0, 6.0), angular=AngularSpring(K=0.5),
                     rotation="energy", averaging_length=1.0)
    F = np.array([[[1.0 + eps, 0.0], [0.0, 1.0]]])
    r = rve.evaluate(Kinematics(F), rve.initial_state(1), Want(tangent=False))
    assert bool(r.converged[0])
    Pxx = float(r.P[0, 0, 0])
    assert steps[-1].reactions["right"][0] == pytest.approx(Pxx, rel=1e-6)
    assert steps[-1].reactions["left"][0] == pytest.approx(-Pxx, rel=1e-6)


def test_probe_box_is_the_orientation_of_the_box_segments():
    net, which, _ = build_sample((3.0, 2.0), 40.0, 0.3, 88.0, 2, GRIPS)
    m = _model(net, which, GRIPS)
    lo, hi = np.array([1.0, 0.5]), np.array([2.0, 1.5])
    pr = probe_box(m, m.X, lo, hi)
    mid = 0.5 * (m.X[net.segments[:, 0]] + m.X[net.segments[:, 1]])
    sel = np.all((mid >= lo) & (mid <= hi), axis=1)
    Om, tot = orientation_tensor(m.X, net.segments[sel])
    b = birefringence(Om, tot, 1.0)                          # undeformed: area = box area 1
    assert pr["segments"] == int(sel.sum()) and pr["area"] == pytest.approx(1.0, rel=1e-12)
    assert pr["gamma"] == pytest.approx(float(b["gamma"]), rel=1e-12)
    assert pr["phi"] == pytest.approx(float(b["phi"]), rel=1e-12)


def test_build_sample_grips_only_the_gripped_edges():
    net, which, _ = build_sample((3.0, 2.0), 40.0, 0.3, 88.0, 2, GRIPS)
    Xb = net.nodes[net.boundary]
    assert np.all((np.abs(Xb[:, 0]) < 1e-12) | (np.abs(Xb[:, 0] - 3.0) < 1e-12))
    assert set(which.tolist()) == {0, 1}
    assert np.all(which == (Xb[:, 0] > 1.5))
    # free-edge ends are dangling and pruned: no node of degree 1 off the grips
    deg = net.degree
    assert np.all(deg[net.interior] >= 2)
    with pytest.raises(InputError, match="free component"):
        SampleGrip("right", "right", (0.1, None))


# --------------------------------------------------------------------- the scene driver
SCENE = {
    "scene": {"name": "tiny_dns"},
    "mesh": {"size": [0.3, 0.5], "divisions": [1, 2]},
    "regions": [{"name": "tissue", "model": "network", "select": "all",
                 "params": {"generate": {"fibrils": 20, "kappa": 0.3, "mean_angle": 88.0,
                                         "seed": 1},
                            "alpha": 40.0, "beta": 6.0, "K": 0.005, "rotation": "energy",
                            "averaging_length": 0.1}}],
    "bcs": [{"boundary": "left", "type": "clamped"},
            {"boundary": "right", "type": "displacement", "displacement": [0.03, 0.0]}],
    "load": {"initial_step": 0.5, "max_step": 0.5, "stops": [0.5]},
    "physics": {"use_Q": True, "higher_order": True},
}


def test_run_dns_writes_forces_probe_and_record(tmp_path):
    from fe2_dolfinx.scenes import parse_scene
    from fe2_dolfinx.scenes.dns import central_cell_box, run_dns
    sc = parse_scene(copy.deepcopy(SCENE), create_models=False)
    np.testing.assert_allclose(central_cell_box(sc), [[0.0, 0.0], [0.3, 0.25]])
    res = run_dns(sc, tmp_path / "d", probes={"whole": [[0, 0], [0.3, 0.5]]})
    assert res.failed is None and res.steps[-1].load == 1.0
    rec = json.loads((tmp_path / "d" / "run.json").read_text())
    assert rec["status"] == "completed" and len(rec["steps"]) == len(res.steps)
    info = rec["sample"]
    assert info["size_averaging_lengths"] == [3.0, 5.0]
    # the density matched (default): the closest of the tries (a small sample's scatter)
    tries = [t["length_density_ratio"] for t in info["density_tries"]]
    assert abs(info["length_density_ratio"] - 1) == min(abs(t - 1) for t in tries) < 0.05
    assert len(tries) > 1 or abs(tries[0] - 1) <= 0.005
    rows = list(csv.DictReader(open(tmp_path / "d" / "forces.csv")))
    assert [float(r["load"]) for r in rows] == [s.load for s in res.steps]
    assert float(rows[-1]["right_ux"]) == pytest.approx(0.03)      # scene units (mm)
    assert float(rows[-1]["right_Rx"]) == pytest.approx(res.steps[-1].reactions["right"][0])
    assert float(rows[-1]["right_Rx"]) > 0 and \
        float(rows[-1]["left_Rx"]) == pytest.approx(-float(rows[-1]["right_Rx"]), rel=1e-6)
    pr = list(csv.DictReader(open(tmp_path / "d" / "probe.csv")))
    assert len(pr) == len(rows) and float(pr[0]["probe_y"]) == pytest.approx(0.125)
    allp = list(csv.DictReader(open(tmp_path / "d" / "probes.csv")))
    assert {r["probe"] for r in allp} == {"central", "whole"}
    assert sorted(p.name for p in (tmp_path / "d").glob("state_[0-9]*.npz")) == \
        [f"state_{s.step:04d}.npz" for s in res.steps]               # both are stops
    with np.load(tmp_path / "d" / "state_last.npz") as z:
        assert int(z["step"]) == res.steps[-1].step and float(z["load"]) == 1.0


def test_profile_of_a_whole_network_step_reads_every_iteration(tmp_path):
    """benchmarks/profile_dns_step.py takes one step from a run's saved equilibrium with the
    run's load-path code and reads the energy descent's per-iteration debug record (residual,
    shift, step scale): one row per Newton iteration, the scales in (0, 1]."""
    import importlib.util
    from pathlib import Path

    from fe2_dolfinx.scenes import parse_scene
    from fe2_dolfinx.scenes.dns import run_dns
    run_dns(parse_scene(copy.deepcopy(SCENE), create_models=False), tmp_path / "d")
    script = Path(__file__).resolve().parents[2] / "benchmarks" / "profile_dns_step.py"
    spec = importlib.util.spec_from_file_location("profile_dns_step", script)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    res = mod.profile(tmp_path / "d", 0.25, 200, {})
    assert res["converged"] and res["load"] == 1.0 and res["iterations"] > 0
    rows = np.array(res["per_iteration"]["rows"])
    assert rows.shape == (res["iterations"], 5)
    assert np.array_equal(rows[:, 1], np.arange(res["iterations"]))
    assert np.all((rows[:, 4] > 0) & (rows[:, 4] <= 1)) and np.all(np.isfinite(rows[:, 2]))
    assert sum(res["step_scale_histogram"]["counts"]) == res["iterations"]
    assert res["factorizations"] >= res["iterations"]
    with pytest.raises(InputError, match="state_last.npz"):
        (tmp_path / "d" / "state_last.npz").unlink()
        mod.profile(tmp_path / "d", 0.25, 200, {})


def test_dns_scene_errors():
    from fe2_dolfinx.scenes import parse_scene
    from fe2_dolfinx.scenes.dns import dns_from_scene
    raw = copy.deepcopy(SCENE)
    raw["regions"].append(dict(copy.deepcopy(raw["regions"][0]), name="other", select="rest"))
    raw["regions"][0]["select"] = None
    raw["regions"][0].pop("select")
    raw["regions"][0]["box"] = [[0, 0], [0.1, 0.1]]
    with pytest.raises(SceneError, match="supports one region"):
        dns_from_scene(parse_scene(raw, create_models=False))
    raw = copy.deepcopy(SCENE)
    raw["bcs"][1]["displacement"] = [0.03, "free"]
    with pytest.raises(SceneError, match="free component"):
        dns_from_scene(parse_scene(raw, create_models=False))
    raw = copy.deepcopy(SCENE)
    raw["regions"][0]["model"] = "neo-hookean"
    raw["regions"][0]["params"] = {}
    with pytest.raises(SceneError, match="fibrillogenesis law"):
        dns_from_scene(parse_scene(raw, create_models=False))
    raw = copy.deepcopy(SCENE)          # eq. 22's per-micromesh length: not for the sample
    raw["regions"][0]["params"].pop("averaging_length", None)
    raw["regions"][0]["params"]["fibril_density"] = 500.0
    with pytest.raises(SceneError, match=r"fibril_density = 500.0: the whole network"):
        dns_from_scene(parse_scene(raw, create_models=False))


def test_default_newton_options_keep_validity_checks():
    from fe2_dolfinx.micro.dns import DNS_NEWTON
    o = NewtonOptions(**DNS_NEWTON)
    assert o.max_gap_closure > 0 and o.max_dstretch == math.inf and o.max_rotation == math.inf


def _killed_after(scene, outdir, steps):
    """Run the whole network in a forked process that dies (os._exit: no clean-up, as a
    killed job) right after its step ``steps`` was written."""
    import multiprocessing as mp
    import os

    def child():
        import fe2_dolfinx.scenes.dns as D
        orig = D._Writer.__call__

        def call(self, model, rec, x, eq):
            orig(self, model, rec, x, eq)
            if rec.step == steps:
                os._exit(0)
        D._Writer.__call__ = call
        D.run_dns(scene, outdir)
    p = mp.get_context("fork").Process(target=child)
    p.start()
    p.join()
    assert p.exitcode == 0


def test_a_killed_run_resumes_where_it_stopped(tmp_path):
    """A whole-network run killed after its second of four steps goes on from its last saved
    equilibrium (``resume=True``) and ends with the forces, probes and step records of the run
    that was not stopped; the record notes the resumption and counts the kept part's cost."""
    from fe2_dolfinx.errors import InputError
    from fe2_dolfinx.scenes import parse_scene
    from fe2_dolfinx.scenes.dns import run_dns
    raw = copy.deepcopy(SCENE)
    raw["load"] = {"initial_step": 0.25, "max_step": 0.25, "stops": []}
    sc = parse_scene(copy.deepcopy(raw), create_models=False)
    whole = run_dns(sc, tmp_path / "a")
    assert [s.step for s in whole.steps] == [1, 2, 3, 4]
    _killed_after(sc, tmp_path / "b", 2)
    rec = json.loads((tmp_path / "b" / "run.json").read_text())
    assert rec["status"] == "running" and len(rec["steps"]) == 2
    res = run_dns(parse_scene(copy.deepcopy(raw), create_models=False), tmp_path / "b",
                  resume=True)
    assert res.failed is None and [s.step for s in res.steps] == [3, 4]
    for name in ("forces.csv", "probe.csv", "probes.csv"):
        a = list(csv.DictReader(open(tmp_path / "a" / name)))
        b = list(csv.DictReader(open(tmp_path / "b" / name)))
        assert len(a) == len(b) == 4, name
        for ra, rb in zip(a, b):
            for k in ra:
                if k in ("wall", "cpu", "predictor", "probe"):
                    continue
                np.testing.assert_allclose(float(rb[k]), float(ra[k]), rtol=1e-9, atol=1e-12,
                                           err_msg=f"{name} {k}")
    rec = json.loads((tmp_path / "b" / "run.json").read_text())
    assert rec["status"] == "completed" and [s["step"] for s in rec["steps"]] == [1, 2, 3, 4]
    assert rec["resumed"][0]["from_step"] == 2 and rec["cpu_s"] >= sum(
        s["cpu"] for s in rec["steps"])
    with pytest.raises(InputError, match="completed"):
        run_dns(sc, tmp_path / "b", resume=True)
    other = copy.deepcopy(raw)
    other["regions"][0]["params"]["generate"]["seed"] = 99
    _killed_after(sc, tmp_path / "c", 1)
    with pytest.raises(InputError, match="another sample"):
        run_dns(parse_scene(other, create_models=False), tmp_path / "c", resume=True)


def test_study_goes_on_with_a_stopped_whole_network(tmp_path):
    """The study's runner resumes a stopped whole-network run of the same spec (a study called
    again after its session ended) instead of starting it again; its cost counts both parts."""
    from fe2_dolfinx.scenes import parse_scene
    from fe2_dolfinx.scenes.study import _spec_file, run_one
    raw = copy.deepcopy(SCENE)
    raw["load"] = {"initial_step": 0.25, "max_step": 0.25, "stops": []}
    spec = {"kind": "dns", "raw": raw, "path": str(tmp_path / "scene.toml"), "seed": None,
            "probes": {}, "density": "length"}
    folder = tmp_path / "runs" / "dns" / "s0"
    sc = parse_scene(copy.deepcopy(raw), tmp_path / "scene.toml", create_models=False)
    _killed_after(sc, folder, 3)
    _spec_file(folder).write_text(json.dumps(spec))
    cost = run_one(spec, folder)
    assert cost["returncode"] == 0 and cost["resumed"] and not cost["reused"]
    rec = json.loads((folder / "run.json").read_text())
    assert rec["status"] == "completed" and rec["resumed"][0]["from_step"] == 3
    assert cost["cpu_s"] == rec["cpu_s"] >= sum(s["cpu"] for s in rec["steps"])   # the whole run
    assert len(list(csv.DictReader(open(folder / "forces.csv")))) == 4
    assert run_one(spec, folder)["reused"]                   # now completed: reused as it is


def test_kink_held_by_an_active_set_reaches_the_same_equilibria(caplog):
    """NewtonOptions.kink_active: the energy descent's step holds the pairs it would carry
    into their barrier at θ_b (an active set) instead of scaling the whole network's step to
    the first crossing. A small whole network (100 fibrils per area, 2 x 3 areas) to 50 % in
    ten steps: the active set acts (pairs are held), and every step ends at the same
    equilibrium as with the kink limit alone: grip forces equal to 1e-8 (both solves converge
    to the scaled residual 1e-9; seen: 5e-12)."""
    import logging

    from fe2_dolfinx.micro.dns import solve_load_path
    from fe2_dolfinx.micro.equilibrium import NewtonOptions
    from fe2_dolfinx.scenes import parse_scene
    from fe2_dolfinx.scenes.dns import dns_from_scene
    raw = copy.deepcopy(SCENE)
    raw["regions"][0]["params"]["generate"]["fibrils"] = 100
    raw["mesh"]["size"] = [0.2, 0.3]
    raw["bcs"][1]["displacement"] = [0.1, 0.0]
    raw["load"] = {"initial_step": 0.1, "max_step": 0.1, "stops": []}
    forces = {}
    for rounds in (0, 5):
        model, path, _ = dns_from_scene(parse_scene(copy.deepcopy(raw), create_models=False))
        model.newton = NewtonOptions(**{**model.newton.__dict__, "kink_active": rounds})
        caplog.clear()
        with caplog.at_level(logging.DEBUG, logger="fe2_dolfinx.micro.equilibrium"):
            steps = solve_load_path(model, path)
        held = [r.args[0] for r in caplog.records if "kink held" in str(r.msg)]
        assert (len(held) > 0 and max(held) > 0) if rounds else not held
        assert model.failed is None and steps[-1].load == pytest.approx(1.0)
        forces[rounds] = np.array([s.reactions["right"][0] for s in steps])
    np.testing.assert_allclose(forces[5], forces[0], rtol=1e-8)

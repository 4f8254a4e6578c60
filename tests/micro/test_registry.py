"""The model registry: plug-ins by entry point (lazily), import paths only when trusted, path
settings resolved from the scene's folder for every model, providers for run.json.

Plug-ins are fake distributions written into a temporary folder put on ``sys.path`` (a
``*.dist-info`` with ``METADATA`` and ``entry_points.txt``), which is what an installed package
looks like to :mod:`importlib.metadata`; nothing is installed.
"""
from __future__ import annotations

import sys
import textwrap

import pytest

from fe2_dolfinx.errors import InputError
from fe2_dolfinx.micro import registry
from fe2_dolfinx.micro.analytic import NeoHookean

MODULE = '''
from fe2_dolfinx.micro.analytic import NeoHookean

def make(mu=1.0, lam=1.0, table=None, files=None):
    m = NeoHookean(mu=mu, lam=lam)
    m.seen = {"table": table, "files": files}
    return m

make.path_params = ("table.file", "files")

def broken(**kw):
    raise RuntimeError("never called")
'''


def _dist(root, dist, version, entries, module=None, modname=None):
    info = root / f"{dist.replace('-', '_')}-{version}.dist-info"     # as a wheel names it
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: {version}\n")
    lines = "\n".join(f"{k} = {v}" for k, v in entries.items())
    (info / "entry_points.txt").write_text(f"[{registry.ENTRY_POINT_GROUP}]\n{lines}\n")
    if module is not None:
        (root / f"{modname}.py").write_text(textwrap.dedent(module))


@pytest.fixture
def plugins(tmp_path, monkeypatch):
    """A folder on sys.path for fake installed distributions; the scan is redone around it."""
    monkeypatch.syspath_prepend(str(tmp_path))
    registry.refresh_plugins()
    yield tmp_path
    for name in [m for m in sys.modules if m.startswith("fakeplug")]:
        del sys.modules[name]
    registry.refresh_plugins()


def test_entry_point_found_lazily_with_its_package(plugins):
    _dist(plugins, "fakeplug", "1.2.3", {"fake-point": "fakeplug_mod:make"}, MODULE, "fakeplug_mod")
    assert "fake-point" in registry.available_models()
    prov = registry.model_provider("fake-point")
    assert (prov.source, prov.package, prov.version, prov.target) == (
        "entry point", "fakeplug", "1.2.3", "fakeplug_mod:make")
    assert "fakeplug_mod" not in sys.modules            # listed, not imported
    m = registry.create_model("fake-point", mu=2.0)
    assert "fakeplug_mod" in sys.modules and isinstance(m, NeoHookean) and m.mu == 2.0


def test_path_params_resolved_for_a_plugin(plugins, tmp_path):
    _dist(plugins, "fakeplug", "1.2.3", {"fake-point": "fakeplug_mod:make"}, MODULE, "fakeplug_mod")
    params = {"table": {"file": "data/net.npz", "other": "x.npz"}, "files": ["a.npz", "/abs/b.npz"]}
    scene_dir = tmp_path / "scenes"
    m = registry.create_model("fake-point", base_dir=scene_dir, **params)
    assert m.seen["table"] == {"file": str(scene_dir / "data/net.npz"), "other": "x.npz"}
    assert m.seen["files"] == [str(scene_dir / "a.npz"), "/abs/b.npz"]
    assert params["table"]["file"] == "data/net.npz"      # the caller's table is not modified


def test_builtin_network_path_resolved_from_base_dir(tmp_path):
    from fe2_dolfinx.micro.generate import generate_network
    from fe2_dolfinx.micro.network import save_network
    save_network(generate_network(20, 0.0, 0.0, 1), tmp_path / "n.npz")
    m = registry.create_model("affine", network="n.npz", base_dir=tmp_path)
    assert m.network.n_segments > 0
    with pytest.raises(InputError, match="no such network file"):
        registry.create_model("affine", network="n.npz", base_dir=tmp_path / "elsewhere")


def test_plugin_cannot_take_a_builtin_name(plugins):
    _dist(plugins, "fakeplug", "0.1", {"network": "fakeplug_mod:make"}, MODULE, "fakeplug_mod")
    assert registry.model_provider("network").source == "built-in"
    assert [p.package for p in registry.shadowed_plugins()] == ["fakeplug"]


def test_two_packages_one_name_is_an_error_naming_both(plugins):
    _dist(plugins, "fakeplug", "0.1", {"twin": "fakeplug_a:make"})
    _dist(plugins, "fakeplug-other", "0.2", {"twin": "fakeplug_b:make"})
    with pytest.raises(InputError, match=r"twin.*several installed packages.*fakeplug 0\.1.*"
                                         r"fakeplug-other 0\.2"):
        registry.create_model("twin")


def test_broken_plugin_says_which_package(plugins):
    _dist(plugins, "fakeplug", "0.3", {"gone": "fakeplug_missing:make"})
    with pytest.raises(InputError, match=r"'gone' \(entry point fakeplug_missing:make of package "
                                         r"fakeplug 0\.3\): failed to load: ModuleNotFoundError"):
        registry.create_model("gone")


def test_import_path_needs_trust():
    name = "fe2_dolfinx.micro.analytic:NeoHookean"
    with pytest.raises(InputError, match="allowed only for a trusted scene"):
        registry.create_model(name, mu=1.0, lam=1.0)
    m = registry.create_model(name, allow_import_paths=True, mu=1.0, lam=1.0)
    assert isinstance(m, NeoHookean)
    prov = registry.model_provider(name)
    assert (prov.source, prov.package) == ("import path", "fe2-dolfinx")
    with pytest.raises(InputError, match="has no attribute 'Nope'"):
        registry.create_model("fe2_dolfinx.micro.analytic:Nope", allow_import_paths=True)
    with pytest.raises(InputError, match="cannot import module 'no_such_mod_xyz'"):
        registry.create_model("no_such_mod_xyz:f", allow_import_paths=True)


def test_dotted_name_gets_a_hint():
    with pytest.raises(InputError, match=r"unknown.*'fe2_dolfinx\.micro\.analytic:NeoHookean'"):
        registry.create_model("fe2_dolfinx.micro.analytic.NeoHookean")


def test_registered_model_and_names():
    def factory(**kw):
        return NeoHookean(**kw)
    factory.path_params = ()
    registry.register_model("test-registered", factory)
    try:
        assert registry.model_provider("test-registered").source == "registered"
        with pytest.raises(InputError, match="already registered"):
            registry.register_model("test-registered", factory)
        with pytest.raises(InputError, match="already registered"):
            registry.register_model("network", factory)
        with pytest.raises(InputError, match="without ':'"):
            registry.register_model("a:b", factory)
    finally:
        registry._REGISTRY.pop("test-registered", None)


def test_doctor_lists_plugins_with_package_and_version(plugins):
    from fe2_dolfinx.cli.doctor import Report, _format, _model_checks
    _dist(plugins, "fakeplug", "1.2.3", {"fake-point": "fakeplug_mod:make",
                                         "fake-broken": "fakeplug_missing:make",
                                         "affine": "fakeplug_mod:make"}, MODULE, "fakeplug_mod")
    rep = Report()
    rep.info["fe2_dolfinx"] = {"version": "0", "root": "/x"}
    _model_checks(rep)
    by = {c.name: c for c in rep.checks}
    assert by["micro models"].version == "affine neo-hookean network"
    assert by["model fake-point"].ok and by["model fake-point"].version == "fakeplug 1.2.3"
    assert not by["model fake-broken"].ok and "failed to load" in by["model fake-broken"].error
    assert "built-in model has this name" in by["model affine"].error
    assert not rep.problems                     # plug-in trouble is a warning, never a failure
    text = _format(rep)
    assert "model fake-point fakeplug 1.2.3" in " ".join(text.split())
    assert {m["name"]: m["loads"] for m in rep.info["micro_models"]}["fake-broken"] is False


def test_clean_merge_tolerance_from_the_spec():
    """``clean = {merge_tol = ...}`` contracts the short segments of a generated network (the
    scene-1 study's 1e-3 merges 31 node pairs of this one, the default 1e-9 none), and a bad
    table is refused with the offending key or value named."""
    from fe2_dolfinx.errors import InputError
    from fe2_dolfinx.micro.registry import build_network
    gen = dict(fibrils=555, kappa=0.5, mean_angle=0.0, seed=111)
    net0, rep0 = build_network(generate=gen)
    net1, rep1 = build_network(generate=gen, clean={"merge_tol": 1e-3})
    assert rep0.merged_nodes == 0 and rep1.merged_nodes == 31
    assert net1.n_nodes == net0.n_nodes - 31
    with pytest.raises(InputError, match=r"clean.merge_tol: expected a number in \[0, 0.1\], got 1.0"):
        build_network(generate=gen, clean={"merge_tol": 1.0})
    with pytest.raises(InputError, match=r"unknown key\(s\) \['tol'\]"):
        build_network(generate=gen, clean={"tol": 1e-3})


# ---------------------------------------------------------------- eq. 22: fibril density
_GEN = {"fibrils": 40, "kappa": 0.3, "mean_angle": 88.0, "seed": 3}


def test_fibril_density_sets_the_averaging_length_by_eq_22():
    """l = Σ L_R / ρ of the cleaned micromesh, for both network models; the same model as one
    given that averaging length directly (the same P)."""
    import numpy as np

    from fe2_dolfinx.micro.protocol import Kinematics
    rho = 250.0
    for name in ("network", "affine"):
        m = registry.create_model(name, generate=_GEN, fibril_density=rho, K=0.01)
        total = m.network.total_length
        assert m.averaging_length == pytest.approx(total / rho, rel=1e-15)
        ref = registry.create_model(name, generate=_GEN, averaging_length=total / rho, K=0.01)
        F = np.array([[[1.03, 0.01], [0.0, 0.99]]])
        a = m.evaluate(Kinematics(F), m.initial_state(1))
        b = ref.evaluate(Kinematics(F), ref.initial_state(1))
        np.testing.assert_array_equal(a.P, b.P)
    # a micromesh with more fibrils at the same density: a longer averaging length
    big = registry.create_model("network", generate={**_GEN, "fibrils": 120}, fibril_density=rho)
    small = registry.create_model("network", generate=_GEN, fibril_density=rho)
    assert big.averaging_length > 1.3 * small.averaging_length


def test_fibril_density_and_averaging_length_together_is_an_error_naming_both():
    with pytest.raises(InputError, match=r"averaging_length = 0.1 and fibril_density = 250"):
        registry.create_model("network", generate=_GEN, averaging_length=0.1,
                              fibril_density=250.0)
    with pytest.raises(InputError, match=r"fibril_density"):
        registry.create_model("network", generate=_GEN, fibril_density=-1.0)


def test_newton_options_flag_is_a_bool():
    """``newton.kink_out`` is a flag: true or false, anything else an error naming it."""
    m = registry.create_model("network", generate=_GEN, newton={"kink_out": True})
    assert m.newton.kink_out is True
    assert registry.create_model("network", generate=_GEN).newton.kink_out is False
    with pytest.raises(InputError, match=r"newton.kink_out: expected true or false, got 'no'"):
        registry.create_model("network", generate=_GEN, newton={"kink_out": "no"})

"""The example plug-in's models pass fe2-dolfinx's conformance check, and are found by entry point.

Run against the installed package: ``python -m pytest examples/plugin/tests`` (the ``src``
layout keeps the source folder itself off ``sys.path``).
"""
from __future__ import annotations

from importlib import metadata

import numpy as np
import pytest

from fe2_dolfinx.micro.conformance import check_micro_model
from fe2_dolfinx.micro.protocol import Kinematics, Want
from fe2_dolfinx.micro.registry import ENTRY_POINT_GROUP, create_model, model_provider
from fe2_plugin_example.models import SoftplusLaw, make_softplus_network, make_yeoh

RNG = np.random.default_rng(7)


def _kin(n, amp, H=False):
    F = np.eye(2) + amp * RNG.uniform(-1, 1, (n, 2, 2))
    return Kinematics(F, amp * RNG.uniform(-1, 1, (n, 2, 2, 2)) if H else None)


def test_yeoh_conformance():
    # closed form: the FD error is truncation only, O(h^2) ~ 1e-10 at h = 1e-5
    rep = check_micro_model(make_yeoh(c1=0.5, c2=0.3, k=2.0), _kin(5, 0.2), rtol=1e-7)
    assert rep.ok and rep.errors["dPdF"] < 1e-7


def test_yeoh_is_neo_hooke_for_c2_zero():
    from fe2_dolfinx.micro.analytic import neo_hookean_P
    F = _kin(4, 0.2).F
    P = make_yeoh(c1=0.75, c2=0.0, k=2.0).evaluate(Kinematics(F), None, Want(tangent=False)).P
    np.testing.assert_allclose(P, neo_hookean_P(F, 1.5, 2.0), rtol=1e-13, atol=1e-14)


def test_yeoh_rejects_bad_values():
    from fe2_dolfinx.errors import InputError
    with pytest.raises(InputError, match="c1: expected a positive number, got -1"):
        make_yeoh(c1=-1)


def test_softplus_law_derivative():
    law = SoftplusLaw(k=2.0, eps_t=0.05)
    lam = np.linspace(0.6, 1.6, 41)
    f, df = law.force(lam)
    h = 1e-6
    fd = (law.force(lam + h)[0] - law.force(lam - h)[0]) / (2 * h)
    np.testing.assert_allclose(df, fd, rtol=1e-7, atol=1e-9)
    assert law.force(np.array([1.0]))[0][0] == 0.0 and df[-1] == pytest.approx(2.0, rel=1e-4)


def test_softplus_network_conformance(tmp_path):
    m = make_softplus_network(generate={"fibrils": 30, "kappa": 0.3, "mean_angle": 30.0,
                                        "seed": 3}, k=1.0, K=0.01, averaging_length=0.1)
    # the default tolerances of the conformance check (h = 1e-5, rtol = 1e-5; its docstring)
    rep = check_micro_model(m, _kin(3, 0.02, H=True), with_Q=True)
    assert rep.ok, str(rep)


def test_entry_points_are_installed():
    names = {ep.name: ep.value for ep in metadata.entry_points(group=ENTRY_POINT_GROUP)}
    assert names.get("example-yeoh") == "fe2_plugin_example.models:make_yeoh"
    prov = model_provider("example-softplus-network")
    assert (prov.source, prov.package, prov.version) == ("entry point", "fe2-plugin-example",
                                                         metadata.version("fe2-plugin-example"))
    assert create_model("example-yeoh", c1=1.0).c1 == 1.0

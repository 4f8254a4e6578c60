"""A gmsh mesh from meshes/ with physical groups gives the same answer as the built-in rectangle."""
from __future__ import annotations

import copy

import numpy as np
import pytest

pytest.importorskip("dolfinx")
pytest.importorskip("gmsh")

from mpi4py import MPI  # noqa: E402

from fe2_dolfinx.scenes import parse_scene  # noqa: E402
from fe2_dolfinx.scenes.runner import build_scene  # noqa: E402

pytestmark = pytest.mark.mpi

RAW = {
    "mesh": {"type": "rectangle", "size": [3.0, 5.0], "divisions": [3, 5]},
    "regions": [{"name": "tissue", "model": "neo-hookean", "select": "all",
                 "params": {"mu": 1.0, "lam": 2.0}}],
    "bcs": [{"boundary": "left", "type": "clamped"},
            {"boundary": "right", "type": "displacement", "displacement": [0.9, 0.2]}],
    "load": {"initial_step": 0.5},
    "solver": {"snes_rtol": 1e-14, "snes_atol": 1e-12},
}


@pytest.mark.parametrize("fname", ["strip_3x5.geo", "strip_3x5.msh"])
def test_gmsh_mesh_matches_rectangle(fname):
    comm = MPI.COMM_WORLD
    gm = copy.deepcopy(RAW)
    gm["mesh"] = {"type": "gmsh", "file": fname}
    gm["regions"][0].pop("select")
    gm["regions"][0]["physical"] = "tissue"
    gm["solver"]["prefix"] = "gmsh_"
    R = {}
    for tag, raw in (("rect", copy.deepcopy(RAW)), ("gmsh", gm)):
        S = build_scene(parse_scene(raw), comm)
        R[tag] = S.solver.solve()[-1].reactions
    for g in ("left", "right"):
        # same mesh, other numbering: equal to the solver tolerance (|R| < 1e-12)
        np.testing.assert_allclose(R["gmsh"][g], R["rect"][g], rtol=1e-10, atol=1e-11)

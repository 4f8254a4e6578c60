"""A complete small micro model, written against fe2-dolfinx's protocol alone (docs/micro_models.md).

``AffineSprings``: every segment of a micromesh follows the macro F (an affine network) and
carries the force of a linear spring in the Green-Lagrange strain of its stretch,
``f = k (λ² − 1) / 2`` (force units), along its current direction. The averaged first Piola
stress of the unit RVE (reference area 1, averaging length l in macro length units) is

    P_iJ = (1 / l) Σ_s f_s x_si D_sJ / |x_s|,   x_s = F D_s,  D_s = X_s1 − X_s0,

and its tangent is closed-form. It has no Q and no H (``supports_Q = supports_H = False``).

What it shows of the contract:

* the **state** is an ``ArrayState``: here one history array, ``max_stretch`` (n,), the largest
  fibril stretch each point has been through (committed only when the macro step converged);
* the **extras** are declared (``extra_shapes``): ``max_stretch`` and ``cauchy``;
* the optional **geometry** (``MicroGeometry``): reference nodes, segments, and the node
  positions for given kinematics and state, which the micromesh snapshots draw;
* a **factory** for the registry (``make_springs(**params)``), whose bad values raise
  ``InputError`` naming the key.

Numpy only. Run ``python examples/micro_model/run_springs.py`` for the conformance check and a
small FE² strip with it.
"""
from __future__ import annotations

import numpy as np

from fe2_dolfinx.errors import InputError
from fe2_dolfinx.micro.network import Network
from fe2_dolfinx.micro.protocol import ArrayState, Kinematics, MicroResponse, Want, cauchy_stress
from fe2_dolfinx.micro.registry import build_network

__all__ = ["AffineSprings", "make_springs"]


class AffineSprings:
    """Affine network of linear Green-strain springs (see the module docstring).

    Args:
        network: the micromesh (unit square).
        k: spring stiffness (force units), > 0.
        averaging_length: l, the side of the averaging area in macro length units, > 0.
    """

    name = "springs"
    supports_Q = False
    supports_H = False
    #: the extras of evaluate(..., want.extras): key -> per-point shape
    extra_shapes = {"max_stretch": (), "cauchy": (2, 2)}

    def __init__(self, network: Network, k: float = 1.0, averaging_length: float = 1.0):
        self.network, self.k, self.averaging_length = network, float(k), float(averaging_length)
        X = network.nodes
        self.D = X[network.segments[:, 1]] - X[network.segments[:, 0]]      # (S, 2)

    # -------------------------------------------------------------- the protocol
    def initial_state(self, n_points: int) -> ArrayState:
        return ArrayState(int(n_points), {"max_stretch": np.ones(int(n_points))})

    def evaluate(self, kin: Kinematics, state: ArrayState, want: Want = Want()) -> MicroResponse:
        n = kin.n
        if state.n != n:
            raise ValueError(f"AffineSprings.evaluate: state of {state.n} points, kin of {n}")
        F = kin.F
        x = np.einsum("piJ,sJ->psi", F, self.D)                  # (n, S, 2) current segments
        L0 = np.linalg.norm(self.D, axis=1)                       # (S,)
        ell = np.linalg.norm(x, axis=2)                           # (n, S)
        lam = ell / L0
        f = 0.5 * self.k * (lam ** 2 - 1.0)                       # force per segment
        e = x / ell[..., None]                                    # unit directions
        s = f / (ell * self.averaging_length)                     # P = Σ s x ⊗ D
        P = np.einsum("ps,psi,sJ->piJ", s, x, self.D)
        ok = np.isfinite(P).all(axis=(1, 2)) & (np.linalg.det(F) > 0)
        hist = np.maximum(state["max_stretch"], np.where(ok, lam.max(axis=1, initial=1.0), 1.0))
        r = MicroResponse(P=np.where(ok[:, None, None], P, 0.0),
                          state=ArrayState(n, {"max_stretch": hist}), converged=ok,
                          iterations=np.zeros(n, int), residual=np.zeros(n))
        if want.tangent:
            # d(s x_i)/dF_kL = s δ_ik D_L + x_i (ds/dell) e_k D_L,  ds/dell = d(f/ell)/dell / l
            dfdl = self.k * lam / L0                              # df/dell
            ds = (dfdl / ell - f / ell ** 2) / self.averaging_length
            eye = np.eye(2)
            r.dPdF = (np.einsum("ps,ik,sJ,sL->piJkL", s, eye, self.D, self.D)
                      + np.einsum("ps,psi,psk,sJ,sL->piJkL", ds, x, e, self.D, self.D))
        if want.Q:
            r.Q = np.zeros((n, 2))
            if want.tangent:
                r.dQdF = np.zeros((n, 2, 2, 2))
        if want.extras:
            r.extras = {"max_stretch": hist.copy(), "cauchy": cauchy_stress(r.P, F)}
        return r

    # -------------------------------------------------------------- optional geometry
    @property
    def reference_nodes(self) -> np.ndarray:
        """(N, 2) reference node positions (unit RVE)."""
        return self.network.nodes

    @property
    def segments(self) -> np.ndarray:
        """(S, 2) segment node pairs."""
        return self.network.segments

    def node_positions(self, kin: Kinematics, state: ArrayState) -> np.ndarray:
        """(n, N, 2): every node follows F about the RVE centre (½, ½)."""
        return 0.5 + np.einsum("pij,bj->pbi", kin.F, self.network.nodes - 0.5)


def _positive(key, v):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v <= 0:
        raise InputError(f"{key}: expected a positive number, got {v!r}")
    return float(v)


def make_springs(network=None, generate=None, clean=True, k=1.0, averaging_length=1.0):
    """The registry's factory: ``params = {network | generate, clean, k, averaging_length}``.

    ``network``: a ``.npz`` micromesh file (a path setting, resolved from the scene's folder);
    ``generate``: the built-in generator's parameters (``{fibrils, kappa, mean_angle, seed}``).
    """
    net, _ = build_network(network, generate, clean)
    return AffineSprings(net, k=_positive("k", k),
                         averaging_length=_positive("averaging_length", averaging_length))


make_springs.path_params = ("network",)


# ------------------------------------------------------------------ running it
def main(argv=None, comm=None) -> dict:
    """Check the model against the contract, register it, and run the strip of
    ``springs_strip.toml`` beside this file with micromesh snapshots. Collective (every rank
    calls it; ``mpirun -n 2 python springs.py`` works).

    Returns:
        ``{"conformance": errors, "records": [step records as dicts], "out": folder}``.
    """
    import argparse
    from pathlib import Path

    from mpi4py import MPI

    from fe2_dolfinx.macro.snapshots import MicroSnapshots
    from fe2_dolfinx.micro.conformance import check_micro_model
    from fe2_dolfinx.micro.registry import register_model
    from fe2_dolfinx.scenes import load_scene
    from fe2_dolfinx.scenes.runner import run_scene

    p = argparse.ArgumentParser(description="the AffineSprings micro model in a small FE² strip")
    p.add_argument("--out", default="out_springs", help="run folder (a new one)")
    a = p.parse_args(argv)
    comm = comm or MPI.COMM_WORLD
    here = Path(__file__).resolve().parent
    # 1. the conformance check: state, extras, geometry, tangents, objectivity, batching
    model = make_springs(generate={"fibrils": 30, "seed": 1}, k=2.0, averaging_length=0.5)
    F = np.eye(2) + 0.1 * np.random.default_rng(0).standard_normal((4, 2, 2))
    report = check_micro_model(model, Kinematics(F))          # raises, naming what fails
    # 2. a name for scenes (a package would declare an entry point instead: docs/plugins.md)
    register_model("springs", make_springs, overwrite=True)
    # 3. the scene, as any other
    scene = load_scene(here / "springs_strip.toml")
    snaps = MicroSnapshots(a.out, every=1)
    run = run_scene(scene, comm, a.out, on_step=[snaps])
    snaps.final()
    snaps.close()
    return {"conformance": report.errors, "out": a.out,
            "records": [r.to_dict() for r in run.records]}


if __name__ == "__main__":
    import logging
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    result = main()
    last = result["records"][-1]
    print(f"conformance: {result['conformance']}")
    print(f"{len(result['records'])} steps, load {last['load']:.3f}, right grip reaction "
          f"{last['reactions']['right']}; outputs in {result['out']}/")

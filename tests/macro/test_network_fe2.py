"""FE² with the network RVE: Jacobian vs FD (Q and H on), quadratic Newton convergence, rank
independence, and the homogeneous patch test against the single-RVE uniaxial answer.

Small seeded networks (50 fibrils, isotropic, K = 0.5) keep each test to seconds.
"""
from __future__ import annotations

import logging

import numpy as np
import pytest

pytest.importorskip("dolfinx")
pytest.importorskip("fe2_dolfinx.micro.rve")

from mpi4py import MPI  # noqa: E402

from fe2_dolfinx.macro.build import build_fe2, rectangle  # noqa: E402
from fe2_dolfinx.macro.solver import LoadPath  # noqa: E402
from fe2_dolfinx.micro.network import Network, save_network  # noqa: E402
from fe2_dolfinx.micro.registry import build_network, create_model  # noqa: E402
from macro_helpers import strip_grips  # noqa: E402
from test_jacobian_fd import fd_check  # noqa: E402
from test_patch import patch_grips  # noqa: E402

pytestmark = pytest.mark.mpi
log = logging.getLogger(__name__)
GEN = {"fibrils": 50, "kappa": 0.0, "mean_angle": 0.0, "seed": 3}
#: network-run SNES tolerances: the micro equilibrium (rtol 1e-12 of the force scale) puts a
#: floor of ~1e-10 under |R| (forces ~1e2 on this mesh); atol 1e-8 sits above it
NET_SNES = {"snes_rtol": 1e-12, "snes_atol": 1e-8, "snes_max_it": 12}


def network_model(**kw):
    params = dict(generate=GEN, K=0.5, averaging_length=0.1, newton={"rtol": 1e-12})
    params.update(kw)
    return create_model("network", **params)


def strip(comm, model, use_Q=True, prefix="net_", ux=0.06, **kw):
    msh = rectangle(comm, (1.0, 1.0), (2, 2))
    return build_fe2(msh, [("net", model, None)], strip_grips(msh, ux), use_Q=use_Q,
                     use_H=use_Q, snes_options=dict(NET_SNES),
                     load_path=LoadPath(initial_step=0.34), prefix=prefix, **kw)


def test_network_jacobian_matches_fd():
    comm = MPI.COMM_WORLD
    msh = rectangle(comm, (1.0, 1.0), (2, 2))
    msh.geometry.x[:, 0] += 0.05 * msh.geometry.x[:, 1] * msh.geometry.x[:, 0]
    S = build_fe2(msh, [("net", network_model(), None)], strip_grips(msh, 0.04, 0.01),
                  use_Q=True, use_H=True, prefix="nfd_")
    # measured 4e-10 (h = 1e-6, micro rtol 1e-12); the bound leaves room for the micro noise
    # (rtol * force scale / h ~ 1e-6 relative at worst)
    err = fd_check(S, h=1e-6, amp=0.02)
    assert err < 1e-6


def _asymptotic_rates(hist, floor):
    """Pairs (r_k, r_k+1) / r_0 above the noise floor."""
    r = np.asarray(hist) / hist[0]
    keep = np.asarray(hist) > floor
    return [(r[k], r[k + 1]) for k in range(len(r) - 1) if keep[k + 1]]


def test_network_newton_converges_quadratically(capsys):
    comm = MPI.COMM_WORLD
    S = strip(comm, network_model())
    recs = S.solver.solve()
    hist_consistent = [r.residual_history for r in recs]
    S2 = strip(comm, network_model(), prefix="netnq_", q_tangent=False)
    recs2 = S2.solver.solve()
    with capsys.disabled():
        if comm.rank == 0:
            for tag, rr in (("consistent", recs), ("without Q tangent", recs2)):
                for r in rr:
                    print(f"\n[{tag}] step {r.step} lam {r.load:.3f}: |R| = "
                          + " ".join(f"{h:.2e}" for h in r.residual_history))
    for hist in hist_consistent:
        assert len(hist) <= 7
        # quadratic: r_k+1 / r0 <= C (r_k / r0)^2 once in the asymptotic range (r_k/r0 < 1e-2);
        # C = 50 covers the pre-asymptotic constant seen here (~1-10); entries at the micro
        # noise floor (1e3 x atol) are left out
        for a, b in _asymptotic_rates(hist, 1e3 * NET_SNES["snes_atol"]):
            if a < 1e-2:
                assert b <= 50 * a * a, (a, b, hist)
    # the same answer either way; without Q's tangent Newton is at best linear
    np.testing.assert_allclose(recs2[-1].reactions["right"], recs[-1].reactions["right"],
                               rtol=1e-8)
    assert sum(r.snes_iterations for r in recs2) >= sum(r.snes_iterations for r in recs)


def test_network_rank_independent():
    def run(comm, prefix):
        recs = strip(comm, network_model(), prefix=prefix).solver.solve()
        return np.array([np.r_[r.reactions["left"], r.reactions["right"]] for r in recs])
    Rw = run(MPI.COMM_WORLD, "nrw_")
    Rs = run(MPI.COMM_SELF, "nrs_")
    assert np.abs(Rw - Rs).max() <= 1e-8 * np.abs(Rs).max()


def mirrored_network(tmp_path, comm):
    """A network mirror-symmetric about y = 1/2: a generated one squeezed into the lower half
    and reflected, so that F = diag(.) gives P_xy = P_yx = 0 (needed for a homogeneous
    uniaxial state with free lateral edges)."""
    net, _ = build_network(generate=GEN)
    X = net.nodes.copy()
    X[:, 1] *= 0.5
    n = len(X)
    # reference coordinates of the generator are exact 0/1 on the edge: exact test is fine
    fold = np.isclose(X[:, 1], 0.5, rtol=0, atol=1e-12)
    idx = np.where(fold, np.arange(n), n + np.cumsum(~fold) - 1)
    Xm = X[~fold].copy()
    Xm[:, 1] = 1.0 - Xm[:, 1]
    nodes = np.vstack([X, Xm])
    segs = np.vstack([net.segments, idx[net.segments]])
    on_edge = (np.isclose(nodes, 0.0, atol=1e-12) | np.isclose(nodes, 1.0, atol=1e-12)).any(1)
    mnet = Network(nodes, segs, np.flatnonzero(on_edge), meta={"mirrored": GEN})
    path = tmp_path / f"mirrored-rank{comm.rank}.npz"
    save_network(mnet, path)
    return path


def test_network_patch_matches_single_rve(tmp_path):
    from fe2_dolfinx.micro.loadpath import LoadPathOptions, run_load_path
    comm = MPI.COMM_WORLD
    path = mirrored_network(tmp_path, comm)
    model = create_model("network", network=str(path), clean=False, K=0.5,
                         averaging_length=0.1, newton={"rtol": 1e-12})
    size, strain = (1.0, 1.0), 0.05
    single = run_load_path(model, "uniaxial", strain, steps=5,
                           options=LoadPathOptions(lateral_rtol=1e-10, lateral_atol=1e-12))
    last = single.steps[-1] if hasattr(single, "steps") else single.records[-1]
    assert last.converged
    msh = rectangle(comm, size, (2, 2))
    S = build_fe2(msh, [("net", model, None)], patch_grips(msh, strain * size[0]),
                  snes_options=dict(NET_SNES), load_path=LoadPath(initial_step=0.2),
                  prefix="npatch_")
    rec = S.solver.solve()[-1]
    F, _ = S.coupler.kinematics()
    Fex = np.asarray(last.F)
    err = comm.allreduce(np.abs(F - Fex).max() if len(F) else 0.0, op=MPI.MAX)
    # uniform field equal to the single-RVE state: both at micro rtol 1e-12 and lateral
    # |P_yy| <= 1e-10 max|P|; the lateral stretch is then exact to ~1e-10 / stiffness ratio
    assert err < 1e-7
    Pxx = np.asarray(last.P)[0, 0]
    assert rec.reactions["right"][0] == pytest.approx(Pxx * size[1], rel=1e-7)

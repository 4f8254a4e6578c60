"""The micro work plan (fe2_dolfinx.macro.workplan): rank-independent point ids, the
cost-balanced assignment, the exchange of point-major arrays, and a whole plan run with a
counting model (sharing needs equal kinematics and equal start states; solves move to balance
the recorded cost; every owner gets the answer it would have computed itself). Serial and under
mpirun -n 2."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from mpi4py import MPI

from fe2_dolfinx.macro.workplan import (BALANCE_SLACK, Job, WorkPlan, assign, concat_states,
                                        exchange, global_point_ids, put_rows, state_digests)
from fe2_dolfinx.micro.protocol import ArrayState, MicroResponse, Want

pytestmark = pytest.mark.mpi


def test_assign_is_deterministic_owner_first_and_balanced():
    rng = np.random.default_rng(0)
    for size in (1, 2, 3, 5):
        owner = rng.integers(0, size, 400)
        cost = 1 + rng.integers(0, 50, 400).astype(float)
        cost[:3] = 700.0                          # a few very expensive points (near a grip)
        w = assign(owner, cost, size, "cost")
        np.testing.assert_array_equal(w, assign(owner, cost, size, "cost"))
        load = np.bincount(w, weights=cost, minlength=size)
        assert load.max() <= load.mean() + cost.max()            # the greedy's guarantee
        assert load.max() / load.mean() <= 1.1
        np.testing.assert_array_equal(assign(owner, cost, size, "off"), owner)
        # owner first: loads that are already even move nothing
        even = np.repeat(np.arange(size), 10)
        np.testing.assert_array_equal(assign(even, np.ones(10 * size), size, "cost"), even)


def test_global_point_ids_do_not_depend_on_the_partition():
    comm = MPI.COMM_WORLD
    rng = np.random.default_rng(1)
    X = np.round(rng.random((60, 2)) * 100, 3)          # the same cloud on every rank
    part = np.array_split(np.arange(60), comm.size)[comm.rank]
    gid_world = global_point_ids(comm, X[part])
    gid_self = global_point_ids(MPI.COMM_SELF, X)
    np.testing.assert_array_equal(gid_world, gid_self[part])
    everything = np.concatenate(comm.allgather(gid_world))
    np.testing.assert_array_equal(np.sort(everything), np.arange(60))


def test_exchange_round_trip():
    comm = MPI.COMM_WORLD
    out = []
    for d in range(comm.size):
        n = 1 + comm.rank + 2 * d
        out.append({"a": np.full((n, 3), 10 * comm.rank + d, np.float64),
                    "b": (np.arange(n) % 2).astype(bool),
                    "c": np.full((n, 2, 2), comm.rank, np.float16)})
    got = exchange(comm, out)
    for src, msg in enumerate(got):
        n = 1 + src + 2 * comm.rank
        np.testing.assert_array_equal(msg["a"], np.full((n, 3), 10 * src + comm.rank))
        np.testing.assert_array_equal(msg["b"], np.arange(n) % 2 == 1)
        assert msg["c"].dtype == np.float16 and np.all(msg["c"] == src)


def test_states_of_different_layouts_concatenate_and_digest():
    a = ArrayState(2, {"x": np.ones((2, 3)), "Y": np.ones((2, 3, 4), np.float16)})
    b = ArrayState(1, {"x": np.zeros((1, 3)), "Y": np.ones((1, 3, 12), np.float16)})
    c = concat_states([a, b])
    assert c.n == 3 and c["Y"].shape == (3, 3, 12) and np.all(c["Y"][:2, :, 4:] == 0)
    d = put_rows(a, [1], b)
    assert d["Y"].shape == (2, 3, 12) and np.all(d["x"][1] == 0) and np.all(d["x"][0] == 1)
    h = state_digests(c)
    assert h.shape == (3, 2) and np.all(h[0] == h[1]) and np.any(h[0] != h[2])


class Counting:
    """A point model whose P is F plus the state's offset, with a cost (iterations) set by the
    state: the plan must route every point to the right answer."""

    name, supports_Q, supports_H = "counting", False, False

    def __init__(self):
        self.points = 0

    def initial_state(self, n):
        return ArrayState(n, {"off": np.zeros((n, 1)), "its": np.zeros(n, np.int64)})

    def evaluate(self, kin, state, want):
        self.points += kin.n
        P = kin.F + state["off"][:, :, None]
        r = MicroResponse(P=P, state=ArrayState(kin.n, {"off": state["off"] + 1.0,
                                                        "its": state["its"].copy()}),
                          converged=np.ones(kin.n, bool), iterations=state["its"].copy(),
                          residual=np.zeros(kin.n))
        if want.tangent:
            r.dPdF = np.broadcast_to(np.einsum("ik,JL->iJkL", np.eye(2), np.eye(2)),
                                     (kin.n, 2, 2, 2, 2)).copy()
        return r


def test_plan_shares_equal_points_and_balances_cost():
    comm = MPI.COMM_WORLD
    N = 24
    X = np.stack([np.arange(N) % 6, np.arange(N) // 6], axis=1).astype(float)
    part = np.array_split(np.arange(N), comm.size)[comm.rank]   # the costly half on the last
    region = SimpleNamespace(points=np.arange(len(part)))
    plan = WorkPlan(comm, X[part], [region], share=True, balance="cost")
    model = Counting()
    g = part
    F = np.tile(np.eye(2), (len(g), 1, 1))
    F[:, 0, 0] += 0.01 * g                         # all different ...
    F[g % 4 == 0, 0, 0] = 1.5                      # ... but every 4th point equal
    off = np.zeros((len(g), 1))
    off[g == 8] = 7.0                              # point 8: same F as 0, 4, ..., other state
    its = np.where(g >= N // 2, 40, 0)             # the second half costly
    state = ArrayState(len(g), {"off": off, "its": its})
    theta = np.zeros((len(g), 12))
    theta[:, :4] = (F - np.eye(2)).reshape(-1, 4)
    job = Job(idx=np.arange(len(g)), F=F, H=None, state=state, theta=theta,
              cost=1.0 + its, kappa=np.full((len(g), 2), np.inf),
              weight=np.ones((len(g), 2)))
    calls = []

    def call(k, kin, st):
        calls.append(kin.n)
        return model.evaluate(kin, st, Want(tangent=True))

    def digests(k, rows):
        return state_digests(state.take(np.asarray(rows)))

    res, = plan.run([job], call, Want(tangent=True), 0.0, digests)
    # every owner got its own answer: P = F + its state's offset, trial state from its group
    np.testing.assert_array_equal(res.fields["P"], (F + off[:, :, None]).reshape(-1, 4))
    np.testing.assert_array_equal(res.state["off"], off + 1.0)
    # groups: {0, 4} (8 has another offset, 12, 16, 20 another cost in their state) and
    # {12, 16, 20}
    shared = res.shared
    np.testing.assert_array_equal(shared, np.isin(g, [4, 16, 20]))
    solved = comm.allreduce(model.points)
    assert solved == N - 3
    assert len(calls) == 1                         # one call per region and evaluation
    assert np.all(res.iterations[shared] == 0)
    loads = np.array(plan.last["loads"])
    if comm.size > 1:
        assert comm.allreduce(plan.last["moved_here"]) == plan.last["moved"] > 0
        assert loads.max() <= (1 + BALANCE_SLACK) * loads.mean() + 41
    # balance off: nothing moves, same answers
    plan_off = WorkPlan(comm, X[part], [region], share=True, balance="off")
    model.points = 0
    res2, = plan_off.run([job], call, Want(tangent=True), 0.0, digests)
    assert plan_off.last["moved"] == 0
    np.testing.assert_array_equal(res2.fields["P"], res.fields["P"])
    assert comm.allreduce(model.points) == solved

"""An exception on one rank reaches every rank: no rank is left waiting in a collective.

A user's micro model that raises on one rank only (a bug that shows at some Gauss points) used
to hang ``mpirun``: the other ranks waited in the next collective for ever (measured before the
fix: rank 0 still waiting after 60 s). Under ``mpirun -n 2`` these tests fail by hanging (the
MPI stage's timeout stops them); serially they check the single-rank behaviour is unchanged.
"""
from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("dolfinx")

from mpi4py import MPI  # noqa: E402

from fe2_dolfinx.errors import RankError  # noqa: E402
from fe2_dolfinx.macro.collective import together  # noqa: E402
from fe2_dolfinx.macro.solver import LoadPath  # noqa: E402
from fe2_dolfinx.micro.analytic import NeoHookean  # noqa: E402
from fe2_dolfinx.micro.protocol import ArrayState  # noqa: E402
from macro_helpers import setup_strip  # noqa: E402

pytestmark = pytest.mark.mpi


def test_together_raises_on_every_rank():
    comm = MPI.COMM_WORLD
    last = comm.size - 1
    with together(comm, "nothing"):      # no exception: nothing raised anywhere
        pass
    expected = ValueError if comm.rank == last else RankError
    with pytest.raises(expected) as info:
        with together(comm, "the local work"):
            if comm.rank == last:
                raise ValueError("bad value 7")
    if comm.rank != last:
        assert f"rank {last}" in str(info.value) and "ValueError: bad value 7" in str(info.value)
    comm.barrier()                         # every rank got here: nobody waits


class RaisesOnce:
    """NeoHookean that raises ZeroDivisionError at its ``at``-th call on the world's last rank."""

    name, supports_Q, supports_H = "raises_once", True, False

    def __init__(self, at=3):
        self.inner, self.calls, self.at = NeoHookean(1.0, 2.0), 0, at

    def initial_state(self, n):
        return ArrayState(n, {})

    def evaluate(self, kin, state, want):
        self.calls += 1
        comm = MPI.COMM_WORLD
        if self.calls == self.at and comm.rank == comm.size - 1:
            raise ZeroDivisionError("plug-in bug")
        return self.inner.evaluate(kin, state, want)


def test_micro_model_raising_on_one_rank_stops_every_rank():
    comm = MPI.COMM_WORLD
    model = RaisesOnce()
    S = setup_strip(comm, model, ux=0.9, path=LoadPath(initial_step=0.25), prefix="rt_")
    expected = ZeroDivisionError if comm.rank == comm.size - 1 else RankError
    with pytest.raises(expected, match="plug-in bug"):
        S.solver.solve()
    # the error is not taken for a micro failure: no cut-back was tried
    assert S.solver.total_cutbacks == 0
    assert np.isfinite(S.u.x.array).all()
    comm.barrier()

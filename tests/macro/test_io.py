"""Run outputs: DG0 cell averages, forces.csv rows, run.json provenance (serial and np2)."""
from __future__ import annotations

import csv
import json

import numpy as np
import pytest

pytest.importorskip("dolfinx")

from mpi4py import MPI  # noqa: E402

from fe2_dolfinx.macro.build import build_fe2, rectangle  # noqa: E402
from fe2_dolfinx.macro.io import RunWriter  # noqa: E402
from fe2_dolfinx.macro.solver import LoadPath  # noqa: E402
from fe2_dolfinx.micro.analytic import NeoHookean  # noqa: E402
from macro_helpers import NO_STALL, TIGHT  # noqa: E402
from test_patch import patch_grips, single_point_uniaxial  # noqa: E402

pytestmark = pytest.mark.mpi


def test_outputs_of_a_homogeneous_run(tmp_out):
    comm = MPI.COMM_WORLD
    model = NeoHookean(1.0, 2.0, q0=(0.0, 0.0))
    msh = rectangle(comm, (3.0, 5.0), (3, 5))
    S = build_fe2(msh, [("all", model, None)], patch_grips(msh, 0.6), use_Q=True,
                  snes_options=dict(TIGHT), stall=NO_STALL, load_path=LoadPath(initial_step=0.5), prefix="io_")
    w = RunWriter(S, tmp_out, {"name": "io-test"}, xdmf=True, extras=True)
    S.solver.on_step.append(w.on_step)
    recs = S.solver.solve()
    w.finish()
    l2, P = single_point_uniaxial(model, 1.2)
    n_own = S.rule.n_own_cells
    P0 = w._dg0["P"].x.array.reshape(-1, 4)[:n_own]
    # homogeneous: every cell average equals the point stress (solver tolerance)
    assert np.abs(P0 - P.reshape(1, 4)).max(initial=0.0) < 1e-9
    sig = w._dg0["cauchy"].x.array.reshape(-1, 4)[:n_own]
    F = np.diag([1.2, l2])
    assert np.abs(sig - (P @ F.T / np.linalg.det(F)).reshape(1, 4)).max(initial=0.0) < 1e-9
    comm.barrier()
    rows = list(csv.DictReader(open(tmp_out / "forces.csv")))
    assert len(rows) == len(recs)
    assert float(rows[-1]["right_Rx"]) == pytest.approx(recs[-1].reactions["right"][0], rel=1e-12)
    assert float(rows[-1]["right_ux"]) == pytest.approx(0.6)
    rec = json.load(open(tmp_out / "run.json"))
    assert rec["status"] == "completed" and rec["scene"]["name"] == "io-test"
    assert rec["provenance"]["dolfinx"].startswith("0.5")
    st = rec["steps"][-1]
    assert set(st["timings"]) == {"micro", "assembly", "solve", "communication", "other"}
    assert len(st["timings"]["micro"]) == comm.size
    assert st["q_ratio"] == pytest.approx(0.0, abs=1e-12)       # Q = q0 = 0 here
    assert (tmp_out / "fields.xdmf").is_file() and (tmp_out / "fields.h5").is_file()


class _FlagsUnstable(NeoHookean):
    """Neo-Hooke that reports its points with F_xx > 1.15 unstable (a wiring test double)."""

    def evaluate(self, kin, state, want):
        r = super().evaluate(kin, state, want)
        r.stable = kin.F[:, 0, 0] <= 1.15
        return r


def test_unstable_points_are_counted_per_step(tmp_out):
    """The committed responses' ``stable`` flags reach the step record, the log and forces.csv
    (all ranks summed): none below F_xx = 1.15, every Gauss point above it."""
    comm = MPI.COMM_WORLD
    model = _FlagsUnstable(1.0, 2.0, q0=(0.0, 0.0))
    msh = rectangle(comm, (3.0, 5.0), (2, 2))
    S = build_fe2(msh, [("all", model, None)], patch_grips(msh, 0.6), use_Q=False,
                  snes_options=dict(TIGHT), stall=NO_STALL, load_path=LoadPath(initial_step=0.1, max_step=0.1),
                  prefix="io_unstable_")
    w = RunWriter(S, tmp_out, {"name": "io-unstable"}, xdmf=False, extras=False)
    S.solver.on_step.append(w.on_step)
    recs = S.solver.solve()
    w.finish()
    n_points = comm.allreduce(S.rule.n_own)
    stretch = [1 + 0.6 * r.load / 3.0 for r in recs]          # homogeneous F_xx at the step
    assert [r.micro_unstable for r in recs] == [n_points if s > 1.15 else 0 for s in stretch]
    comm.barrier()
    rows = list(csv.DictReader(open(tmp_out / "forces.csv")))
    assert [int(r["micro_unstable"]) for r in rows] == [r.micro_unstable for r in recs]


def test_provenance_is_read_once_per_process(monkeypatch):
    """A demo that runs several scenes records one commit for all of them, the one its code
    came from, even when the checkout moves on meanwhile (git is not asked again)."""
    import subprocess

    from fe2_dolfinx.macro import io as fio
    first = fio.provenance()
    calls = []
    monkeypatch.setattr(subprocess, "run", lambda *a, **k: calls.append(a))
    again = fio.provenance()
    assert again == first and calls == []
    again["git_commit"] = "changed"                  # a copy: the cached record stays
    assert fio.provenance() == first

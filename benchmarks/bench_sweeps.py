"""Benchmark: the micro sweeps of a real FE² load path, replayed whole and split in two, with the
few-points kernels as they are and as they were, side by side in one run.

Usage::

    python benchmarks/bench_sweeps.py [--fibrils 500] [--mesh 3 5] [--steps 10]
                                      [--extension 1.5] [--repeats 1] [--parts replay hard]
                                      [--kernels now unpaired nostop before]
                                      [--tag TAG] [--no-write]

What it measures. On two ranks every rank solves half of a sweep's points, so its batches are
half as large, and a batch iterates while any of its points is unconverged: the last
iterations of a sweep run on a few points, and each rank runs its own such tail. This benchmark
separates that cost from the two processes slowing each other:

1. **Capture.** Scene 2 (`bench_reuse.py`'s variant: ``--fibrils`` per averaging area,
   ``--mesh``, ``--steps`` equal steps to ``--extension`` mm, energy rotation) runs on one rank
   in this process; every call of the network RVE (its kinematics, start states and request)
   is kept, with its micro iterations.
2. **Replay**, one process, one core: each sweep (a call of more than one point) is solved
   **whole** (one batch, as on one rank) and in **halves** (its points split in two by index,
   one batch each, one after the other: the two ranks' work without their contention), with
   the kernels (``--kernels``, default all) **now**, **unpaired** (the one-point
   factorisation one row at a time, without ``ldl.Symbolic.pair``, and ``ldl.FEW_LANES`` 8, as
   before the row pairs), **nostop** (the shift search factorising every try to the end:
   ``equilibrium.SHIFT_SEARCH_STOPS`` off) and **before** (that, and ``ldl.BatchedLDL`` for
   fewer than 8 points as before the one-point kernels: the entry-major copy and the loops
   over few points of ``ldl._numeric``; the solves on the lanes' copied factors by
   ``ldl._solve``; the same bits, tested). The variants are alternated per sweep (the order
   reversed every other sweep); wall seconds (``time.perf_counter``) summed over the sweeps,
   the minimum over ``--repeats``.
3. The factorisation's seconds by the number of points factorised together (now, whole and
   halves): where the tail's cost sits.
4. **Hard points** (``--parts hard``): the three slowest points of the two sweeps with the most
   iterations, alone, now, without the row pairs, and without the shift search's stop (the
   same iterations and bits expected), and where the first non-positive pivot of each failing one-point try came.

Prints ``halves / whole: N.NN x`` (the cost of splitting a sweep, now), ``<variant> / now``
for each split, and the factorisation table; writes ``benchmarks/results/bench_sweeps-<date>[-TAG].json``
with the machine information.
"""
from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import collections  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

#: bins of the factorisation table: points factorised together, at most
LANE_BINS = (1, 2, 3, 7, 16, 32, 64, 128, 256)


# ---------------------------------------------------------------------- the kernels before
def _numeric_lanes_before(vals, rows, offset, nd, shift, up_ptr, up_idx, pos_up, pos_lo,
                          pos_diag, Lp, Li, sched_ptr, sched_col, sched_slot, run_len, pair,
                          symmetric, stop_tol, Lx, Ux, D, Dinv, singular, stopped, pivot_scale):
    """``ldl._numeric_lanes``'s arguments, the work as before: the entry-major copy, then the
    loops over few points of ``ldl._numeric`` to the end (no stop at a non-positive pivot)."""
    from fe2_dolfinx.micro import ldl
    T = np.ascontiguousarray(vals[rows, offset:offset + nd].T)
    if np.any(shift):
        T[pos_diag] += shift[None, :]
    pivot_scale[:] = np.abs(T[pos_diag])
    ldl._numeric(T, up_ptr, up_idx, pos_up, pos_lo, pos_diag, Lp, Li, sched_ptr, sched_col,
                 sched_slot, symmetric, Lx, Ux, D, Dinv, singular)


def _solve_lanes_before(q, Lp, Li, Lx, Ux, Dinv, lanes, rhs, out):
    """``ldl._solve_lanes``'s arguments, the work as before: the lanes' factors copied, then
    the loops over few points of ``ldl._solve``."""
    from fe2_dolfinx.micro import ldl
    ldl._solve(q, Lp, Li, np.ascontiguousarray(Lx[:, lanes]), np.ascontiguousarray(Ux[:, lanes]),
               np.ascontiguousarray(Dinv[:, lanes]), rhs, out)


def _numeric_lanes_unpaired(vals, rows, offset, nd, shift, up_ptr, up_idx, pos_up, pos_lo,
                            pos_diag, Lp, Li, sched_ptr, sched_col, sched_slot, run_len, pair,
                            *rest):
    """``ldl._numeric_lanes`` without the row pairs (``pair`` all False: one row at a time)."""
    _numeric_lanes_unpaired.kernel(vals, rows, offset, nd, shift, up_ptr, up_idx, pos_up, pos_lo,
                                   pos_diag, Lp, Li, sched_ptr, sched_col, sched_slot, run_len,
                                   np.zeros_like(pair), *rest)


#: the kernel variants: as they are; without the one-point kernel's row pairs and with
#: ``ldl.FEW_LANES`` = 8 (the kernels before both); the shift search factorising to the end
#: (``equilibrium.SHIFT_SEARCH_STOPS`` off); and that, with the few-points kernels before the
#: one-point kernels as well (and ``FEW_LANES`` = 8)
KERNELS = ("now", "unpaired", "nostop", "before")
#: ``ldl.FEW_LANES`` of the variants "unpaired" and "before"
FEW_LANES_BEFORE = 8


class Kernels:
    """Switch ``micro.ldl``'s few-points kernels and the shift search's stop between the
    variants of :data:`KERNELS` (a context)."""

    def __init__(self, which: str):
        if which not in KERNELS:
            raise ValueError(f"kernels: expected one of {KERNELS}, got {which!r}")
        self.which = which

    def __enter__(self):
        from fe2_dolfinx.micro import equilibrium, ldl
        self.saved = (ldl._numeric_lanes, ldl._solve_lanes, ldl.FEW_LANES,
                      equilibrium.SHIFT_SEARCH_STOPS)
        if self.which in ("nostop", "before"):
            equilibrium.SHIFT_SEARCH_STOPS = False
        if self.which in ("unpaired", "before"):
            ldl.FEW_LANES = FEW_LANES_BEFORE
        if self.which == "unpaired":
            _numeric_lanes_unpaired.kernel = ldl._numeric_lanes     # the compiled one
            ldl._numeric_lanes = _numeric_lanes_unpaired
        if self.which == "before":
            ldl._numeric_lanes, ldl._solve_lanes = _numeric_lanes_before, _solve_lanes_before
        return self

    def __exit__(self, *exc):
        from fe2_dolfinx.micro import equilibrium, ldl
        (ldl._numeric_lanes, ldl._solve_lanes, ldl.FEW_LANES,
         equilibrium.SHIFT_SEARCH_STOPS) = self.saved
        return False


# ---------------------------------------------------------------------- capture
def capture(args) -> tuple:
    """Run the scene on one rank; returns (model, calls, run wall seconds): calls a list of
    dicts (kin, state, want, iterations) in the order made."""
    from mpi4py import MPI

    from benchmarks.bench_reuse import overrides
    from fe2_dolfinx.micro import rve as rvemod
    from fe2_dolfinx.scenes import load_scene
    from fe2_dolfinx.scenes.runner import run_scene
    calls, models = [], []
    orig = rvemod.NetworkRVE.evaluate

    def spy(self, kin, state, want=rvemod.Want()):
        r = orig(self, kin, state, want)
        calls.append({"kin": kin, "state": state, "want": want,
                      "iterations": np.asarray(r.iterations).copy()})
        if not models or models[-1] is not self:
            models.append(self)
        return r
    ns = argparse.Namespace(fibrils=args.fibrils, mesh=args.mesh, rotation="energy", K=0.005,
                            extension=args.extension, steps=args.steps, predictor=None)
    scene = load_scene("case2", overrides(ns, "case2", {}))
    rvemod.NetworkRVE.evaluate = spy
    try:
        with tempfile.TemporaryDirectory() as td:
            t0 = time.perf_counter()
            run_scene(scene, MPI.COMM_SELF, Path(td) / "run")
            wall = time.perf_counter() - t0
    finally:
        rvemod.NetworkRVE.evaluate = orig
    if len(set(map(id, models))) != 1:
        raise RuntimeError(f"expected one network RVE model in the scene, found {len(models)}")
    return models[0], calls, wall


# ---------------------------------------------------------------------- replay
def _bin(n: int) -> int:
    return next(b for b in LANE_BINS + (10 ** 9,) if n <= b)


def replay(model, calls, repeats: int, kernels=KERNELS) -> dict:
    """The four variants' seconds per sweep (minimum over repeats) and the factorisation's
    seconds by points factorised together (now)."""
    from fe2_dolfinx.micro import ldl
    sweeps = [k for k, c in enumerate(calls) if c["kin"].n > 1]
    variants = [(k, s) for k in kernels for s in ("whole", "halves")]
    secs = {v: np.full(len(sweeps), np.inf) for v in variants}
    fac = collections.defaultdict(lambda: [0, 0.0])
    orig = ldl.BatchedLDL.__init__
    state = {"tag": None}

    def spy(self, *a, **kw):
        t = time.perf_counter()
        orig(self, *a, **kw)
        if state["tag"] is not None:
            e = fac[(state["tag"], _bin(self.npts))]
            e[0] += 1
            e[1] += time.perf_counter() - t
    ldl.BatchedLDL.__init__ = spy
    try:
        for rep in range(repeats):
            for j, k in enumerate(sweeps):
                c = calls[k]
                n = c["kin"].n
                parts = {"whole": [np.arange(n)],
                         "halves": [np.arange(n // 2), np.arange(n // 2, n)]}
                order = variants if (j + rep) % 2 == 0 else variants[::-1]
                for kern, split in order:
                    state["tag"] = split if (kern == "now" and rep == 0) else None
                    with Kernels(kern):
                        t = time.perf_counter()
                        for idx in parts[split]:
                            model.evaluate(c["kin"].take(idx), c["state"].take(idx), c["want"])
                        dt = time.perf_counter() - t
                    secs[kern, split][j] = min(secs[kern, split][j], dt)
                print(f"  sweep {j + 1:3d}/{len(sweeps)} ({n} points, iterations max "
                      f"{int(c['iterations'].max())}): "
                      + ", ".join(f"{a} {b} {secs[a, b][j]:.2f} s" for a, b in variants),
                      flush=True)
    finally:
        ldl.BatchedLDL.__init__ = orig
        state["tag"] = None
    return {"sweeps": sweeps, "seconds": secs, "factorisation": dict(fac)}


def row_work(sym) -> np.ndarray:
    """(n,) the share of the factorisation's row updates done once rows 0..k are factorised."""
    w = np.zeros(sym.n)
    cnt = sym.sched_slot - sym.Lp[sym.sched_col] + 1
    row = np.repeat(np.arange(sym.n), np.diff(sym.sched_ptr))
    np.add.at(w, row, cnt)
    return np.cumsum(w) / max(w.sum(), 1.0)


def hard_points(model, calls, repeats: int = 2) -> list:
    """The slowest points: the three slowest points of each of the two sweeps with the most
    iterations, solved alone now, without the one-point kernel's row pairs, and without the
    shift search's stop (alternated, the minimum of ``repeats``); iterations and P, dP/dF
    compared bit for bit; and, without
    the stop, the one-point factorisations that were not positive definite and where their
    first non-positive pivot came (share of the factorisation's row updates done by then)."""
    from fe2_dolfinx.micro import ldl
    from fe2_dolfinx.micro.equilibrium import PIVOT_TOL
    sweeps = sorted((k for k, c in enumerate(calls) if c["kin"].n > 1),
                    key=lambda k: -int(calls[k]["iterations"].max()))[:2]
    work = row_work(model.topo.ldl_symbolic)
    census = {"on": False, "tries": 0, "first": []}
    orig = ldl.BatchedLDL.__init__

    def spy(self, *a, **kw):
        orig(self, *a, **kw)
        if census["on"] and self.npts == 1:
            census["tries"] += 1
            bad = np.flatnonzero(self.D[:, 0] <= PIVOT_TOL * self.pivot_scale[:, 0])
            if len(bad):
                census["first"].append(float(work[bad[0]]))
    out = []
    ldl.BatchedLDL.__init__ = spy
    try:
        for k in sweeps:
            c = calls[k]
            idx = np.argsort(-c["iterations"], kind="stable")[:3]
            kin, st = c["kin"].take(idx), c["state"].take(idx)
            hk = ("now", "unpaired", "nostop")
            t, r = {v: np.inf for v in hk}, {}
            for rep in range(repeats):
                for kern in (hk if rep % 2 == 0 else hk[::-1]):
                    census["on"] = kern == "nostop" and rep == 0
                    with Kernels(kern):
                        t0 = time.perf_counter()
                        r[kern] = model.evaluate(kin, st, c["want"])
                        t[kern] = min(t[kern], time.perf_counter() - t0)
                    census["on"] = False
            a = r["now"]
            same = {f: all(np.array_equal(getattr(a, f), getattr(r[v], f)) for v in hk[1:])
                    for f in ("iterations", "P", "dPdF")}
            row = {"call": k, "iterations": [int(i) for i in a.iterations],
                   "same_iterations": bool(same["iterations"]), "same_P": bool(same["P"]),
                   "same_dPdF": bool(same["dPdF"]), "stop_s": t["now"],
                   "unpaired_s": t["unpaired"], "nostop_s": t["nostop"]}
            out.append(row)
            print(f"  hard points of sweep {k} (iterations {row['iterations']}): now "
                  f"{t['now']:.2f} s, without the row pairs {t['unpaired']:.2f} s, without the "
                  f"stop {t['nostop']:.2f} s; same iterations {row['same_iterations']}, same P "
                  f"{row['same_P']}, same dP/dF {row['same_dPdF']}", flush=True)
    finally:
        ldl.BatchedLDL.__init__ = orig
    f = np.array(census["first"])
    summary = {"one_point_tries": census["tries"], "not_positive_definite": len(f),
               "first_bad_pivot_work_median": float(np.median(f)) if len(f) else None,
               "first_bad_pivot_work_mean": float(np.mean(f)) if len(f) else None}
    if len(f):
        print(f"  without the stop: {census['tries']} one-point factorisations, {len(f)} not "
              f"positive definite; their first non-positive pivot after a median "
              f"{100 * np.median(f):.2g} % (mean {100 * np.mean(f):.2g} %) of the row updates",
              flush=True)
    return [{"summary": summary}] + out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--fibrils", type=int, default=500)
    ap.add_argument("--mesh", type=int, nargs=2, default=[3, 5])
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--extension", type=float, default=1.5)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--parts", nargs="+", choices=("replay", "hard"), default=["replay", "hard"],
                    help="replay: every sweep in the six variants; hard: the slowest points "
                         "with and without the shift search's stop")
    ap.add_argument("--kernels", nargs="+", choices=KERNELS, default=list(KERNELS),
                    help="the variants replayed ('now' first: the others are relative to it)")
    ap.add_argument("--tag", default="")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args(argv)
    if args.repeats < 1:
        ap.error(f"--repeats: expected at least 1, got {args.repeats}")
    if args.kernels[0] != "now" or len(set(args.kernels)) != len(args.kernels):
        ap.error(f"--kernels: expected 'now' first and no variant twice, got {args.kernels}")
    from benchmarks._record import save_record
    load0 = os.getloadavg()
    print(f"capture: scene 2, {args.fibrils} fibrils, mesh {args.mesh[0]} x {args.mesh[1]}, "
          f"{args.steps} steps to {args.extension} mm, one rank", flush=True)
    model, calls, wall = capture(args)
    its = [c["iterations"] for c in calls]
    print(f"  {len(calls)} micro calls, {sum(len(i) for i in its)} point solves, "
          f"{sum(int(i.sum()) for i in its)} micro iterations, load path {wall:.1f} s",
          flush=True)
    hard = hard_points(model, calls) if "hard" in args.parts else []
    if "replay" not in args.parts:
        save_record("bench_sweeps", args, load0, {"hard_points": hard})
        return 0
    kern = args.kernels
    rep = replay(model, calls, args.repeats, kern)
    tot = {f"{a}_{b}": float(np.sum(v)) for (a, b), v in rep["seconds"].items()}
    split = {k: tot[f"{k}_halves"] / tot[f"{k}_whole"] for k in kern}
    ratios = {f"{k}_over_now": {s: tot[f"{k}_{s}"] / tot[f"now_{s}"] for s in ("whole", "halves")}
              for k in kern[1:]}
    print(f"summed over {len(rep['sweeps'])} sweeps: "
          + "; ".join(f"{k} whole {tot[k + '_whole']:.1f} s, halves {tot[k + '_halves']:.1f} s"
                      for k in kern))
    print(f"halves / whole: {split['now']:.2f} x ("
          + ", ".join(f"{k}: {split[k]:.2f} x" for k in kern[1:]) + ")")
    for k in kern[1:]:
        r = ratios[f"{k}_over_now"]
        print(f"{k} / now: whole {r['whole']:.2f} x, halves {r['halves']:.2f} x")
    table = []
    for (split, b), (count, s) in sorted(rep["factorisation"].items(), key=lambda kv: kv[0][1]):
        table.append({"split": split, "points_at_most": b, "calls": count, "seconds": s})
    for split in ("whole", "halves"):
        rows = [r for r in table if r["split"] == split]
        print(f"factorisation, now, {split}: "
              + ", ".join(f"<= {r['points_at_most']} points {r['seconds']:.1f} s "
                          f"({r['calls']} calls)" for r in rows))
    save_record("bench_sweeps", args, load0, {
        "capture": {"calls": len(calls), "point_solves": int(sum(len(i) for i in its)),
                    "micro_iterations": int(sum(int(i.sum()) for i in its)),
                    "load_path_wall_s": wall},
        "sweeps": [{"call": k, "points": int(calls[k]["kin"].n),
                    "iterations_max": int(calls[k]["iterations"].max()),
                    "iterations_sum": int(calls[k]["iterations"].sum()),
                    **{f"{a}_{b}_s": float(v[j]) for (a, b), v in rep["seconds"].items()}}
                   for j, k in enumerate(rep["sweeps"])],
        "totals_s": tot, "halves_over_whole": split, **ratios,
        "factorisation_by_points": table, "hard_points": hard})
    return 0


if __name__ == "__main__":
    sys.exit(main())

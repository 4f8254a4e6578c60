"""Benchmark: the compiled batched L D Lᵀ factorisation against its previous form (row views),
side by side in one run, per batch size.

Usage::

    python benchmarks/bench_ldl.py [--lanes 12 16 30 32 60 64 128] [--few 1 2 4 7 11] [--repeats 7]
                                   [--crossover 8 10 12 14 16] [--points 30 60]
                                   [--split 60 30 15] [--tag TAG] [--no-write]

The matrix: the free-dof stiffness of scene 2's 500-fibril RVE (energy rotation, K = 0.005)
near ``F = diag(1.05, 0.99)``, the same pattern for every lane, each lane's values scaled by
``1 + 1e-3 u`` (u uniform), so that every lane is a different matrix of the same pattern.

* **factorisation**, ms per point: ``micro.ldl.BatchedLDL`` as it is (the row updates take the
  2-D arrays and row indices) against the kernel it replaced (each row update made row views,
  kept here as the baseline), alternated A, B, A, B ... ``--repeats`` times, the minimum of
  each; the factors compared bit for bit;
* **few points** (``--few``, batches below ``ldl.FEW_LANES``), ms per point: ``BatchedLDL``
  as it is (one point at a time on its contiguous data, the scalar fused kernel with the rows
  of a node paired) against the same kernel one row at a time (``Symbolic.pair`` off), and
  against the loops over few points (``ldl._numeric`` on the entry-major copy), each pair
  alternated, the minimum of each; the factors compared bit for bit;
* **crossover** (``--crossover``, none by default), ms per point: the factorisation (LDLᵀ, and
  the LDU of the same matrices as for the chord model) and a one-right-hand-side solve of n
  points, one point at a time against batched (``ldl.FEW_LANES`` set either way), alternated:
  where ``FEW_LANES`` belongs;
* **warm step**, ms per point: the RVE's warm step with tangent (P, Q and the 12-column
  tangents) for ``--points`` points (the same draw as ``bench_rve.py``), with the module's
  symmetric kernel switched between the two (all else the same), alternated, the median;
* **batch size**: the same 60 points (F0 + a draw of |δF_ij| ≤ 1e-2, like the first sweep of
  a load step) solved in batches of each ``--split`` size, warm step with tangent, CPU seconds
  for all 60, the median; now, and with the baseline kernel and no padding
  (``ldl.padded_lanes`` switched off); each relative to its first batch size.

Prints a table and ``factorisation, 30 points per batch: N.NN x``; writes
``benchmarks/results/bench_ldl-<date>[-TAG].json`` with the machine information.
"""
from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
from numba import njit  # noqa: E402

from fe2_dolfinx.micro import ldl  # noqa: E402


# ---------------------------------------------------------------------- the baseline kernel
# (not cached: numba's cache of a script run as __main__ does not load in a module imported
# from its path, as the test does)
@njit(cache=False, fastmath={"contract"})
def _v_axpy(y, a, x):
    for p in range(y.shape[0]):
        y[p] -= a[p] * x[p]


@njit(cache=False, fastmath={"contract"})
def _v_axpy2(y, a0, x0, a1, x1):
    for p in range(y.shape[0]):
        y[p] = y[p] - a0[p] * x0[p] - a1[p] * x1[p]


@njit(cache=False, fastmath={"contract"})
def _v_axpy4(y, a0, x0, a1, x1, a2, x2, a3, x3):
    for p in range(y.shape[0]):
        y[p] = y[p] - a0[p] * x0[p] - a1[p] * x1[p] - a2[p] * x2[p] - a3[p] * x3[p]


@njit(cache=False)
def views_fused(T, up_ptr, up_idx, pos_up, pos_diag, Lp, Li, sched_ptr, sched_col,
                sched_slot, run_len, Lx, D, Dinv, singular):
    """``ldl._numeric_fused`` as it was, with row views passed to the row updates."""
    n = D.shape[0]
    npts = D.shape[1]
    z = np.zeros((n, npts))
    for p in range(npts):
        singular[p] = False
    for k in range(n):
        ldl._start_row(T, k, up_ptr, up_idx, pos_up, pos_diag, z, D)
        s = sched_ptr[k]
        while s < sched_ptr[k + 1]:
            w = run_len[s]
            a0 = sched_col[s]
            a1 = a0 + w - 1
            for i in range(w):
                c = a0 + i
                zc = z[c]
                for r in range(1, a1 - c + 1):
                    _v_axpy(z[c + r], Lx[Lp[c] + r - 1], zc)
            nsh = sched_slot[s + w - 1] - Lp[a1]
            r0 = Lp[a1]
            i = 0
            while i + 4 <= w:
                c = a0 + i
                b0 = Lp[c] + a1 - c
                b1 = Lp[c + 1] + a1 - c - 1
                b2 = Lp[c + 2] + a1 - c - 2
                b3 = Lp[c + 3] + a1 - c - 3
                z0, z1, z2, z3 = z[c], z[c + 1], z[c + 2], z[c + 3]
                for t in range(nsh):
                    _v_axpy4(z[Li[r0 + t]], Lx[b0 + t], z0, Lx[b1 + t], z1, Lx[b2 + t], z2,
                             Lx[b3 + t], z3)
                i += 4
            if i + 2 <= w:
                c = a0 + i
                b0 = Lp[c] + a1 - c
                b1 = Lp[c + 1] + a1 - c - 1
                z0, z1 = z[c], z[c + 1]
                for t in range(nsh):
                    _v_axpy2(z[Li[r0 + t]], Lx[b0 + t], z0, Lx[b1 + t], z1)
                i += 2
            if i < w:
                c = a0 + i
                b0 = Lp[c] + a1 - c
                z0 = z[c]
                for t in range(nsh):
                    _v_axpy(z[Li[r0 + t]], Lx[b0 + t], z0)
            for i in range(w):
                c = a0 + i
                ldl._pivot_update(True, z[c], z[c], Dinv[c], Lx[sched_slot[s + i]],
                                  Lx[sched_slot[s + i]], D[k])
            s += w
        ldl._pivot_inverse(D[k], Dinv[k], singular)


# ---------------------------------------------------------------------- setup
def rve_and_matrix():
    """The 500-fibril RVE, its converged state near F0, and one factorisation's arguments."""
    from benchmarks._rve import F0, scene2_rve
    from fe2_dolfinx.micro.protocol import Kinematics
    m, state, want = scene2_rve()
    H0 = np.zeros((1, 2, 2, 2))
    cap = {}
    orig = ldl.BatchedLDL.__init__

    def spy(self, sym, vals, offset=0, symmetric=True, rows=None, shift=None, **kw):
        if symmetric and "args" not in cap:
            cap["args"] = (sym, np.array(vals[:1]), offset)
        return orig(self, sym, vals, offset, symmetric, rows, shift, **kw)
    ldl.BatchedLDL.__init__ = spy
    try:
        m.evaluate(Kinematics(F0[None] + 1e-3, H0), state, want)
    finally:
        ldl.BatchedLDL.__init__ = orig
    return m, state, F0, H0, want, cap["args"]


def factor_views(sym, V, offset):
    npts = V.shape[0]
    Lx, D = np.empty((sym.nnz_L, npts)), np.empty((sym.n, npts))
    Dinv, sing = np.empty((sym.n, npts)), np.zeros(npts, np.bool_)
    T = np.ascontiguousarray(V[:, offset:offset + sym.n_data].T)
    views_fused(T, sym.up_ptr, sym.up_idx, sym.pos_up, sym.pos_diag, sym.Lp, sym.Li,
                sym.sched_ptr, sym.sched_col, sym.sched_slot, sym.run_len, Lx, D, Dinv, sing)
    return Lx, D


def factor_ab(sym, V, offset, baseline, repeats: int):
    """``ldl.BatchedLDL`` of the points V against ``baseline(sym, V, offset)`` -> (Lx, D),
    alternated ``repeats`` times: (same factors bit for bit, the minimum seconds of each)."""
    new, old = ldl.BatchedLDL(sym, V, offset), baseline(sym, V, offset)   # (compiles)
    same = bool(np.array_equal(new.Lx, old[0]) and np.array_equal(new.D, old[1]))
    tn, to = [], []
    for _ in range(repeats):
        t = time.perf_counter()
        ldl.BatchedLDL(sym, V, offset)
        tn.append(time.perf_counter() - t)
        t = time.perf_counter()
        baseline(sym, V, offset)
        to.append(time.perf_counter() - t)
    return same, min(tn), min(to)


def factor_loops(sym, V, offset):
    """Below FEW_LANES as before: the entry-major copy, then ``ldl._numeric``'s loops over few
    points (the lane loop outside each column's entries)."""
    npts = V.shape[0]
    Lx, D = np.empty((sym.nnz_L, npts)), np.empty((sym.n, npts))
    Dinv, sing = np.empty((sym.n, npts)), np.zeros(npts, np.bool_)
    T = np.ascontiguousarray(V[:, offset:offset + sym.n_data].T)
    np.abs(T[sym.pos_diag])
    ldl._numeric(T, sym.up_ptr, sym.up_idx, sym.pos_up, sym.pos_lo, sym.pos_diag, sym.Lp,
                 sym.Li, sym.sched_ptr, sym.sched_col, sym.sched_slot, True, Lx, Lx, D, Dinv,
                 sing)
    return Lx, D


def _unpaired(sym):
    """A copy of ``sym`` without row pairs (``Symbolic.pair`` all False)."""
    out = ldl.Symbolic.__new__(ldl.Symbolic)
    out.__dict__.update(sym.__dict__)
    out.pair = np.zeros_like(sym.pair)
    return out


def factor_unpaired(sym, V, offset):
    """Below FEW_LANES without the row pairs: the scalar fused kernel one row at a time (as
    before the pairs; ``ldl._one_fused`` with ``pair`` all False)."""
    lu = ldl.BatchedLDL(_unpaired(sym), V, offset)
    return lu.Lx, lu.D


def few_points(sym, row, offset, rng, args) -> list:
    """Batches below FEW_LANES (a hard point's last iterations run alone): ``BatchedLDL`` as
    it is (each point's data contiguous, the scalar fused kernel, rows paired) against the
    same without the row pairs, and against the loops over few points of ``ldl._numeric``
    (the entry-major copy); each pair alternated, the minimum of each; the factors compared
    bit for bit."""
    out = []
    for n in args.few:
        V = np.repeat(row, n, axis=0) * (1.0 + 1e-3 * rng.random((n, 1)))
        same_u, tn_u, tu = factor_ab(sym, V, offset, factor_unpaired, args.repeats)
        same_l, tn_l, tl = factor_ab(sym, V, offset, factor_loops, args.repeats)
        r = {"lanes": n, "ms_per_point": 1e3 * min(tn_u, tn_l) / n,
             "ms_per_point_unpaired": 1e3 * tu / n, "ms_per_point_loops": 1e3 * tl / n,
             "speedup_unpaired": tu / tn_u, "speedup": tl / tn_l,
             "same_bits": bool(same_u and same_l)}
        out.append(r)
        print(f"  few points, {n:4d} lanes: loops {r['ms_per_point_loops']:.3f}, unpaired "
              f"{r['ms_per_point_unpaired']:.3f}, now {r['ms_per_point']:.3f} ms per point "
              f"(unpaired / now {r['speedup_unpaired']:.2f} x, loops / now {r['speedup']:.2f} "
              f"x), same bits {r['same_bits']}", flush=True)
    return out


def crossover(sym, row, offset, rng, args) -> list:
    """Where factorising one point at a time stops paying (``ldl.FEW_LANES``): for each
    ``args.crossover`` batch size n, ``BatchedLDL`` (LDLᵀ, and the LDU of the same matrices, as
    for the chord model) and a one-right-hand-side solve of all n (LDLᵀ), one point at a time (the
    threshold set above n) and batched (set to 1), alternated, the minimum of each."""
    keep = ldl.FEW_LANES
    out = []
    for n in args.crossover:
        V = np.repeat(row, n, axis=0) * (1.0 + 1e-3 * rng.random((n, 1)))
        rhs = rng.standard_normal((n, sym.n))
        t = {(m, k): np.inf for m in ("one", "batched") for k in ("ldlt", "ldu", "solve")}
        try:
            for rep in range(args.repeats + 1):        # the first round compiles
                for mode in (("one", "batched") if rep % 2 == 0 else ("batched", "one")):
                    ldl.FEW_LANES = n + 1 if mode == "one" else 1
                    lus = {}
                    for kind, symmetric in (("ldlt", True), ("ldu", False)):
                        t0 = time.perf_counter()
                        lus[kind] = ldl.BatchedLDL(sym, V, offset, symmetric)
                        dt = time.perf_counter() - t0
                        if rep:
                            t[mode, kind] = min(t[mode, kind], dt)
                    t0 = time.perf_counter()
                    lus["ldlt"].solve(rhs)
                    if rep:
                        t[mode, "solve"] = min(t[mode, "solve"], time.perf_counter() - t0)
        finally:
            ldl.FEW_LANES = keep
        r = {"points": n}
        for k in ("ldlt", "ldu", "solve"):
            r[f"{k}_ms_per_point_one"] = 1e3 * t["one", k] / n
            r[f"{k}_ms_per_point_batched"] = 1e3 * t["batched", k] / n
            r[f"{k}_batched_over_one"] = t["batched", k] / t["one", k]
        out.append(r)
        print(f"  crossover, {n:4d} points, ms per point one at a time / batched: LDLT "
              f"{r['ldlt_ms_per_point_one']:.3f} / {r['ldlt_ms_per_point_batched']:.3f}, LDU "
              f"{r['ldu_ms_per_point_one']:.3f} / {r['ldu_ms_per_point_batched']:.3f}, solve "
              f"{r['solve_ms_per_point_one']:.3f} / {r['solve_ms_per_point_batched']:.3f}",
              flush=True)
    return out


def batch_sizes(m, state, want, args) -> list:
    """The same 60 points in batches of each ``args.split`` size, now and before (the baseline
    kernel, no padding): CPU seconds for all 60 (medians), each relative to the first size."""
    from benchmarks._rve import F0
    from fe2_dolfinx.micro.protocol import Kinematics
    n = 60
    F = F0[None] + np.random.default_rng(1).uniform(-1e-2, 1e-2, (n, 2, 2))
    H = np.zeros((n, 2, 2, 2))
    st = state.take(np.zeros(n, int))
    kernel, pad = ldl._numeric_fused, ldl.padded_lanes

    def run(size):
        c0 = time.process_time()
        for s in range(0, n, size):
            idx = np.arange(s, min(s + size, n))
            m.evaluate(Kinematics(F[idx], H[idx]), st.take(idx), want)
        return time.process_time() - c0
    t = {(b, size): [] for b in ("now", "before") for size in args.split}
    for _ in range(max(3, args.repeats // 2)):
        for size in args.split:
            for b in ("now", "before"):
                if b == "before":
                    ldl._numeric_fused, ldl.padded_lanes = views_fused, lambda k: k
                try:
                    t[b, size].append(run(size))
                finally:
                    ldl._numeric_fused, ldl.padded_lanes = kernel, pad
    rows = []
    for size in args.split:
        row = {"batch": size}
        for b in ("now", "before"):
            row[f"{b}_s"] = statistics.median(t[b, size])
            row[f"{b}_relative"] = row[f"{b}_s"] / statistics.median(t[b, args.split[0]])
        rows.append(row)
        print(f"  60 points in batches of {size:3d}: now {row['now_s']:.2f} s "
              f"({row['now_relative']:.2f} x), before {row['before_s']:.2f} s "
              f"({row['before_relative']:.2f} x)", flush=True)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--lanes", type=int, nargs="+", default=[12, 15, 16, 30, 32, 45, 60, 64, 128])
    ap.add_argument("--few", type=int, nargs="*", default=[1, 2, 4, 7, 11],
                    help="batch sizes below FEW_LANES for the few-points part (none: skip)")
    ap.add_argument("--crossover", type=int, nargs="*", default=[],
                    help="batch sizes (at least 8) to time one point at a time against batched")
    ap.add_argument("--points", type=int, nargs="+", default=[30, 60])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--split", type=int, nargs="*", default=[60, 30, 15],
                    help="batch sizes for the same 60 points (none: skip that part)")
    ap.add_argument("--tag", default="")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args(argv)
    bad = [n for n in args.lanes + args.points if n < ldl.FEW_LANES]
    if bad:
        ap.error(f"--lanes/--points: expected at least {ldl.FEW_LANES} (the batched kernel's "
                 f"threshold), got {bad}")
    if any(not 1 <= n < ldl.FEW_LANES for n in args.few):
        ap.error(f"--few: expected batch sizes in [1, {ldl.FEW_LANES - 1}] (below the batched "
                 f"kernel's threshold), got {args.few}")
    if any(n < 8 for n in args.crossover):
        ap.error(f"--crossover: expected batch sizes of at least 8 (the batched solve's own "
                 f"loops for fewer points are compiled in), got {args.crossover}")
    if any(not 1 <= n <= 60 for n in args.split):
        ap.error(f"--split: expected batch sizes in [1, 60] (of the same 60 points), got "
                 f"{args.split}")
    from fe2_dolfinx.micro.protocol import Kinematics
    from benchmarks._record import save_record
    load0 = os.getloadavg()
    m, state, F0, H0, want, (sym, row, offset) = rve_and_matrix()
    print(f"500-fibril RVE: n = {sym.n} free dofs, nnz(L) = {sym.nnz_L}")
    rng = np.random.default_rng(0)
    fac = []
    for n in args.lanes:
        V = np.repeat(row, n, axis=0) * (1.0 + 1e-3 * rng.random((n, 1)))
        same, tn, to = factor_ab(sym, V, offset, factor_views, args.repeats)
        row_ = {"lanes": n, "ms_per_point": 1e3 * tn / n, "ms_per_point_views": 1e3 * to / n,
                "speedup": to / tn, "same_bits": same}
        fac.append(row_)
        print(f"  factorisation, {n:4d} lanes: {row_['ms_per_point_views']:.3f} -> "
              f"{row_['ms_per_point']:.3f} ms per point ({row_['speedup']:.2f} x), same bits "
              f"{same}", flush=True)
    few = few_points(sym, row, offset, rng, args)
    cross = crossover(sym, row, offset, rng, args)
    warm = []
    current = ldl._numeric_fused
    for n in args.points:
        F = F0[None] + np.random.default_rng(1).uniform(-1e-3, 1e-3, (n, 2, 2))
        kin, st = Kinematics(F, np.repeat(H0, n, axis=0)), state.take(np.zeros(n, int))
        tn, to, P = [], [], {}
        for _ in range(max(3, args.repeats // 2)):
            for name, kern, ts in (("new", current, tn), ("views", views_fused, to)):
                ldl._numeric_fused = kern
                try:
                    c0 = time.process_time()
                    P[name] = m.evaluate(kin, st, want).P
                    ts.append(time.process_time() - c0)
                finally:
                    ldl._numeric_fused = current
        row_ = {"points": n, "ms_per_point": 1e3 * statistics.median(tn) / n,
                "ms_per_point_views": 1e3 * statistics.median(to) / n,
                "speedup": statistics.median(to) / statistics.median(tn),
                "same_P": bool(np.array_equal(P["new"], P["views"]))}
        warm.append(row_)
        print(f"  warm step with tangent, {n:4d} points: {row_['ms_per_point_views']:.2f} -> "
              f"{row_['ms_per_point']:.2f} ms per point ({row_['speedup']:.2f} x), same P "
              f"{row_['same_P']}", flush=True)
    split = batch_sizes(m, state, want, args) if args.split else []
    f30 = [r for r in fac if r["lanes"] == 30]
    if f30:
        print(f"factorisation, 30 points per batch: {f30[0]['speedup']:.2f} x")
    save_record("bench_ldl", args, load0, {"n": int(sym.n), "nnz_L": int(sym.nnz_L),
                                           "factorisation": fac, "few_points": few,
                                           "crossover": cross,
                                           "warm_step": warm,
                                           "batch_size": split})
    return 0


if __name__ == "__main__":
    sys.exit(main())

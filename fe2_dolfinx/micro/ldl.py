"""Batched sparse LDLᵀ (and LDU) of many matrices that share one sparsity pattern (numba).

Every Gauss point of a region carries the same network, so every point's K_ii has the same
pattern. The symbolic work is done once per topology (:class:`Symbolic`: the fill-reducing order,
the elimination tree, the pattern of L and the exact schedule of the up-looking numeric
factorisation, as in QDLDL); then the numeric factorisation runs for a batch of points at once
with the data laid out (entry, point), so that the innermost loop runs over points and
vectorises.

* Symmetric matrices (energy-based models): ``P A Pᵀ = L D Lᵀ`` with diagonal pivots in the
  fill-reducing order (no pivoting, as the reference's SuperLU with threshold 0). The number of
  negative entries of D is the number of negative eigenvalues (Sylvester's law of inertia): the
  stability verdict comes with the factorisation.
* Non-symmetric matrices with a symmetric pattern (the chord model, eq. 16): ``P A Pᵀ = L D U``
  with unit triangular L and U of transposed patterns, by the same schedule, without pivoting.
  The chord model's Jacobian is the segments' symmetric positive stiffness plus small angular
  terms, so diagonal pivots are what the reference's SuperLU (threshold 0.01) takes too; a zero
  pivot marks the point singular (the solver then shifts its diagonal), and a point whose pivots
  lose accuracy shows up as a residual that does not fall (rejected steps), as with any solver.

A singular point (an exactly zero pivot) is reported per point; it does not stop the others.

Import through :mod:`.backend` (which sets numba's cache folder first).
"""
from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["Symbolic", "BatchedLDL"]

#: below this many points a batch is factorised one point at a time by the scalar kernels
#: (:func:`_numeric_lanes`); from it on, by the kernels vectorised over points, whose cost per
#: call is mostly per entry of L (a call each) and too much for a few points. The crossover,
#: measured at 500 fibrils (``benchmarks/bench_ldl.py --crossover``): LDLᵀ even at 12
#: points, LDU at 10
FEW_LANES = 12
#: below this many points the solves run one point at a time (:func:`_solve_lanes`), from it
#: on vectorised over points (even at 8-9 points, measured likewise)
FEW_SOLVE = 8
#: batches of FEW_LANES points or more are padded to a multiple of this many lanes (copies of
#: the first point's matrix): the vectorised loops over points then have no scalar remainder
#: (LLVM's vector loop takes 16 doubles per pass here and runs the rest lane by lane: a batch of
#: 32 cost less than one of 30; benchmarks/bench_ldl.py)
LANE_BLOCK = 16


def padded_lanes(npts: int) -> int:
    """The lanes a batch of ``npts`` points is factorised with (``npts`` itself below
    :data:`FEW_LANES`, else the next multiple of :data:`LANE_BLOCK`)."""
    if npts < FEW_LANES:
        return npts
    return -(-npts // LANE_BLOCK) * LANE_BLOCK


@njit(cache=True)
def _symbolic(n, up_ptr, up_idx):
    """Elimination tree, column counts and the numeric schedule of the up-looking LDLᵀ.

    Args:
        up_ptr, up_idx: strictly upper part of the (permuted, symmetric-pattern) matrix in CSC:
            the rows i < k of column k.

    Returns:
        (Lp, Li, sched_ptr, sched_col, sched_slot): L's column pointers and row indices; for
        row k, the columns c it updates, in processing order, and the slot of entry (k, c).
    """
    etree = np.full(n, -1, np.int64)
    lnz = np.zeros(n, np.int64)
    work = np.full(n, -1, np.int64)
    for j in range(n):
        work[j] = j
        for e in range(up_ptr[j], up_ptr[j + 1]):
            i = up_idx[e]
            while work[i] != j:
                if etree[i] == -1:
                    etree[i] = j
                lnz[i] += 1
                work[i] = j
                i = etree[i]
    Lp = np.zeros(n + 1, np.int64)
    for i in range(n):
        Lp[i + 1] = Lp[i] + lnz[i]
    nnz = Lp[n]
    Li = np.empty(nnz, np.int64)
    nxt = Lp[:n].copy()
    sched_ptr = np.zeros(n + 1, np.int64)
    sched_col = np.empty(nnz, np.int64)
    sched_slot = np.empty(nnz, np.int64)
    mark = np.full(n, -1, np.int64)
    buf = np.empty(n, np.int64)
    yidx = np.empty(n, np.int64)
    s = 0
    for k in range(n):
        ny = 0
        for e in range(up_ptr[k], up_ptr[k + 1]):
            i = up_idx[e]
            if mark[i] == k:
                continue
            mark[i] = k
            buf[0] = i
            ne = 1
            i = etree[i]
            while i != -1 and i < k:
                if mark[i] == k:
                    break
                mark[i] = k
                buf[ne] = i
                ne += 1
                i = etree[i]
            while ne > 0:
                ne -= 1
                yidx[ny] = buf[ne]
                ny += 1
        for t in range(ny - 1, -1, -1):
            c = yidx[t]
            slot = nxt[c]
            nxt[c] += 1
            Li[slot] = k
            sched_col[s] = c
            sched_slot[s] = slot
            s += 1
        sched_ptr[k + 1] = s
    return Lp, Li, sched_ptr, sched_col, sched_slot


@njit(cache=True)
def _runs(n, Lp, Li, sched_ptr, sched_col):
    """Runs of the numeric schedule over one supernode: (len(sched_col),) int, at the first
    entry of each run its width w (columns c, c+1, ..., c+w−1, the last being the end of c's
    fundamental supernode), 0 elsewhere.

    In a fundamental supernode (parent(j) = j + 1 and count(j) = count(j + 1) + 1) the columns
    share the rows below the supernode, so a row k in the pattern of a column is in the
    pattern of every later column of its supernode: the schedule of row k takes the columns
    from c to the supernode's end one after the other, and their updates of the shared rows
    can be made in one pass (:func:`_numeric_fused`).
    """
    end = np.arange(n)
    for j in range(n - 2, -1, -1):
        if Lp[j + 1] > Lp[j] and Li[Lp[j]] == j + 1 and \
                Lp[j + 1] - Lp[j] == Lp[j + 2] - Lp[j + 1] + 1:
            end[j] = end[j + 1]
    out = np.zeros(len(sched_col), np.int64)
    for k in range(n):
        s = sched_ptr[k]
        while s < sched_ptr[k + 1]:
            c = sched_col[s]
            w = end[c] - c + 1
            ok = s + w <= sched_ptr[k + 1]
            if ok:
                for i in range(w):
                    if sched_col[s + i] != c + i:
                        ok = False
                        break
            if not ok:
                w = 1
            out[s] = w
            s += w
    return out


class Symbolic:
    """The symbolic analysis of one pattern, shared by every point (built once per topology).

    Args:
        q: (n,) fill-reducing order: position k of the permuted matrix holds original index q[k].
        indptr, indices: CSR pattern of the permuted matrix (symmetric pattern, diagonal present).
        data_map: (nnz,) for each entry of the permuted CSR, its position in the caller's data
            array (the original block's data order).
    """

    def __init__(self, q, indptr, indices, data_map):
        n = len(q)
        self.n = n
        self.q = np.ascontiguousarray(q, np.int64)
        indptr = np.asarray(indptr, np.int64)
        indices = np.asarray(indices, np.int64)
        data_map = np.asarray(data_map, np.int64)
        self.n_data = int(data_map.max(initial=-1)) + 1       # the block's data length
        rows = np.repeat(np.arange(n), np.diff(indptr))
        # position of (r, c) in the permuted CSR
        key = rows * n + indices
        order = np.argsort(key, kind="stable")
        skey = key[order]

        def pos(r, c):
            k = np.searchsorted(skey, r * n + c)
            if np.any(k >= len(skey)) or np.any(skey[np.minimum(k, len(skey) - 1)] != r * n + c):
                raise ValueError("Symbolic: the pattern is not symmetric or lacks its diagonal")
            return order[k]

        up = indices < rows                          # (r, c) with c < r: upper entry (c, r)
        col_k = rows[up]                              # column k of the upper part
        row_i = indices[up]                           # its row i < k
        o = np.lexsort((row_i, col_k))
        col_k, row_i = col_k[o], row_i[o]
        self.up_ptr = np.searchsorted(col_k, np.arange(n + 1)).astype(np.int64)
        self.up_idx = row_i.astype(np.int64)
        self.pos_up = data_map[pos(row_i, col_k)]    # A[i, k], i < k
        self.pos_lo = data_map[pos(col_k, row_i)]    # A[k, i]
        self.pos_diag = data_map[pos(np.arange(n), np.arange(n))]
        (self.Lp, self.Li, self.sched_ptr, self.sched_col,
         self.sched_slot) = _symbolic(n, self.up_ptr, self.up_idx)
        self.run_len = _runs(n, self.Lp, self.Li, self.sched_ptr, self.sched_col)
        self.pair = _row_pairs(n, self.Lp, self.Li, self.sched_ptr, self.sched_col,
                               self.sched_slot, self.run_len)

    @property
    def nnz_L(self) -> int:
        """Entries of L below the diagonal."""
        return int(self.Lp[-1])


@njit(cache=True, fastmath={"contract"})
def _axpy(z, i, a, j, c, npts):
    """z[i] -= a[j] * z[c] over the first ``npts`` lanes (rows of 2-D entry × point arrays).

    A function of its own that takes the arrays and row indices, not the rows: LLVM then
    vectorises the loop (inline, it did not, measured), and no row view is made (a view costs a
    reference count; at 30 points per batch the factorisation ran 1.19 x faster without them,
    measured with ``benchmarks/bench_ldl.py``)."""
    for p in range(npts):
        z[i, p] -= a[j, p] * z[c, p]


@njit(cache=True, fastmath={"contract"})
def _axpy_t(y, i, r, a, j, c, npts):
    """y[i, r] -= a[j] * y[c, r] over the first ``npts`` lanes (y: (n, m, lanes))."""
    for p in range(npts):
        y[i, r, p] -= a[j, p] * y[c, r, p]


@njit(cache=True, fastmath={"contract"})
def _pivot_update(symmetric, zc, wc, dinv, lx, ux, dk):
    """Entry (k, c) of L (and U) from the eliminated rows zc (wc), and its update of D_k."""
    if symmetric:
        for p in range(zc.shape[0]):
            v = zc[p] * dinv[p]
            lx[p] = v
            dk[p] -= zc[p] * v
            zc[p] = 0.0
    else:
        for p in range(zc.shape[0]):
            u = zc[p] * dinv[p]
            ux[p] = u
            lx[p] = wc[p] * dinv[p]
            dk[p] -= wc[p] * u
            zc[p] = 0.0
            wc[p] = 0.0


@njit(cache=True)
def _start_row(T, k, up_ptr, up_idx, pos, pos_diag, z, D):
    """Row k's entries above the diagonal into z (their data positions ``pos``: ``pos_up``
    for A[i, k], ``pos_lo`` for A[k, i]) and its diagonal into D[k]."""
    npts = D.shape[1]
    for e in range(up_ptr[k], up_ptr[k + 1]):
        i = up_idx[e]
        a = pos[e]
        for p in range(npts):
            z[i, p] = T[a, p]
    dk = pos_diag[k]
    for p in range(npts):
        D[k, p] = T[dk, p]


@njit(cache=True)
def _pivot_inverse(dk, dinv, singular):
    """1 / D_k per point (0 and ``singular`` marked where a pivot is exactly zero)."""
    for p in range(dk.shape[0]):
        d = dk[p]
        if d == 0.0:
            singular[p] = True
            dinv[p] = 0.0
        else:
            dinv[p] = 1.0 / d


@njit(cache=True, fastmath={"contract"})
def _axpy2(z, i, a, b0, c0, b1, c1, npts):
    """z[i] -= a[b0] z[c0] + a[b1] z[c1], in that order (the same rounding as two
    :func:`_axpy`)."""
    for p in range(npts):
        z[i, p] = z[i, p] - a[b0, p] * z[c0, p] - a[b1, p] * z[c1, p]


@njit(cache=True, fastmath={"contract"})
def _axpy4(z, i, a, b0, c0, b1, c1, b2, c2, b3, c3, npts):
    """z[i] -= a[b0] z[c0] + a[b1] z[c1] + a[b2] z[c2] + a[b3] z[c3], in that order (as four
    :func:`_axpy`)."""
    for p in range(npts):
        z[i, p] = (z[i, p] - a[b0, p] * z[c0, p] - a[b1, p] * z[c1, p] - a[b2, p] * z[c2, p]
                   - a[b3, p] * z[c3, p])


@njit(cache=True)
def _numeric_fused(T, up_ptr, up_idx, pos_up, pos_diag, Lp, Li, sched_ptr, sched_col,
                   sched_slot, run_len, Lx, D, Dinv, singular):
    """:func:`_numeric` for symmetric matrices and many points, with the updates of a row by
    the columns of one supernode run (:func:`_runs`) fused: first the updates inside the run
    (a small triangle), then the shared rows below it in one pass per four columns, each row
    loaded and stored once instead of once per column. The same operations in the same order
    as :func:`_numeric` (bitwise the same factors, tested), about 1.3 × faster (500 fibrils,
    measured)."""
    n = D.shape[0]
    npts = D.shape[1]
    z = np.zeros((n, npts))
    for p in range(npts):
        singular[p] = False
    for k in range(n):
        _start_row(T, k, up_ptr, up_idx, pos_up, pos_diag, z, D)
        s = sched_ptr[k]
        while s < sched_ptr[k + 1]:
            w = run_len[s]
            a0 = sched_col[s]
            a1 = a0 + w - 1
            for i in range(w):                  # inside the run: rows a0 + 1 .. a1
                c = a0 + i
                for r in range(1, a1 - c + 1):
                    _axpy(z, c + r, Lx, Lp[c] + r - 1, c, npts)
            nsh = sched_slot[s + w - 1] - Lp[a1]    # shared rows below the run, above row k
            r0 = Lp[a1]
            i = 0
            while i + 4 <= w:
                c = a0 + i
                b0 = Lp[c] + a1 - c
                b1 = Lp[c + 1] + a1 - c - 1
                b2 = Lp[c + 2] + a1 - c - 2
                b3 = Lp[c + 3] + a1 - c - 3
                for t in range(nsh):
                    _axpy4(z, Li[r0 + t], Lx, b0 + t, c, b1 + t, c + 1, b2 + t, c + 2,
                           b3 + t, c + 3, npts)
                i += 4
            if i + 2 <= w:
                c = a0 + i
                b0 = Lp[c] + a1 - c
                b1 = Lp[c + 1] + a1 - c - 1
                for t in range(nsh):
                    _axpy2(z, Li[r0 + t], Lx, b0 + t, c, b1 + t, c + 1, npts)
                i += 2
            if i < w:
                c = a0 + i
                b0 = Lp[c] + a1 - c
                for t in range(nsh):
                    _axpy(z, Li[r0 + t], Lx, b0 + t, c, npts)
            for i in range(w):
                c = a0 + i
                _pivot_update(True, z[c], z[c], Dinv[c], Lx[sched_slot[s + i]],
                              Lx[sched_slot[s + i]], D[k])
            s += w
        _pivot_inverse(D[k], Dinv[k], singular)


@njit(cache=True)
def _numeric(T, up_ptr, up_idx, pos_up, pos_lo, pos_diag, Lp, Li, sched_ptr, sched_col,
             sched_slot, symmetric, Lx, Ux, D, Dinv, singular):
    """Numeric LDLᵀ / LDU of every point: T (nnz, npts) the matrices' data entry-major (a
    point's entries in one column: the reads of row k are contiguous over the points); Lx, Ux
    (nnz_L, npts), D, Dinv (n, npts), singular (npts,) outputs."""
    n = D.shape[0]
    npts = D.shape[1]
    z = np.zeros((n, npts))
    w = np.zeros((n, npts)) if not symmetric else z
    for p in range(npts):
        singular[p] = False
    for k in range(n):
        _start_row(T, k, up_ptr, up_idx, pos_up, pos_diag, z, D)
        if not symmetric:
            _start_row(T, k, up_ptr, up_idx, pos_lo, pos_diag, w, D)
        for s in range(sched_ptr[k], sched_ptr[k + 1]):
            c = sched_col[s]
            slot = sched_slot[s]
            if npts >= FEW_LANES:
                for j in range(Lp[c], slot):
                    _axpy(z, Li[j], Lx, j, c, npts)
                if not symmetric:
                    for j in range(Lp[c], slot):
                        _axpy(w, Li[j], Ux, j, c, npts)
                _pivot_update(symmetric, z[c], w[c], Dinv[c], Lx[slot], Ux[slot], D[k])
            else:       # few points: the loop over the column's entries innermost (the
                # reference of the one-point kernels, which BatchedLDL takes below FEW_LANES)
                for p in range(npts):
                    zp = z[c, p]
                    for j in range(Lp[c], slot):
                        z[Li[j], p] -= Lx[j, p] * zp
                    if symmetric:
                        v = zp * Dinv[c, p]
                        Lx[slot, p] = v
                        D[k, p] -= zp * v
                    else:
                        wp = w[c, p]
                        for j in range(Lp[c], slot):
                            w[Li[j], p] -= Ux[j, p] * wp
                        u = zp * Dinv[c, p]
                        Ux[slot, p] = u
                        Lx[slot, p] = wp * Dinv[c, p]
                        D[k, p] -= wp * u
                        w[c, p] = 0.0
                    z[c, p] = 0.0
        _pivot_inverse(D[k], Dinv[k], singular)


@njit(cache=True)
def _end_row(k, dk, akk, stop_tol, D, Dinv):
    """Row k's pivot dk into D, Dinv (n,) of one point; returns 2 where ``stop_tol`` > 0 and
    dk ≤ stop_tol |akk| (D and Dinv NaN from row k on: the factorisation is void), 1 where dk
    is exactly zero (Dinv 0), else 0."""
    D[k] = dk
    if stop_tol > 0.0 and dk <= stop_tol * abs(akk):
        for i in range(k, D.shape[0]):
            D[i] = np.nan
            Dinv[i] = np.nan
        return 2
    if dk == 0.0:
        Dinv[k] = 0.0
        return 1
    Dinv[k] = 1.0 / dk
    return 0


@njit(cache=True)
def _row_pairs(n, Lp, Li, sched_ptr, sched_col, sched_slot, run_len):
    """(n,) bool: row k is factorised together with row k + 1 (:func:`_one_fused`), chosen
    greedily from the top: k and k + 1 are one fundamental supernode's (L[k + 1, k] is column
    k's first entry) and row k + 1's schedule is row k's, entry for entry and run for run,
    then column k alone (a 2-D network's node: its two dofs). Each run's last column then has
    row k + 1 right after row k, so row k + 1's shared rows are row k's and row k."""
    pair = np.zeros(n, np.bool_)
    k = 0
    while k < n - 1:
        s0, s1, s2 = sched_ptr[k], sched_ptr[k + 1], sched_ptr[k + 2]
        ok = (s2 - s1 == s1 - s0 + 1 and sched_col[s2 - 1] == k and run_len[s2 - 1] == 1
              and Lp[k + 1] > Lp[k] and Li[Lp[k]] == k + 1)
        if ok:
            for i in range(s1 - s0):
                if sched_col[s1 + i] != sched_col[s0 + i] or run_len[s1 + i] != run_len[s0 + i]:
                    ok = False
                    break
        if ok:
            s = s0
            while s < s1:
                w = run_len[s]
                if sched_slot[s1 + (s - s0) + w - 1] != sched_slot[s + w - 1] + 1:
                    ok = False
                    break
                s += w
        if ok:
            pair[k] = True
            k += 2
        else:
            k += 1
    return pair


@njit(cache=True, inline="always")
def _one_run(z, y, paired, Lx, Lp, Li, a0, w, nsh, r0):
    """The updates of one run (columns a0 .. a0 + w − 1) of one row's z (n,), scalar, and of
    the next row's y as well where ``paired`` (each entry of L loaded once for both): first
    inside the run, then the ``nsh`` shared rows from slot r0 of the run's last column, four
    columns at a time; the operations and their order per row are :func:`_numeric`'s."""
    a1 = a0 + w - 1
    if not paired:
        for i in range(w):                  # inside the run: rows a0 + 1 .. a1
            c = a0 + i
            zc = z[c]
            for r in range(1, a1 - c + 1):
                z[c + r] -= Lx[Lp[c] + r - 1] * zc
        i = 0
        while i + 4 <= w:
            c = a0 + i
            b0 = Lp[c] + a1 - c
            b1 = Lp[c + 1] + a1 - c - 1
            b2 = Lp[c + 2] + a1 - c - 2
            b3 = Lp[c + 3] + a1 - c - 3
            z0, z1, z2, z3 = z[c], z[c + 1], z[c + 2], z[c + 3]
            for t in range(nsh):
                ii = Li[r0 + t]
                z[ii] = (z[ii] - Lx[b0 + t] * z0 - Lx[b1 + t] * z1 - Lx[b2 + t] * z2
                         - Lx[b3 + t] * z3)
            i += 4
        if i + 2 <= w:
            c = a0 + i
            b0 = Lp[c] + a1 - c
            b1 = Lp[c + 1] + a1 - c - 1
            z0, z1 = z[c], z[c + 1]
            for t in range(nsh):
                ii = Li[r0 + t]
                z[ii] = z[ii] - Lx[b0 + t] * z0 - Lx[b1 + t] * z1
            i += 2
        if i < w:
            c = a0 + i
            b0 = Lp[c] + a1 - c
            z0 = z[c]
            for t in range(nsh):
                z[Li[r0 + t]] -= Lx[b0 + t] * z0
        return
    for i in range(w):
        c = a0 + i
        zc, yc = z[c], y[c]
        for r in range(1, a1 - c + 1):
            lv = Lx[Lp[c] + r - 1]
            z[c + r] -= lv * zc
            y[c + r] -= lv * yc
    i = 0
    while i + 4 <= w:
        c = a0 + i
        b0 = Lp[c] + a1 - c
        b1 = Lp[c + 1] + a1 - c - 1
        b2 = Lp[c + 2] + a1 - c - 2
        b3 = Lp[c + 3] + a1 - c - 3
        z0, z1, z2, z3 = z[c], z[c + 1], z[c + 2], z[c + 3]
        y0, y1, y2, y3 = y[c], y[c + 1], y[c + 2], y[c + 3]
        for t in range(nsh):
            ii = Li[r0 + t]
            l0, l1, l2, l3 = Lx[b0 + t], Lx[b1 + t], Lx[b2 + t], Lx[b3 + t]
            z[ii] = z[ii] - l0 * z0 - l1 * z1 - l2 * z2 - l3 * z3
            y[ii] = y[ii] - l0 * y0 - l1 * y1 - l2 * y2 - l3 * y3
        i += 4
    if i + 2 <= w:
        c = a0 + i
        b0 = Lp[c] + a1 - c
        b1 = Lp[c + 1] + a1 - c - 1
        z0, z1 = z[c], z[c + 1]
        y0, y1 = y[c], y[c + 1]
        for t in range(nsh):
            ii = Li[r0 + t]
            l0, l1 = Lx[b0 + t], Lx[b1 + t]
            z[ii] = z[ii] - l0 * z0 - l1 * z1
            y[ii] = y[ii] - l0 * y0 - l1 * y1
        i += 2
    if i < w:
        c = a0 + i
        b0 = Lp[c] + a1 - c
        z0, y0 = z[c], y[c]
        for t in range(nsh):
            ii = Li[r0 + t]
            l0 = Lx[b0 + t]
            z[ii] -= l0 * z0
            y[ii] -= l0 * y0


@njit(cache=True, inline="always")
def _one_run_row(y, k, Lx, Lp, a0, w, t):
    """y[k] −= the run's columns' entries at shared-row offset t (row k) times y at those
    columns: the entry of row k + 1's shared rows that is row k (:func:`_one_fused`; after
    row k's entries of the run are known), grouped as in :func:`_one_run`."""
    a1 = a0 + w - 1
    i = 0
    while i + 4 <= w:
        c = a0 + i
        y[k] = (y[k] - Lx[Lp[c] + a1 - c + t] * y[c] - Lx[Lp[c + 1] + a1 - c - 1 + t] * y[c + 1]
                - Lx[Lp[c + 2] + a1 - c - 2 + t] * y[c + 2]
                - Lx[Lp[c + 3] + a1 - c - 3 + t] * y[c + 3])
        i += 4
    if i + 2 <= w:
        c = a0 + i
        y[k] = y[k] - Lx[Lp[c] + a1 - c + t] * y[c] - Lx[Lp[c + 1] + a1 - c - 1 + t] * y[c + 1]
        i += 2
    if i < w:
        c = a0 + i
        y[k] -= Lx[Lp[c] + a1 - c + t] * y[c]


@njit(cache=True, inline="always")
def _one_entries(z, s, a0, w, sched_slot, Lx, Dinv, dk):
    """Row entries L[k, c] = z[c] / D_c of a run's columns (schedule entries s ..), their update
    of the pivot dk (returned), z zeroed there."""
    for i in range(w):
        c = a0 + i
        zc = z[c]
        v = zc * Dinv[c]
        Lx[sched_slot[s + i]] = v
        dk -= zc * v
        z[c] = 0.0
    return dk


@njit(cache=True)
def _one_fused(T, up_ptr, up_idx, pos_up, pos_diag, Lp, Li, sched_ptr, sched_col, sched_slot,
               run_len, pair, stop_tol, z, y, Lx, D, Dinv):
    """LDLᵀ of one symmetric matrix, scalar: T (n_data,) its data; z, y (n,) zeros (left zero);
    Lx (nnz_L,), D, Dinv (n,) outputs. The supernode runs fused as in :func:`_numeric_fused`,
    each column's entries held in registers, and the rows ``pair`` (:func:`_row_pairs`)
    factorised two at a time, each entry of L loaded once for both (1.35-1.38 x faster at 500
    fibrils, ``benchmarks/bench_ldl.py --few``). Per row, the operations and their order are
    those of :func:`_numeric`'s loops for few points (the same bits, tested).

    ``stop_tol`` > 0: stop at the first pivot D_k ≤ stop_tol |A_kk| (the matrix is not
    positive definite; D and Dinv NaN from row k on, Lx left undefined, z and y zeroed).
    Returns 0, 1 where a pivot is exactly zero, 2 where it stopped (:func:`_end_row`)."""
    n = D.shape[0]
    sing = 0
    k = 0
    while k < n:
        pr = pair[k]
        for e in range(up_ptr[k], up_ptr[k + 1]):
            z[up_idx[e]] = T[pos_up[e]]
        dk = T[pos_diag[k]]
        dk2 = 0.0
        if pr:
            for e in range(up_ptr[k + 1], up_ptr[k + 2]):
                y[up_idx[e]] = T[pos_up[e]]
            dk2 = T[pos_diag[k + 1]]
        s = sched_ptr[k]
        d2 = sched_ptr[k + 1] - s           # row k + 1's entry of the same column
        while s < sched_ptr[k + 1]:
            w = run_len[s]
            a0 = sched_col[s]
            a1 = a0 + w - 1
            nsh = sched_slot[s + w - 1] - Lp[a1]    # shared rows below the run, above row k
            _one_run(z, y, pr, Lx, Lp, Li, a0, w, nsh, Lp[a1])
            dk = _one_entries(z, s, a0, w, sched_slot, Lx, Dinv, dk)
            if pr:
                _one_run_row(y, k, Lx, Lp, a0, w, nsh)
                dk2 = _one_entries(y, s + d2, a0, w, sched_slot, Lx, Dinv, dk2)
            s += w
        r = _end_row(k, dk, T[pos_diag[k]], stop_tol, D, Dinv)
        if r != 2 and pr:
            # row k + 1's last entry: column k alone (L[k + 1, k], column k's first entry)
            sing = max(sing, r)
            dk2 = _one_entries(y, sched_ptr[k + 2] - 1, k, 1, sched_slot, Lx, Dinv, dk2)
            r = _end_row(k + 1, dk2, T[pos_diag[k + 1]], stop_tol, D, Dinv)
        if r == 2:
            for i in range(n):
                z[i] = 0.0
                y[i] = 0.0
            return 2
        sing = max(sing, r)
        k += 2 if pr else 1
    return sing


@njit(cache=True)
def _one_ldu(T, up_ptr, up_idx, pos_up, pos_lo, pos_diag, Lp, Li, sched_ptr, sched_col,
             sched_slot, stop_tol, z, w, Lx, Ux, D, Dinv):
    """L D U of one matrix of symmetric pattern, scalar, column by column (the operations and
    order of :func:`_numeric`'s loops for few points): z, w (n,) zeros; Lx, Ux (nnz_L,), D,
    Dinv (n,) outputs. ``stop_tol`` and the return value as in :func:`_one_fused`."""
    n = D.shape[0]
    sing = 0
    for k in range(n):
        for e in range(up_ptr[k], up_ptr[k + 1]):
            z[up_idx[e]] = T[pos_up[e]]
            w[up_idx[e]] = T[pos_lo[e]]
        dk = T[pos_diag[k]]
        for s in range(sched_ptr[k], sched_ptr[k + 1]):
            c = sched_col[s]
            slot = sched_slot[s]
            zc = z[c]
            for j in range(Lp[c], slot):
                z[Li[j]] -= Lx[j] * zc
            wc = w[c]
            for j in range(Lp[c], slot):
                w[Li[j]] -= Ux[j] * wc
            u = zc * Dinv[c]
            Ux[slot] = u
            Lx[slot] = wc * Dinv[c]
            dk -= wc * u
            w[c] = 0.0
            z[c] = 0.0
        r = _end_row(k, dk, T[pos_diag[k]], stop_tol, D, Dinv)
        if r == 2:
            for i in range(n):
                z[i] = 0.0
                w[i] = 0.0
            return 2
        sing = max(sing, r)
    return sing


@njit(cache=True)
def _numeric_lanes(vals, rows, offset, nd, shift, up_ptr, up_idx, pos_up, pos_lo, pos_diag, Lp, Li,
                   sched_ptr, sched_col, sched_slot, run_len, pair, symmetric, stop_tol, Lx, Ux,
                   D, Dinv, singular, stopped, pivot_scale):
    """:func:`_numeric` for a few points, one point at a time with the scalar kernels
    (:func:`_one_fused`, :func:`_one_ldu`) on a contiguous copy of each point's row of the
    point-major ``vals`` (its ``nd`` data from ``offset``, ``shift[p]`` added to the diagonal where
    nonzero); the factors are written to the (entry, point) outputs, the |diagonal| to
    ``pivot_scale`` (n, npts). ``stop_tol`` > 0: a point stops at its first pivot
    D_k ≤ stop_tol |A_kk| (see :func:`_one_fused`; ``stopped`` marked) and its D is NaN from
    row k on. Faster per point than the loops over points below FEW_LANES (500 fibrils,
    ``benchmarks/bench_ldl.py --few``): the data of one point are contiguous, the supernode
    runs are fused and a node's two rows are factorised together (:func:`_one_fused`)."""
    n = D.shape[0]
    nnz = Lx.shape[0]
    T = np.empty(nd)
    z = np.zeros(n)
    wz = np.zeros(n)
    lx = np.empty(nnz)
    ux = np.empty(nnz)
    d = np.empty(n)
    dinv = np.empty(n)
    for p in range(rows.shape[0]):
        row = rows[p]
        for e in range(nd):
            T[e] = vals[row, offset + e]
        if shift[p] != 0.0:
            for i in range(n):
                T[pos_diag[i]] += shift[p]
        for i in range(n):
            pivot_scale[i, p] = abs(T[pos_diag[i]])
        if symmetric:
            sg = _one_fused(T, up_ptr, up_idx, pos_up, pos_diag, Lp, Li, sched_ptr, sched_col,
                            sched_slot, run_len, pair, stop_tol, z, wz, lx, d, dinv)
        else:
            sg = _one_ldu(T, up_ptr, up_idx, pos_up, pos_lo, pos_diag, Lp, Li, sched_ptr,
                          sched_col, sched_slot, stop_tol, z, wz, lx, ux, d, dinv)
        singular[p] = sg == 1
        stopped[p] = sg == 2
        for j in range(nnz):
            Lx[j, p] = lx[j]
        if not symmetric:
            for j in range(nnz):
                Ux[j, p] = ux[j]
        for i in range(n):
            D[i, p] = d[i]
            Dinv[i, p] = dinv[i]


@njit(cache=True)
def _solve(q, Lp, Li, Lx, Ux, Dinv, rhs, out):
    """Solve for every point of the factorisation: rhs, out (k, n, m) in the original
    (unpermuted) order; Lx, Ux (nnz_L, k), Dinv (n, k)."""
    n = Dinv.shape[0]
    k = rhs.shape[0]
    m = rhs.shape[2]
    y = np.empty((n, m, k))
    for i in range(n):
        qi = q[i]
        for p in range(k):
            for r in range(m):
                y[i, r, p] = rhs[p, qi, r]
    few = k < FEW_SOLVE
    for c in range(n):
        if few:
            for r in range(m):
                for p in range(k):
                    yc = y[c, r, p]
                    for j in range(Lp[c], Lp[c + 1]):
                        y[Li[j], r, p] -= Lx[j, p] * yc
        else:
            for j in range(Lp[c], Lp[c + 1]):
                i = Li[j]
                for r in range(m):
                    _axpy_t(y, i, r, Lx, j, c, k)
    for i in range(n):
        for r in range(m):
            for p in range(k):
                y[i, r, p] *= Dinv[i, p]
    for c in range(n - 1, -1, -1):
        if few:
            for r in range(m):
                for p in range(k):
                    acc = y[c, r, p]
                    for j in range(Lp[c], Lp[c + 1]):
                        acc -= Ux[j, p] * y[Li[j], r, p]
                    y[c, r, p] = acc
        else:
            for j in range(Lp[c], Lp[c + 1]):
                i = Li[j]
                for r in range(m):
                    _axpy_t(y, c, r, Ux, j, i, k)
    for i in range(n):
        qi = q[i]
        for p in range(k):
            for r in range(m):
                out[p, qi, r] = y[i, r, p]


@njit(cache=True)
def _solve_lanes(q, Lp, Li, Lx, Ux, Dinv, lanes, rhs, out):
    """:func:`_solve` for a few points, one at a time: point p of rhs, out (k, n, m) with the
    factors of lane ``lanes[p]`` (no copy of the factors), its right-hand sides contiguous
    (n, m), so that the innermost loop runs over them. The operations and their order are
    those of :func:`_solve`'s loops for few points (the same bits, tested)."""
    n = Dinv.shape[0]
    m = rhs.shape[2]
    y = np.empty((n, m))
    for p in range(lanes.shape[0]):
        lane = lanes[p]
        for i in range(n):
            qi = q[i]
            for r in range(m):
                y[i, r] = rhs[p, qi, r]
        if m == 1:          # one right-hand side: column c's value held in a register
            for c in range(n):
                yc = y[c, 0]
                for j in range(Lp[c], Lp[c + 1]):
                    y[Li[j], 0] -= Lx[j, lane] * yc
            for i in range(n):
                y[i, 0] *= Dinv[i, lane]
            for c in range(n - 1, -1, -1):
                acc = y[c, 0]
                for j in range(Lp[c], Lp[c + 1]):
                    acc -= Ux[j, lane] * y[Li[j], 0]
                y[c, 0] = acc
        else:               # several: the loop over them innermost (contiguous)
            for c in range(n):
                for j in range(Lp[c], Lp[c + 1]):
                    i = Li[j]
                    a = Lx[j, lane]
                    for r in range(m):
                        y[i, r] -= a * y[c, r]
            for i in range(n):
                d = Dinv[i, lane]
                for r in range(m):
                    y[i, r] *= d
            for c in range(n - 1, -1, -1):
                for j in range(Lp[c], Lp[c + 1]):
                    i = Li[j]
                    u = Ux[j, lane]
                    for r in range(m):
                        y[c, r] -= u * y[i, r]
        for i in range(n):
            qi = q[i]
            for r in range(m):
                out[p, qi, r] = y[i, r]


class BatchedLDL:
    """The factorisations of many points' matrices of one pattern (see the module docstring).

    Args:
        sym: the shared :class:`Symbolic` analysis.
        vals: (·, ·) point-major data; the matrix entries sit at ``offset + data_map``.
        offset: where the block's data start in each row of ``vals``.
        symmetric: LDLᵀ (True) or LDU (False).
        rows: (npts,) the rows of ``vals`` to factorise (default all): no copy is made.
        shift: (npts,) added to each matrix's diagonal (default none).
        stop_tol: > 0: where only positive definiteness matters (a shift search), a batch of
            fewer than FEW_LANES points stops each point's factorisation at its first pivot
            D_k ≤ stop_tol |A_kk|: that point is then ``stopped`` (its factorisation void: its
            solutions NaN, ``negative_pivots`` −1). An indefinite start usually shows it within
            the first few per cent of the rows (a sweep's slowest points, whose shift search
            fails every other factorisation). Larger batches ignore it.

    Attributes:
        singular: (npts,) bool, an exactly zero pivot (the factorisation of that point is void).
        stopped: (npts,) bool, stopped at a non-positive pivot (``stop_tol``).
    """

    def __init__(self, sym: Symbolic, vals: np.ndarray, offset: int = 0, symmetric: bool = True,
                 rows=None, shift=None, stop_tol: float = 0.0):
        rows = (np.arange(vals.shape[0]) if rows is None
                else np.ascontiguousarray(rows, dtype=np.int64))
        npts = len(rows)
        shift = np.zeros(npts) if shift is None else np.ascontiguousarray(shift, np.float64)
        self.sym, self.n, self.npts, self.symmetric = sym, sym.n, npts, bool(symmetric)
        # lanes beyond npts: copies of the first point (each lane's arithmetic is its own, so
        # the padding changes no bit of the others; it is dropped from every result)
        self.lanes = npad = padded_lanes(npts)
        nnz = sym.nnz_L
        self._Lx = np.empty((nnz, npad))
        self._Ux = self._Lx if symmetric else np.empty((nnz, npad))
        self._D = np.empty((sym.n, npad))
        self._Dinv = np.empty((sym.n, npad))
        singular = np.zeros(npad, np.bool_)
        self.stopped = np.zeros(npts, np.bool_)
        if 0 < npts < FEW_LANES and sym.n:
            # few points: one at a time, each point's data contiguous (no entry-major copy)
            self.pivot_scale = np.empty((sym.n, npts))
            _numeric_lanes(vals, rows, offset, sym.n_data, shift, sym.up_ptr, sym.up_idx,
                           sym.pos_up, sym.pos_lo, sym.pos_diag, sym.Lp, sym.Li,
                           sym.sched_ptr, sym.sched_col, sym.sched_slot, sym.run_len, sym.pair,
                           self.symmetric, float(stop_tol), self._Lx, self._Ux, self._D,
                           self._Dinv, singular, self.stopped, self.pivot_scale)
        elif npts and sym.n:
            nnz = sym.n_data
            # the points' data entry-major (one copy, 0.08 ms per 500-fibril point: reading the
            # point-major rows in place costs 1 ms per point in cache misses, measured)
            T = np.empty((nnz, npad))
            T[:, :npts] = vals[rows, offset:offset + nnz].T
            if np.any(shift):
                T[sym.pos_diag, :npts] += shift[None, :]
            T[:, npts:] = T[:, :1]
            self.pivot_scale = np.abs(T[sym.pos_diag, :npts])   # (n, npts): |A_ii|, factor order
            if self.symmetric:
                _numeric_fused(T, sym.up_ptr, sym.up_idx, sym.pos_up, sym.pos_diag, sym.Lp,
                               sym.Li, sym.sched_ptr, sym.sched_col, sym.sched_slot,
                               sym.run_len, self._Lx, self._D, self._Dinv, singular)
            else:
                _numeric(T, sym.up_ptr, sym.up_idx, sym.pos_up, sym.pos_lo, sym.pos_diag,
                         sym.Lp, sym.Li, sym.sched_ptr, sym.sched_col, sym.sched_slot,
                         self.symmetric, self._Lx, self._Ux, self._D, self._Dinv, singular)
        else:
            self.pivot_scale = np.zeros((sym.n, npts))
        self.singular = singular[:npts]
        self._void = self.singular | self.stopped       # no solution: NaN in every solve
        # the factors of the batch's own points (views without the padding)
        self.Lx, self.Ux = self._Lx[:, :npts], self._Ux[:, :npts]
        self.D, self.Dinv = self._D[:, :npts], self._Dinv[:, :npts]

    def solve(self, rhs: np.ndarray, lanes=None) -> np.ndarray:
        """Solve A x = rhs for the points ``lanes`` (default all): rhs (k, n) or (k, n, m)."""
        shape = rhs.shape
        k = self.npts if lanes is None else len(lanes)
        if k < FEW_SOLVE:       # one point at a time, on the factors in place
            sel = (np.arange(k, dtype=np.int64) if lanes is None
                   else np.ascontiguousarray(lanes, dtype=np.int64))
            m = 1 if rhs.ndim == 2 else rhs.shape[2]
            r = np.ascontiguousarray(rhs.reshape(k, self.n, m), dtype=np.float64)
            out = np.empty_like(r)
            if self.n and k:
                _solve_lanes(self.sym.q, self.sym.Lp, self.sym.Li, self._Lx, self._Ux,
                             self._Dinv, sel, r, out)
            out[self._void[sel]] = np.nan
            return out.reshape(shape)
        if lanes is None or (len(lanes) == self.npts and np.array_equal(lanes, np.arange(self.npts))):
            lanes = slice(None)
            Lx, Ux, Dinv = self._Lx, self._Ux, self._Dinv
            k = self.npts
        else:       # a subset: its columns copied (cheaper than the solve itself)
            lanes = np.asarray(lanes, np.int64)
            Lx = np.ascontiguousarray(self._Lx[:, lanes])
            Ux = Lx if self.symmetric else np.ascontiguousarray(self._Ux[:, lanes])
            Dinv = np.ascontiguousarray(self._Dinv[:, lanes])
            k = len(lanes)
        kp = Dinv.shape[1]                   # k, or the padded lanes of the whole batch
        m = 1 if rhs.ndim == 2 else rhs.shape[2]
        r = np.empty((kp, self.n, m))
        r[:k] = rhs.reshape(k, self.n, m)
        if kp > k:
            r[k:] = r[:1]
        out = np.empty_like(r)
        if self.n and k:
            _solve(self.sym.q, self.sym.Lp, self.sym.Li, Lx, Ux, Dinv, r, out)
        out = out[:k]
        out[self._void[lanes]] = np.nan
        return out.reshape(shape)

    def negative_pivots(self) -> np.ndarray:
        """(npts,) non-positive entries of D (−1 for a singular or stopped point or non-finite
        values); a pivot D_i is positive above ``equilibrium.PIVOT_TOL`` times its own row's |A_ii| (a
        floppy mode's pivot is round-off of either sign, see PIVOT_TOL). For a symmetric matrix: its
        negative and zero eigenvalues (Sylvester). For the LDU of a non-symmetric one: zero when
        every leading principal minor (in the fill-reducing order) is positive; for the chord
        model's nearly symmetric Jacobian this is the stability test used
        (``docs/theory.md`` §6)."""
        from .equilibrium import PIVOT_TOL
        neg = np.sum(self.D <= PIVOT_TOL * self.pivot_scale, axis=0).astype(int)
        neg[self.singular | ~np.all(np.isfinite(self.D), axis=0)] = -1
        return neg

"""Compiled (numba) assembly of network forces and stiffness into a fixed sparse pattern.

The same mechanics as :meth:`.equilibrium.NetworkMechanics._evaluate_numpy` (the reference),
written as loops over points and elements: segment forces of the exponential (eq. 14-15, with
the cap continuation and the compression barrier) or linear law, and the angular pairs, either
energy-based (linear spring plus crossing barrier, through ``M ∇θ`` and
``M' ∇θ⊗∇θ + M ∇∇θ``) or the paper's chord force (eq. 16, with a smoothed sign and the crossing
barrier through its energy). Stiffness entries go straight into the data arrays of the four
blocks (ii, ib, bi, bb) of a fixed CSR pattern (``dst`` maps each local entry to its position),
in the same order as the reference's sparse sums, so the two agree to round-off.

Only the built-in laws are compiled (:func:`law_params` says which); any other law object runs
on the reference path. Import this module only through :mod:`.backend` (which sets numba's
cache folder first).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .laws import AngularSpring, ExponentialLaw, LinearLaw

__all__ = ["law_params", "assemble", "step_scale"]

TWO_PI = 2.0 * math.pi

#: law kinds
EXP, LIN = 0, 1
#: angular kinds
ANG_NONE, ANG_ENERGY, ANG_CHORD = 0, 1, 2


def law_params(law, angular, rotation: str, barrier_K: float, chord_sign_width: float):
    """The float parameter vector of the compiled kernel, or None if a law is not built in.

    Layout: [law kind, α or k, β, λ_b, barrier scale, angular kind, K, K_b, chord width].
    """
    if type(law) is ExponentialLaw:
        lp = [EXP, law.alpha, law.beta, law.barrier_stretch, law.barrier_scale * law.alpha]
    elif type(law) is LinearLaw:
        lp = [LIN, law.k, 0.0, 0.0, 0.0]
    else:
        return None
    if rotation == "none" or angular is None:
        ap = [ANG_NONE, 0.0, 0.0, chord_sign_width]
    elif type(angular) is AngularSpring:
        Kb = angular.barrier_K if angular.barrier_K is not None else barrier_K
        ap = [ANG_ENERGY if rotation == "energy" else ANG_CHORD, angular.K, float(Kb or 0.0),
              chord_sign_width]
    else:
        return None
    return np.array(lp + ap, dtype=np.float64)


@njit(cache=True)
def _segment_law(kind, a, b, lb, bs, lam, lc):
    """(f, df/dλ) of the segment law at stretch λ with cap λc (inf: none)."""
    if kind == EXP:
        le = lam if lam < lc else lc
        e = math.exp(b * 0.5 * (le * le - 1.0))
        f = a * (e - 1.0)
        df = a * b * le * e
        if lam > lc:
            f = f + df * (lam - le)
        if lb > 0.0 and lam < lb:
            lm = lam if lam > 1e-300 else 1e-300
            r = lb / lm - 1.0
            f += -bs * r * r
            df += 2.0 * bs * r * lb / (lm * lm)
        return f, df
    return a * (lam - 1.0), a


@njit(cache=True)
def _barrier(th, tb, Kb):
    """Crossing-barrier moment and its derivative (energy K_b ln²(θ/θ_b), θ < θ_b)."""
    if tb > 0.0 and th < tb and Kb != 0.0:
        t = th if th > 1e-150 else 1e-150
        lg = math.log(tb / t)
        return -2.0 * Kb * lg / t, 2.0 * Kb * (1.0 + lg) / (t * t)
    return 0.0, 0.0


@njit(cache=True)
def _energy_pair_K(Kp, gth, a0, a1, b0, b1, aa, bb, Me, dMe):
    """Add ``dMe ∇θ⊗∇θ + Me ∇∇θ`` of one angular pair to the local 6 × 6 matrix Kp."""
    for i in range(6):
        for j in range(6):
            Kp[i, j] += dMe * gth[i] * gth[j]
    # dp(v) = (R − 2 (R v) ⊗ v / |v|²) / |v|², R = [[0, −1], [1, 0]];  Haa = −dp(a), Hbb = dp(b)
    Ra0, Ra1 = -a1, a0
    Rb0, Rb1 = -b1, b0
    ha00 = -((0.0 - 2.0 * Ra0 * a0 / aa) / aa)
    ha01 = -((-1.0 - 2.0 * Ra0 * a1 / aa) / aa)
    ha10 = -((1.0 - 2.0 * Ra1 * a0 / aa) / aa)
    ha11 = -((0.0 - 2.0 * Ra1 * a1 / aa) / aa)
    hb00 = (0.0 - 2.0 * Rb0 * b0 / bb) / bb
    hb01 = (-1.0 - 2.0 * Rb0 * b1 / bb) / bb
    hb10 = (1.0 - 2.0 * Rb1 * b0 / bb) / bb
    hb11 = (0.0 - 2.0 * Rb1 * b1 / bb) / bb
    _hess_blocks(Kp, 0, 0, Me * ha00, Me * hb00)
    _hess_blocks(Kp, 0, 1, Me * ha01, Me * hb01)
    _hess_blocks(Kp, 1, 0, Me * ha10, Me * hb10)
    _hess_blocks(Kp, 1, 1, Me * ha11, Me * hb11)


@njit(cache=True)
def _hess_blocks(Kp, i, j, ma, mb):
    """Entry (i, j) of M ∇∇θ's 2 × 2 blocks over (o, m, n): Me Haa at (m, m), Me Hbb at (n, n),
    their sum at (o, o), minus each at (o, m), (m, o) and (o, n), (n, o)."""
    Kp[2 + i, 2 + j] += ma
    Kp[4 + i, 4 + j] += mb
    Kp[i, j] += ma + mb
    Kp[i, 2 + j] -= ma
    Kp[2 + i, j] -= ma
    Kp[i, 4 + j] -= mb
    Kp[4 + i, j] -= mb


@njit(cache=True)
def assemble(x, cap, theta_ref, seg, L0, tri, theta0, tb, degenerate, seg_dst, tri_dst, prm,
             need_K, g, K, T, theta, valid):
    """Internal forces and stiffness of many points (the compiled twin of the reference).

    Args:
        x: (n, N, 2) positions; cap: (n,) stretch caps (inf: none); theta_ref: (n, t)
            reference angles for unwrapping; seg (m, 2), L0 (m,); tri (t, 3), theta0 (t,),
            tb (t,) barrier angles, degenerate (t,) bool; seg_dst (m, 16), tri_dst (t, 36)
            positions of the local entries in K's rows (−1: none); prm: :func:`law_params`.
        need_K: fill K.
        g (n, ndof), K (n, nnz), T (n, m), theta (n, t), valid (n,): outputs, overwritten
            (K only where need_K).
    """
    n = x.shape[0]
    m = seg.shape[0]
    nt = tri.shape[0]
    kind = int(prm[0])
    a_, b_, lb, bs = prm[1], prm[2], prm[3], prm[4]
    akind = int(prm[5])
    Ksp, Kb, w = prm[6], prm[7], prm[8]
    Kp = np.empty((6, 6))
    ks = np.empty(4)
    gth = np.empty(6)
    gl = np.empty(6)
    for p in range(n):
        for i in range(g.shape[1]):
            g[p, i] = 0.0
        if need_K:
            for i in range(K.shape[1]):
                K[p, i] = 0.0
        lc = cap[p]
        for s in range(m):
            i0, i1 = seg[s, 0], seg[s, 1]
            d0 = x[p, i1, 0] - x[p, i0, 0]
            d1 = x[p, i1, 1] - x[p, i0, 1]
            ell = math.sqrt(d0 * d0 + d1 * d1)
            es = ell if ell > 1e-300 else 1e-300
            e0, e1 = d0 / es, d1 / es
            lam = ell / L0[s]
            f, df = _segment_law(kind, a_, b_, lb, bs, lam, lc)
            T[p, s] = f
            g[p, 2 * i0] += -f * e0
            g[p, 2 * i0 + 1] += -f * e1
            g[p, 2 * i1] += f * e0
            g[p, 2 * i1 + 1] += f * e1
            if need_K:
                c1 = df / L0[s]
                c2 = f / es
                e00, e01, e11 = e0 * e0, e0 * e1, e1 * e1
                ks[0] = c1 * e00 + c2 * (1.0 - e00)
                ks[1] = c1 * e01 + c2 * (0.0 - e01)
                ks[2] = ks[1]
                ks[3] = c1 * e11 + c2 * (1.0 - e11)
                for r in range(4):
                    for c in range(4):
                        pos = seg_dst[s, 4 * r + c]
                        if pos >= 0:
                            v = ks[2 * (r % 2) + c % 2]
                            if (r < 2) != (c < 2):
                                v = -v
                            K[p, pos] += v
        ok = True
        if akind != ANG_NONE:
            for t in range(nt):
                o, mi, ni = tri[t, 0], tri[t, 1], tri[t, 2]
                a0 = x[p, mi, 0] - x[p, o, 0]
                a1 = x[p, mi, 1] - x[p, o, 1]
                b0 = x[p, ni, 0] - x[p, o, 0]
                b1 = x[p, ni, 1] - x[p, o, 1]
                ang = math.atan2(a0 * b1 - a1 * b0, a0 * b0 + a1 * b1)
                if ang < 0:
                    ang += TWO_PI
                ref = theta_ref[p, t]
                th = ref + ((ang - ref + math.pi) % TWO_PI) - math.pi
                theta[p, t] = th
                if not ((th > 0.0 and th < TWO_PI) or degenerate[t]):
                    ok = False
                aa = a0 * a0 + a1 * a1
                bb = b0 * b0 + b1 * b1
                pa0, pa1 = -a1 / aa, a0 / aa
                pb0, pb1 = -b1 / bb, b0 / bb
                gth[0] = pa0 - pb0
                gth[1] = pa1 - pb1
                gth[2] = -pa0
                gth[3] = -pa1
                gth[4] = pb0
                gth[5] = pb1
                th0 = theta0[t]
                if akind == ANG_ENERGY:
                    Mb, dMb = _barrier(th, tb[t], Kb)
                    Me = Ksp * (th - th0) + Mb
                    dMe = Ksp + dMb
                    for i in range(6):
                        gl[i] = Me * gth[i]
                    if need_K:
                        for i in range(6):
                            for j in range(6):
                                Kp[i, j] = 0.0
                        _energy_pair_K(Kp, gth, a0, a1, b0, b1, aa, bb, Me, dMe)
                else:
                    # chord force (eq. 16): B = M g_s c along the chord m -> n
                    M = Ksp * (th - th0)
                    dM = Ksp
                    if w > 0:
                        gs = math.tanh((math.pi - th) / w)
                        dgs = -(1.0 - gs * gs) / w
                    else:
                        gs = 1.0 if th < math.pi else -1.0
                        dgs = 0.0
                    c0 = x[p, ni, 0] - x[p, mi, 0]
                    c1_ = x[p, ni, 1] - x[p, mi, 1]
                    lch = math.sqrt(c0 * c0 + c1_ * c1_)
                    if lch < 1e-300:
                        lch = 1e-300
                    u0, u1 = c0 / lch, c1_ / lch
                    Bm = M * gs
                    gl[0] = 0.0
                    gl[1] = 0.0
                    gl[2] = -Bm * u0
                    gl[3] = -Bm * u1
                    gl[4] = Bm * u0
                    gl[5] = Bm * u1
                    if need_K:
                        for i in range(6):
                            for j in range(6):
                                Kp[i, j] = 0.0
                        cf = gs * dM + dgs * M
                        ks[0] = (1.0 - u0 * u0) / lch       # (I − c ⊗ c) / |chord|
                        ks[1] = (0.0 - u0 * u1) / lch
                        ks[2] = ks[1]
                        ks[3] = (1.0 - u1 * u1) / lch
                        for r in range(2):
                            ur = u0 if r == 0 else u1
                            for c in range(6):
                                v = cf * ur * gth[c]
                                if c >= 2 and c < 4:
                                    v -= Bm * ks[2 * r + c - 2]
                                elif c >= 4:
                                    v += Bm * ks[2 * r + c - 4]
                                Kp[2 + r, c] = -v
                                Kp[4 + r, c] = v
                    Mb, dMb = _barrier(th, tb[t], Kb)
                    if Mb != 0.0 or dMb != 0.0:
                        for i in range(6):
                            gl[i] += Mb * gth[i]
                        if need_K:
                            _energy_pair_K(Kp, gth, a0, a1, b0, b1, aa, bb, Mb, dMb)
                for i in range(3):
                    node = tri[t, i]
                    g[p, 2 * node] += gl[2 * i]
                    g[p, 2 * node + 1] += gl[2 * i + 1]
                if need_K:
                    for i in range(6):
                        for j in range(6):
                            pos = tri_dst[t, 6 * i + j]
                            if pos >= 0:
                                K[p, pos] += Kp[i, j]
        valid[p] = ok
        if not ok:
            for i in range(g.shape[1]):
                g[p, i] = np.nan


@njit(cache=True)
def step_scale(x, dx, fdofs, seg, L0, tri, degenerate, theta, max_step, max_rotation,
               max_dstretch, max_gap_closure, tb, kink_landing, kink_out, out):
    """Largest factor ≤ 1 keeping each point's step within the trust limits (per point): the
    compiled twin of ``equilibrium._step_scale``.

    x (n, ndof) positions, dx (n, nf) step on the free dofs ``fdofs``; tri (t, 3) angular
    pairs (empty: no gap limit), theta (n, t) their angles at x; tb (t,) barrier angles and
    kink_landing (0: off) for the barrier-kink limit, on crossings into the barrier and, with
    kink_out, out of it too; out (n,).
    """
    n = x.shape[0]
    ndof = x.shape[1]
    u = np.zeros(ndof)
    for p in range(n):
        mx = 0.0
        for k in range(dx.shape[1]):
            v = abs(dx[p, k])
            if v > mx:
                mx = v
        for k in range(ndof):
            u[k] = 0.0
        for k in range(fdofs.shape[0]):
            u[fdofs[k]] = dx[p, k]
        r = 0.0
        q = 0.0
        for s in range(seg.shape[0]):
            i0, i1 = seg[s, 0], seg[s, 1]
            d0 = x[p, 2 * i1] - x[p, 2 * i0]
            d1 = x[p, 2 * i1 + 1] - x[p, 2 * i0 + 1]
            e0 = u[2 * i1] - u[2 * i0]
            e1 = u[2 * i1 + 1] - u[2 * i0 + 1]
            ll = d0 * d0 + d1 * d1
            lls = ll if ll > 1e-300 else 1e-300
            rot = abs(d0 * e1 - d1 * e0) / lls
            dl = abs(d0 * e0 + d1 * e1) / math.sqrt(lls) / L0[s]
            if rot > r:
                r = rot
            if dl > q:
                q = dl
        sc = 1.0
        if mx > max_step:
            sc = max_step / (mx if mx > 1e-300 else 1e-300)
        if r > max_rotation:
            v = max_rotation / (r if r > 1e-300 else 1e-300)
            if v < sc:
                sc = v
        if q > max_dstretch:
            v = max_dstretch / (q if q > 1e-300 else 1e-300)
            if v < sc:
                sc = v
        if max_gap_closure > 0.0 or kink_landing > 0.0:
            for t in range(tri.shape[0]):
                if degenerate[t]:
                    continue
                o, mi, ni = tri[t, 0], tri[t, 1], tri[t, 2]
                a0 = x[p, 2 * mi] - x[p, 2 * o]
                a1 = x[p, 2 * mi + 1] - x[p, 2 * o + 1]
                b0 = x[p, 2 * ni] - x[p, 2 * o]
                b1 = x[p, 2 * ni + 1] - x[p, 2 * o + 1]
                da0 = u[2 * mi] - u[2 * o]
                da1 = u[2 * mi + 1] - u[2 * o + 1]
                db0 = u[2 * ni] - u[2 * o]
                db1 = u[2 * ni + 1] - u[2 * o + 1]
                aa = a0 * a0 + a1 * a1
                bb = b0 * b0 + b1 * b1
                dth = ((b0 * db1 - b1 * db0) / (bb if bb > 1e-300 else 1e-300)
                       - (a0 * da1 - a1 * da0) / (aa if aa > 1e-300 else 1e-300))
                th = theta[p, t]
                if kink_landing > 0.0 and tb[t] > 0.0 and dth != 0.0:
                    # the step may carry the pair across θ_b only by kink_landing θ_b
                    if th > tb[t]:
                        land = tb[t] * (1.0 - kink_landing)
                        if th + dth < land:
                            v = (land - th) / dth
                            if v < sc:
                                sc = v
                    elif kink_out and th < tb[t]:
                        land = tb[t] * (1.0 + kink_landing)
                        if th + dth > land:
                            v = (land - th) / dth
                            if v < sc:
                                sc = v
                if max_gap_closure <= 0.0:
                    continue
                gap = th if dth < 0 else TWO_PI - th
                if gap <= 0.0:
                    continue
                adt = abs(dth)
                v = max_gap_closure * gap / (adt if adt > 1e-300 else 1e-300)
                if v < sc:
                    sc = v
        out[p] = sc

"""Seeded fibrillogenesis generator of fibril networks (micromeshes) in the unit-square RVE.

The model (Chandran & Barocas' "micromesh", after the collagen-gel fibrillogenesis generator):

* ``n_fibrils`` nucleation sites are drawn uniformly in the unit square, all at time 0.
* Each fibril is a straight line through its site; it grows from both tips at the same fixed
  rate (1 RVE length per unit time), so at time ``t`` a tip that is still growing is at distance
  ``t`` from its site.
* Fibril directions are axial (θ and θ + π are the same fibril) and follow the axial von Mises
  law with density ``p(θ) = exp(κ cos 2(θ − μ)) / (π I0(κ))`` on ``θ ∈ [0, π)``; equivalently
  ``2θ ~ VonMises(2μ, κ)``, and θ is half of that angle. ``κ = 0`` is isotropic (uniform θ).
  This is the convention of the small-angle light scattering fits the paper's scene parameters
  come from (κ = 0.832 / 1.51 for normal / wound skin, κ = 0.3 for the cross-loaded gel).
* A growing tip stops when it reaches a point already covered by another fibril (a crosslink
  node is created there; it splits the fibril that was hit, so it typically joins three
  segments) or the RVE edge (a boundary node, with the edge coordinate set to exactly 0.0 or
  1.0).

Algorithm (exact and event-driven; there is no step size). Two fibril lines ``A`` and ``B``
cross at most once, at a point ``q`` that tip ``a`` of ``A`` reaches at time ``t_a = |q − p_A|``
and tip ``b`` of ``B`` at ``t_b = |q − p_B|``. If ``t_a > t_b``, tip ``a`` is stopped at ``q``
exactly when (i) ``a`` is still growing at ``t_a`` and (ii) ``b`` did reach ``q`` (``b`` had not
stopped before ``t_b``); otherwise ``A`` passes and nothing happens at ``q``. All candidate
crossings are computed at once with numpy (O(n²) line pairs, vectorised; ~0.6 M pairs at 1130
fibrils), then resolved in time order with a heap, in the manner of Dijkstra's algorithm: when the
earliest pending candidate of a tip is popped at time ``T``, every tip whose stop time is below
``T`` is already final, so condition (ii) can be decided. A tip examines its candidates in time
order until the first valid one, so the Python-level work is a few heap operations per tip.
Compared with stepping all tips by a growth increment, this is exact (no tip overshoots or
misses a thin gap, no mutual-crossing artefacts within one step), independent of a step size
and faster.

Nucleation points on existing fibrils: all sites nucleate at time 0, when every fibril has zero
length, so no site lies on a fibril when it nucleates; later a tip that reaches another fibril's
site finds it already covered (a fibril covers its own site from ``t = 0``) and stops there like
at any other crossing (a crosslink in the middle of the hit fibril). Ties (two tips reaching the
same point at the same instant, a tip hitting another tip's end point exactly, a corner) have
probability zero; they are resolved deterministically by the ordering ``(time, tip id)``.

Output topology: node ``2 f + s`` is where tip ``s`` (0: towards −d, 1: towards +d) of fibril
``f`` stopped; a crosslink node is the stopped tip's node, inserted into the hit fibril. Each
fibril is split at the nodes lying on it, in order along the fibril, into straight segments
(``fibril`` holds the fibril id per segment; a fibril's nucleation site is not a node). The
network is *not* cleaned: components with no path to the boundary and free ends (only with a
growth time limit) are kept; use :func:`fe2_dolfinx.micro.clean.clean_network`.

Determinism: the random numbers come from ``numpy.random.default_rng(seed)`` (PCG64): first the
sites (``rng.random((n, 2))``), then one uniform per fibril (``rng.random(n)``) mapped to θ by
the inverse of the axial von Mises CDF, computed here (so the result does not depend on the
numpy version's ``Generator.vonmises`` algorithm). Sorting uses explicit tie-breakers, no set or
dict order matters. The same seed gives the same topology and, up to the last-bit differences
that some platforms' ``cos``/``sin``/``exp`` may show, the same coordinates on any machine; meta
``topology_sha1`` fingerprints the topology.

Pure numpy; never imports dolfinx, petsc4py or mpi4py.
"""
from __future__ import annotations

import hashlib
import heapq
import logging
import math

import numpy as np

from ..errors import InputError
from .network import Network

log = logging.getLogger(__name__)

__all__ = ["generate_network", "sample_axial_vonmises", "axial_vonmises_cdf", "GENERATOR_VERSION",
           "KAPPA_MAX", "derived_seed", "SEED_STREAMS", "generate_sample"]

#: bumped whenever the same parameters could give a different network
GENERATOR_VERSION = "fibrillogenesis-1"

#: largest accepted concentration: the CDF series needs ~10 sqrt(κ) terms; at κ = 1e4 the
#: angular spread of θ is already below 0.3 degrees
KAPPA_MAX = 1e4

# Relative size of |cross(d_a, d_b)| below which two fibril lines count as parallel (never meet
# inside the unit square unless |q| ~ 1/den > 1e12, i.e. far outside).
_PARALLEL_TOL = 1e-12


#: streams of :func:`derived_seed`: the draws of a micromesh ensemble within one run, the
#: members of an ensemble of runs, the assignment of elements to the draws of an ensemble, the
#: whole-network samples of a scene
SEED_STREAMS = {"draw": 1, "run": 2, "assign": 3, "sample": 4}


def derived_seed(seed: int, stream: str, index: int) -> int:
    """A generator seed derived from ``seed`` for member ``index`` of a seed stream.

    ``numpy.random.SeedSequence((seed, stream id, index))`` hashed to a 31-bit non-negative
    integer (fits a TOML or JSON integer and :func:`generate_network`'s check). The hash is
    numpy's documented SeedSequence mixing, independent of the numpy version and of the
    platform; distinct ``(seed, stream, index)`` give practically independent seeds (unlike
    ``seed + index``, whose neighbours are another run's seeds).

    Args:
        seed: the base seed (≥ 0), e.g. a region's ``generate.seed``.
        stream: a key of :data:`SEED_STREAMS` ("draw", "run", "assign" or "sample").
        index: the member (≥ 0).

    Raises:
        InputError: an unknown stream or a negative seed / index.
    """
    if stream not in SEED_STREAMS:
        raise InputError(f"derived_seed: stream {stream!r} unknown; expected one of "
                         f"{sorted(SEED_STREAMS)}")
    if int(seed) < 0 or int(index) < 0:
        raise InputError(f"derived_seed: expected seed and index >= 0, got {seed!r}, {index!r}")
    ss = np.random.SeedSequence((int(seed), SEED_STREAMS[stream], int(index)))
    return int(ss.generate_state(1, dtype=np.uint32)[0] >> 1)


# ------------------------------------------------------------------ direction sampling
def _vm_cdf_centered(x: np.ndarray, kappa: float, n_terms: int) -> np.ndarray:
    """CDF of VonMises(0, κ) on [−π, π]: F(x) = 1/2 + x/(2π) + (1/π) Σ_j I_j(κ)/I_0(κ) sin(j x)/j."""
    from scipy.special import ive

    j = np.arange(1, n_terms + 1, dtype=np.float64)
    ratio = ive(j, kappa) / ive(0, kappa)  # scaled Bessel functions: no overflow at large κ
    x = np.asarray(x, dtype=np.float64)
    s = np.sin(np.multiply.outer(x, j)) @ (ratio / j)
    return 0.5 + x / (2 * np.pi) + s / np.pi


def _n_terms(kappa: float) -> int:
    # I_j(κ)/I_0(κ) ≈ exp(−j²/(2κ)) at large κ and κ^j/(2^j j!) at small κ: with this many
    # terms the truncated tail is below 1e-17
    return 30 + int(10 * math.sqrt(max(kappa, 0.0)))


def _unwrapped_cdf(y: np.ndarray, kappa: float, n_terms: int) -> np.ndarray:
    """∫_{−π}^{y} of the 2π-periodic VonMises(0, κ) density, for any real y."""
    k = np.floor((y + np.pi) / (2 * np.pi))
    return k + _vm_cdf_centered(y - 2 * np.pi * k, kappa, n_terms)


def axial_vonmises_cdf(theta, mean_angle_deg: float = 0.0, kappa: float = 0.0) -> np.ndarray:
    """CDF on ``[0, π)`` of the axial von Mises law used by :func:`generate_network`.

    Args:
        theta: array of axial angles (radians; reduced to ``[0, π)``).
        mean_angle_deg: mean direction μ (degrees from the x axis).
        kappa: concentration κ ≥ 0 of ``p(θ) ∝ exp(κ cos 2(θ − μ))``.

    Returns:
        ``P(Θ ≤ θ)`` for ``Θ`` on ``[0, π)``, same shape as ``theta``.
    """
    mu = math.radians(mean_angle_deg)
    th = np.mod(np.asarray(theta, dtype=np.float64), np.pi)
    if kappa == 0:
        return th / np.pi
    nt = _n_terms(kappa)
    # ψ = 2Θ − 2μ (mod 2π) ~ VonMises(0, κ): P(0 ≤ 2Θ ≤ 2θ) = H(2θ − 2μ) − H(−2μ)
    out = _unwrapped_cdf(2 * th - 2 * mu, kappa, nt) - _unwrapped_cdf(np.asarray(-2 * mu), kappa, nt)
    return np.clip(out, 0.0, 1.0)


def sample_axial_vonmises(u: np.ndarray, mean_angle_deg: float, kappa: float) -> np.ndarray:
    """Map uniforms ``u ∈ [0, 1)`` to axial von Mises angles θ ∈ [0, π) (inverse CDF).

    Inverts the centred CDF of ``ψ = 2(θ − μ) ~ VonMises(0, κ)`` (vectorised): 12 bisection
    halvings of [−π, π] bracket the root to 1.5e-3, then safeguarded Newton steps converge it
    to machine precision; finally ``θ = (μ + ψ/2) mod π``.

    Args:
        u: (n,) uniforms in [0, 1).
        mean_angle_deg: μ in degrees from the x axis.
        kappa: concentration κ ≥ 0.

    Returns:
        (n,) float64 angles in radians, in ``[0, π)``.
    """
    from scipy.special import ive

    u = np.asarray(u, dtype=np.float64)
    mu = math.radians(mean_angle_deg)
    if kappa == 0:
        psi = 2 * np.pi * u - np.pi
    else:
        if not 0 < kappa <= KAPPA_MAX:
            raise InputError(f"kappa: expected a number in [0, {KAPPA_MAX:g}], got {kappa!r}")
        nt = _n_terms(kappa)
        c = 1.0 / (2 * np.pi * ive(0, kappa))
        psi = np.empty_like(u)
        step = max(1, 2_000_000 // nt)  # bounds the (chunk, n_terms) work array
        for i0 in range(0, len(u), step):
            uc = u[i0:i0 + step]
            lo = np.full_like(uc, -np.pi)
            hi = np.full_like(uc, np.pi)
            for _ in range(12):
                mid = 0.5 * (lo + hi)
                below = _vm_cdf_centered(mid, kappa, nt) < uc
                lo = np.where(below, mid, lo)
                hi = np.where(below, hi, mid)
            x = 0.5 * (lo + hi)
            for _ in range(6):
                f = c * np.exp(kappa * (np.cos(x) - 1.0))  # the density, > 0
                x = np.clip(x - (_vm_cdf_centered(x, kappa, nt) - uc) / f, lo, hi)
            psi[i0:i0 + step] = x
    return np.mod(mu + 0.5 * psi, np.pi)


# ------------------------------------------------------------------ geometry helpers
def _edge_time(p: np.ndarray, d: np.ndarray, size=(1.0, 1.0)) -> np.ndarray:
    """(n,) distance from p (n,2) along unit d (n,2) to the edge of the rectangle
    [0, size[0]] × [0, size[1]] (default the unit square), and whether an x edge is first."""
    a, b = float(size[0]), float(size[1])
    with np.errstate(divide="ignore", invalid="ignore"):
        tx = np.where(d[:, 0] > 0, (a - p[:, 0]) / d[:, 0],
                      np.where(d[:, 0] < 0, -p[:, 0] / d[:, 0], np.inf))
        ty = np.where(d[:, 1] > 0, (b - p[:, 1]) / d[:, 1],
                      np.where(d[:, 1] < 0, -p[:, 1] / d[:, 1], np.inf))
    return np.minimum(tx, ty), tx <= ty


def _crossings(p, d, t_minus, t_plus, chunk=4096):
    """All crossings inside the square of fibril lines i < j.

    Returns arrays (i, j, s, u): the lines cross at ``p_i + s d_i = p_j + u d_j`` with
    ``s ∈ (−t_minus_i, t_plus_i)`` and ``u ∈ (−t_minus_j, t_plus_j)``.
    """
    n = len(p)
    out_i, out_j, out_s, out_u = [], [], [], []
    for i0 in range(0, n, chunk):
        i1 = min(n, i0 + chunk)
        ii = np.arange(i0, i1)[:, None]
        jj = np.arange(n)[None, :]
        rx = p[None, :, 0] - p[i0:i1, None, 0]
        ry = p[None, :, 1] - p[i0:i1, None, 1]
        dix, diy = d[i0:i1, None, 0], d[i0:i1, None, 1]
        djx, djy = d[None, :, 0], d[None, :, 1]
        den = dix * djy - diy * djx
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (rx * djy - ry * djx) / den
            u = (rx * diy - ry * dix) / den
            ok = ((jj > ii) & (np.abs(den) > _PARALLEL_TOL)
                  & (s > -t_minus[i0:i1, None]) & (s < t_plus[i0:i1, None])
                  & (u > -t_minus[None, :]) & (u < t_plus[None, :]))
        a, b = np.nonzero(ok)
        out_i.append(a + i0)
        out_j.append(b)
        out_s.append(s[a, b])
        out_u.append(u[a, b])
    return (np.concatenate(out_i), np.concatenate(out_j), np.concatenate(out_s),
            np.concatenate(out_u))


def _crossings_local(p, d, t_minus, t_plus, reach, size):
    """:func:`_crossings` for lines whose tips reach at most ``reach`` from their sites:
    two such lines can only cross within reach of both if their sites are closer than
    ``2 reach``, so the sites are binned in cells of side ``2 reach`` and each cell is tested
    against its own and the neighbouring cells only (the same crossings, in another order).
    """
    n = len(p)
    h = 2.0 * float(reach)
    nx = max(1, int(math.ceil(float(size[0]) / h)))
    ny = max(1, int(math.ceil(float(size[1]) / h)))
    cx = np.minimum((p[:, 0] / h).astype(np.int64), nx - 1)
    cy = np.minimum((p[:, 1] / h).astype(np.int64), ny - 1)
    cell = cy * nx + cx
    order = np.argsort(cell, kind="stable")
    start = np.searchsorted(cell[order], np.arange(nx * ny + 1))
    out_i, out_j, out_s, out_u = [], [], [], []
    for jy in range(ny):
        for jx in range(nx):
            c = jy * nx + jx
            rows = order[start[c]:start[c + 1]]
            if len(rows) == 0:
                continue
            nb = [order[start[yy * nx + xx]:start[yy * nx + xx + 1]]
                  for yy in range(max(0, jy - 1), min(ny, jy + 2))
                  for xx in range(max(0, jx - 1), min(nx, jx + 2))]
            cols = np.concatenate(nb)
            ii, jj = rows[:, None], cols[None, :]
            rx = p[jj, 0] - p[ii, 0]
            ry = p[jj, 1] - p[ii, 1]
            dix, diy = d[ii, 0], d[ii, 1]
            djx, djy = d[jj, 0], d[jj, 1]
            den = dix * djy - diy * djx
            with np.errstate(divide="ignore", invalid="ignore"):
                s = (rx * djy - ry * djx) / den
                u = (rx * diy - ry * dix) / den
                ok = ((jj > ii) & (np.abs(den) > _PARALLEL_TOL)
                      & (s > -t_minus[ii]) & (s < t_plus[ii])
                      & (u > -t_minus[jj]) & (u < t_plus[jj]))
            a, b = np.nonzero(ok)
            out_i.append(rows[a])
            out_j.append(cols[b])
            out_s.append(s[a, b])
            out_u.append(u[a, b])
    if not out_i:
        z = np.zeros(0)
        return z.astype(np.int64), z.astype(np.int64), z, z
    return (np.concatenate(out_i), np.concatenate(out_j), np.concatenate(out_s),
            np.concatenate(out_u))


def _check_params(n_fibrils, kappa, mean_angle_deg, seed, growth_step, max_steps):
    if isinstance(n_fibrils, bool) or not isinstance(n_fibrils, (int, np.integer)) or n_fibrils < 1:
        raise InputError(f"n_fibrils: expected a positive integer, got {n_fibrils!r}")
    try:
        kappa = float(kappa)
    except (TypeError, ValueError):
        raise InputError(f"kappa: expected a number >= 0, got {kappa!r}") from None
    if not (math.isfinite(kappa) and kappa >= 0):
        raise InputError(f"kappa: expected a finite number >= 0, got {kappa!r}")
    if kappa > KAPPA_MAX:
        raise InputError(f"kappa: expected at most {KAPPA_MAX:g} (angular spread below 0.3 deg "
                         f"already), got {kappa!r}")
    try:
        mean_angle_deg = float(mean_angle_deg)
    except (TypeError, ValueError):
        raise InputError(f"mean_angle_deg: expected a number (degrees), got {mean_angle_deg!r}") from None
    if not math.isfinite(mean_angle_deg):
        raise InputError(f"mean_angle_deg: expected a finite angle in degrees, got {mean_angle_deg!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError(f"seed: expected a non-negative integer, got {seed!r}")
    if growth_step is not None:
        growth_step = float(growth_step)
        if not (math.isfinite(growth_step) and growth_step > 0):
            raise InputError(f"growth_step: expected a positive length (RVE units), got {growth_step!r}")
    if max_steps is not None:
        if isinstance(max_steps, bool) or not isinstance(max_steps, (int, np.integer)) or max_steps < 1:
            raise InputError(f"max_steps: expected a positive integer, got {max_steps!r}")
        if growth_step is None:
            raise InputError("max_steps: expected growth_step as well (the growth time limit is "
                             "growth_step * max_steps), got max_steps alone")
    return int(n_fibrils), kappa, mean_angle_deg, int(seed), growth_step, max_steps


def _grow(p: np.ndarray, d: np.ndarray, size, t_limit: float, reach=None):
    """Grow fibrils from sites p (n, 2) in directions d (n, 2) inside [0, size[0]] × [0,
    size[1]] until they stop at another fibril, the edge or the time ``t_limit`` (the
    algorithm of the module docstring).

    Args:
        reach: None (every line pair is a candidate), or any value: ``t_limit`` is finite and
            only lines whose sites are within ``2 t_limit`` are tested (:func:`_crossings_local`;
            the same network, far less work for a large sample).

    Returns:
        (nodes (2n, 2), segments (m, 2), edge tips (k,), fibril (m,), counts dict).
    """
    n = len(p)
    # tips: id 2f (direction −d), 2f + 1 (direction +d); tip times to the edge
    t_plus, plus_x = _edge_time(p, d, size)
    t_minus, minus_x = _edge_time(p, -d, size)

    # candidate stop events: the later-arriving tip L at time T, the earlier tip E at time tE
    if reach is None:
        ci, cj, cs, cu = _crossings(p, d, t_minus, t_plus)
    else:           # tips reach at most t_limit: only nearby lines can stop each other
        ci, cj, cs, cu = _crossings_local(p, d, np.minimum(t_minus, t_limit),
                                          np.minimum(t_plus, t_limit), t_limit, size)
    tip_i = 2 * ci + (cs > 0)
    tip_j = 2 * cj + (cu > 0)
    ti, tj = np.abs(cs), np.abs(cu)
    i_later = ti > tj  # ties (probability 0): j counts as later
    ev_L = np.where(i_later, tip_i, tip_j)
    ev_E = np.where(i_later, tip_j, tip_i)
    ev_T = np.where(i_later, ti, tj)
    ev_tE = np.where(i_later, tj, ti)
    ev_sE = np.where(i_later, cu, cs)  # signed parameter of the crossing along E's fibril
    keep = ev_T < t_limit
    ev_L, ev_E, ev_T, ev_tE, ev_sE = ev_L[keep], ev_E[keep], ev_T[keep], ev_tE[keep], ev_sE[keep]
    order = np.lexsort((ev_E, ev_T, ev_L))  # by tip, then time, then the other tip
    ev_L, ev_E, ev_T, ev_tE, ev_sE = (a[order] for a in (ev_L, ev_E, ev_T, ev_tE, ev_sE))
    n_tips = 2 * n
    start = np.searchsorted(ev_L, np.arange(n_tips + 1))

    t_edge = np.empty(n_tips)
    t_edge[0::2], t_edge[1::2] = t_minus, t_plus
    E_l, T_l, tE_l = ev_E.tolist(), ev_T.tolist(), ev_tE.tolist()
    start_l, tedge_l = start.tolist(), t_edge.tolist()

    INF = math.inf
    stop = [INF] * n_tips       # final stop time (set once)
    how = [0] * n_tips          # 0 crossing, 1 edge, 2 time limit
    hit = [-1] * n_tips         # event index for crossings
    ptr = start_l[:-1].copy()
    heap = []
    for tip in range(n_tips):
        k = ptr[tip]
        heap.append((T_l[k] if k < start_l[tip + 1] else min(tedge_l[tip], t_limit), tip))
    heapq.heapify(heap)
    n_rejected = 0
    while heap:
        T, tip = heapq.heappop(heap)
        k = ptr[tip]
        if k >= start_l[tip + 1]:  # no crossing left: the edge or the time limit
            stop[tip] = T
            how[tip] = 1 if tedge_l[tip] <= t_limit else 2
            continue
        if stop[E_l[k]] < tE_l[k]:  # the other tip stopped before getting there: pass
            n_rejected += 1
            ptr[tip] = k + 1
            heapq.heappush(heap, (T_l[k + 1] if k + 1 < start_l[tip + 1]
                                  else min(tedge_l[tip], t_limit), tip))
            continue
        stop[tip] = T
        hit[tip] = k

    stop = np.asarray(stop)
    how = np.asarray(how)
    hit = np.asarray(hit)
    fib_of_tip = np.arange(n_tips) // 2
    sign = np.where(np.arange(n_tips) % 2 == 1, 1.0, -1.0)
    dirs = d[fib_of_tip] * sign[:, None]
    nodes = p[fib_of_tip] + stop[:, None] * dirs

    # boundary tips: snap the edge coordinate to exactly 0.0 or 1.0
    edge = np.flatnonzero(how == 1)
    x_first = np.where(np.arange(n_tips) % 2 == 1, plus_x[fib_of_tip], minus_x[fib_of_tip])
    ax = np.where(x_first[edge], 0, 1)
    val = np.where(dirs[edge, ax] > 0, np.asarray(size, float)[ax], 0.0)
    nodes[edge, ax] = val
    np.clip(nodes, 0.0, np.asarray(size, float), out=nodes)

    # nodes on each fibril: its own two tips plus the tips that stopped on it
    xl = np.flatnonzero(how == 0)
    host_tip = ev_E[hit[xl]]
    host_fib = host_tip // 2
    host_s = ev_sE[hit[xl]]
    on_fib = np.concatenate([fib_of_tip, host_fib])
    on_s = np.concatenate([sign * stop, host_s])
    on_node = np.concatenate([np.arange(n_tips), xl])
    o = np.lexsort((on_node, on_s, on_fib))
    on_fib, on_node = on_fib[o], on_node[o]
    same = on_fib[1:] == on_fib[:-1]
    segments = np.column_stack([on_node[:-1][same], on_node[1:][same]])
    fibril = on_fib[:-1][same]

    counts = {"n_crosslinks": int(len(xl)), "n_free_ends": int(np.count_nonzero(how == 2)),
              "n_boundary_tips": int(len(edge)), "n_candidates": int(len(ev_T)),
              "n_passed": int(n_rejected)}
    return nodes, segments, edge, fibril, counts


def generate_network(n_fibrils: int, kappa: float = 0.0, mean_angle_deg: float = 0.0,
                     seed: int = 0, *, growth_step: float | None = None,
                     max_steps: int | None = None) -> Network:
    """Grow a fibril network in the unit square by seeded fibrillogenesis (see module docstring).

    Args:
        n_fibrils: number of nucleated fibrils (≥ 1). The paper uses about 130 to 1130.
        kappa: axial von Mises concentration κ ≥ 0 (0: isotropic).
        mean_angle_deg: mean fibril direction μ, degrees from the x axis (any real; axial, so
            μ and μ + 180 are the same).
        seed: non-negative integer seed of ``numpy.random.default_rng``.
        growth_step: growth per step (RVE lengths). The generator is exact and event driven, so
            this has no effect on its own; with ``max_steps`` it sets a growth time limit.
        max_steps: with ``growth_step``: growth stops at time ``growth_step * max_steps``; tips
            still growing then end free (interior nodes of degree 1, pruned by
            :func:`~fe2_dolfinx.micro.clean.clean_network`).

    Returns:
        The (uncleaned) :class:`Network`: ``nodes`` (2 n_fibrils, 2) in [0, 1]², ``segments``
        (m, 2), ``boundary`` ids of tips that reached the edge, ``fibril`` (m,) fibril id per
        segment, and ``meta`` with the generator version, all parameters, the seed, the axial
        convention, counts and ``topology_sha1``.

    Raises:
        InputError: a parameter out of range (the message names it).
    """
    n, kappa, mean_angle_deg, seed, growth_step, max_steps = _check_params(
        n_fibrils, kappa, mean_angle_deg, seed, growth_step, max_steps)
    t_limit = growth_step * max_steps if max_steps is not None else math.inf
    if growth_step is not None and max_steps is None:
        log.info("growth_step=%g has no effect without max_steps (exact event-driven growth)",
                 growth_step)

    rng = np.random.default_rng(seed)
    p = rng.random((n, 2))
    theta = sample_axial_vonmises(rng.random(n), mean_angle_deg, kappa)
    d = np.column_stack([np.cos(theta), np.sin(theta)])

    nodes, segments, edge, fibril, counts = _grow(p, d, (1.0, 1.0), t_limit)
    meta = {
        "generator": GENERATOR_VERSION,
        "n_fibrils": n,
        "kappa": kappa,
        "mean_angle_deg": mean_angle_deg,
        "seed": seed,
        "growth_step": growth_step,
        "max_steps": max_steps,
        "axial_convention": "p(theta) ~ exp(kappa*cos(2*(theta-mu))) on [0, pi): "
                            "2*theta ~ VonMises(2*mu, kappa)",
        **{k: counts[k] for k in ("n_crosslinks", "n_free_ends", "n_boundary_tips")},
        "topology_sha1": hashlib.sha1(np.ascontiguousarray(segments, dtype="<i8").tobytes()
                                      + np.ascontiguousarray(edge, dtype="<i8").tobytes()).hexdigest(),
    }
    log.debug("generated %d fibrils: %s", n, counts)
    return Network(nodes, segments, edge, fibril, meta)


#: first growth-time limit of :func:`generate_sample`, in mean site spacings (``1/√density``);
#: doubled until no tip reaches it, so the network is the one unlimited growth gives
SAMPLE_REACH0 = 8.0


def generate_sample(size, density: float, kappa: float = 0.0, mean_angle_deg: float = 0.0,
                    seed: int = 0):
    """Grow a fibril network filling the rectangle ``[0, a] × [0, b]`` by the same
    fibrillogenesis law as :func:`generate_network` (the whole-network reference).

    ``n = round(density · a · b)`` sites are drawn uniformly in the rectangle (``rng.random((n,
    2)) · size``, then one uniform per fibril for its direction, as in the unit square); the
    fibrils grow from both tips until they stop at another fibril or at the sample's edge. With
    lengths in averaging lengths and ``density`` the RVE's fibril count, the sample holds the
    RVE's law at the RVE's nucleation density (``docs/theory.md`` §10).

    The growth is computed with a time limit ``T`` (first ``SAMPLE_REACH0 / √density``), which
    lets only lines with sites closer than ``2T`` be tested against each other; if any tip is
    still growing at ``T``, ``T`` is doubled and the growth recomputed. The result is exactly
    the network of unlimited growth (up to ``T`` the growth is the same, and no tip grows
    past it), at a cost about linear in n instead of n².

    Args:
        size: (a, b) sides of the sample (RVE lengths: averaging lengths).
        density: sites per unit area (the RVE's fibril count), > 0.
        kappa, mean_angle_deg, seed: as :func:`generate_network`.

    Returns:
        The uncleaned :class:`~.network.SampleNetwork` (``boundary``: every tip that reached an
        edge), meta as :func:`generate_network`'s plus ``size``, ``density``, ``reach``.

    Raises:
        InputError: a parameter out of range.
    """
    from .network import SampleNetwork
    try:
        a, b = (float(v) for v in size)
    except (TypeError, ValueError):
        raise InputError(f"size: expected two positive lengths (a, b), got {size!r}") from None
    if not (math.isfinite(a) and math.isfinite(b) and a > 0 and b > 0):
        raise InputError(f"size: expected two positive lengths (a, b), got {size!r}")
    try:
        density = float(density)
    except (TypeError, ValueError):
        raise InputError(f"density: expected a positive number, got {density!r}") from None
    if not (math.isfinite(density) and density > 0):
        raise InputError(f"density: expected a positive number (sites per unit area), got "
                         f"{density!r}")
    n = max(1, int(round(density * a * b)))
    n, kappa, mean_angle_deg, seed, _, _ = _check_params(n, kappa, mean_angle_deg, seed,
                                                         None, None)
    rng = np.random.default_rng(seed)
    p = rng.random((n, 2)) * np.array([a, b])
    theta = sample_axial_vonmises(rng.random(n), mean_angle_deg, kappa)
    d = np.column_stack([np.cos(theta), np.sin(theta)])
    reach = SAMPLE_REACH0 / math.sqrt(density)
    while True:
        if 2.0 * reach >= max(a, b) * math.sqrt(2.0):       # every pair is a candidate
            nodes, segments, edge, fibril, counts = _grow(p, d, (a, b), math.inf)
            reach = math.inf
            break
        nodes, segments, edge, fibril, counts = _grow(p, d, (a, b), reach, reach=True)
        if counts["n_free_ends"] == 0:
            break
        log.debug("generate_sample: %d tips still growing at %.3g; doubling the limit",
                  counts["n_free_ends"], reach)
        reach *= 2.0
    meta = {
        "generator": GENERATOR_VERSION,
        "n_fibrils": n,
        "kappa": kappa,
        "mean_angle_deg": mean_angle_deg,
        "seed": seed,
        "size": [a, b],
        "density": density,
        "reach": reach,
        "axial_convention": "p(theta) ~ exp(kappa*cos(2*(theta-mu))) on [0, pi): "
                            "2*theta ~ VonMises(2*mu, kappa)",
        **{k: counts[k] for k in ("n_crosslinks", "n_free_ends", "n_boundary_tips")},
        "topology_sha1": hashlib.sha1(np.ascontiguousarray(segments, dtype="<i8").tobytes()
                                      + np.ascontiguousarray(edge, dtype="<i8").tobytes()).hexdigest(),
    }
    log.debug("generated a %g x %g sample with %d fibrils: %s", a, b, n, counts)
    return SampleNetwork(nodes, segments, edge, fibril, meta, (a, b))

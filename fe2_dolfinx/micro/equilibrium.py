"""Network equilibrium: batched sparse assembly, damped Newton, condensed sensitivities.

Many RVE instances (one per Gauss point) share one network topology. All per-point work is
vectorised over points: local element vectors/matrices are computed as dense arrays of shape
``(n_points, n_elements, ...)`` and summed into the global residual and the sparse Jacobian by
precomputed sparse summation operators. Linear systems of all active points are solved together
as one block-diagonal sparse matrix (one SuperLU factorisation per Newton iteration, in a
fill-reducing order computed once per topology).

Conventions (see ``docs/theory.md``):

* ``x`` (n_points, n_nodes, 2) current node positions in RVE units; dof ``2*node + c``.
* ``g(x)`` (n_points, 2 n_nodes) the *internal force vector*: ``g = ∂E/∂x`` for energy-based parts;
  the force that the network exerts on node a is ``−g_a``. Equilibrium: ``g_a = 0`` at free nodes.
  The external force holding a boundary node is ``f_b = g_b``.
* ``K = ∂g/∂x``; symmetric for the energy-based angular spring, non-symmetric for the paper's
  chord force (eq. 16), which is not derived from an energy.

Pure numpy/scipy; never imports dolfinx, petsc4py or mpi4py.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..errors import InputError
from .laws import AngularSpring, ExponentialLaw
from .network import Network

log = logging.getLogger(__name__)

__all__ = ["NetworkTopology", "NetworkMechanics", "NewtonOptions", "EquilibriumResult",
           "solve_equilibrium", "minimize_energy", "solve_stabilized", "condense", "TWO_PI"]

TWO_PI = 2.0 * np.pi
#: the blocks of the stiffness (free/boundary rows x free/boundary columns), in storage order
K_BLOCKS = ("ii", "ib", "bi", "bb")
#: reference angle (rad) below which two segments at a node count as overlapping
DEGENERATE_ANGLE = 1e-6
_R = np.array([[0.0, -1.0], [1.0, 0.0]])  # rotation by +90°


def _angle_ccw(a, b):
    """Counter-clockwise angle from vector a to b, in [0, 2π). Shapes (..., 2)."""
    th = np.arctan2(a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0],
                    a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1])
    return np.where(th < 0, th + TWO_PI, th)


def _angle_gradient(a, b, aa, bb):
    """∇θ of the angle θ from a = x_m − x_o to b = x_n − x_o over the nodes (o, m, n):
    shape (..., 6), from a, b (..., 2) and their squared lengths aa, bb (...)."""
    pa = (a @ _R.T) / aa[..., None]       # ∂ang(a)/∂a
    pb = (b @ _R.T) / bb[..., None]
    return np.concatenate([pa - pb, -pa, pb], axis=-1)


class NetworkTopology:
    """Index arrays and sparse summation operators of one network (shared by all points).

    Angular pairs: at every node of degree ≥ 2 the incident segments are sorted by reference
    angle; each pair of angular neighbours (m, n), n counter-clockwise after m, forms a triple
    (o, m, n) with reference angle θ0 ∈ (0, 2π). At degree-2 nodes only the pair with θ0 < π
    is kept (the other is the same constraint and would double the stiffness).

    Args:
        net: the network.
        rotation: "chord" (paper eq. 16) or "energy" (angular spring from an energy);
            "none" drops angular pairs altogether.
    """

    def __init__(self, net: Network, rotation: str = "chord"):
        if rotation not in ("chord", "energy", "none"):
            raise InputError(f"rotation: expected 'chord', 'energy' or 'none', got {rotation!r}")
        self.net = net
        self.rotation = rotation
        N = net.n_nodes
        self.n_nodes = N
        self.ndof = 2 * N
        self.seg = net.segments
        self.L0 = net.lengths0
        self.bnodes = net.boundary
        # free nodes: interior nodes carrying at least one segment (isolated nodes stay put)
        self.fnodes = net.interior[net.degree[net.interior] > 0]
        self.nb, self.nf_nodes = len(self.bnodes), len(self.fnodes)
        self.bdofs = np.stack([2 * self.bnodes, 2 * self.bnodes + 1], 1).ravel()
        self.fdofs = np.stack([2 * self.fnodes, 2 * self.fnodes + 1], 1).ravel()
        self.nf = len(self.fdofs)
        self.triples, self.theta0 = self._angular_triples() if rotation != "none" else (
            np.zeros((0, 3), np.int64), np.zeros(0))
        # Pairs of (nearly) overlapping segments at a node (θ0 ≈ 0, seen in traced networks)
        # cannot be told apart from a crossing: they get no barrier and no crossing check.
        self.degenerate = (self.theta0 < DEGENERATE_ANGLE) | (self.theta0 > TWO_PI - DEGENERATE_ANGLE)
        if np.any(self.degenerate):
            log.warning("%d angular pair(s) with reference angle below %.0e rad (overlapping "
                        "segments): no crossing barrier for them", int(self.degenerate.sum()),
                        DEGENERATE_ANGLE)
        self._build_patterns()

    # ---------------------------------------------------------------- angular pairs
    def _angular_triples(self):
        X = self.net.nodes
        s = self.seg
        # incidence list: (node, other end)
        ends = np.concatenate([s, s[:, ::-1]])
        node, other = ends[:, 0], ends[:, 1]
        d = X[other] - X[node]
        ang = np.arctan2(d[:, 1], d[:, 0])
        order = np.lexsort((other, ang, node))  # deterministic: by node, then angle, then id
        node, other, ang = node[order], other[order], ang[order]
        deg = np.bincount(node, minlength=self.n_nodes)
        start = np.concatenate([[0], np.cumsum(deg)[:-1]])
        rank = np.arange(len(node)) - start[node]
        nxt = start[node] + (rank + 1) % deg[node]  # ccw neighbour (wraps around)
        o, m, n = node, other, other[nxt]
        keep = deg[node] >= 2
        th0 = np.mod(ang[nxt] - ang, TWO_PI)
        th0 = np.where(th0 <= 0, th0 + TWO_PI, th0)
        # degree-2: keep only the pair with the smaller angle (one constraint)
        deg2 = deg[node] == 2
        keep &= ~(deg2 & ((th0 > np.pi) | ((th0 == np.pi) & (rank == 1))))
        tri = np.stack([o, m, n], 1)[keep]
        return tri.astype(np.int64), th0[keep]

    # ------------------------------------------------------------- sparse patterns
    def _build_patterns(self):
        s, t = self.seg, self.triples
        sd = np.concatenate([2 * s[:, :1], 2 * s[:, :1] + 1, 2 * s[:, 1:], 2 * s[:, 1:] + 1], 1)
        td = np.concatenate([2 * t[:, 0:1], 2 * t[:, 0:1] + 1, 2 * t[:, 1:2], 2 * t[:, 1:2] + 1,
                             2 * t[:, 2:3], 2 * t[:, 2:3] + 1], 1) if len(t) else np.zeros((0, 6), np.int64)
        self.seg_dofs, self.tri_dofs = sd, td  # (m, 4), (t, 6)
        # residual summation: local vector entries -> global dofs
        vec_rows = np.concatenate([sd.ravel(), td.ravel()])
        self.n_loc_vec = len(vec_rows)
        self.S_vec = sp.csr_matrix((np.ones(len(vec_rows)), (vec_rows, np.arange(len(vec_rows)))),
                                   shape=(self.ndof, len(vec_rows)))
        self.S_vec_seg = self.S_vec[:, :sd.size].tocsr()      # the segments' part
        # matrix COO pattern
        rows = np.concatenate([np.repeat(sd, 4, axis=1).ravel(), np.repeat(td, 6, axis=1).ravel()])
        cols = np.concatenate([np.tile(sd, (1, 4)).ravel(), np.tile(td, (1, 6)).ravel()])
        self.n_loc_mat = len(rows)
        # map global dof -> (is_free, index within block)
        is_free = np.zeros(self.ndof, bool)
        is_free[self.fdofs] = True
        loc = np.empty(self.ndof, np.int64)
        loc[self.fdofs] = np.arange(self.nf)
        loc[self.bdofs] = np.arange(len(self.bdofs))
        self.is_free, self.loc = is_free, loc
        self.blocks = {}
        for name, rf, cf in (("ii", True, True), ("ib", True, False), ("bi", False, True),
                             ("bb", False, False)):
            sel = np.flatnonzero((is_free[rows] == rf) & (is_free[cols] == cf))
            r, c = loc[rows[sel]], loc[cols[sel]]
            nr = self.nf if rf else len(self.bdofs)
            nc = self.nf if cf else len(self.bdofs)
            key = r * nc + c
            uk, inv = np.unique(key, return_inverse=True)
            S = sp.csr_matrix((np.ones(len(sel)), (inv, sel)), shape=(len(uk), self.n_loc_mat))
            indptr = np.searchsorted(uk // nc, np.arange(nr + 1)) if nc else np.zeros(nr + 1, np.int64)
            self.blocks[name] = dict(S=S, indices=(uk % nc).astype(np.int32) if nc else uk.astype(np.int32),
                                     indptr=indptr.astype(np.int64), shape=(nr, nc))
        # diagonal positions of the ii block (for regularisation)
        b = self.blocks["ii"]
        diag = np.empty(self.nf, np.int64)
        rows_ii = np.repeat(np.arange(self.nf), np.diff(b["indptr"]))
        hit = np.flatnonzero(rows_ii == b["indices"])
        diag[rows_ii[hit]] = hit
        self.diag_ii = diag
        # the stiffness of a point is held as the data of its four blocks, one after the other
        # (K_BLOCKS order): K[:, kslice(name)] is block ``name``'s CSR data
        self.k_offsets, off = {}, 0
        for name in K_BLOCKS:
            nnz = len(self.blocks[name]["indices"])
            self.k_offsets[name] = (off, off + nnz)
            off += nnz
        self.nnz_K = off
        # local entry -> position in K (each local entry belongs to exactly one block)
        dst = np.full(self.n_loc_mat, -1, np.int64)
        for name in K_BLOCKS:
            S = self.blocks[name]["S"].tocoo()
            dst[S.col] = self.k_offsets[name][0] + S.row
        self.k_dst = dst
        self.S_K = sp.vstack([self.blocks[name]["S"] for name in K_BLOCKS]).tocsr()

    def kslice(self, name: str) -> slice:
        """The columns of the stiffness data K (n, nnz_K) that hold block ``name``."""
        a, b = self.k_offsets[name]
        return slice(a, b)

    @property
    def ldl_symbolic(self):
        """The symbolic LDLᵀ of the ii block in :attr:`ii_order`, shared by every point
        (compiled backend, :class:`~.ldl.Symbolic`; built once, about 10-20 ms at 500 fibrils)."""
        if getattr(self, "_ldl_symbolic", None) is None:
            from .ldl import Symbolic
            o = self.ii_order
            self._ldl_symbolic = Symbolic(o["q"], o["indptr"], o["indices"], o["map"])
        return self._ldl_symbolic

    @property
    def kernel_data(self) -> dict:
        """Index arrays of the compiled assembly (:func:`~.kernels.assemble`)."""
        if getattr(self, "_kernel_data", None) is None:
            m = len(self.seg)
            nt = len(self.triples)
            self._kernel_data = dict(
                seg=np.ascontiguousarray(self.seg, np.int64),
                L0=np.ascontiguousarray(self.L0, np.float64),
                tri=np.ascontiguousarray(self.triples.reshape(nt, 3), np.int64),
                theta0=np.ascontiguousarray(self.theta0, np.float64),
                degenerate=np.ascontiguousarray(self.degenerate, np.bool_),
                seg_dst=np.ascontiguousarray(self.k_dst[:16 * m].reshape(m, 16)),
                tri_dst=np.ascontiguousarray(self.k_dst[16 * m:].reshape(nt, 36)),
                fdofs=np.ascontiguousarray(self.fdofs, np.int64))
        return self._kernel_data

    @property
    def ii_order(self) -> dict:
        """Fill-reducing symmetric order of the ii block (minimum degree on Aᵀ + A, from
        SuperLU, computed once on the pattern) and the permuted block's CSR structure:
        ``q`` (nf,) with position k holding free dof q[k]; ``map`` (nnz,) data positions of
        the permuted block in the original data order; ``indices``, ``indptr``."""
        if getattr(self, "_ii_order", None) is None:
            b = self.blocks["ii"]
            nf, nnz = self.nf, len(b["indices"])
            A = sp.csr_matrix((np.arange(1, nnz + 1, dtype=float), b["indices"], b["indptr"]),
                              shape=b["shape"])
            if nf:
                # structure only: a diagonally dominant matrix of this pattern
                D = sp.csr_matrix((np.ones(nnz), b["indices"], b["indptr"]), shape=b["shape"])
                D = D + sp.diags(np.asarray(abs(D).sum(axis=1)).ravel() + 1.0)
                pc = _factorize(D.tocsc()).perm_c
                q = np.empty_like(pc)
                q[pc] = np.arange(nf)
            else:
                q = np.zeros(0, np.int64)
            B = A[q][:, q].tocsr()
            B.sort_indices()
            self._ii_order = dict(q=q, map=(B.data - 1).astype(np.int64),
                                  indices=B.indices.astype(np.int64), indptr=B.indptr.astype(np.int64))
        return self._ii_order

    # --------------------------------------------------------------------- helpers
    def dense_K(self, K: np.ndarray) -> np.ndarray:
        """The full (ndof, ndof) stiffness of one point from its data K (nnz_K,) (tests)."""
        out = np.zeros((self.ndof, self.ndof))
        dofs = {True: self.fdofs, False: self.bdofs}
        for name, (rf, cf) in zip(K_BLOCKS, ((True, True), (True, False), (False, True),
                                             (False, False))):
            B = self.block_matrix(name, K[self.kslice(name)]).toarray()
            out[np.ix_(dofs[rf], dofs[cf])] = B
        return out

    def block_matrix(self, name: str, vals: np.ndarray) -> sp.csr_matrix:
        """Block ``name`` of one point as a CSR matrix from its data array (nnz,)."""
        b = self.blocks[name]
        return sp.csr_matrix((vals, b["indices"], b["indptr"]), shape=b["shape"])

    def block_diag(self, vals: np.ndarray, name: str = "ii", fmt: str = "csc"):
        """Block-diagonal matrix of many points from their (n, nnz) data of block ``name``."""
        b = self.blocks[name]
        n, nnz = vals.shape
        nr, nc = b["shape"]
        indptr = (b["indptr"][None, :-1] + nnz * np.arange(n)[:, None]).ravel()
        indptr = np.concatenate([indptr, [n * nnz]])
        indices = (b["indices"][None, :].astype(np.int64) + nc * np.arange(n)[:, None]).ravel()
        A = sp.csr_matrix((vals.ravel(), indices, indptr), shape=(n * nr, n * nc))
        return A.tocsc() if fmt == "csc" else A


def _energy_pair(a, b, aa, bb, gth, Me, dMe, need_K):
    """Force and stiffness of angular pairs whose moment ``Me(θ)`` comes from an energy.

    Args:
        a, b: (..., 2) the two segment vectors from the pair's node; aa, bb their squared
            lengths; gth (..., 6) ∇θ over (o, m, n); Me, dMe (...) moment and dMe/dθ.

    Returns:
        (g (..., 6), K (..., 6, 6) or None): ``Me ∇θ`` and ``dMe ∇θ ⊗ ∇θ + Me ∇∇θ``.
    """
    ge = Me[..., None] * gth
    if not need_K:
        return ge, None

    def dp(v, vv):  # ∂p/∂v, p = R v/|v|²
        Rv = v @ _R.T
        return (_R - 2.0 * Rv[..., :, None] * v[..., None, :] / vv[..., None, None]) / vv[..., None, None]

    Haa = -dp(a, aa)
    Hbb = dp(b, bb)
    # ∇∇θ mapped from (a, b) to (o, m, n): a = xm - xo, b = xn - xo. A pair that crossed its
    # neighbour (θ ≤ 0) has a huge barrier stiffness that may overflow: harmless, such a
    # configuration is flagged invalid (NaN forces) and the step rejected
    with np.errstate(over="ignore", invalid="ignore"):
        Ke = dMe[..., None, None] * gth[..., :, None] * gth[..., None, :]
    MHa = Me[..., None, None] * Haa
    MHb = Me[..., None, None] * Hbb
    Ke[..., 2:4, 2:4] += MHa
    Ke[..., 4:6, 4:6] += MHb
    Ke[..., 0:2, 0:2] += MHa + MHb
    Ke[..., 0:2, 2:4] -= MHa
    Ke[..., 2:4, 0:2] -= MHa
    Ke[..., 0:2, 4:6] -= MHb
    Ke[..., 4:6, 0:2] -= MHb
    return ge, Ke


@dataclass(frozen=True)
class NetworkMechanics:
    """Forces and stiffness of a network with given laws (vectorised over points).

    Attributes:
        topo: the topology.
        law: segment force law (``force(lam, cap) -> (f, df/dλ)``).
        angular: angular law (``moment(theta, theta0) -> (m, dm/dθ)``), or None for none.
        chord_sign_width: width (rad) of the smoothed sign g of the chord force around θ = π
            (0: the paper's sharp sign).
        backend: ``"numba"`` (compiled kernels, :mod:`.kernels` and :mod:`.ldl`), ``"numpy"``
            (the reference) or ``"auto"`` (default: :func:`~.backend.default_backend`). A law
            the compiled kernels do not know (a user's own) runs on the reference; the resolved
            name is what the object holds.
    """

    topo: NetworkTopology
    law: object = field(default_factory=ExponentialLaw)
    angular: object = field(default_factory=AngularSpring)
    chord_sign_width: float = 0.05
    backend: str = "auto"

    def __post_init__(self):
        from .backend import resolve_backend
        name = resolve_backend(self.backend)
        prm = None
        if name == "numba":
            from .kernels import law_params
            prm = law_params(self.law, self.angular, self.topo.rotation, self.barrier_K,
                             self.chord_sign_width)
            if prm is None:
                log.info("backend numba: the law %s / %s is not compiled; the reference "
                         "(numpy) assembly runs", type(self.law).__name__,
                         type(self.angular).__name__)
                name = "numpy"
        object.__setattr__(self, "backend", name)
        object.__setattr__(self, "_prm", prm)
        topo = self.topo
        if isinstance(self.angular, AngularSpring):
            tb = np.where(topo.degenerate, 0.0,
                          np.minimum(self.angular.theta_barrier, 0.5 * topo.theta0))
        else:
            tb = np.zeros(len(topo.theta0))
        object.__setattr__(self, "_theta_b", np.ascontiguousarray(tb, np.float64))

    @property
    def compiled(self) -> bool:
        """Whether the compiled kernels run (``backend == "numba"``)."""
        return self.backend == "numba"

    @property
    def force_scale(self) -> float:
        return float(getattr(self.law, "force_scale", 1.0))

    @property
    def barrier_K(self) -> float:
        K = getattr(self.angular, "K", 0.0) or 0.0
        return max(K, 1e-3 * self.force_scale)

    # ---------------------------------------------------------------------------
    def evaluate(self, x: np.ndarray, cap=None, *, need_K=True, need_dcap=False, theta_ref=None):
        """Internal forces (and stiffness data) at positions ``x`` (n, N, 2).

        Args:
            cap: (n,) stretch cap per point or None.
            theta_ref: (n, n_triples) angles of a nearby configuration; the angles at ``x`` are
                unwrapped continuously from them (default: the reference angles θ0), so a
                segment that jumps past its angular neighbour shows up as θ ≤ 0 or θ ≥ 2π.
            need_K: also return the stiffness data K (n, nnz_K): the CSR data of the blocks
                ii, ib, bi, bb one after the other (:meth:`NetworkTopology.kslice`).
            need_dcap: also return ∂g/∂cap (n, ndof) (zero where no segment is capped).

        Returns:
            dict with ``g`` (n, ndof), ``K`` (or None), ``dg_dcap`` (or None),
            ``T`` (n, m) segment forces, ``theta`` (n, n_triples)
            unwrapped angles, ``valid`` (n,) False where a segment crossed its neighbour
            (θ outside (0, 2π)); the forces of such points are NaN. The reference backend
            also returns the local element matrices ``K_loc`` (n, n_loc_mat) with ``K``.
        """
        if self.compiled:
            return self._evaluate_compiled(x, cap, need_K, need_dcap, theta_ref)
        return self._evaluate_numpy(x, cap, need_K, need_dcap, theta_ref)

    def _evaluate_compiled(self, x, cap, need_K, need_dcap, theta_ref):
        from .kernels import assemble
        topo = self.topo
        kd = topo.kernel_data
        n = x.shape[0]
        nt = len(topo.triples)
        x = np.ascontiguousarray(x, dtype=np.float64)
        capv = np.full(n, np.inf) if cap is None else np.ascontiguousarray(
            np.broadcast_to(np.asarray(cap, float), (n,)))
        ref = (np.broadcast_to(topo.theta0, (n, nt)) if theta_ref is None
               else np.ascontiguousarray(theta_ref, dtype=np.float64))
        g = np.empty((n, topo.ndof))
        K = np.empty((n, topo.nnz_K if need_K else 0))
        T = np.empty((n, len(topo.seg)))
        theta = np.empty((n, nt))
        valid = np.empty(n, np.bool_)
        assemble(x, capv, ref, kd["seg"], kd["L0"], kd["tri"], kd["theta0"], self._theta_b,
                 kd["degenerate"], kd["seg_dst"], kd["tri_dst"], self._prm, bool(need_K),
                 g, K, T, theta, valid)
        out = dict(g=g, T=T, theta=theta, valid=valid, K=K if need_K else None)
        if need_dcap:
            out["dg_dcap"] = self.dg_dcap(x, cap)
        return out

    def factorize(self, vals: np.ndarray, rows=None, shift=None, stop_tol: float = 0.0):
        """Factorisations of the ii blocks of many points (one batch).

        Args:
            vals: (k, nnz_ii) ii-block data (``K[:, topo.kslice("ii")]``); or, with ``rows``,
                the full stiffness data K (·, nnz_K), of which the rows ``rows`` are factorised
                (the compiled backend reads them in place, without a copy).
            shift: (k,) added to each point's diagonal (default none).
            stop_tol: > 0 where only positive definiteness is asked: the compiled backend may
                stop a point's factorisation at its first pivot D_k ≤ stop_tol |A_kk| (see
                :class:`~.ldl.BatchedLDL`; its ``negative_pivots`` is then −1); the reference
                ignores it.

        Returns:
            an object with ``solve(rhs, lanes=None)`` (rhs (k', nf) or (k', nf, m) for the
            points ``lanes``), ``negative_pivots()`` (k,) and ``singular`` (k,) bool (an exactly
            singular point: its solutions are NaN). Compiled backend: :class:`~.ldl.BatchedLDL`
            (LDLᵀ, or LDU for the chord model); reference: SuperLU (:class:`BlockLU`).
        """
        symmetric = self.topo.rotation != "chord"
        topo = self.topo
        if self.compiled:
            from .ldl import BatchedLDL
            off = 0 if rows is None else topo.k_offsets["ii"][0]
            return BatchedLDL(topo.ldl_symbolic, vals, off, symmetric, rows=rows, shift=shift,
                              stop_tol=stop_tol)
        if rows is not None:
            vals = vals[rows, topo.kslice("ii")]
        if shift is not None:
            vals = np.array(vals)
            vals[:, topo.diag_ii] += np.asarray(shift)[:, None]
        return SuperLUBatch(topo, vals)

    def step_scale(self, xf, dx, opts, theta, kink=False) -> np.ndarray:
        """(k,) largest factor ≤ 1 keeping each step within the trust limits of ``opts``
        (``theta`` (k, n_triples): the angles at ``xf``, for the angular-gap limit; ``kink``:
        also the barrier-kink limit ``opts.kink_landing``, see :func:`_step_scale`: ``"in"``
        on crossings into the barrier, ``True`` or ``"both"`` on crossings either way)."""
        land = float(opts.kink_landing) if kink and self.angular is not None else 0.0
        both = kink is True or kink == "both"
        if self.compiled:
            from .kernels import step_scale
            kd = self.topo.kernel_data
            out = np.empty(xf.shape[0])
            nt = len(self.topo.triples)
            step_scale(np.ascontiguousarray(xf, np.float64), np.ascontiguousarray(dx, np.float64),
                       kd["fdofs"], kd["seg"], kd["L0"], kd["tri"] if self.angular is not None
                       else kd["tri"][:0], kd["degenerate"],
                       np.ascontiguousarray(theta, np.float64).reshape(len(out), nt),
                       float(opts.max_step), float(opts.max_rotation), float(opts.max_dstretch),
                       float(opts.max_gap_closure), self._theta_b, land, both, out)
            return out
        return _step_scale(self.topo, xf, dx, opts, theta if self.angular is not None else None,
                           self._theta_b if land > 0 else None, land, both)

    def _evaluate_numpy(self, x, cap, need_K, need_dcap, theta_ref):
        topo = self.topo
        n = x.shape[0]
        s = topo.seg
        d = x[:, s[:, 1]] - x[:, s[:, 0]]                     # (n, m, 2)
        ell = np.sqrt(np.einsum("pmi,pmi->pm", d, d))
        ell_safe = np.maximum(ell, 1e-300)
        e = d / ell_safe[..., None]
        lam = ell / topo.L0
        capv = None if cap is None else np.asarray(cap, float)[:, None]
        T, dT = self.law.force(lam, capv)
        ge = T[..., None] * e                                  # force at end 1 along e
        gseg = np.concatenate([-ge, ge], axis=2)              # (n, m, 4)
        out = dict(T=T, lam=lam, ell=ell)
        Kseg = None
        if need_K:
            ee = e[..., :, None] * e[..., None, :]
            k = (dT / topo.L0)[..., None, None] * ee + (T / ell_safe)[..., None, None] * (np.eye(2) - ee)
            Kseg = np.empty((n, len(s), 4, 4))
            Kseg[..., :2, :2] = k
            Kseg[..., 2:, 2:] = k
            Kseg[..., :2, 2:] = -k
            Kseg[..., 2:, :2] = -k
        if need_dcap:
            out["dg_dcap"] = self._dg_dcap(lam, e, capv)
        # angular pairs
        t = topo.triples
        if len(t) and self.angular is not None:
            gtri, Ktri, th = self._angular(x, need_K, theta_ref)
            valid = np.all(((th > 0) & (th < TWO_PI)) | topo.degenerate, axis=1)
        else:
            gtri, Ktri = np.zeros((n, 0, 6)), np.zeros((n, 0, 6, 6))
            th, valid = np.zeros((n, 0)), np.ones(n, bool)
        out["theta"], out["valid"] = th, valid
        loc = np.concatenate([gseg.reshape(n, -1), gtri.reshape(n, -1)], axis=1)
        out["g"] = np.asarray((topo.S_vec @ loc.T).T)
        if not np.all(valid):
            out["g"][~valid] = np.nan
        if need_K:
            out["K_loc"] = np.concatenate([Kseg.reshape(n, -1), Ktri.reshape(n, -1)], axis=1)
            out["K"] = np.asarray((topo.S_K @ out["K_loc"].T).T)
        else:
            out["K"] = None
        return out

    def dg_dcap(self, x: np.ndarray, cap) -> np.ndarray:
        """∂g/∂cap (n, ndof) at positions ``x`` (n, N, 2) (zero where no segment is capped)."""
        s = self.topo.seg
        d = x[:, s[:, 1]] - x[:, s[:, 0]]
        ell = np.sqrt(np.einsum("pmi,pmi->pm", d, d))
        e = d / np.maximum(ell, 1e-300)[..., None]
        return self._dg_dcap(ell / self.topo.L0, e, None if cap is None else np.asarray(cap, float)[:, None])

    def _dg_dcap(self, lam, e, capv):
        topo = self.topo
        n = lam.shape[0]
        if capv is None:
            return np.zeros((n, topo.ndof))
        # f = f(λc) + f'(λc)(λ-λc) above the cap: ∂f/∂λc = f''(λc)(λ-λc); f'' in closed form
        # where the law has it, else by central differences of f'
        if hasattr(self.law, "curvature"):
            f2 = self.law.curvature(capv)
        else:
            h = 1e-6 * np.maximum(1.0, np.abs(capv))
            _, d1 = self.law.force(capv + h, None)
            _, d0 = self.law.force(capv - h, None)
            f2 = (d1 - d0) / (2 * h)
        dfc = np.where(lam > capv, f2 * (lam - capv), 0.0)
        gc = dfc[..., None] * e
        loc = np.concatenate([-gc, gc], axis=2).reshape(n, -1)
        return np.asarray((topo.S_vec_seg @ loc.T).T)

    def _angular(self, x, need_K, theta_ref=None):
        topo = self.topo
        t = topo.triples
        xo, xm, xn = x[:, t[:, 0]], x[:, t[:, 1]], x[:, t[:, 2]]
        a, b = xm - xo, xn - xo
        ref = topo.theta0[None, :] if theta_ref is None else theta_ref
        th = ref + np.mod(_angle_ccw(a, b) - ref + np.pi, TWO_PI) - np.pi
        # The crossing barrier is a potential well (paper): it always acts through its energy,
        # also in the chord model, where a chord force cannot hold two nearly parallel
        # segments of unequal length apart (it turns axial).
        if isinstance(self.angular, AngularSpring):
            tb = np.where(topo.degenerate, 0.0,
                          np.minimum(self.angular.theta_barrier, 0.5 * topo.theta0))
            if topo.rotation == "energy":
                M, dM = self.angular.moment(th, topo.theta0, barrier_K=self.barrier_K, theta_b=tb)
                Mb = dMb = None
            else:
                M, dM = self.angular.spring(th, topo.theta0)
                Mb, dMb = self.angular.barrier(th, self.barrier_K, tb)
        else:
            M, dM = self.angular.moment(th, topo.theta0)
            Mb = dMb = None
        aa = np.einsum("pti,pti->pt", a, a)
        bb = np.einsum("pti,pti->pt", b, b)
        gth = _angle_gradient(a, b, aa, bb)                     # (n, t, 6): ∇θ over (o, m, n)
        n = x.shape[0]
        K = None
        if topo.rotation == "energy":
            ge, Ke = _energy_pair(a, b, aa, bb, gth, M, dM, need_K)
            return ge, Ke, th
        # chord force (paper eq. 16): B = M·gs along the chord m->n, applied at m and n
        # g of eq. 16 is the sign of the angle's determinant, +1 below π and −1 above; the
        # chord force jumps there (its moment about o is continuous: the chord passes through
        # o at θ = π). A tanh of width ``chord_sign_width`` smooths the jump for Newton.
        w = self.chord_sign_width
        if w > 0:
            gs = np.tanh((np.pi - th) / w)
            dgs = -(1.0 - gs * gs) / w
        else:
            gs = np.where(th < np.pi, 1.0, -1.0)
            dgs = np.zeros_like(th)
        ch = xn - xm
        lc = np.sqrt(np.einsum("pti,pti->pt", ch, ch))
        lc = np.maximum(lc, 1e-300)
        c = ch / lc[..., None]
        B = (M * gs)[..., None] * c
        g = np.zeros((n, len(t), 6))
        g[..., 2:4] = -B
        g[..., 4:6] = B
        if need_K:
            Pc = (np.eye(2) - c[..., :, None] * c[..., None, :]) / lc[..., None, None]
            # ∂B/∂(o,m,n) = gs [ c ⊗ M' ∇θ + M ∂c/∂(o,m,n) ]
            dB = (gs * dM + dgs * M)[..., None, None] * c[..., :, None] * gth[..., None, :]
            MPc = (M * gs)[..., None, None] * Pc
            dB[..., :, 2:4] -= MPc
            dB[..., :, 4:6] += MPc
            K = np.zeros((n, len(t), 6, 6))
            K[..., 2:4, :] = -dB
            K[..., 4:6, :] = dB
        if Mb is not None:
            # the barrier acts on the few pairs inside it (θ < θ_b): only those are evaluated
            act = (Mb != 0) | (dMb != 0)
            if np.any(act):
                ge, Ke = _energy_pair(a[act], b[act], aa[act], bb[act], gth[act], Mb[act],
                                      dMb[act], need_K)
                g[act] += ge
                if need_K:
                    K[act] += Ke
        return g, K, th


@dataclass(frozen=True)
class NewtonOptions:
    """Options of the damped Newton solver.

    Attributes:
        rtol: converged when max |g_free| ≤ rtol · force scale, where the force scale is
            max(law force scale, max |segment force|).
        max_iter: Newton iterations per call, and the energy descent's
            (:func:`minimize_energy`) in :class:`~.rve.NetworkRVE`.
        max_iter_stabilized: the stabilised Newton's (:func:`solve_stabilized`, the chord
            model's solver) iterations per call in :class:`~.rve.NetworkRVE`. On scene 2's
            load path (3 × 5, 500 fibrils, chord model) a point next to the pulled grip at the
            bottom free edge reached a cap of 100 at a scaled residual of 2e-2 at 16.7 %
            strain, at every trial of the macro step; with 300 the run completes to 50 %.
            At the paper's resolution (9 × 15) points next to the grips at 19 % need 347-442
            iterations: with 300 each solve stopped at the cap, the fall-backs (a second
            solve, then continuation) took 2931 and the point failed, at every line-search
            trial of the macro step; with 1000 they converge in those 347-442 (their
            replays). The chord model has no energy to descend, so no cheaper fall-back
            exists for it: a failure costs the sub-stepped continuation and, after it, a
            macro cut-back.
        max_step: largest nodal move per Newton step in RVE units (step is scaled down).
        max_rotation: largest segment rotation per Newton step (rad, linearised).
        max_dstretch: largest change of a segment stretch per Newton step.
        ls_max: line-search halvings before the step is rejected and regularisation raised.
        max_gap_closure: largest fraction of the gap between an angular pair's angle and 0
            (closing) or 2π (opening) that one step may close, linearised (0: no limit). A
            fraction-to-the-boundary rule, as in interior-point methods: a pair next to the
            crossing barrier cannot be stepped through it, where the energy's quadratic model
            fails (warm scene-2 points with a pair inside the barrier: the full Newton step
            crossed the pair, and six rejected steps raised the shift before any step was
            accepted, 12 iterations instead of 3; ``docs/performance.md``).
        nonmonotone: :func:`solve_stabilized` accepts a step whose scaled residual norm is
            below this many times the current one (a non-monotone test: see there).
        mu0: initial Levenberg-Marquardt shift (relative to the law's stiffness αβ / mean L0)
            applied after a singular factorisation; a shift relaxed below it is dropped.
        mu_first: where the start of a solve (its first iteration) is not positive definite,
            the shift search goes on from here (×10) instead of from ``mu0``: such a start (a
            boundary jump that compresses segments: their negative geometric stiffness is of the
            order of the law's) needed a shift ≥ 1e-1 at every point sampled (scene-2 drive,
            500 fibrils, F moved by 1e-2 and 3e-2: 237 points), so the tries from 1e-8 up were
            six wasted factorisations per point (``docs/performance.md``).
        mu_reject: the shift after a rejected step (line search exhausted), raised ×10 per
            further rejection. 1e-2 took 20-35 % fewer iterations on the buckling-prone points
            of scene 2 (same states there), but in the FE² runs it led other points to other
            equilibria between macro iterations and the macro Newton stalled (scene 2,
            3 × 5 and 9 × 15 meshes, at 14.75 % strain: 6 and 15+ SNES iterations instead of
            4 and 3); the default stays 1e-6 (``docs/performance.md``).
        xtol: also converged when the Newton correction is below xtol and the residual is below
            sqrt(rtol) · force scale (a residual floor from stiff short-segment springs).
        rtol_start: the initial guess itself is accepted (0 iterations) only below this
            residual; above it at least one Newton correction is made. With ``rtol`` here, a
            warm start after a tiny boundary move (late macro Newton iterations) came back
            uncorrected with a response wrong by 0.1 % in dP/dF (central differences at
            h = 1e-9 on a 60-fibril RVE: 1.1e-3 against the tangent; 4e-7 with a correction),
            and the macro Newton converged linearly below |R| ≈ 1e-7 (tiny scene 2: 9 SNES
            iterations in the first step instead of 3). 1e-12 is 1000× below ``rtol``: one
            Newton step from a residual ~rtol lands near rtol², far below it.
        kink_landing: a step may carry an angular pair's linearised angle across its barrier
            angle θ_b by at most this fraction of θ_b (0: no such limit, the solvers as they
            were). :func:`solve_stabilized`: at every step, into the barrier and out of it;
            :func:`minimize_energy`: into the barrier only, at a point's steps after its first
            shortened or rejected one (a descent that never meets the kink takes the steps it
            took without the rule). The barrier's moment is C0 at θ_b, its
            stiffness jumps there from 0 to 2 K_b / θ_b², times 1/L² on a segment of length
            L: on a segment 2e-5 long, folded onto its neighbour by the chord force, 2e12,
            with the equilibrium 1e-14 inside θ_b. Stiffness from outside the barrier
            predicts no resistance, the full step lands deep inside, and the residual there
            grows linearly with the step length, so halving cannot find an acceptable step;
            the iterates bounced across the kink and stalled at the iteration cap (scene 1,
            chord model, 270-1130 fibrils). Landing next to the kink, the next stiffness is
            that of the barrier side (``docs/theory.md`` §2). The energy descent stalled the
            same way: the 14 failed points of scene 2 at the paper's resolution (41-46 %
            strain, at the free edges next to the grips, one segment in the compression
            barrier: 954-1091 iterations to the cap, each a cut-back of the macro step)
            converge with the inward limit in 59-318 iterations, stable (their replays).
            Limiting the way out as well made 12 other points of that scene bounce across the
            kink where their equilibrium lies just outside it (iteration cap; 28-49 iterations
            with the inward limit alone). On the scene-2 drive with F moved by 1e-3 / 1e-2 /
            3e-2 from the converged state (64 points) the energy descent took 134 / 374 / 1099
            iterations against 134 / 373 / 1114 without the rule, P within 2e-13 / 2e-10 /
            1.2e-9.
        kink_out: the stabilised Newton's kink limit also on crossings out of the barrier
            (False: into the barrier only, as the energy descent). The limit both ways made
            the iterates of chord-model points whose equilibrium lies at the kink chatter
            across it: every step shortened to 1e-7-3e-4 of its length, one pair landing on
            either side in turn (scene 2 at the paper's resolution: at the top free edge,
            37.9 % strain, 2488 iterations; inside, 38.7 %, the iteration cap after 27 029
            with the sub-steps); with the inward limit alone they converge in 67 and 26
            iterations (their replays, ``docs/theory.md`` §2).
        kink_active: the energy descent's kink treatment by an active set, in up to this many
            rounds per iteration (0: off, the kink limit alone). Where the kink limit applies
            (a point's steps after its first shortened one), the pairs that the Newton step
            would carry across θ_b into their barrier are held at θ_b in the step's model: each
            adds the barrier's stiffness at the kink, k = 2 K_b / θ_b², as
            ``k ∇θ ∇θᵀ`` to K_ii and ``k (θ − θ_b) ∇θ`` to the gradient, and the step is
            solved again; a round adds the pairs the new step carries across, and the kink
            limit then acts only on pairs not held. One pair anywhere no longer scales a whole
            network's step (``docs/theory.md`` §2, ``docs/performance.md``). For points of
            few lanes (a whole network, a replay); the step is kept only where it descends.
    """

    rtol: float = 1e-9
    rtol_start: float = 1e-12
    max_iter: int = 100
    max_iter_stabilized: int = 1000
    max_step: float = 0.05
    max_rotation: float = 0.3
    max_dstretch: float = 0.2
    ls_max: int = 8
    mu0: float = 1e-8
    mu_first: float = 1e-2
    mu_reject: float = 1e-6
    xtol: float = 1e-12
    max_gap_closure: float = 0.5
    nonmonotone: float = 10.0
    kink_landing: float = 1e-6
    kink_out: bool = False
    kink_active: int = 0


@dataclass
class EquilibriumResult:
    """Per-point outcome of :func:`solve_equilibrium` (arrays over points)."""

    x: np.ndarray            # (n, N, 2)
    converged: np.ndarray    # (n,) bool
    iterations: np.ndarray   # (n,) int
    residual: np.ndarray     # (n,) scaled residual max|g_free| / force scale
    barrier: np.ndarray      # (n,) int: segments in the compression barrier at the end
    factorizations: int = 0
    seconds: float = 0.0
    theta: np.ndarray | None = None  # (n, n_triples) unwrapped angles at x
    mu: np.ndarray | None = None     # (n,) final Levenberg-Marquardt shift (relative)
    g: np.ndarray | None = None      # (n, ndof) internal force at x
    K: np.ndarray | None = None      # (n, nnz_K) stiffness data at x (NetworkTopology.kslice)
    factors: FactorCache | None = None


#: SuperLU's threshold for preferring the diagonal pivot (SymmetricMode): 0.01 keeps the
#: symmetric order (and fill) on both rotation models; 0.1 adds 25 % fill on the chord model's
#: matrices, 0.5 three times the fill (500 fibrils, measured)
DIAG_PIVOT_THRESH = 0.01


def _factorize(A, diag_pivot_thresh: float = DIAG_PIVOT_THRESH, order: str = "MMD_AT_PLUS_A"):
    """SuperLU factorisation of a sparse matrix with a symmetric pattern.

    The values are symmetric (energy model) or nearly so (chord): a symmetric fill-reducing
    ordering (minimum degree on Aᵀ + A) with diagonal pivots preferred (``SymmetricMode``)
    gives 40 % less fill and ~25 % less time than COLAMD with partial pivoting, and, when no
    off-diagonal pivot was taken, the inertia from the signs of U's diagonal
    (:func:`_negative_pivots`). ``order="NATURAL"`` for a matrix already in a fill-reducing
    order (:class:`BlockLU`).
    """
    return spla.splu(A, permc_spec=order, diag_pivot_thresh=diag_pivot_thresh,
                     options=dict(SymmetricMode=True))


#: a pivot D_i counts as positive only above this fraction of its own row's diagonal entry
#: |A_ii| (in the factorisation's order). A zero-energy (floppy) mode gives a pivot of round-off
#: size and either sign, which must not decide a stability verdict (nor depend on the batch,
#: where the compiled backend's loops round differently for few and many points): measured up
#: to 7e-13 |A_ii| on a 40-fibril network with K = 0 (tests/robustness/test_batch_independence.py),
#: and 5.7e-14 to 2.9e-12 at the gel slab's zero-stiffness modes (hard-case suite). The physical
#: soft pivots are 2.3e-10 |A_ii| and more (scene 1, 1130 fibrils, chord model; scene 2 at the
#: clamp: 1.2e-9). The row's own diagonal, not the matrix's largest: one fibril stretched far up
#: the exponential law (1.2e13 against soft modes of 0.02, a condition number of 6e14, at the top
#: free edge next to scene 2's clamp) made a threshold of 1e-13 of the largest diagonal count
#: the soft positive pivots as zero, and the chord model's stabilised Newton then shifted every
#: step of a stable point (2400 iterations, failed; with this test: 25 iterations, stable;
#: docs/theory.md §6)
PIVOT_TOL = 1e-11
#: the shift search (:func:`_shifted_directions`) needs only whether K_ii + μ k I is positive
#: definite: a batch of few points stops a point's factorisation at its first non-positive
#: pivot (the same verdicts; a sweep's slowest points fail about every other try, and the
#: first such pivot comes after a median 0.002 % of the factorisation's row updates on scene
#: 2's 500-fibril RVE: ``benchmarks/bench_sweeps.py --parts hard``). False: factorise to the
#: end.
SHIFT_SEARCH_STOPS = True


def _negative_pivots(lu, n_blocks: int, nf: int, diag=None) -> np.ndarray:
    """Non-positive pivots of each diagonal block of a factorised symmetric block-diagonal
    matrix: its negative (and zero) eigenvalues by Sylvester's law of inertia (with symmetric
    pivoting, P A Pᵀ = L D Lᵀ with D = diag(U)); −1 for a block in which an off-diagonal pivot
    was taken (inertia unknown). A pivot is positive above ``PIVOT_TOL · |A_ii|`` of its own
    row.

    Args:
        lu: SuperLU object of the block-diagonal matrix (n_blocks blocks of size nf).
        diag: (n_blocks · nf,) the factorised matrix's diagonal (default: the sign alone).
    """
    pc = lu.perm_c
    orig = np.empty_like(pc)
    orig[pc] = np.arange(len(pc))
    blk = orig // nf
    tol = 0.0 if diag is None else PIVOT_TOL * np.abs(np.asarray(diag))[orig]
    neg = np.bincount(blk, weights=lu.U.diagonal() <= tol, minlength=n_blocks).astype(int)
    unknown = np.unique(np.flatnonzero(lu.perm_r != pc) // nf)
    neg[unknown] = -1
    return neg


class BlockLU:
    """Factorisation of the block-diagonal K_ii of many points (one block per point).

    All points share one pattern, so the fill-reducing order is computed once per topology
    (:meth:`NetworkTopology.ii_order`) and the blocks are assembled already permuted; SuperLU
    then factorises in that order (``NATURAL``) without ordering a matrix of n × nf unknowns
    each time: 4.4 instead of 7.4 ms per 500-fibril point (measured, one core). The matrix
    handed to SuperLU is the transpose (the CSR data of the permuted blocks read as CSC: no
    conversion); ``solve`` uses ``trans="T"``.

    Args:
        topo: the topology.
        vals: (n, nnz) ii-block values of the points (``topo.blocks["ii"]`` data order).

    Raises:
        RuntimeError: SuperLU found the matrix exactly singular.
    """

    def __init__(self, topo: "NetworkTopology", vals: np.ndarray):
        o = topo.ii_order
        n, nnz = vals.shape
        nf = topo.nf
        self.n, self.nf, self._q = n, nf, o["q"]
        indptr = np.concatenate([(o["indptr"][None, :-1] + nnz * np.arange(n)[:, None]).ravel(), [n * nnz]])
        indices = (o["indices"][None, :] + nf * np.arange(n)[:, None]).ravel()
        At = sp.csc_matrix((vals[:, o["map"]].ravel(), indices, indptr), shape=(n * nf, n * nf))
        # symmetric (energy-based) K_ii: diagonal pivots only (threshold 0), i.e. L D Lᵀ. Near a
        # stable equilibrium K_ii is positive definite and diagonal pivoting is as stable as
        # Cholesky; with threshold 0.01 SuperLU still swapped rows at a few of the soft
        # (angular, K = 0.005) columns of 500-fibril networks, which leaves the inertia unknown
        # (seen at every Gauss point of Case 2 while the smallest eigenvalue was +0.94).
        thresh = DIAG_PIVOT_THRESH if topo.rotation == "chord" else 0.0
        self.lu = _factorize(At, diag_pivot_thresh=thresh, order="NATURAL")
        self.diag = At.diagonal()

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """Solve K_ii x = rhs for every point: rhs (n, nf) or (n, nf, m), same shape out."""
        shape = rhs.shape
        r = rhs.reshape(self.n, self.nf, -1)[:, self._q]
        x = np.asarray(self.lu.solve(np.ascontiguousarray(r.reshape(self.n * self.nf, -1)), trans="T"))
        out = np.empty_like(r)
        out[:, self._q] = x.reshape(r.shape)
        return out.reshape(shape)

    def negative_pivots(self) -> np.ndarray:
        """(n,) non-positive pivots of each block (symmetric blocks: negative and zero
        eigenvalues), −1 where unknown."""
        return _negative_pivots(self.lu, self.n, self.nf, self.diag)


class SuperLUBatch:
    """The reference factorisation of a batch: one :class:`BlockLU` of all points, or, where
    SuperLU finds the block-diagonal matrix exactly singular, one per point (so that a singular
    point marks only itself: the answer of a point never depends on the batch it is in).

    Args:
        topo: the topology; vals: (k, nnz_ii) ii-block data.

    Attributes:
        singular: (k,) bool.
    """

    def __init__(self, topo: "NetworkTopology", vals: np.ndarray):
        k = vals.shape[0]
        self.n, self.nf = k, topo.nf
        self.singular = np.zeros(k, bool)
        try:
            self.parts = [(BlockLU(topo, vals), np.arange(k))]
        except RuntimeError:
            self.parts = []
            for p in range(k):      # failure path only
                try:
                    self.parts.append((BlockLU(topo, vals[p:p + 1]), np.array([p])))
                except RuntimeError:
                    self.singular[p] = True

    def solve(self, rhs: np.ndarray, lanes=None) -> np.ndarray:
        """Solve for the points ``lanes`` (default all): rhs (k', nf) or (k', nf, m)."""
        lanes = np.arange(self.n) if lanes is None else np.asarray(lanes)
        out = np.full(rhs.shape, np.nan)
        where = np.full(self.n, -1)
        where[lanes] = np.arange(len(lanes))
        for lu, pts in self.parts:
            sel = where[pts]
            if np.all(sel >= 0) and len(self.parts) == 1 and len(lanes) == self.n:
                out[sel] = lu.solve(rhs[sel])
                continue
            full = np.zeros((len(pts),) + rhs.shape[1:])
            full[sel >= 0] = rhs[sel[sel >= 0]]
            x = lu.solve(full)
            out[sel[sel >= 0]] = x[sel >= 0]
        return out

    def negative_pivots(self) -> np.ndarray:
        neg = np.full(self.n, -1)
        for lu, pts in self.parts:
            neg[pts] = lu.negative_pivots()
        return neg


#: factorised blocks a :class:`FactorCache` keeps: per point of its solve, and at least (a
#: memory bound: 128 blocks of 550 fibrils are about 250 MB; small solves are never capped)
FACTOR_BLOCKS_PER_POINT = 2
FACTOR_BLOCKS_MIN = 64


class FactorCache:
    """The latest factorisation of each point's Jacobian block in one Newton solve.

    A Newton iteration factorises the block-diagonal Jacobian of its active points; the last
    one a point took part in is kept (older ones are dropped once no point refers to them) so
    that :func:`condense` can reuse it for the tangent at the converged state (by iterative
    refinement) instead of factorising again.

    The points of one solve converge at different iterations, so many factorisations can stay
    referenced, each holding the blocks of every point active then: a batch of 64 points of
    550 fibrils (scene 3 at the paper's size, a 10 % load step) kept 1366 blocks alive (2.5 GB;
    a rank of the FE² run was OOM-killed at 12 GB). At most ``max_blocks`` blocks are kept
    (default ``FACTOR_BLOCKS_PER_POINT`` = 2 per point, at least ``FACTOR_BLOCKS_MIN`` = 64;
    measured on that batch: 125 blocks, peak RSS 0.67 instead of 2.5 GB, same iterations):
    beyond that the factorisations holding the most blocks per point still referring to them
    are dropped first, and those points are factorised afresh for their tangent (the hard
    points that took many iterations anyway).
    """

    def __init__(self, n_points: int, nf: int, max_blocks: int | None = None):
        self.nf = nf
        self.entries: list = []                 # [lu or None, points (k,)]
        self.owner = np.full(n_points, -1)      # entry index per point (−1: none)
        self.pos = np.zeros(n_points, int)      # block position of the point in its entry
        self.max_blocks = (max(int(FACTOR_BLOCKS_PER_POINT * n_points), FACTOR_BLOCKS_MIN)
                           if max_blocks is None else int(max_blocks))
        self.dropped = 0                        # points that lost their factorisation to the cap

    def add(self, lu, points: np.ndarray) -> None:
        self.owner[points] = len(self.entries)
        self.pos[points] = np.arange(len(points))
        self.entries.append([lu, np.asarray(points).copy()])
        refs = np.bincount(self.owner[self.owner >= 0], minlength=len(self.entries))
        for i, e in enumerate(self.entries):
            if refs[i] == 0:
                e[0] = None
        live = [i for i, e in enumerate(self.entries) if e[0] is not None]
        blocks = sum(len(self.entries[i][1]) for i in live)
        # the newest entry (the points active now) is always kept
        for i in sorted(live[:-1], key=lambda i: -len(self.entries[i][1]) / refs[i]):
            if blocks <= self.max_blocks:
                break
            blocks -= len(self.entries[i][1])
            self.entries[i][0] = None
            lost = self.owner == i
            self.dropped += int(np.count_nonzero(lost))
            self.owner[lost] = -1

    def live_blocks(self) -> int:
        """Blocks held by the factorisations kept (memory ∝ this)."""
        return sum(len(e[1]) for e in self.entries if e[0] is not None)

    def forget(self, points: np.ndarray) -> None:
        """Points whose state no longer comes from this solve (fall-backs) lose their hint."""
        self.owner[points] = -1


def _force_scale(mech, T):
    return np.maximum(mech.force_scale, np.max(np.abs(T), axis=1, initial=0.0))


def _residual_norm(mech, g, T):
    """Scaled max-norm residual max|g_free| / force scale (the convergence measure)."""
    return np.max(np.abs(g[:, mech.topo.fdofs]), axis=1, initial=0.0) / _force_scale(mech, T)


def _merit(mech, g, T):
    """Scaled 2-norm residual: the line-search merit (Newton steps are descent directions)."""
    return np.linalg.norm(g[:, mech.topo.fdofs], axis=1) / _force_scale(mech, T)


def _step_scale(topo, xf, dx, opts, theta=None, theta_b=None, kink_landing=0.0, kink_out=True):
    """Largest factor ≤ 1 keeping the step within the trust limits of ``opts`` (per point);
    with the angles ``theta`` (n, n_triples) at ``xf`` also the angular-gap limit
    (``opts.max_gap_closure``); with the barrier angles ``theta_b`` (n_triples,) and
    ``kink_landing`` > 0 also the barrier-kink limit: a pair's linearised angle may cross its
    θ_b only by ``kink_landing`` θ_b in one step (into the barrier; out of it too with
    ``kink_out``; the step lands next to the kink of the
    barrier's moment, where the next stiffness is that of the far side)."""
    n = xf.shape[0]
    mx = np.max(np.abs(dx), axis=1, initial=0.0)
    scale = np.where(mx > opts.max_step, opts.max_step / np.maximum(mx, 1e-300), 1.0)
    full = np.zeros_like(xf)
    full[:, topo.fdofs] = dx
    x = xf.reshape(n, -1, 2)
    u = full.reshape(n, -1, 2)
    s = topo.seg
    d = x[:, s[:, 1]] - x[:, s[:, 0]]
    dd = u[:, s[:, 1]] - u[:, s[:, 0]]
    ll = np.einsum("pmi,pmi->pm", d, d)
    rot = np.abs(d[..., 0] * dd[..., 1] - d[..., 1] * dd[..., 0]) / np.maximum(ll, 1e-300)
    dlam = np.abs(np.einsum("pmi,pmi->pm", d, dd)) / np.sqrt(np.maximum(ll, 1e-300)) / topo.L0
    r = np.max(rot, axis=1, initial=0.0)
    q = np.max(dlam, axis=1, initial=0.0)
    scale = np.minimum(scale, np.where(r > opts.max_rotation, opts.max_rotation / np.maximum(r, 1e-300), 1.0))
    scale = np.minimum(scale, np.where(q > opts.max_dstretch, opts.max_dstretch / np.maximum(q, 1e-300), 1.0))
    t = topo.triples
    gap_limit = theta is not None and opts.max_gap_closure > 0 and len(t)
    kink_limit = theta is not None and theta_b is not None and kink_landing > 0 and len(t)
    if gap_limit or kink_limit:
        # linearised angle change of each pair: dθ = ∇θ · u = p_b · δb − p_a · δa
        a = x[:, t[:, 1]] - x[:, t[:, 0]]
        b = x[:, t[:, 2]] - x[:, t[:, 0]]
        da = u[:, t[:, 1]] - u[:, t[:, 0]]
        db = u[:, t[:, 2]] - u[:, t[:, 0]]
        cross_a = a[..., 0] * da[..., 1] - a[..., 1] * da[..., 0]
        cross_b = b[..., 0] * db[..., 1] - b[..., 1] * db[..., 0]
        dth = (cross_b / np.maximum(np.einsum("pti,pti->pt", b, b), 1e-300)
               - cross_a / np.maximum(np.einsum("pti,pti->pt", a, a), 1e-300))
    if gap_limit:
        gap = np.where(dth < 0, theta, TWO_PI - theta)
        lim = np.where(topo.degenerate | (gap <= 0), np.inf,
                       opts.max_gap_closure * gap / np.maximum(np.abs(dth), 1e-300))
        lim = np.min(lim, axis=1, initial=np.inf)
        scale = np.minimum(scale, np.minimum(lim, 1.0))
    if kink_limit:
        tbv = np.broadcast_to(theta_b, theta.shape)
        out = theta > tbv
        land = np.where(out, tbv * (1.0 - kink_landing), tbv * (1.0 + kink_landing))
        crosses = ((tbv > 0) & ~topo.degenerate & (dth != 0)
                   & np.where(out, theta + dth < land,
                              kink_out & (theta < tbv) & (theta + dth > land)))
        lim = np.where(crosses, (land - theta) / np.where(dth == 0, 1.0, dth), np.inf)
        scale = np.minimum(scale, np.minimum(np.min(lim, axis=1, initial=np.inf), 1.0))
    return scale


def _kscale(mech) -> float:
    """Stiffness scale k = αβ / mean L⁰ of the Levenberg-Marquardt / positivity shifts."""
    return getattr(mech.law, "stiffness0", mech.force_scale) / max(float(np.mean(mech.topo.L0)), 1e-12)


def _result(mech, xf, conv, its, mu, g, Kl, T, thr, nfact, factors, t0) -> EquilibriumResult:
    """The result record of a Newton solve. g, K, T and the angles are those of the final
    x of every point (the line searches evaluate their trials with the stiffness and keep what
    they accept), so nothing is evaluated again here."""
    topo = mech.topo
    n = xf.shape[0]
    x = xf.reshape(n, -1, 2)
    lb = getattr(mech.law, "barrier_stretch", 0.0)
    if lb:
        d = x[:, topo.seg[:, 1]] - x[:, topo.seg[:, 0]]
        barrier = np.sum(np.sqrt(np.einsum("pmi,pmi->pm", d, d)) / topo.L0 < lb, axis=1)
    else:
        barrier = np.zeros(n, int)
    res = _residual_norm(mech, g, T)
    conv &= np.isfinite(res)
    out = EquilibriumResult(x, conv, its, res, barrier, nfact, time.perf_counter() - t0)
    out.theta, out.mu, out.g, out.K, out.factors = thr, mu, g, Kl, factors
    return out


def solve_equilibrium(mech: NetworkMechanics, x_init: np.ndarray, cap=None,
                      opts: NewtonOptions = NewtonOptions(), theta_ref=None) -> EquilibriumResult:
    """Damped Newton on the free nodes of many RVEs at once.

    Each Newton iteration assembles the Jacobians of all active points, factorises them as one
    block-diagonal matrix and solves; the step is limited (nodal move, segment rotation, stretch
    change), then a vectorised backtracking line search on the scaled 2-norm residual accepts
    or halves it per point. A point whose step is rejected gets a Levenberg-Marquardt shift
    (relaxed again after full steps); this also handles floppy (singular) networks at K = 0.
    Angles are tracked continuously from ``theta_ref``; a step in which a segment jumps past
    its angular neighbour gives a NaN residual and is halved.

    Args:
        mech: the network mechanics.
        x_init: (n, N, 2) initial positions; boundary nodes must already be at their prescribed
            positions (they are not moved); free nodes hold the initial guess.
        cap: (n,) stretch cap per point or None.
        opts: Newton options.
        theta_ref: (n, n_triples) unwrapped angles of a configuration near ``x_init``
            (default θ0).

    Returns:
        EquilibriumResult. Never raises for a hard point: it reports ``converged=False``.
    """
    t0 = time.perf_counter()
    topo = mech.topo
    n = x_init.shape[0]
    fd = topo.fdofs
    xf = x_init.reshape(n, -1).copy()
    conv = np.zeros(n, bool)
    its = np.zeros(n, int)
    mu = np.zeros(n)
    kscale = _kscale(mech)
    capa = None if cap is None else np.asarray(cap, float)
    nt = len(topo.triples)
    thr = np.broadcast_to(topo.theta0, (n, nt)).copy() if theta_ref is None else np.array(theta_ref, float)
    capsel = (lambda idx: None) if capa is None else (lambda idx: capa[idx])

    ev = mech.evaluate(xf.reshape(n, -1, 2), capa, need_K=True, theta_ref=thr)
    g, Kl, T = ev["g"], ev["K"], ev["T"]
    thr = ev["theta"]
    res = _residual_norm(mech, g, T)
    merit = _merit(mech, g, T)
    nfact = 0
    # the reference reuses its last factorisations for the tangent (condense); the compiled
    # backend factorises afresh at the solution (cheaper than keeping them)
    factors = None if mech.compiled else FactorCache(n, topo.nf)
    active = np.flatnonzero(np.isfinite(res))      # an invalid start cannot be repaired here
    if topo.nf == 0:
        conv[:] = True
        active = active[:0]
    for it in range(opts.max_iter + 1):
        done = res[active] <= (opts.rtol if it else opts.rtol_start)
        conv[active[done]] = True
        active = active[~done]
        if len(active) == 0 or it == opts.max_iter:
            break
        lu = mech.factorize(Kl, rows=active, shift=mu[active] * kscale)
        nfact += 1
        sing = lu.singular
        if np.any(sing):                   # exactly singular: regularise those points
            mu[active[sing]] = np.maximum(mu[active[sing]] * 10, opts.mu0)
            if np.all(sing):
                continue
        dx = -lu.solve(g[active[~sing]][:, fd], np.flatnonzero(~sing))
        if factors is not None:
            factors.add(lu, active)
        active = active[~sing]
        na = len(active)
        its[active] += 1
        bad = ~np.all(np.isfinite(dx), axis=1)
        dx[bad] = 0.0
        dx *= mech.step_scale(xf[active], dx, opts, thr[active])[:, None]
        small = np.max(np.abs(dx), axis=1, initial=0.0) < opts.xtol
        alpha = np.ones(na)
        pending = ~bad
        base = xf[active]
        for ls in range(opts.ls_max + 1):
            idx = np.flatnonzero(pending)
            if len(idx) == 0:
                break
            trial = base[idx].copy()
            trial[:, fd] += alpha[idx, None] * dx[idx]
            pts = active[idx]
            # the full step (usually accepted) is evaluated with its stiffness; backtracked
            # trials with the forces only (5x cheaper at 500 fibrils), and the stiffness of
            # those accepted is evaluated once afterwards
            withK = ls == 0
            ev = mech.evaluate(trial.reshape(len(idx), -1, 2), capsel(pts), need_K=withK,
                               theta_ref=thr[pts])
            rn = _residual_norm(mech, ev["g"], ev["T"])
            mn = _merit(mech, ev["g"], ev["T"])
            ok = np.isfinite(mn) & ((mn < (1 - 1e-4 * alpha[idx]) * merit[pts]) |
                                    (rn <= opts.rtol) | small[idx])
            acc, sel = pts[ok], np.flatnonzero(ok)
            xa = trial[sel]
            ea = {k: ev[k][sel] for k in ("g", "T", "theta")}
            if len(sel):
                ea["K"] = ev["K"][sel] if withK else mech.evaluate(
                    xa.reshape(len(sel), -1, 2), capsel(acc), need_K=True,
                    theta_ref=thr[acc])["K"]
                xf[acc] = xa
                g[acc], Kl[acc], T[acc], thr[acc] = ea["g"], ea["K"], ea["T"], ea["theta"]
                res[acc], merit[acc] = rn[sel], mn[sel]
            pending[idx[ok]] = False
            alpha[idx[~ok]] *= 0.5
        rejected = active[pending | bad]
        full = active[~pending & ~bad & (alpha == 1.0)]
        mu[full] = np.where(mu[full] / 1e3 < opts.mu0, 0.0, mu[full] / 1e3)
        mu[rejected] = np.maximum(mu[rejected] * 10, opts.mu_reject)
        # residual floor: the correction vanishes while the residual is small but not tiny
        floor = small & ~pending & (res[active] <= np.sqrt(opts.rtol))
        conv[active[floor]] = True
        keep = ~floor & (mu[active] < 1e12)       # an exploded shift means a hopeless point
        active = active[keep]
    return _result(mech, xf, conv, its, mu, g, Kl, T, thr, nfact, factors, t0)


def _shifted_directions(mech, K, g, active, mu, kscale, opts, factors=None, first=False):
    """Steps ``d = −(K_ii + μ k I)⁻¹ g`` of the points ``active`` with, per point, the smallest
    shift μ (×10 from ``opts.mu0``, or from ``opts.mu_first`` on a solve's ``first`` iteration;
    up to 30 tries) for which the factorisation has no negative
    pivot: positive definite for symmetric K_ii (a descent direction of the energy); for the
    chord model's LDU, all pivots positive. ``mu`` is raised in place. Each round's
    factorisation is used at once and dropped (memory: one at a time), or kept in ``factors``
    (reference backend) when every point of the round took it.

    Returns:
        (d (k, nf), have (k,) bool: a direction was found, factorisations made).
    """
    topo = mech.topo
    fd = topo.fdofs
    dx = np.zeros((len(active), topo.nf))
    have = np.zeros(len(active), bool)
    todo = np.arange(len(active))
    nfact = 0
    for _ in range(30):
        if len(todo) == 0:
            break
        lu = mech.factorize(K, rows=active[todo], shift=mu[active[todo]] * kscale,
                            stop_tol=PIVOT_TOL if SHIFT_SEARCH_STOPS else 0.0)
        neg = lu.negative_pivots()
        nfact += 1
        pd = neg == 0
        if np.any(pd):
            sel = np.flatnonzero(pd)
            dx[todo[pd]] = -lu.solve(g[active[todo[pd]]][:, fd], sel)
            have[todo[pd]] = True
            if np.all(pd) and factors is not None:
                factors.add(lu, active[todo])
        del lu
        bad = todo[~pd]
        mu[active[bad]] = np.maximum(mu[active[bad]] * 10.0, opts.mu_first if first else opts.mu0)
        todo = bad
    return dx, have, nfact


def _kink_held_direction(mech, xf, K, g, theta, d0, mu, p, kscale, opts):
    """The energy descent's step of one point with the kink held by an active set
    (``opts.kink_active`` rounds; see :class:`NewtonOptions`). xf (ndof,), K (nnz_K,),
    g (ndof,), theta (n_triples,) at the iterate, d0 (nf,) its plain step; mu (n,) the shifts,
    raised in place at point p as :func:`_shifted_directions` does.

    Returns:
        (d (nf,), step scale, held pairs (indices), factorisations), or d None where no pair
        crosses or the held step is no descent direction (the caller keeps the plain step).
    """
    topo = mech.topo
    t = topo.triples
    fd = topo.fdofs
    tb = mech._theta_b
    ang = mech.angular
    Kb = ang.barrier_K if getattr(ang, "barrier_K", None) is not None else mech.barrier_K
    x = xf.reshape(-1, 2)
    a = x[t[:, 1]] - x[t[:, 0]]
    b = x[t[:, 2]] - x[t[:, 0]]
    gth = _angle_gradient(a, b, np.maximum(np.einsum("ti,ti->t", a, a), 1e-300),
                          np.maximum(np.einsum("ti,ti->t", b, b), 1e-300))     # (t, 6)
    land = tb * (1.0 - opts.kink_landing)
    outside = (tb > 0) & ~topo.degenerate & (theta > tb)
    tdofs = topo.tri_dofs
    loc0 = len(topo.seg) * 16

    def dtheta(d):
        full = np.zeros(topo.ndof)
        full[fd] = d
        return np.einsum("tj,tj->t", gth, full[tdofs])

    held = np.zeros(len(t), bool)
    d, nfact, dth = d0, 0, dtheta(d0)
    for _ in range(int(opts.kink_active)):
        cross = outside & ~held & (theta + dth < land)
        if not np.any(cross):
            break
        held |= cross
        h = np.flatnonzero(held)
        k = 2.0 * Kb / tb[h] ** 2
        Km = K.copy()
        np.add.at(Km, topo.k_dst[loc0 + 36 * h[:, None] + np.arange(36)[None, :]],
                  k[:, None] * (gth[h][:, :, None] * gth[h][:, None, :]).reshape(len(h), 36))
        gm = g.copy()
        np.add.at(gm, tdofs[h], (k * (theta[h] - tb[h]))[:, None] * gth[h])
        mp = mu[p:p + 1].copy()
        dd, have, nf = _shifted_directions(mech, Km[None], gm[None], np.array([0]), mp,
                                           kscale, opts)
        nfact += nf
        mu[p] = mp[0]
        if not have[0]:
            return None, 1.0, held, nfact
        d = dd[0]
        dth = dtheta(d)
    if log.isEnabledFor(logging.DEBUG):
        log.debug("kink held: %d pairs after %d factorisations, descent %s",
                  int(np.count_nonzero(held)), nfact, bool(float(g[fd] @ d) < 0.0))
    if not np.any(held) or float(g[fd] @ d) >= 0.0:
        return None, 1.0, held, nfact
    # the trust limits without the kink, then the kink limit on the pairs not held
    sc = float(mech.step_scale(xf[None], d[None], opts, theta[None], kink=False)[0])
    free = outside & ~held & (theta + dth < land)
    if np.any(free):
        sc = min(sc, float(np.min((land[free] - theta[free]) / dth[free])))
    return d, sc, held, nfact


def minimize_energy(mech: NetworkMechanics, x_init: np.ndarray, cap=None,
                    opts: NewtonOptions = NewtonOptions(), theta_ref=None,
                    max_iter: int = 300, start: dict | None = None) -> EquilibriumResult:
    """Newton minimisation of the network energy (energy-based models only), for many RVEs.

    :func:`solve_equilibrium` drives the residual to zero and accepts steps that reduce its
    norm; near a fold of the equilibrium path (a buckling or snap-through point, where K_ii
    turns indefinite) that merit has a non-zero local minimum and Newton stalls. This solver
    instead descends the energy: each step solves ``(K_ii + μ k I) d = −g`` with the smallest
    shift μ (×10 from 1e-8) for which the factorisation has no negative pivot (inertia, see
    ``docs/theory.md`` §6), so d is a descent direction; the step (trust limits as in
    ``opts``) is accepted by an Armijo test on the energy change, computed from the internal
    forces by Simpson's rule along the step (no energy function needed: the forces at the
    start, the mid-point and the end; the end's with the stiffness, needed there when the step
    is accepted). μ is
    divided by 10 after full steps. It converges to a stable equilibrium (K_ii positive
    definite), e.g. the buckled state after a snap-through.

    Args:
        as :func:`solve_equilibrium`; ``max_iter``: Newton iterations; ``start``: the evaluation
        at ``x_init`` with the stiffness, where the caller has made it (see :func:`_descend`).

    Returns:
        EquilibriumResult (never raises for a hard point).

    Raises:
        InputError: the model is not conservative (``rotation="chord"``).
    """
    if mech.topo.rotation == "chord":
        raise InputError("minimize_energy: the chord model (paper eq. 16) has no energy; "
                         "use solve_equilibrium or solve_stabilized")
    return _descend(mech, x_init, cap, opts, theta_ref, max_iter, "energy", start)


def solve_stabilized(mech: NetworkMechanics, x_init: np.ndarray, cap=None,
                     opts: NewtonOptions = NewtonOptions(), theta_ref=None,
                     max_iter: int = 300, start: dict | None = None) -> EquilibriumResult:
    """Stabilised Newton for any model, the non-conservative chord model (eq. 16) included.

    The step is that of :func:`minimize_energy`, ``(K_ii + μ k I) d = −g`` with the smallest
    shift μ for which the factorisation's pivots are all positive (for the chord model's
    nearly symmetric Jacobian: its LDU without pivoting), so a point near an unstable
    equilibrium (compressed fibrils, buckling) is not drawn into it but moves on as along the
    damped dynamics ẋ = −g, like pseudo-transient continuation; μ is divided by 10 after full
    steps, so near a stable equilibrium the steps become Newton's. Without an energy the step
    is accepted by a non-monotone test on the scaled residual norm: finite and below
    ``opts.nonmonotone`` times the current one (a buckling network must pass through larger
    residuals on its way off an unstable state: with a monotone test the chord model stalled on
    scene 1's networks at 2-5 % strip-biaxial extension, measured); otherwise halved.

    Args, returns: as :func:`solve_equilibrium`; ``max_iter``: iterations; ``start``: as in
    :func:`minimize_energy`.
    """
    return _descend(mech, x_init, cap, opts, theta_ref, max_iter, "residual", start)


def _descend(mech, x_init, cap, opts, theta_ref, max_iter, accept, start=None) -> EquilibriumResult:
    """The loop of :func:`minimize_energy` (``accept="energy"``: an Armijo test on the energy
    change) and :func:`solve_stabilized` (``"residual"``: the non-monotone residual test).
    ``start``: the caller's :meth:`NetworkMechanics.evaluate` at ``x_init`` with ``need_K``
    and ``theta_ref`` (saves that evaluation); its arrays are taken over, not copied."""
    t0 = time.perf_counter()
    topo = mech.topo
    n = x_init.shape[0]
    fd = topo.fdofs
    xf = x_init.reshape(n, -1).copy()
    conv = np.zeros(n, bool)
    its = np.zeros(n, int)
    mu = np.zeros(n)
    kscale = _kscale(mech)
    capa = None if cap is None else np.asarray(cap, float)
    capsel = (lambda idx: None) if capa is None else (lambda idx: capa[idx])
    nt = len(topo.triples)
    thr = np.broadcast_to(topo.theta0, (n, nt)).copy() if theta_ref is None else np.array(theta_ref, float)
    ev = start if start is not None else mech.evaluate(xf.reshape(n, -1, 2), capa,
                                                       need_K=True, theta_ref=thr)
    g, Kl, T = ev["g"], ev["K"], ev["T"]
    thr = ev["theta"]
    res = _residual_norm(mech, g, T)
    merit = _merit(mech, g, T)
    nfact = 0
    factors = None if mech.compiled else FactorCache(n, topo.nf)
    kinked = np.zeros(n, bool)      # energy descent: the points that took a shortened step
    active = np.flatnonzero(np.isfinite(res))
    if topo.nf == 0:
        conv[:] = True
        active = active[:0]
    for it in range(max_iter + 1):
        done = res[active] <= (opts.rtol if it else opts.rtol_start)
        conv[active[done]] = True
        active = active[~done]
        if len(active) == 0 or it == max_iter:
            break
        dx, have, nf = _shifted_directions(mech, Kl, g, active, mu, kscale, opts, factors,
                                           first=it == 0)
        nfact += nf
        its[active] += 1
        sc = mech.step_scale(xf[active], dx, opts, thr[active],
                             kink=(("both" if opts.kink_out else "in")
                                   if accept == "residual" else False))
        kp = np.flatnonzero(kinked[active]) if accept == "energy" else []
        if len(kp) and opts.kink_active > 0 and mech.angular is not None:
            for j in kp:        # the kink held by an active set (few points: one at a time)
                p = active[j]
                d, s_, held, nf = _kink_held_direction(mech, xf[p], Kl[p], g[p], thr[p],
                                                       dx[j], mu, p, kscale, opts)
                nfact += nf
                if d is not None:
                    dx[j], sc[j] = d, s_
                else:
                    sc[j] = mech.step_scale(xf[p][None], dx[j][None], opts, thr[p][None],
                                            kink="in")[0]
        elif len(kp):   # the energy descent: the kink limit once a step was not taken in full
            sc[kp] = mech.step_scale(xf[active[kp]], dx[kp], opts, thr[active[kp]], kink="in")
        dx *= sc[:, None]
        if log.isEnabledFor(logging.DEBUG) and len(active) <= 4:
            # a few points (a whole network, a replay): the iterate's residual, the shift of
            # its step and the step's trust-limit scale (benchmarks/profile_dns_step.py)
            log.debug("%s it %d: residual %s, shift %s, step scale %s", accept, it,
                      np.array2string(res[active], precision=3),
                      np.array2string(mu[active], precision=1),
                      np.array2string(sc, precision=3))
        small = have & (np.max(np.abs(dx), axis=1, initial=0.0) < opts.xtol)
        slope = np.einsum("pf,pf->p", g[active][:, fd], dx)
        alpha = np.ones(len(active))
        pending = have & (slope < 0) if accept == "energy" else have.copy()
        base = xf[active]
        for ls in range(opts.ls_max + 4):
            idx = np.flatnonzero(pending)
            if len(idx) == 0:
                break
            pts = active[idx]
            # the end of the step with its stiffness on the first trial (usually accepted: the
            # stiffness is needed there), forces only after
            withK = ls == 0
            trial = base[idx].copy()
            trial[:, fd] += alpha[idx, None] * dx[idx]
            ev1 = mech.evaluate(trial.reshape(len(idx), -1, 2), capsel(pts), need_K=withK,
                                theta_ref=thr[pts])
            if accept == "energy":
                mid = base[idx].copy()
                mid[:, fd] += (0.5 * alpha[idx])[:, None] * dx[idx]
                gm = mech.evaluate(mid.reshape(len(idx), -1, 2), capsel(pts), need_K=False,
                                   theta_ref=thr[pts])["g"]
                # Simpson's rule for ΔE = α ∫₀¹ g(x + tαd)·d dt (g at t = 0 is the slope's)
                dE = alpha[idx] / 6.0 * (slope[idx]
                                         + 4.0 * np.einsum("pf,pf->p", gm[:, fd], dx[idx])
                                         + np.einsum("pf,pf->p", ev1["g"][:, fd], dx[idx]))
                ok = np.isfinite(dE) & (dE <= 1e-4 * alpha[idx] * slope[idx])
            else:
                mn = _merit(mech, ev1["g"], ev1["T"])
                ok = np.isfinite(mn) & (mn < opts.nonmonotone * merit[pts])
            if np.any(ok):
                sel = np.flatnonzero(ok)
                ps = pts[sel]
                evn = {k: ev1[k][sel] for k in ("g", "T", "theta")}
                evn["K"] = ev1["K"][sel] if withK else mech.evaluate(
                    trial[sel].reshape(len(sel), -1, 2), capsel(ps), need_K=True,
                    theta_ref=thr[ps])["K"]
                xf[ps] = trial[sel]
                g[ps], Kl[ps], T[ps] = evn["g"], evn["K"], evn["T"]
                thr[ps] = evn["theta"]
                res[ps] = _residual_norm(mech, evn["g"], evn["T"])
                merit[ps] = _merit(mech, evn["g"], evn["T"])
            pending[idx[ok]] = False
            alpha[idx[~ok]] *= 0.5
        rejected = active[pending | ~have]
        full = active[~pending & have & (alpha == 1.0)]
        mu[full] = np.where(mu[full] / 10.0 < opts.mu0, 0.0, mu[full] / 10.0)
        mu[rejected] = np.maximum(mu[rejected] * 10.0, opts.mu0 * 100)
        kinked[active[~pending & have & (alpha < 1.0)]] = True
        kinked[rejected] = True
        # residual floor, as in solve_equilibrium: the descent step vanishes while the residual
        # is small but not tiny (stiff short-segment springs)
        floor = small & (res[active] <= np.sqrt(opts.rtol))
        conv[active[floor]] = True
        active = active[~floor & (mu[active] < 1e12)]
    return _result(mech, xf, conv, its, mu, g, Kl, T, thr, nfact, factors, t0)


#: iterative refinement of a reused factorisation (condense): converged when every column's
#: remaining error is below REFINE_TOL of that column's size, or when the corrections stop
#: shrinking below REFINE_FLOOR (round-off of the ill-conditioned K_ii: a fresh direct solve is
#: no more accurate; seen at 1e-11 to 3e-11 with the chord model at K = 0.01). The remaining
#: error after a correction c_k is estimated from the observed contraction ρ = |c_k| / |c_{k-1}|
#: as ρ |c_k| (the next correction), accepted only when ρ ≤ REFINE_RHO (a clearly contracting
#: iteration); the first correction, with no ρ yet, must itself be below REFINE_TOL. Otherwise
#: give up after REFINE_MAX corrections or when a correction shrinks by less than half, and
#: factorise afresh. 1e-10 is two orders below what the macro Newton needs of its tangent (its
#: relative tolerance is 1e-8) and far below the FD checks' 1e-5.
REFINE_TOL = 1e-10
REFINE_FLOOR = 1e-8
REFINE_RHO = 0.1
REFINE_MAX = 8


def _refined_solve(topo, lu, lu_points, targets, pos, vals, rhs):
    """Solve ``K_ii(x*) X = rhs`` for points ``targets`` with the factorisation ``lu`` of a
    nearby matrix (the last Newton iterate's), by iterative refinement against the exact
    block values ``vals`` (k, nnz).

    Returns (X (k, nf, m), converged (k,) bool).
    """
    nfd = topo.nf
    k, _, m = rhs.shape
    nb = len(lu_points)
    A = topo.block_diag(vals, "ii", "csr")

    def lu_solve(r):
        full = np.zeros((nb, nfd, m))
        full[pos] = r
        return lu.solve(full)[pos]

    X = lu_solve(rhs)
    todo = np.arange(k)
    ok = np.zeros(k, bool)
    last = np.full(k, np.inf)
    for _ in range(REFINE_MAX):
        if len(todo) == 0:
            break
        r = rhs - np.asarray(A @ X.reshape(k * nfd, m)).reshape(k, nfd, m)
        dX = lu_solve(r)
        X[todo] += dX[todo]
        size = np.max(np.abs(X[todo]), axis=1)                     # (t, m)
        corr = np.max(np.abs(dX[todo]), axis=1)
        rel = np.max(corr / np.maximum(size, 1e-300), axis=1)      # worst column
        stalled = ~(rel <= 0.5 * last[todo])
        prev = last[todo]
        rho = np.where(np.isfinite(prev), rel / np.where(np.isfinite(prev), prev, 1.0), np.inf)
        good = ((rel <= REFINE_TOL) | ((rho <= REFINE_RHO) & (rho * rel <= REFINE_TOL))
                | (stalled & (rel <= REFINE_FLOOR)))
        ok[todo[good]] = True
        slow = ~good & stalled
        last[todo] = rel
        todo = todo[~good & ~slow]
    ok &= np.all(np.isfinite(X), axis=(1, 2))
    return X, ok


def condense(mech: NetworkMechanics, x: np.ndarray, M: np.ndarray, cap=None,
             dcap: np.ndarray | None = None, mu: float = 0.0, theta_ref=None,
             eq: EquilibriumResult | None = None, inertia: bool = False):
    """Sensitivities of free-node positions and boundary forces to the boundary drive.

    The boundary positions move as ``dx_b = M dθ`` (M: (2 n_b, n_modes), the same for all
    points). At equilibrium ``K_ii dx_i + K_ib dx_b (+ ∂g_i/∂cap dcap) = 0``, so

        dx_i/dθ = −K_ii⁻¹ (K_ib M + ∂g_i/∂cap ⊗ dcap/dθ)
        df_b/dθ =  K_bb M + K_bi dx_i/dθ + ∂g_b/∂cap ⊗ dcap/dθ

    With ``eq`` (the :func:`solve_equilibrium` result that produced ``x``) its forces and
    stiffness at ``x`` are used, and each point's last Newton factorisation (at the iterate
    before ``x``) is reused by iterative refinement against the exact ``K_ii(x)``: the tangent
    is exact to the refinement tolerance without a new factorisation. Points without a usable
    factorisation (converged without a Newton step, fall-backs, refinement not contracting)
    are factorised afresh, all together as one block-diagonal matrix.

    Args:
        x: (n, N, 2) converged positions.
        M: (2 n_b, n_modes) boundary drive modes (boundary dof order of ``topo.bdofs``).
        cap: (n,) caps or None; dcap: (n, n_modes) derivative of the cap w.r.t. the modes.
        mu: relative regularisation of K_ii (for floppy networks).
        eq: the equilibrium result at ``x`` (optional, saves an evaluation and factorisations).
        inertia: also count the negative eigenvalues of each K_ii (symmetric models only).

    Returns:
        (dxi, dfb, g, ok): (n, nf, n_modes), (n, 2 n_b, n_modes), the internal force
        (n, ndof) and (n,) False where the condensation failed (singular or invalid state);
        with ``inertia``, a fifth array (n,) int: negative eigenvalues of K_ii (of the
        factorised matrix: the last Newton iterate's where reused), −1 where unknown.
    """
    topo = mech.topo
    n = x.shape[0]
    m = M.shape[1]
    need_dcap = cap is not None and dcap is not None
    if eq is not None and eq.K is not None and eq.g is not None:
        g, K = eq.g, eq.K
        dgc = mech.dg_dcap(x, cap) if need_dcap else None
        factors = eq.factors
    else:
        ev = mech.evaluate(x, cap, need_K=True, need_dcap=need_dcap, theta_ref=theta_ref)
        g, K, dgc = ev["g"], ev["K"], ev.get("dg_dcap")
        factors = None
    V = {k: K[:, topo.kslice(k)] for k in K_BLOCKS}
    nfd, nbd = topo.nf, len(topo.bdofs)
    # K_ib M and K_bb M for all points at once (block-diagonal sparse times stacked M)
    Ms = np.tile(M, (n, 1))
    rhs = np.asarray(topo.block_diag(V["ib"], "ib", "csr") @ Ms).reshape(n, nfd, m)
    KbbM = np.asarray(topo.block_diag(V["bb"], "bb", "csr") @ Ms).reshape(n, nbd, m)
    if need_dcap:
        rhs += dgc[:, topo.fdofs, None] * dcap[:, None, :]
    ok = np.all(np.isfinite(g), axis=1) & np.all(np.isfinite(K), axis=1)
    neg = np.full(n, -1)
    if nfd:
        vals = np.array(V["ii"])
        kscale = _kscale(mech)
        if mu:
            vals[:, topo.diag_ii] += mu * kscale
        sol = np.full((n, nfd, m), np.nan)
        done = np.zeros(n, bool)
        if factors is not None and not mu:
            for j, (lu, pts) in enumerate(factors.entries):
                tgt = np.flatnonzero((factors.owner == j) & ok)
                if lu is None or len(tgt) == 0:
                    continue
                X, good = _refined_solve(topo, lu, pts, tgt, factors.pos[tgt], vals[tgt], rhs[tgt])
                sol[tgt[good]] = X[good]
                done[tgt[good]] = True
                if inertia:
                    neg[tgt] = lu.negative_pivots()[factors.pos[tgt]]
        rest = np.flatnonzero(ok & ~done)
        if len(rest):
            lu = mech.factorize(vals[rest])
            sol[rest] = lu.solve(rhs[rest])
            if inertia:
                neg[rest] = lu.negative_pivots()
            # singular points: one by one with a tiny shift (floppy networks); a point that
            # still fails gets NaN sensitivities and is reported by the caller
            for p in rest[lu.singular]:     # failure path only, not the hot path
                for shift in (1e-10, 1e-7):
                    v = vals[p:p + 1].copy()
                    v[:, topo.diag_ii] += shift * kscale
                    lp = mech.factorize(v)
                    if not lp.singular[0]:
                        sol[p] = lp.solve(rhs[p:p + 1])[0]
                        break
            del lu
        dxi = -sol
    else:
        dxi = np.zeros((n, 0, m))
        neg[:] = 0
    ok &= np.all(np.isfinite(dxi), axis=(1, 2))
    dxi[~ok] = 0.0
    dfb = KbbM
    if nfd:
        dfb += np.asarray(topo.block_diag(V["bi"], "bi", "csr") @ dxi.reshape(n * nfd, m)).reshape(n, nbd, m)
    if need_dcap:
        dfb += dgc[:, topo.bdofs, None] * dcap[:, None, :]
    if inertia:
        return dxi, dfb, g, ok, neg
    return dxi, dfb, g, ok

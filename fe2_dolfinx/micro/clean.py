"""Clean-up of fibril networks: what a real (traced or generated) network needs before mechanics.

A network part with no path to the RVE boundary carries no load and makes the equilibrium
problem singular; dangling ends (interior nodes of degree 1) carry no force either and only add
zero-stiffness modes; coincident nodes, zero-length and duplicate segments break the segment
law. :func:`clean_network` removes all of these and says what it removed in a
:class:`CleanReport` (also logged at INFO and stored in the result's ``meta["clean"]``).
:func:`collapse_degree2` merges chains of interior degree-2 nodes whose segments are (nearly)
collinear, as in the traced ``*_polyline`` networks.

Pure numpy/scipy; never imports dolfinx, petsc4py or mpi4py.
"""
from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from ..errors import InputError, NetworkFormatError
from .network import Network

log = logging.getLogger(__name__)

__all__ = ["CleanReport", "clean_network", "collapse_degree2", "connected_parts"]


@dataclass(frozen=True)
class CleanReport:
    """What :func:`clean_network` removed (counts), in the order the steps run.

    Attributes:
        nodes_in, segments_in, boundary_in: sizes of the input network.
        merged_nodes: nodes merged into a coincident node (within ``merge_tol``).
        zero_length_segments: segments removed because both ends became the same node.
        duplicate_segments: segments removed because another one joins the same two nodes.
        removed_components: connected components removed (fewer than ``min_boundary_nodes``
            boundary nodes: no path to the boundary).
        component_nodes, component_segments: nodes / segments in those components.
        pruned_dangling_segments, pruned_dangling_nodes: removed by repeatedly pruning interior
            nodes of degree 1 (a boundary node left without segments counts here too).
        isolated_nodes: nodes that had no segment in the input (after merging), dropped.
        isolated_boundary_nodes: how many of those were boundary nodes.

    ``nodes_in = merged_nodes + isolated_nodes + component_nodes + pruned_dangling_nodes +
    nodes_out`` and ``segments_in = zero_length_segments + duplicate_segments +
    component_segments + pruned_dangling_segments + segments_out``.
        nodes_out, segments_out, boundary_out: sizes of the result.
        kept_components: connected components in the result.
    """

    nodes_in: int
    segments_in: int
    boundary_in: int
    merged_nodes: int = 0
    zero_length_segments: int = 0
    duplicate_segments: int = 0
    removed_components: int = 0
    component_nodes: int = 0
    component_segments: int = 0
    pruned_dangling_segments: int = 0
    pruned_dangling_nodes: int = 0
    isolated_nodes: int = 0
    isolated_boundary_nodes: int = 0
    nodes_out: int = 0
    segments_out: int = 0
    boundary_out: int = 0
    kept_components: int = 0

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)

    @property
    def changed(self) -> bool:
        """True when anything was removed or merged."""
        return (self.nodes_in, self.segments_in) != (self.nodes_out, self.segments_out)

    def __str__(self) -> str:
        return (f"clean: {self.nodes_in}->{self.nodes_out} nodes, {self.segments_in}->"
                f"{self.segments_out} segments, {self.boundary_in}->{self.boundary_out} boundary; "
                f"removed {self.removed_components} floating component(s) "
                f"({self.component_nodes} nodes, {self.component_segments} segments), "
                f"pruned {self.pruned_dangling_segments} dangling segment(s), merged "
                f"{self.merged_nodes} coincident node(s), dropped {self.zero_length_segments} "
                f"zero-length + {self.duplicate_segments} duplicate segment(s) and "
                f"{self.isolated_nodes} isolated node(s); {self.kept_components} component(s) kept")


def connected_parts(n_nodes: int, segments: np.ndarray) -> tuple[int, np.ndarray]:
    """Connected components of the graph (nodes, segments).

    Args:
        n_nodes: number of nodes.
        segments: (m, 2) int node pairs.

    Returns:
        (n_components, labels) with labels (n_nodes,) int component id per node (an isolated
        node is its own component).
    """
    segments = np.asarray(segments, dtype=np.int64).reshape(-1, 2)
    g = coo_matrix((np.ones(len(segments), dtype=np.int8), (segments[:, 0], segments[:, 1])),
                   shape=(n_nodes, n_nodes))
    n_comp, labels = connected_components(g, directed=False)
    return int(n_comp), labels.astype(np.int64)


def _merge_coincident(nodes, boundary_mask, tol):
    """Map each node to the smallest id within tol of it (transitively); boundary coords win."""
    from scipy.spatial import cKDTree

    n = len(nodes)
    rep = np.arange(n)
    if tol <= 0 or n < 2:
        return rep, nodes
    pairs = cKDTree(nodes).query_pairs(r=tol, output_type="ndarray")
    if len(pairs) == 0:
        return rep, nodes
    _, lab = connected_parts(n, pairs)
    # representative: the smallest id in each group (deterministic)
    first = np.full(lab.max() + 1, n, dtype=np.int64)
    np.minimum.at(first, lab, np.arange(n))
    rep = first[lab]
    nodes = nodes.copy()
    # a merged group containing a boundary node keeps that node's (on-edge) coordinates
    bidx = np.flatnonzero(boundary_mask & (rep != np.arange(n)))
    for i in bidx[np.argsort(bidx, kind="stable")]:
        r = rep[i]
        if not boundary_mask[r]:
            nodes[r] = nodes[i]
    return rep, nodes


def _used(n, segments):
    used = np.zeros(n, dtype=bool)
    used[segments.ravel()] = True
    return used


def _dedupe(segments, fibril):
    """Drop self-loops and repeated node pairs (keeping the first). Returns kept mask parts."""
    loop = segments[:, 0] == segments[:, 1]
    key = np.sort(segments, axis=1)
    idx = np.flatnonzero(~loop)
    _, first = np.unique(key[idx], axis=0, return_index=True)
    keep = np.zeros(len(segments), dtype=bool)
    keep[idx[first]] = True
    return keep, int(loop.sum()), int((~loop).sum() - len(first))


def clean_network(net: Network, *, prune_dangling: bool = True, merge_tol: float = 1e-9,
                  min_boundary_nodes: int = 1) -> tuple[Network, CleanReport]:
    """Remove what carries no load; renumber compactly.

    Steps, in order: merge nodes closer than ``merge_tol`` (a group keeps its smallest id, and a
    boundary member's coordinates); drop segments whose ends became one node and repeated node
    pairs (the first one is kept, with its fibril id); remove connected components with fewer
    than ``min_boundary_nodes`` boundary nodes; if ``prune_dangling``, repeatedly remove
    interior nodes of degree 1 with their segment (boundary nodes are never pruned; they are
    prescribed); drop nodes without segments; renumber nodes and segments keeping their
    relative order.

    Args:
        net: the network to clean (not modified).
        prune_dangling: prune dangling ends (default True).
        merge_tol: distance (RVE units) below which nodes are coincident; 0 disables merging.
            A larger value also contracts very short segments: generated networks have a few
            segments far shorter than the mean (500 fibrils: ~30 below 1e-3, the shortest
            ~1e-7, against a mean of 0.035), which make angular springs very stiff;
            ``merge_tol=1e-3`` merges their ends into crosslinks of degree 4 (nodes move by
            at most ``merge_tol``; no crossings appeared in our checks, but none is ruled
            out at that scale).
        min_boundary_nodes: a component needs at least this many boundary nodes to stay (1:
            any path to the boundary; 2 also removes parts hanging from a single boundary
            node, which can rotate freely about it when the rotational stiffness is 0).

    Returns:
        (cleaned network, report). The cleaned network's meta is the input's plus
        ``meta["clean"]`` (the report as a dict).

    Raises:
        NetworkFormatError: nothing is left (no component reaches the boundary).
        InputError: a bad option value.
    """
    if not (merge_tol >= 0 and math.isfinite(merge_tol)):
        raise InputError(f"merge_tol: expected a finite distance >= 0, got {merge_tol!r}")
    if int(min_boundary_nodes) != min_boundary_nodes or min_boundary_nodes < 1:
        raise InputError(f"min_boundary_nodes: expected an integer >= 1, got {min_boundary_nodes!r}")
    n0, m0, k0 = net.n_nodes, net.n_segments, len(net.boundary)
    nodes = np.array(net.nodes)
    bmask = np.zeros(n0, dtype=bool)
    bmask[net.boundary] = True

    # 1. coincident nodes
    rep, nodes = _merge_coincident(nodes, bmask, merge_tol)
    merged = int(np.count_nonzero(rep != np.arange(n0)))
    bm = np.zeros(n0, dtype=bool)
    np.logical_or.at(bm, rep, bmask)  # a group is on the boundary if any member is
    bmask = bm & (rep == np.arange(n0))
    segs = rep[net.segments]
    fib = np.array(net.fibril)

    # 2. zero-length and duplicate segments
    keep, n_zero, n_dup = _dedupe(segs, fib)
    segs, fib = segs[keep], fib[keep]
    valid = rep == np.arange(n0)  # merged-away nodes are counted in merged_nodes
    used2 = _used(n0, segs)
    isolated = valid & ~used2

    # 3. components without (enough) boundary
    n_comp, lab = connected_parts(n0, segs)
    has_seg = np.zeros(n_comp, dtype=bool)
    has_seg[lab[segs[:, 0]]] = True
    nb = np.bincount(lab[bmask], minlength=n_comp)
    drop_comp = has_seg & (nb < min_boundary_nodes)
    seg_drop = drop_comp[lab[segs[:, 0]]]
    segs, fib = segs[~seg_drop], fib[~seg_drop]
    used3 = _used(n0, segs)

    # 4. dangling ends: interior nodes of degree 1, repeatedly
    pruned_segs = 0
    if prune_dangling:
        live = np.ones(len(segs), dtype=bool)
        deg = np.bincount(segs.ravel(), minlength=n0)
        while True:
            leaf = (deg == 1) & ~bmask
            if not leaf.any():
                break
            kill = live & (leaf[segs[:, 0]] | leaf[segs[:, 1]])
            live &= ~kill
            pruned_segs += int(kill.sum())
            deg = np.bincount(segs[live].ravel(), minlength=n0)
        segs, fib = segs[live], fib[live]
    used = _used(n0, segs)

    # 5. renumber (nodes without segments are dropped)
    new_id = np.cumsum(used) - 1
    out_nodes = nodes[used]
    out_segs = new_id[segs]
    out_bnd = new_id[np.flatnonzero(used & bmask)]
    n_drop_comp = int(drop_comp.sum())
    if len(out_segs) == 0 or len(out_bnd) == 0:
        raise NetworkFormatError(
            f"clean_network: expected a network with a load path to the boundary, got none "
            f"({n_drop_comp} component(s) with fewer than {min_boundary_nodes} boundary node(s) "
            f"removed, {pruned_segs} dangling segment(s) pruned from {m0} segments)")
    n_comp_out, _ = connected_parts(len(out_nodes), out_segs)
    report = CleanReport(
        nodes_in=n0, segments_in=m0, boundary_in=k0, merged_nodes=merged,
        zero_length_segments=n_zero, duplicate_segments=n_dup,
        removed_components=n_drop_comp, component_nodes=int(np.count_nonzero(used2 & ~used3)),
        component_segments=int(seg_drop.sum()), pruned_dangling_segments=pruned_segs,
        pruned_dangling_nodes=int(np.count_nonzero(used3 & ~used)),
        isolated_nodes=int(isolated.sum()), isolated_boundary_nodes=int(np.count_nonzero(isolated & bmask)),
        nodes_out=len(out_nodes), segments_out=len(out_segs), boundary_out=len(out_bnd),
        kept_components=n_comp_out)
    log.info("%s", report)
    meta = dict(net.meta)
    meta["clean"] = report.as_dict() | {"prune_dangling": bool(prune_dangling),
                                        "merge_tol": float(merge_tol),
                                        "min_boundary_nodes": int(min_boundary_nodes)}
    # the input's record type (a SampleNetwork keeps its box)
    return dataclasses.replace(net, nodes=out_nodes, segments=out_segs, boundary=out_bnd,
                               fibril=fib, meta=meta), report


def collapse_degree2(net: Network, straightness_tol: float = 1e-6) -> Network:
    """Merge chains of interior degree-2 nodes whose two segments are nearly collinear.

    A degree-2 interior node ``v`` between ``a`` and ``b`` is removed when the angle between
    ``v − a`` and ``b − v`` is at most ``straightness_tol`` (radians); a run of such nodes
    becomes one segment joining the two nodes that end the run. The tolerance is per node, so
    a gently curved chain can still be straightened: with ``straightness_tol = π`` every
    interior degree-2 node goes (crosslink-to-crosslink chords, as in the non-polyline real
    networks; that changes the network's slack and hence its mechanics). Segments that would
    become a loop or repeat an existing node pair are dropped. Nodes are renumbered compactly.

    Args:
        net: the network (not modified).
        straightness_tol: maximal turning angle (radians, in [0, π]) at a removed node.

    Returns:
        The network with the chains collapsed; ``meta["collapse_degree2"]`` holds the
        tolerance and the number of nodes removed.
    """
    if not (0 <= straightness_tol <= math.pi):
        raise InputError(f"straightness_tol: expected an angle in [0, pi] radians, got {straightness_tol!r}")
    n = net.n_nodes
    segs = np.asarray(net.segments)
    deg = net.degree
    bmask = np.zeros(n, dtype=bool)
    bmask[net.boundary] = True
    cand = np.flatnonzero((deg == 2) & ~bmask)
    # the two neighbours of each candidate
    inc_seg = np.concatenate([np.arange(len(segs)), np.arange(len(segs))])
    inc_node = segs.T.ravel()
    other = segs[:, ::-1].T.ravel()
    order = np.lexsort((inc_seg, inc_node))
    inc_node, other, inc_seg = inc_node[order], other[order], inc_seg[order]
    first = np.searchsorted(inc_node, cand)
    a, b = other[first], other[first + 1]
    x = net.nodes
    u = x[cand] - x[a]
    w = x[b] - x[cand]
    cosang = np.einsum("ij,ij->i", u, w) / (np.linalg.norm(u, axis=1) * np.linalg.norm(w, axis=1))
    turn = np.arccos(np.clip(cosang, -1.0, 1.0))
    removable = np.zeros(n, dtype=bool)
    removable[cand[(turn <= straightness_tol) & (a != b)]] = True

    # walk chains from every segment end at a kept node, through removable nodes
    adj_start = np.searchsorted(inc_node, np.arange(n + 1))
    seg_used = np.zeros(len(segs), dtype=bool)
    new_segs, new_fib = [], []
    inc_node_l, other_l, inc_seg_l = inc_node.tolist(), other.tolist(), inc_seg.tolist()
    adj_l = adj_start.tolist()
    rem_l = removable.tolist()
    fib_l = net.fibril.tolist()
    # unordered node pairs present (membership only; iteration order is never used): first the
    # segments between two kept nodes, which stay as they are
    seen = {(min(p, q), max(p, q)) for p, q in segs.tolist() if not (rem_l[p] or rem_l[q])}

    def emit(chain, f):
        # chain: node ids from a kept node through removed ones to a kept node; emit its chord,
        # or, where the chord would be a loop or repeat a pair, keep one or two inner nodes
        ends = (min(chain[0], chain[-1]), max(chain[0], chain[-1]))
        if len(chain) == 2:
            keep_at = [0, 1]  # a segment between kept nodes
        elif chain[0] != chain[-1] and ends not in seen:
            keep_at = [0, len(chain) - 1]
        elif chain[0] != chain[-1] and len(chain) >= 3:
            keep_at = [0, len(chain) // 2, len(chain) - 1]
        elif len(chain) >= 4:
            keep_at = [0, len(chain) // 3, (2 * len(chain)) // 3, len(chain) - 1]
        else:
            keep_at = list(range(len(chain)))  # too short to change: keep as it is
        for i, j in zip(keep_at[:-1], keep_at[1:]):
            new_segs.append((chain[i], chain[j]))
            new_fib.append(f)
            seen.add((min(chain[i], chain[j]), max(chain[i], chain[j])))

    for s in range(len(segs)):
        if seg_used[s]:
            continue
        p, q = int(segs[s, 0]), int(segs[s, 1])
        if rem_l[p] and rem_l[q]:
            continue  # walked from a kept end (or a pure cycle, handled below)
        if rem_l[p]:
            p, q = q, p  # start at the kept end
        seg_used[s] = True
        chain = [p, q]
        cur, cs = q, s
        while rem_l[cur]:
            k0, k1 = adj_l[cur], adj_l[cur] + 1
            nxt_k = k1 if inc_seg_l[k0] == cs else k0
            cs = inc_seg_l[nxt_k]
            cur = other_l[nxt_k]
            seg_used[cs] = True
            chain.append(cur)
        emit(chain, fib_l[s])
    # cycles made only of removable nodes (no path to anything else): keep them as they were
    for s in np.flatnonzero(~seg_used).tolist():
        new_segs.append((int(segs[s, 0]), int(segs[s, 1])))
        new_fib.append(fib_l[s])
    new_segs = np.asarray(new_segs, dtype=np.int64).reshape(-1, 2)
    new_fib = np.asarray(new_fib, dtype=np.int64)
    used = np.zeros(n, dtype=bool)
    used[new_segs.ravel()] = True
    new_id = np.cumsum(used) - 1
    meta = dict(net.meta)
    meta["collapse_degree2"] = {"straightness_tol": float(straightness_tol),
                                "removed_nodes": int(n - used.sum())}
    log.info("collapse_degree2: %d -> %d nodes, %d -> %d segments (tol %.3g rad)",
             n, int(used.sum()), len(segs), len(new_segs), straightness_tol)
    return Network(net.nodes[used], new_id[new_segs], new_id[np.flatnonzero(used & bmask)],
                   new_fib, meta)

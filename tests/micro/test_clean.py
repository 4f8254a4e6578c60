"""Network clean-up on synthetic cases and on every real network in shared/data/networks."""
import os
from pathlib import Path

import numpy as np
import pytest

from fe2_dolfinx.errors import InputError, NetworkFormatError
from fe2_dolfinx.micro.clean import clean_network, collapse_degree2, connected_parts
from fe2_dolfinx.micro.network import Network, load_network


def shared_dir() -> Path:
    """The shared folder: $FE2_SHARED, else <repo root>/../shared (as in a fresh clone's CI)."""
    env = os.environ.get("FE2_SHARED")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[2].parent / "shared"


NETWORK_DIR = shared_dir() / "data" / "networks"
REAL = sorted(NETWORK_DIR.glob("*.npz")) if NETWORK_DIR.is_dir() else []


def check_identities(rep):
    assert rep.nodes_in == (rep.merged_nodes + rep.isolated_nodes + rep.component_nodes
                            + rep.pruned_dangling_nodes + rep.nodes_out)
    assert rep.segments_in == (rep.zero_length_segments + rep.duplicate_segments
                               + rep.component_segments + rep.pruned_dangling_segments
                               + rep.segments_out)


def check_clean(c: Network):
    """A cleaned network: every component reaches the boundary, no interior leaves."""
    assert (c.degree > 0).all()
    assert (c.degree[c.interior] >= 2).all()
    ncomp, lab = connected_parts(c.n_nodes, c.segments)
    has_b = np.zeros(ncomp, dtype=bool)
    has_b[lab[c.boundary]] = True
    assert has_b.all()
    assert len(np.unique(np.sort(c.segments, axis=1), axis=0)) == c.n_segments


def synthetic():
    """A boundary-spanning cross, a floating triangle, a dangling chain, an isolated node,
    a duplicate segment and a node coincident with another (1e-12 apart)."""
    nodes = np.array([
        [0.0, 0.5], [0.5, 0.5], [1.0, 0.5],          # 0-2: horizontal line through the middle
        [0.5, 0.0], [0.5, 1.0],                      # 3-4: vertical line ends
        [0.2, 0.2], [0.3, 0.2], [0.25, 0.3],         # 5-7: floating triangle
        [0.7, 0.7], [0.8, 0.8], [0.9, 0.85],         # 8-10: dangling chain from node 1
        [0.1, 0.9],                                  # 11: isolated
        [0.5 + 1e-12, 0.5],                          # 12: coincident with node 1
    ])
    segs = np.array([
        [0, 1], [1, 2], [3, 1], [12, 4],             # the cross (node 12 == node 1)
        [5, 6], [6, 7], [7, 5],                      # triangle
        [1, 8], [8, 9], [9, 10],                     # dangling chain
        [2, 1],                                      # duplicate of [1, 2]
    ])
    boundary = [0, 2, 3, 4]
    return Network(nodes, segs, boundary, np.arange(len(segs)), {"name": "synthetic"})


def test_synthetic_counts():
    net = synthetic()
    c, rep = clean_network(net)
    assert rep.merged_nodes == 1
    assert rep.duplicate_segments == 1
    assert rep.zero_length_segments == 0
    assert rep.removed_components == 1 and rep.component_nodes == 3 and rep.component_segments == 3
    assert rep.pruned_dangling_segments == 3 and rep.pruned_dangling_nodes == 3
    assert rep.isolated_nodes == 1 and rep.isolated_boundary_nodes == 0
    assert (rep.nodes_out, rep.segments_out, rep.boundary_out) == (5, 4, 4)
    assert rep.kept_components == 1
    check_identities(rep)
    check_clean(c)
    # the cross survives intact, numbered in input order
    np.testing.assert_array_equal(c.nodes, net.nodes[[0, 1, 2, 3, 4]])
    assert sorted(map(tuple, np.sort(c.segments, 1))) == [(0, 1), (1, 2), (1, 3), (1, 4)]
    np.testing.assert_array_equal(c.boundary, [0, 2, 3, 4])
    assert c.meta["name"] == "synthetic" and c.meta["clean"]["merged_nodes"] == 1
    s = str(rep)
    assert "\n" not in s and "1 floating component" in s and "3 dangling" in s


def test_no_pruning_keeps_dangling_chain():
    c, rep = clean_network(synthetic(), prune_dangling=False)
    assert rep.pruned_dangling_segments == 0 and rep.segments_out == 7
    check_identities(rep)


def test_zero_length_after_merge():
    nodes = np.array([[0, 0.5], [0.5, 0.5], [0.5 + 1e-11, 0.5], [1, 0.5]])
    net = Network(nodes, [[0, 1], [1, 2], [2, 3]], [0, 3])
    c, rep = clean_network(net)
    assert rep.merged_nodes == 1 and rep.zero_length_segments == 1 and c.n_segments == 2
    check_identities(rep)


def test_boundary_coordinates_win_a_merge():
    # node 0 (not listed as boundary, 1e-12 off the edge) and boundary node 1 merge: the group
    # keeps the smallest id, the boundary member's coordinates, and is a boundary node
    nodes = np.array([[1e-12, 0.5], [0.0, 0.5], [0.5, 0.5], [1.0, 0.5]])
    net = Network(nodes, [[0, 2], [1, 2], [2, 3]], [1, 3])
    c, rep = clean_network(net)
    assert rep.merged_nodes == 1 and rep.duplicate_segments == 1
    assert c.n_nodes == 3 and len(c.boundary) == 2
    assert c.nodes[c.boundary[0], 0] == 0.0


def test_component_hanging_from_one_boundary_node():
    # a loop attached to the boundary at one node only
    nodes = np.array([[0.0, 0.5], [0.3, 0.5], [0.4, 0.6], [0.4, 0.4],
                      [0.5, 0.0], [0.5, 1.0]])
    segs = [[0, 1], [1, 2], [2, 3], [3, 1], [4, 5]]
    net = Network(nodes, segs, [0, 4, 5])
    c1, r1 = clean_network(net)
    assert r1.removed_components == 0 and c1.n_segments == 5
    c2, r2 = clean_network(net, min_boundary_nodes=2)
    assert r2.removed_components == 1 and c2.n_segments == 1
    check_identities(r2)


def test_nothing_left_raises():
    nodes = np.array([[0.0, 0.5], [0.3, 0.5], [0.6, 0.5]])
    net = Network(nodes, [[1, 2]], [0])
    with pytest.raises(NetworkFormatError, match="expected a network with a load path"):
        clean_network(net)


def test_bad_options():
    with pytest.raises(InputError, match="merge_tol"):
        clean_network(synthetic(), merge_tol=-1)
    with pytest.raises(InputError, match="min_boundary_nodes"):
        clean_network(synthetic(), min_boundary_nodes=0)
    with pytest.raises(InputError, match="straightness_tol"):
        collapse_degree2(synthetic(), straightness_tol=4.0)


def test_collapse_degree2_straight_chain():
    # 0 -- 1 -- 2 -- 3 straight (1, 2 collapsible), 3 -- 4 bent at 3? 3 is degree 2 but bent
    nodes = np.array([[0.0, 0.5], [0.2, 0.5], [0.4, 0.5], [0.6, 0.5], [0.8, 0.7], [1.0, 0.7]])
    net = Network(nodes, [[0, 1], [1, 2], [2, 3], [3, 4], [4, 5]], [0, 5])
    c = collapse_degree2(net, straightness_tol=1e-6)
    assert c.n_nodes == 4 and c.n_segments == 3
    np.testing.assert_allclose(c.total_length, net.total_length, rtol=1e-14)
    call = collapse_degree2(net, straightness_tol=np.pi)
    assert call.n_segments == 1 and call.n_nodes == 2


def test_collapse_keeps_parallel_chains_and_loops():
    # two chains between crosslinks 1 and 2, and a loop on node 1
    nodes = np.array([[0.0, 0.5], [0.3, 0.5], [0.7, 0.5], [1.0, 0.5],
                      [0.5, 0.6], [0.5, 0.4], [0.3, 0.8], [0.2, 0.8], [0.25, 0.9]])
    segs = [[0, 1], [2, 3], [1, 4], [4, 2], [1, 5], [5, 2], [1, 6], [6, 7], [7, 8], [8, 1]]
    net = Network(nodes, segs, [0, 3])
    c = collapse_degree2(net, straightness_tol=np.pi)
    # the first chain becomes the chord 1-2, the second keeps its middle node, the loop two
    assert c.n_segments == 2 + 1 + 2 + 3
    assert len(np.unique(np.sort(c.segments, 1), axis=0)) == c.n_segments
    ncomp, _ = connected_parts(c.n_nodes, c.segments)
    assert ncomp == 1


@pytest.mark.skipif(not REAL, reason=f"no real networks found in {NETWORK_DIR}")
@pytest.mark.parametrize("path", REAL, ids=[p.name for p in REAL])
def test_real_network_cleans(path):
    net = load_network(path)
    assert net.meta.get("source")
    c, rep = clean_network(net)
    check_identities(rep)
    check_clean(c)
    assert rep.nodes_out > 0.5 * rep.nodes_in
    assert c.lengths0.min() > 0
    if "polyline" in path.name:
        # the polyline traces have long floppy degree-2 chains; collapsing them all gives the
        # published crosslink-to-crosslink network's topology (same counts and degree
        # histogram; which inner node a parallel chain keeps differs, so lengths differ a bit)
        assert (c.degree == 2).sum() > 0.5 * c.n_nodes
        straight = collapse_degree2(c, straightness_tol=np.pi)
        ref = load_network(path.with_name(path.name.replace("_polyline", "")))
        assert (straight.n_nodes, straight.n_segments) == (ref.n_nodes, ref.n_segments)
        np.testing.assert_array_equal(np.bincount(straight.degree), np.bincount(ref.degree))
        np.testing.assert_allclose(straight.total_length, ref.total_length, rtol=0.01)
        check_clean(straight)
    if path.name.startswith("mumfim"):
        assert c.degree.max() >= 10  # high-degree crosslinks survive untouched

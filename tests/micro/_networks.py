"""Small networks for the micro tests (built in code; no files needed)."""
import numpy as np

from fe2_dolfinx.micro.clean import clean_network
from fe2_dolfinx.micro.generate import generate_network
from fe2_dolfinx.micro.network import Network


def lattice(k: int) -> Network:
    """A k x k square lattice of segments spanning the unit square (no edge-parallel segments
    on the boundary); boundary nodes are the lattice points on the edges, corners excluded."""
    g = np.linspace(0.0, 1.0, k + 1)
    X, Y = np.meshgrid(g, g, indexing="ij")
    nodes = np.c_[X.ravel(), Y.ravel()]
    idx = np.arange(len(nodes)).reshape(k + 1, k + 1)
    segs = []
    for i in range(k + 1):
        for j in range(k + 1):
            if i < k and 0 < j < k:
                segs.append((idx[i, j], idx[i + 1, j]))
            if j < k and 0 < i < k:
                segs.append((idx[i, j], idx[i, j + 1]))
    segs = np.array(segs)
    used = np.unique(segs)
    keep = np.zeros(len(nodes), bool)
    keep[used] = True
    new = -np.ones(len(nodes), int)
    new[keep] = np.arange(keep.sum())
    nodes = nodes[keep]
    segs = new[segs]
    bnd = np.flatnonzero(np.any(np.isclose(nodes, 0) | np.isclose(nodes, 1), axis=1))
    return Network(nodes, segs, bnd)


def chain(n_seg: int = 3, y: float = 0.5) -> Network:
    """A single straight fibril along x at height y, split into n_seg segments."""
    x = np.linspace(0.0, 1.0, n_seg + 1)
    nodes = np.c_[x, np.full_like(x, y)]
    segs = np.c_[np.arange(n_seg), np.arange(1, n_seg + 1)]
    return Network(nodes, segs, [0, n_seg])


def generated(n_fibrils=60, kappa=0.0, mean_angle=0.0, seed=3) -> Network:
    net, _ = clean_network(generate_network(n_fibrils, kappa, mean_angle, seed), merge_tol=1e-3)
    return net

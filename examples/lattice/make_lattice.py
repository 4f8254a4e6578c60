"""Write a triangular fibril lattice in fe2-dolfinx's network file format (``.npz``).

    /usr/bin/python3 make_lattice.py [--rows 6] [-o triangular_lattice.npz]

A user's own micromesh needs only numpy: the format (``fe2_dolfinx/micro/network.py``) is

* ``nodes``    (n, 2) float64, reference coordinates in the unit square [0, 1]^2;
* ``segments`` (m, 2) int64, the node pairs of straight fibril pieces;
* ``boundary`` (k,) int64, the nodes on the square's edge (a coordinate 0 or 1), whose
  positions the macro kinematics prescribe;
* optional ``fibril`` (m,) int64 and ``meta`` (a JSON string).

The lattice: equilateral triangles of side ``a = 2 h / sqrt(3)``, rows ``h = 1 / rows`` apart at
``y = (j + 1/2) h`` (no row on an edge), every second row shifted by ``a/2``, rotated by
``angle`` degrees about the centre; segments that leave the square are cut at the edge, where
the cut ends become boundary nodes. Every free node keeps its six neighbours' directions, so an
affine field is an equilibrium of the lattice (the network RVE then equals the affine model).
"""
from __future__ import annotations

import argparse
import json

import numpy as np


def _clip(p, q):
    """The part of segment p-q inside [0, 1]^2 (Liang-Barsky), or None."""
    t0, t1 = 0.0, 1.0
    d = q - p
    for k in range(2):
        # inside the square: num + t * den >= 0 for both sides of coordinate k
        for num, den in ((p[k], d[k]), (1.0 - p[k], -d[k])):
            if den == 0.0:
                if num < 0.0:
                    return None
            elif den > 0.0:
                t0 = max(t0, -num / den)
            else:
                t1 = min(t1, -num / den)
    if t1 - t0 < 1e-9:
        return None
    return p + t0 * d, p + t1 * d


def triangular_lattice(rows: int = 6, angle: float = 0.0):
    """(nodes, segments, boundary) of a triangular lattice cut to the unit square."""
    h = 1.0 / rows
    a = 2.0 * h / np.sqrt(3.0)
    c, s = np.cos(np.radians(angle)), np.sin(np.radians(angle))
    R = np.array([[c, -s], [s, c]])
    span = int(np.ceil(2.0 / a)) + 2                   # generous: cut afterwards
    pts = {}
    for j in range(-span, span + 1):
        for i in range(-span, span + 1):
            pts[(i, j)] = np.array([(i + 0.5 * (j % 2)) * a, (j + 0.5) * h])
    pts = {k: 0.5 + R @ (p - 0.5) for k, p in pts.items()}
    nodes, index = [], {}

    def node(x):
        key = tuple(np.round(x, 12))
        if key not in index:
            index[key] = len(nodes)
            nodes.append(x)
        return index[key]

    segs = []
    for (i, j), p in pts.items():
        odd = j % 2
        for di, dj in ((1, 0), (odd - 1, 1), (odd, 1)):          # right, upper-left, upper-right
            q = pts.get((i + di, j + dj))
            if q is None:
                continue
            cut = _clip(p, q)
            if cut is not None:
                segs.append((node(cut[0]), node(cut[1])))
    nodes = np.clip(np.array(nodes), 0.0, 1.0)
    on_edge = np.min(np.stack([nodes[:, 0], 1 - nodes[:, 0], nodes[:, 1], 1 - nodes[:, 1]]), 0)
    boundary = np.flatnonzero(on_edge < 1e-9)
    return nodes, np.array(segs, dtype=np.int64), boundary


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rows", type=int, default=6, help="lattice rows across the RVE (default 6)")
    ap.add_argument("--angle", type=float, default=15.0,
                    help="rotation of the lattice in degrees (default 15)")
    ap.add_argument("-o", "--output", default="triangular_lattice.npz")
    a = ap.parse_args(argv)
    nodes, segs, bnd = triangular_lattice(a.rows, a.angle)
    meta = {"generator": "examples/lattice/make_lattice.py", "rows": a.rows, "angle": a.angle}
    np.savez(a.output, nodes=nodes, segments=segs, boundary=bnd,
             meta=np.array(json.dumps(meta)))
    print(f"wrote {a.output}: {len(nodes)} nodes ({len(bnd)} on the edge), {len(segs)} segments")


if __name__ == "__main__":
    main()

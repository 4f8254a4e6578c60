"""``fe2 network``: make, clean and inspect fibril networks (micromeshes).

Subcommands::

    fe2 network generate --fibrils N [--kappa K] [--mean-angle DEG] [--seed S] [--no-clean]
                         -o OUT.npz [--png [PNG]] [--vtk [VTK]]
    fe2 network clean IN.npz -o OUT.npz [--no-prune] [--merge-tol TOL]
                      [--min-boundary-nodes K] [--collapse-degree2 [RAD]] [--png [PNG]] [--vtk [VTK]]
    fe2 network show NETWORK.npz [--png OUT.png] [--json]

Only numpy/scipy (and matplotlib for ``--png``) are imported; no FEniCSx module.
"""
from __future__ import annotations

import argparse
import json
import logging
import math
from pathlib import Path

from ..errors import InputError
from ._checks import check_int as _int

log = logging.getLogger(__name__)

__all__ = ["add_parser"]


# ------------------------------------------------------------------ value checks


def _float(name: str, text, *, minimum: float | None = None, what: str = "a number") -> float:
    try:
        v = float(str(text))
    except ValueError:
        raise InputError(f"{name}: expected {what}, got {text}") from None
    if not math.isfinite(v) or (minimum is not None and v < minimum):
        raise InputError(f"{name}: expected {what}, got {text}")
    return v


def _output_path(text) -> Path:
    p = Path(str(text))
    if p.suffix and p.suffix != ".npz":
        raise InputError(f"-o/--output: expected a .npz file name, got {text}")
    p = p.with_suffix(".npz")
    if p.exists() and p.is_dir():
        raise InputError(f"-o/--output: expected a file name, got the folder {text}")
    return p


def _side_path(opt, out: Path, suffix: str, name: str, allowed: tuple[str, ...]) -> Path | None:
    """--png/--vtk: None (not asked), '' (next to OUT), or a path."""
    if opt is None:
        return None
    if opt == "":
        return out.with_suffix(suffix)
    p = Path(opt)
    if p.suffix not in allowed:
        raise InputError(f"{name}: expected a file name ending in {' or '.join(allowed)}, got {opt}")
    return p


def _write_pictures(net, png: Path | None, vtk: Path | None) -> list[str]:
    done = []
    if png is not None:
        from ..micro.draw import plot_network
        plot_network(net, path=png)
        done.append(f"wrote {png}")
    if vtk is not None:
        import numpy as np

        from ..micro.draw import write_vtk
        bflag = np.zeros(net.n_nodes, dtype=np.int8)
        bflag[net.boundary] = 1
        write_vtk(vtk, net.nodes, net.segments,
                  cell_data={"fibril": net.fibril, "length0": net.lengths0},
                  point_data={"boundary": bflag, "degree": net.degree})
        done.append(f"wrote {vtk}")
    return done


# ------------------------------------------------------------------ commands
def _generate(args: argparse.Namespace) -> int:
    from ..micro.clean import clean_network
    from ..micro.generate import generate_network
    from ..micro.network import save_network

    n = _int("--fibrils", args.fibrils, minimum=1)
    kappa = _float("--kappa", args.kappa, minimum=0.0, what="a finite number >= 0")
    mu = _float("--mean-angle", args.mean_angle, what="a finite angle in degrees")
    seed = _int("--seed", args.seed, minimum=0)
    out = _output_path(args.output)
    png = _side_path(args.png, out, ".png", "--png", (".png",))
    vtk = _side_path(args.vtk, out, ".vtk", "--vtk", (".vtk", ".vtu"))

    net = generate_network(n, kappa, mu, seed)
    print(f"generated {n} fibrils (kappa {kappa:g}, mean angle {mu:g} deg, seed {seed}): "
          f"{net.summary()}")
    if not args.no_clean:
        net, report = clean_network(net)
        print(report)
    path = save_network(net, out)
    print(f"wrote {path}")
    for line in _write_pictures(net, png, vtk):
        print(line)
    return 0


def _clean(args: argparse.Namespace) -> int:
    from ..micro.clean import clean_network, collapse_degree2
    from ..micro.network import load_network, save_network

    net = load_network(args.network)
    out = _output_path(args.output)
    png = _side_path(args.png, out, ".png", "--png", (".png",))
    vtk = _side_path(args.vtk, out, ".vtk", "--vtk", (".vtk", ".vtu"))
    tol = _float("--merge-tol", args.merge_tol, minimum=0.0, what="a distance >= 0 (RVE units)")
    kmin = _int("--min-boundary-nodes", args.min_boundary_nodes, minimum=1)
    collapse = None
    if args.collapse_degree2 is not None:
        collapse = _float("--collapse-degree2", args.collapse_degree2, minimum=0.0,
                          what="an angle in [0, pi] radians")
        if collapse > math.pi:
            raise InputError(f"--collapse-degree2: expected an angle in [0, pi] radians, "
                             f"got {args.collapse_degree2}")
    print(f"read {args.network}: {net.summary()}")
    net, report = clean_network(net, prune_dangling=not args.no_prune, merge_tol=tol,
                                min_boundary_nodes=kmin)
    print(report)
    if collapse is not None:
        before = net.n_nodes
        net = collapse_degree2(net, straightness_tol=collapse)
        print(f"collapse_degree2 (tol {collapse:g} rad): {before} -> {net.n_nodes} nodes")
    path = save_network(net, out)
    print(f"wrote {path}: {net.summary()}")
    for line in _write_pictures(net, png, vtk):
        print(line)
    return 0


def _format_stats(s: dict) -> str:
    sl = s["segment_length"]
    om = s["Omega0"]
    lines = [
        f"nodes            {s['n_nodes']} ({s['n_boundary']} boundary, {s['n_interior']} interior)",
        f"segments         {s['n_segments']}"
        + (f" on {s['n_fibrils']} fibrils" if s.get("n_fibrils") else ""),
        f"components       {s['n_components']}",
        f"total length     {s['total_length']:.6g} (RVE units: fibril length per unit RVE area)",
        f"segment length   mean {sl['mean']:.4g}  std {sl['std']:.4g}  min {sl['min']:.4g}  "
        f"median {sl['q50']:.4g}  max {sl['max']:.4g}",
        "degree histogram " + "  ".join(f"{d}:{c}" for d, c in enumerate(s["degree_histogram"]) if c),
        f"mean degree      {s['mean_degree']:.4g} (interior {s['mean_interior_degree']:.4g})"
        if s["mean_interior_degree"] is not None else f"mean degree      {s['mean_degree']:.4g}",
        f"Omega0           [[{om[0][0]:.4f}, {om[0][1]:.4f}], [{om[1][0]:.4f}, {om[1][1]:.4f}]]"
        f"  (Omega0_xx {s['Omega0_xx']:.4f})",
        f"retardation0     {s['retardation0']:.4g}  extinction angle0 "
        f"{s['extinction_angle0_deg']:.2f} deg",
    ]
    if "generator_params" in s:
        gp = dict(s["generator_params"])
        name = gp.pop("generator", "?")
        lines.append(f"generator        {name} (" + ", ".join(f"{k} {v}" for k, v in gp.items()) + ")")
    return "\n".join(lines)


def _show(args: argparse.Namespace) -> int:
    from ..micro.network import load_network
    from ..micro.stats import network_statistics

    net = load_network(args.network)
    png = None
    if args.png is not None:
        png = Path(args.png)
        if png.suffix != ".png":
            raise InputError(f"--png: expected a file name ending in .png, got {args.png}")
    stats = network_statistics(net)
    if args.json:
        print(json.dumps({"file": str(args.network), **stats}, indent=1))
    else:
        print(f"{args.network}")
        print(_format_stats(stats))
        for key in ("source", "license"):
            if net.meta.get(key):
                print(f"{key:<16} {net.meta[key]}")
    if png is not None:
        from ..micro.draw import plot_network
        plot_network(net, path=png)
        if not args.json:
            print(f"wrote {png}")
    return 0


# ------------------------------------------------------------------ parser
def add_parser(subparsers) -> None:
    """Register ``fe2 network`` and its subcommands on an argparse subparsers object."""
    p = subparsers.add_parser(
        "network", help="generate, clean and inspect fibril networks (micromeshes)",
        description="Generate, clean and inspect fibril networks (.npz; format in "
                    "fe2_dolfinx.micro.network).")
    sub = p.add_subparsers(dest="network_command", metavar="<subcommand>")
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])

    g = sub.add_parser(
        "generate", help="grow a network by seeded fibrillogenesis",
        description="Grow a fibril network in the unit-square RVE (fibrils nucleate at random "
                    "sites, grow from both tips, stop at other fibrils or the edge; axial von "
                    "Mises directions), clean it and save it as .npz.")
    g.add_argument("--fibrils", "-n", required=True, metavar="N", help="number of fibrils (> 0)")
    g.add_argument("--kappa", default="0", metavar="K",
                   help="von Mises concentration (>= 0; 0 = isotropic; default 0)")
    g.add_argument("--mean-angle", default="0", metavar="DEG",
                   help="mean fibril direction, degrees from the x axis (default 0)")
    g.add_argument("--seed", default="0", metavar="S", help="random seed (integer >= 0; default 0)")
    g.add_argument("--no-clean", action="store_true",
                   help="keep parts without a path to the boundary (default: clean)")
    g.add_argument("-o", "--output", required=True, metavar="OUT.npz", help="output network file")
    g.add_argument("--png", nargs="?", const="", default=None, metavar="PNG",
                   help="also draw it (default name: OUT.png)")
    g.add_argument("--vtk", nargs="?", const="", default=None, metavar="VTK",
                   help="also write VTK line cells (.vtk or .vtu; default name: OUT.vtk)")
    g.set_defaults(func=_generate)

    c = sub.add_parser(
        "clean", help="remove floating parts and dangling ends from a network file",
        description="Clean a network (e.g. traced from a micrograph): merge coincident nodes, "
                    "drop zero-length and duplicate segments, remove parts without a path to the "
                    "boundary, prune dangling ends; optionally collapse straight degree-2 chains.")
    c.add_argument("network", metavar="NETWORK.npz", help="input network file")
    c.add_argument("-o", "--output", required=True, metavar="OUT.npz", help="output network file")
    c.add_argument("--no-prune", action="store_true", help="keep dangling ends")
    c.add_argument("--merge-tol", default="1e-9", metavar="TOL",
                   help="distance below which nodes are merged (RVE units; default 1e-9)")
    c.add_argument("--min-boundary-nodes", default="1", metavar="K",
                   help="boundary nodes a component needs to be kept (default 1)")
    c.add_argument("--collapse-degree2", nargs="?", const=str(math.pi), default=None,
                   metavar="RAD", help="merge chains of degree-2 nodes turning by at most RAD "
                                       "radians at each node (default when given: pi = all)")
    c.add_argument("--png", nargs="?", const="", default=None, metavar="PNG",
                   help="also draw it (default name: OUT.png)")
    c.add_argument("--vtk", nargs="?", const="", default=None, metavar="VTK",
                   help="also write VTK line cells (default name: OUT.vtk)")
    c.set_defaults(func=_clean)

    s = sub.add_parser("show", help="print statistics of a network file",
                       description="Print the statistics of a network: sizes, total length, "
                                   "segment lengths, node degrees, orientation tensor.")
    s.add_argument("network", metavar="NETWORK.npz", help="network file")
    s.add_argument("--png", default=None, metavar="OUT.png", help="also draw it")
    s.add_argument("--json", action="store_true", help="print the statistics as JSON")
    s.set_defaults(func=_show)

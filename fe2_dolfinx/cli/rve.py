"""``fe2 rve``: drive one RVE (network or affine model) along a homogeneous load path.

Usage::

    fe2 rve NETWORK.npz | --generate FIBRILS,KAPPA,ANGLE,SEED
            [--path uniaxial|strip-biaxial|shear|F] [--strain E] [--F a,b,c,d] [--steps N]
            [--model network|affine] [--alpha A] [--beta B] [--K K] [--rotation chord|energy|none]
            [--cap macro|none|LAMBDA] [--averaging-length L] [--rtol R] [--max-iter M]
            [--max-halvings H] [--merge-tol TOL] [--no-clean]
            -o OUTDIR [--save-positions] [--plot]

Writes ``OUTDIR/rve.jsonl`` (one JSON record per step, flushed as it goes), ``OUTDIR/
provenance.json`` (inputs, network metadata, seeds, versions, git commit, date, machine; written
before the run and completed after it), and optionally ``OUTDIR/positions.npz`` (equilibrium
node positions per converged step) and ``OUTDIR/rve.png`` (stress-strain curve and the deformed
network). The path logic lives in :mod:`fe2_dolfinx.micro.loadpath`. Exit code 0 when every step
converged, 1 when the path stopped at an unconverged step (it is in the JSONL with
``"converged": false``), 2 for bad input.

Only numpy/scipy (and matplotlib for ``--plot``) are imported; no FEniCSx module.
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import platform
import sys
from pathlib import Path

from ..errors import InputError
from ._checks import check_int as _int

log = logging.getLogger(__name__)

__all__ = ["add_parser", "provenance"]

_PATHS = ("uniaxial", "strip-biaxial", "shear", "F")


# ------------------------------------------------------------------ value checks
def _float(name, text, *, what="a finite number", ok=lambda v: True) -> float:
    try:
        v = float(str(text))
    except ValueError:
        raise InputError(f"{name}: expected {what}, got {text}") from None
    if not (math.isfinite(v) and ok(v)):
        raise InputError(f"{name}: expected {what}, got {text}")
    return v




def _parse_generate(text):
    parts = str(text).split(",")
    if len(parts) != 4:
        raise InputError(f"--generate: expected FIBRILS,KAPPA,ANGLE,SEED (4 comma-separated "
                         f"values), got {text!r}")
    n = _int("--generate FIBRILS", parts[0].strip(), minimum=1)
    kappa = _float("--generate KAPPA", parts[1].strip(), what="a finite number >= 0",
                   ok=lambda v: v >= 0)
    angle = _float("--generate ANGLE", parts[2].strip(), what="a finite angle in degrees")
    seed = _int("--generate SEED", parts[3].strip(), minimum=0)
    return dict(fibrils=n, kappa=kappa, mean_angle=angle, seed=seed)


def _parse_F(text):
    parts = str(text).split(",")
    if len(parts) != 4:
        raise InputError(f"--F: expected 4 comma-separated numbers F11,F12,F21,F22 (row by "
                         f"row), got {text!r}")
    vals = [_float("--F", p.strip(), what="4 finite numbers F11,F12,F21,F22") for p in parts]
    det = vals[0] * vals[3] - vals[1] * vals[2]
    if det <= 0:
        raise InputError(f"--F: expected a deformation gradient with det F > 0, got {text!r} "
                         f"(det {det:.6g})")
    return [[vals[0], vals[1]], [vals[2], vals[3]]]


def _parse_cap(text):
    t = str(text).strip().lower()
    if t in ("macro", "none"):
        return t
    return _float("--cap", text, what="'macro', 'none' or a stretch > 1", ok=lambda v: v > 1)


def _check(args) -> dict:
    """All inputs, checked, as plain values."""
    if (args.network is None) == (args.generate is None):
        raise InputError("expected exactly one of NETWORK.npz or --generate FIBRILS,KAPPA,ANGLE,"
                         f"SEED, got network={args.network!r}, --generate={args.generate!r}")
    c = dict(network=args.network, generate=None if args.generate is None else _parse_generate(args.generate))
    c["path"] = args.path
    c["steps"] = _int("--steps", args.steps, minimum=1)
    if args.path == "F":
        if args.F is None:
            raise InputError("--path F: expected --F F11,F12,F21,F22, got none")
        if args.strain is not None:
            raise InputError(f"--strain: not used with --path F (the path is I -> F), got {args.strain}")
        c["F"] = _parse_F(args.F)
        c["strain"] = None
    else:
        if args.F is not None:
            raise InputError(f"--F: only used with --path F, got --path {args.path} --F {args.F}")
        if args.strain is None:
            raise InputError(f"--strain: expected the final strain of the {args.path} path, got none")
        if args.path == "shear":
            c["strain"] = _float("--strain", args.strain, what="a finite shear")
        else:
            c["strain"] = _float("--strain", args.strain, what="an engineering strain > -1",
                                 ok=lambda v: v > -1)
        c["F"] = None
    c["model"] = args.model
    c["alpha"] = _float("--alpha", args.alpha, what="a force unit > 0", ok=lambda v: v > 0)
    c["beta"] = _float("--beta", args.beta, what="a nonlinearity > 0", ok=lambda v: v > 0)
    c["K"] = _float("--K", args.K, what="a rotational stiffness >= 0", ok=lambda v: v >= 0)
    c["rotation"] = args.rotation
    c["backend"] = args.backend
    c["cap"] = _parse_cap(args.cap)
    c["averaging_length"] = _float("--averaging-length", args.averaging_length,
                                   what="a length > 0", ok=lambda v: v > 0)
    c["rtol"] = _float("--rtol", args.rtol, what="a tolerance in (0, 1)", ok=lambda v: 0 < v < 1)
    c["max_iter"] = (None if args.max_iter is None
                     else _int("--max-iter", args.max_iter, minimum=1))
    c["max_halvings"] = _int("--max-halvings", args.max_halvings, minimum=0)
    if args.merge_tol is None:
        c["merge_tol"] = 1e-3 if c["generate"] is not None else 1e-9
    else:
        c["merge_tol"] = _float("--merge-tol", args.merge_tol, what="a distance >= 0 (RVE units)",
                                ok=lambda v: v >= 0)
    c["clean"] = not args.no_clean
    if args.output is None:
        raise InputError("-o/--output: expected the output folder, got none")
    out = Path(args.output)
    if out.exists() and not out.is_dir():
        raise InputError(f"-o/--output: expected a folder, got the file {args.output}")
    c["output"] = str(out)
    c["save_positions"] = bool(args.save_positions)
    c["plot"] = bool(args.plot)
    return c


# ------------------------------------------------------------------ provenance
def provenance(inputs: dict, network_meta: dict | None = None) -> dict:
    """A provenance record: inputs, network metadata, versions, git commit, date, machine."""
    import numpy
    import scipy

    from .. import __version__
    from ..provenance import git_commit, git_dirty, machine_info, utc_now
    return {
        "command": "fe2 rve",
        "argv": list(sys.argv),
        "inputs": inputs,
        "network": network_meta,
        "versions": {"fe2_dolfinx": __version__, "python": platform.python_version(),
                     "numpy": numpy.__version__, "scipy": scipy.__version__},
        "git_commit": git_commit(), "git_dirty": git_dirty(),
        "date": utc_now(),
        "machine": machine_info(),
    }


def _write_json(path: Path, obj) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(obj, indent=1, default=str) + "\n")
    tmp.replace(path)


# ------------------------------------------------------------------ model
def _network(c):
    from ..micro.clean import clean_network
    from ..micro.network import load_network

    if c["network"] is not None:
        net = load_network(c["network"])
    else:
        from ..micro.generate import generate_network
        g = c["generate"]
        net = generate_network(g["fibrils"], g["kappa"], g["mean_angle"], g["seed"])
    report = None
    if c["clean"]:
        net, report = clean_network(net, merge_tol=c["merge_tol"])   # logs its report
    return net, report


def _model(c, net):
    from ..micro.equilibrium import NewtonOptions
    from ..micro.laws import AngularSpring, ExponentialLaw

    law = ExponentialLaw(alpha=c["alpha"], beta=c["beta"])
    cap = None if c["cap"] == "none" else c["cap"]
    if c["model"] == "affine":
        from ..micro.affine import AffineNetwork
        return AffineNetwork(net, law=law, cap=None if cap == "macro" else cap,
                             averaging_length=c["averaging_length"])
    from dataclasses import fields

    from ..micro.rve import NetworkRVE
    if len(net.interior) == 0:
        raise InputError(f"network: no free node after clean-up ({net.summary()}); expected a "
                         f"network with interior nodes (more fibrils), or --model affine")
    extra = {}
    if "max_substeps" in {f.name for f in fields(NetworkRVE)}:
        # the load path does its own continuation (halving from the last converged sub-step);
        # the RVE's internal substep retries would repeat that work for every failed solve
        extra["max_substeps"] = 1
    caps = ({} if c["max_iter"] is None          # --max-iter: every solver's cap
            else {"max_iter": c["max_iter"], "max_iter_stabilized": c["max_iter"]})
    model = NetworkRVE(net, law=law, angular=AngularSpring(K=c["K"]), rotation=c["rotation"],
                       cap=cap, averaging_length=c["averaging_length"],
                       newton=NewtonOptions(rtol=c["rtol"], **caps),
                       backend=c["backend"], **extra)
    c["backend"] = model.backend            # the one that runs (recorded in provenance)
    return model


# ------------------------------------------------------------------ outputs
def _plot(path: Path, c, records, net, last_positions):
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from ..micro.draw import plot_network

    fig = Figure(figsize=(11, 4.8), dpi=120)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 2, 1)
    s = np.array([0.0] + [r.strain for r in records])
    P = np.array([np.zeros((2, 2))] + [r.P for r in records])
    conv = np.array([True] + [r.converged for r in records])
    for (i, J), lab in (((0, 0), "P_xx"), ((1, 1), "P_yy"), ((0, 1), "P_xy"), ((1, 0), "P_yx")):
        if c["path"] in ("uniaxial", "strip-biaxial") and (i != J):
            continue
        ax.plot(s[conv], P[conv, i, J], ".-", label=lab)
    if not conv.all():
        ax.plot(s[~conv], P[~conv, 0, 0], "rx", label="not converged")
    xl = {"shear": "shear γ", "F": "load fraction t"}.get(c["path"], "engineering strain")
    ax.set_xlabel(xl)
    ax.set_ylabel("first Piola stress (α units / averaging length)")
    ax.set_title(f"{c['model']} model, {c['path']}, K = {c['K']:g}", fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    ax2 = fig.add_subplot(1, 2, 2)
    if last_positions is not None:
        plot_network(last_positions, net.segments, ax=ax2, boundary=net.boundary,
                     lengths0=net.lengths0, color_by="stretch",
                     title=f"deformed network at strain {records[-1].strain:.4g}")
    else:
        plot_network(net, ax=ax2)
    fig.savefig(path, bbox_inches="tight")


def _replay(args: argparse.Namespace) -> int:
    """``fe2 rve --replay FILE``: evaluate a saved point again, with the solvers' trace."""
    import numpy as np

    from ..micro.replay import run_replay

    logging.getLogger("fe2_dolfinx.micro.equilibrium").setLevel(logging.DEBUG)
    model, rec, r = run_replay(args.replay)
    out = {"file": str(args.replay), "model": rec["spec"], "note": rec["note"],
           "F": np.asarray(rec["F"]).tolist(),
           "H": None if rec["H"] is None else np.asarray(rec["H"]).tolist(),
           "converged": bool(r.converged[0]), "iterations": int(r.iterations[0]),
           "residual": float(r.residual[0]),
           "stable": None if r.stable is None else bool(r.stable[0]),
           "failure": None if r.failure is None else str(r.failure[0]),
           "P": r.P[0].tolist(), "info": r.info}
    if args.output:
        o = Path(args.output)
        o.mkdir(parents=True, exist_ok=True)
        _write_json(o / "replay.json", dict(out, provenance=provenance({"replay": str(args.replay)})))
        print(f"wrote {o / 'replay.json'}")
    print(json.dumps(out, indent=1, default=str))
    ok = out["converged"] and out["stable"] is not False
    return 0 if ok else 1


def _run(args: argparse.Namespace) -> int:
    import numpy as np

    from ..micro.loadpath import LoadPathOptions, node_positions, run_load_path

    if args.replay is not None:
        return _replay(args)
    c = _check(args)
    out = Path(c["output"])
    net, report = _network(c)
    model = _model(c, net)
    out.mkdir(parents=True, exist_ok=True)
    meta = dict(net.meta, summary=net.summary(), n_nodes=net.n_nodes, n_segments=net.n_segments,
                n_boundary=int(len(net.boundary)), total_length=net.total_length)
    if report is not None:
        meta["clean"] = report.as_dict()
    prov = provenance(c, meta)
    prov["seeds"] = {"generate": None if c["generate"] is None else c["generate"]["seed"],
                     "network_meta_seed": net.meta.get("seed")}
    prov_path = out / "provenance.json"
    _write_json(prov_path, prov)
    log.info("fe2 rve: %s model, %s path to %s in %d steps; network %s", c["model"], c["path"],
             c["strain"] if c["F"] is None else c["F"], c["steps"], net.summary())

    opts = LoadPathOptions(max_halvings=c["max_halvings"], positions=c["save_positions"] or c["plot"])
    jsonl = out / "rve.jsonl"
    with open(jsonl, "w") as fh:
        def on_step(rec):
            fh.write(json.dumps(rec.as_dict()) + "\n")
            fh.flush()
        res = run_load_path(model, c["path"], c["strain"], c["steps"], F_end=c["F"],
                            options=opts, on_step=on_step)
    written = [jsonl]
    good = [r for r in res.records if r.converged]
    if c["save_positions"]:
        pos = out / "positions.npz"
        np.savez(pos, step=np.array([r.step for r in good], np.int64),
                 strain=np.array([r.strain for r in good]),
                 F=np.array([r.F for r in good]).reshape(-1, 2, 2),
                 x=np.array([r.positions for r in good]).reshape(len(good), net.n_nodes, 2),
                 nodes0=net.nodes, segments=net.segments, boundary=net.boundary)
        written.append(pos)
    if c["plot"]:
        png = out / "rve.png"
        last = good[-1].positions if good else node_positions(model, np.eye(2), model.initial_state(1))
        _plot(png, c, res.records, net, last)
        written.append(png)
    prov["result"] = {"completed": res.completed, "steps_done": len(good),
                      "steps_requested": c["steps"], "seconds": res.seconds,
                      "iterations": int(sum(r.iterations for r in res.records)),
                      "halvings": int(sum(r.halvings for r in res.records)),
                      "files": [str(p) for p in written + [prov_path]]}
    _write_json(prov_path, prov)
    for p in written + [prov_path]:
        print(f"wrote {p}")
    if not res.completed:
        r = res.records[-1]
        print(f"fe2 rve: step {r.step}/{c['steps']} did not converge (strain {r.strain:.6g}, "
              f"residual {r.residual:.3g}) after {r.halvings - 1} halvings; the path stopped "
              f"there (see {jsonl})", file=sys.stderr)
        return 1
    last = res.records[-1]
    print(f"{len(res.records)} steps converged in {res.seconds:.3g} s; final P = "
          f"{np.array(last.P).round(6).tolist()}")
    return 0


# ------------------------------------------------------------------ parser
def add_parser(subparsers) -> None:
    """Register ``fe2 rve`` on an argparse subparsers object."""
    p = subparsers.add_parser(
        "rve", help="drive one RVE along a homogeneous load path",
        description="Apply a homogeneous load path (uniaxial with free lateral contraction, "
                    "strip-biaxial, simple shear, or a given F) to one network (or affine) RVE "
                    "in N continuation steps; write one JSON record per step.")
    p.add_argument("network", nargs="?", default=None, metavar="NETWORK.npz",
                   help="network file (or use --generate)")
    p.add_argument("--generate", default=None, metavar="FIBRILS,KAPPA,ANGLE,SEED",
                   help="grow the network instead of reading one (e.g. 500,0,0,1)")
    p.add_argument("--path", default="uniaxial", choices=_PATHS,
                   help="load path (default uniaxial: F = diag(1+e, lambda_y) with P_yy = 0)")
    p.add_argument("--strain", default=None, metavar="E",
                   help="final engineering strain (uniaxial, strip-biaxial; > -1) or shear")
    p.add_argument("--F", default=None, metavar="F11,F12,F21,F22",
                   help="final deformation gradient for --path F (row by row; det > 0)")
    p.add_argument("--steps", default="10", metavar="N", help="load steps (default 10)")
    p.add_argument("--model", default="network", choices=("network", "affine"),
                   help="network equilibrium or affine kinematics (default network)")
    p.add_argument("--alpha", default="40", metavar="A", help="force unit alpha (default 40)")
    p.add_argument("--beta", default="6", metavar="B", help="nonlinearity beta (default 6)")
    p.add_argument("--K", default="0.01", metavar="K",
                   help="rotational stiffness (>= 0; default 0.01)")
    p.add_argument("--rotation", default="chord", choices=("chord", "energy", "none"),
                   help="rotational resistance: paper's chord force, energy spring, none")
    p.add_argument("--cap", default="macro", metavar="macro|none|LAMBDA",
                   help="force-law stretch cap (default macro: macro stretch + 0.05)")
    p.add_argument("--averaging-length", default="1", metavar="L",
                   help="side of the averaging area in macro length units (default 1)")
    p.add_argument("--rtol", default="1e-9", metavar="R",
                   help="micro equilibrium tolerance, relative to the force scale (default 1e-9)")
    p.add_argument("--max-iter", default=None, metavar="M",
                   help="micro iterations per solve (default: 100 for the energy model's "
                        "descent, 300 for the chord model's stabilised Newton)")
    p.add_argument("--max-halvings", default="6", metavar="H",
                   help="step halvings allowed per load step before giving up (default 6)")
    p.add_argument("--merge-tol", default=None, metavar="TOL",
                   help="clean-up merge distance (default 1e-3 for --generate, 1e-9 for files)")
    p.add_argument("--no-clean", action="store_true", help="use the network as it is")
    p.add_argument("--backend", default="auto", choices=("auto", "numba", "numpy"),
                   help="micro engine: compiled (numba, the default where it imports) or the "
                        "numpy reference")
    p.add_argument("-o", "--output", default=None, metavar="OUTDIR",
                   help="output folder (required, except with --replay)")
    p.add_argument("--replay", default=None, metavar="FILE.npz",
                   help="evaluate a saved failed micro point again (a replay file written by "
                        "an FE² run or benchmarks/hard_cases.py) and print its outcome with the "
                        "solvers' trace; every other option is ignored")
    p.add_argument("--save-positions", action="store_true",
                   help="also write OUTDIR/positions.npz (node positions per step)")
    p.add_argument("--plot", action="store_true",
                   help="also write OUTDIR/rve.png (stress-strain + deformed network)")
    p.set_defaults(func=_run)

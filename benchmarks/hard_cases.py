"""The hard-case suite: a named list of micro load paths that must all converge.

Usage::

    python benchmarks/hard_cases.py [--quick] [--only REGEX] [--workers 2] [--backend numba]
                                    [--out FILE] [--replays DIR] [--no-write]

Each case drives one network RVE (built through the registry, so that a failure can be
replayed) along a homogeneous load path with :func:`~fe2_dolfinx.micro.loadpath.run_load_path`
(the model's own fall-backs and adaptive substeps, and the path's step halvings). A case counts
as **converged** only if every step converged (residual within the micro tolerance) to a
**stable** equilibrium (every pivot of K_ii positive: positive definite for the energy model).
A case that fails writes a replay file of the failing step (``fe2 rve --replay FILE``).

The cases (the chord model is the paper's eq. 16, "energy" the conservative angular spring;
both with K = 0.005, α = 40, β = 6, the cap at the macro stretch + 0.05, θ_b = 0.01):

* ``scene1/<N>/k<κ>a<μ>/s<seed>/<rotation>``: scene 1's networks, every size (130-1130
  fibrils), all 7 orientation distributions, 2 seeds each (the study's seeds), strip-biaxial
  extension to 30 % in 10 steps;
* ``scene2-corner/<rotation>``: scene 2's 500-fibril micromesh (κ = 0.3 about 88°, seed 1,
  averaging length 0.1) driven along a straight path in F to the corner kinematics logged at
  the paper's resolution next to the pulled grip, F = [[1.3613, 0.0028], [-0.3604, 0.8213]]
  (20 steps; the logged path's H is left out);
* ``K0/<rotation>``: K = 0, 270 isotropic fibrils, strip-biaxial to 30 %;
* ``compression/<rotation>``: uniaxial compression to F11 = 0.7 (free lateral contraction;
  buckling), 270 fibrils;
* ``extension50/<rotation>``: uniaxial extension to 50 %, 270 fibrils;
* ``kappa8-across/<rotation>``: κ = 8 about 90° (fibrils along y), strip-biaxial along x to
  30 %, 270 fibrils;
* ``floppy20/<rotation>``: a 20-fibril network (dangling and floppy parts pruned by the
  clean-up, chains left), strip-biaxial to 30 %;
* ``pure-shear/<rotation>``: F = [[1, γ/2], [γ/2, 1]] with γ = 0.5, 270 fibrils;
* ``shared/<file>/<tension|shear>/<rotation>``: the networks in ``../shared/data/networks``
  (traced from a confocal stack of a collagen gel, and MuMFiM's), strip-biaxial to 10 % and
  simple shear to 0.2.

``--quick`` is a subset that runs in about a minute (the test ``tests/micro/
test_hard_cases.py`` runs it, slow-marked). Prints one row per case (case, model, converged,
iterations, CPU seconds, final residual, where and why it failed) and, as the last line,
``hard cases: N/M converged``; writes ``benchmarks/results/hard_cases-<date>.json`` after every
case (``"complete": false`` until the last one), so a run stopped early keeps its record.
"""
from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import multiprocessing as mp  # noqa: E402
import re  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

from fe2_dolfinx.micro.loadpath import LoadPathOptions, run_load_path  # noqa: E402
from fe2_dolfinx.micro.registry import create_model  # noqa: E402
from fe2_dolfinx.micro.replay import save_replay  # noqa: E402
from fe2_dolfinx.provenance import git_commit, git_dirty, machine_info  # noqa: E402

LAW = dict(alpha=40.0, beta=6.0, K=0.005, cap="macro", cap_offset=0.05, theta_barrier=0.01)
ROTATIONS = ("energy", "chord")
SIZES = (130, 270, 555, 850, 1130)
#: scene 1's orientation distributions (κ, mean angle), in the study's order
DISTRIBUTIONS = ((0.0, 0.0), (0.5, 0.0), (0.5, 90.0), (1.0, 0.0), (1.0, 90.0), (2.0, 0.0),
                 (2.0, 90.0))
SEED_BASE = 100
CORNER_F = [[1.3613, 0.0028], [-0.3604, 0.8213]]


def shared_networks_dir() -> Path | None:
    for p in ([Path(os.environ["FE2_SHARED"]) / "data" / "networks"] if "FE2_SHARED" in os.environ
              else []) + [ROOT.parent / "shared" / "data" / "networks"]:
        if p.is_dir():
            return p
    return None


def _case(name, group, net, path, rotation, strain=None, F=None, steps=10, **extra):
    params = dict(LAW, rotation=rotation, **net, **extra)
    return dict(name=name, group=group, params=params, path=path, strain=strain, F=F,
                steps=steps)


def all_cases() -> list[dict]:
    cases = []
    for nf in SIZES:
        for i, (kappa, angle) in enumerate(DISTRIBUTIONS):
            for j in range(2):
                seed = SEED_BASE + 10 * i + j
                for rot in ROTATIONS:
                    cases.append(_case(f"scene1/{nf}/k{kappa:g}a{angle:g}/s{seed}/{rot}", "scene1",
                                       dict(generate=dict(fibrils=nf, kappa=kappa,
                                                          mean_angle=angle, seed=seed)),
                                       "strip-biaxial", rot, strain=0.3))
    iso270 = dict(generate=dict(fibrils=270, kappa=0.0, mean_angle=0.0, seed=3))
    for rot in ROTATIONS:
        cases += [
            _case(f"scene2-corner/{rot}", "scene2", dict(generate=dict(
                fibrils=500, kappa=0.3, mean_angle=88.0, seed=1), averaging_length=0.1),
                  "F", rot, F=CORNER_F, steps=20),
            _case(f"K0/{rot}", "special", iso270, "strip-biaxial", rot, strain=0.3, K=0.0),
            _case(f"compression/{rot}", "special", iso270, "uniaxial", rot, strain=-0.3),
            _case(f"extension50/{rot}", "special", iso270, "uniaxial", rot, strain=0.5,
                  steps=20),
            _case(f"kappa8-across/{rot}", "special", dict(generate=dict(
                fibrils=270, kappa=8.0, mean_angle=90.0, seed=5)), "strip-biaxial", rot,
                  strain=0.3),
            _case(f"floppy20/{rot}", "special", dict(generate=dict(
                fibrils=20, kappa=0.0, mean_angle=0.0, seed=11)), "strip-biaxial", rot,
                  strain=0.3),
            _case(f"pure-shear/{rot}", "special", iso270, "F", rot,
                  F=[[1.0, 0.25], [0.25, 1.0]], steps=10),
        ]
    d = shared_networks_dir()
    if d is not None:
        for f in sorted(d.glob("*.npz")):
            for kind, path, kw in (("tension", "strip-biaxial", dict(strain=0.1)),
                                   ("shear", "shear", dict(strain=0.2))):
                for rot in ROTATIONS:
                    cases.append(_case(f"shared/{f.stem}/{kind}/{rot}", "shared",
                                       dict(network=str(f)), path, rot, **kw))
    return cases


#: the --quick subset (about a minute on one core)
QUICK = (r"^scene1/130/k(0|2)a0/s1(00|50)/", r"^K0/", r"^floppy20/", r"^pure-shear/energy",
         r"^shared/gel_mip_all_crop128/")


def run_case(case: dict, backend: str, replay_dir: str | None) -> dict:
    import logging
    logging.getLogger("fe2_dolfinx").setLevel(logging.WARNING)
    c0, t0 = time.process_time(), time.perf_counter()
    model = create_model("network", backend=backend, **case["params"])
    res = run_load_path(model, case["path"], case["strain"], case["steps"],
                        F_end=None if case["F"] is None else np.array(case["F"]),
                        options=LoadPathOptions(max_halvings=6))
    recs = res.records
    unstable = [r for r in recs if r.converged and r.stable is False]
    ok = res.completed and not unstable
    row = dict(name=case["name"], group=case["group"], rotation=case["params"]["rotation"],
               converged=bool(ok), completed=bool(res.completed),
               steps=len(recs), iterations=int(sum(r.iterations for r in recs)),
               cpu_s=time.process_time() - c0, wall_s=time.perf_counter() - t0,
               residual=float(recs[-1].residual) if recs else None,
               n_free_dofs=int(model.topo.nf), backend=model.backend)
    if not ok:
        bad = unstable[0] if unstable and res.completed else recs[-1]
        row.update(failed_at=bad.strain, failure=bad.failure or ("unstable" if bad.stable is False
                                                                 else "not converged"))
        if replay_dir:
            if not res.completed:       # the failing step from the last converged state
                F_r, good = bad.F, [r for r in recs if r.converged and r.step < bad.step]
                note = dict(case=case["name"], failure=row["failure"], strain=bad.strain)
            else:   # completed through an unstable state: its step, from the state before
                F_r, good = bad.F, [r for r in recs if r.step < bad.step]
                note = dict(case=case["name"], failure=row["failure"], strain=bad.strain,
                            unstable_strains=[r.strain for r in unstable])
            state = res.state if not res.completed else _state_before(model, case, bad.step)
            if state is not None:
                p = Path(replay_dir) / (re.sub(r"[^A-Za-z0-9_.-]+", "_", case["name"]) + ".npz")
                save_replay(p, model.spec, F_r, state,
                            history_F=[r.F for r in good] or None, note=note)
                row["replay"] = str(p)
    return row


def _state_before(model, case: dict, step: int):
    """The committed state after ``step − 1`` steps of the case's path (the same increments:
    the path run again to there; the initial state before step 1), or None."""
    n = case["steps"]
    if step <= 1:
        return model.initial_state(1)
    F_end = None
    if case["F"] is not None:
        F_end = np.eye(2) + (step - 1) / n * (np.array(case["F"]) - np.eye(2))
    strain = None if case["strain"] is None else case["strain"] * (step - 1) / n
    res = run_load_path(model, case["path"], strain, step - 1, F_end=F_end,
                        options=LoadPathOptions(max_halvings=6))
    return res.state if res.completed else None


class _CaseTimeout(Exception):
    pass


def _alarm(signum, frame):
    raise _CaseTimeout


def _run(args_tuple):
    case, backend, replay_dir, limit = args_tuple
    import signal
    signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(int(limit))
    c0 = time.process_time()
    try:
        return run_case(case, backend, replay_dir)
    except _CaseTimeout:            # past the time limit: a failed case, said so
        return dict(name=case["name"], group=case["group"], rotation=case["params"]["rotation"],
                    converged=False, completed=False, failure=f"time limit ({limit:g} s wall)",
                    failed_at=None, iterations=0, cpu_s=time.process_time() - c0,
                    wall_s=float(limit), residual=None)
    except Exception as exc:        # a crash is a failed case, reported with its message
        return dict(name=case["name"], group=case["group"], rotation=case["params"]["rotation"],
                    converged=False, completed=False, error=f"{type(exc).__name__}: {exc}",
                    iterations=0, cpu_s=0.0, wall_s=0.0, residual=None)
    finally:
        signal.alarm(0)


def _fmt_row(r: dict) -> str:
    res = "-" if r.get("residual") is None else f"{r['residual']:.1e}"
    why = ""
    if not r["converged"]:
        why = r.get("error") or f"at {r.get('failed_at')}: {r.get('failure')}"
    return (f"{r['name']:<46} {r['rotation']:>6} {'yes' if r['converged'] else 'NO':>4} "
            f"{r['iterations']:>7d} {r['cpu_s']:>8.1f} {res:>8}  {why}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="the quick subset (about a minute)")
    ap.add_argument("--only", default=None, metavar="REGEX", help="cases whose name matches")
    ap.add_argument("--workers", type=int, default=1, help="processes (default 1)")
    ap.add_argument("--backend", default="auto", choices=("auto", "numba", "numpy"))
    ap.add_argument("--out", default=None, help="JSON path (default benchmarks/results/hard_cases-<date>.json)")
    ap.add_argument("--replays", default=None, metavar="DIR",
                    help="folder for the replay files of failed cases (default: beside the JSON)")
    ap.add_argument("--no-write", action="store_true")
    ap.add_argument("--case-limit", type=float, default=1800.0, metavar="S",
                    help="wall seconds a case may take before it counts as failed (default 1800)")
    args = ap.parse_args(argv)
    cases = all_cases()
    if args.quick:
        cases = [c for c in cases if any(re.search(q, c["name"]) for q in QUICK)]
    if args.only:
        cases = [c for c in cases if re.search(args.only, c["name"])]
    if not cases:
        print("no case selected", file=sys.stderr)
        return 2
    d = ROOT / "benchmarks" / "results"
    stamp = datetime.date.today().isoformat()
    out = Path(args.out) if args.out else d / f"hard_cases-{stamp}{'-quick' if args.quick else ''}.json"
    replay_dir = None if args.no_write and args.replays is None else str(
        Path(args.replays) if args.replays else out.with_suffix("").with_name(out.stem + "-replays"))
    print(f"{len(cases)} cases, {args.workers} worker(s)")
    print(f"{'case':<46} {'model':>6} {'conv':>4} {'its':>7} {'CPU s':>8} {'residual':>8}  failure")
    t0, rows = time.perf_counter(), []
    order = {c["name"]: i for i, c in enumerate(cases)}
    command = " ".join([Path(sys.argv[0]).name] + list(sys.argv[1:] if argv is None else argv))
    head = {"benchmark": "hard_cases", "command": command, "git_commit": git_commit(), "git_dirty": git_dirty(),
            "machine": machine_info(), "law": LAW, "selected": len(cases)}

    def summary():
        rows.sort(key=lambda r: order[r["name"]])
        groups = {}
        for r in rows:
            g = groups.setdefault(f"{r['group']}/{r['rotation']}", [0, 0])
            g[0] += r["converged"]
            g[1] += 1
        return sum(r["converged"] for r in rows), groups

    def write(complete: bool):
        # after every case: a run stopped early keeps the record of what it ran
        if args.no_write:
            return
        n_ok, groups = summary()
        d.mkdir(parents=True, exist_ok=True)
        record = dict(head, date=datetime.datetime.now(datetime.timezone.utc).isoformat(),
                      complete=complete, converged=n_ok, cases=len(rows), groups=groups,
                      seconds=time.perf_counter() - t0, results=rows)
        tmp = out.with_suffix(".json.part")
        tmp.write_text(json.dumps(record, indent=1) + "\n")
        tmp.replace(out)

    jobs = [(c, args.backend, replay_dir, args.case_limit) for c in cases]
    if args.workers > 1:
        with mp.get_context("fork").Pool(args.workers) as pool:
            for r in pool.imap_unordered(_run, jobs):
                rows.append(r)
                print(_fmt_row(r), flush=True)
                write(False)
    else:
        for j in jobs:
            r = _run(j)
            rows.append(r)
            print(_fmt_row(r), flush=True)
            write(False)
    n_ok, groups = summary()
    print()
    for g, (a, b) in sorted(groups.items()):
        print(f"  {g:<20} {a}/{b}")
    write(True)
    if not args.no_write:
        print(f"wrote {out}")
    print(f"hard cases: {n_ok}/{len(rows)} converged")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

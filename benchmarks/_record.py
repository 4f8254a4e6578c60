"""A benchmark's JSON record: what ran, where and when, and its figures (shared by
``bench_cores.py`` and ``bench_ldl.py``)."""
from __future__ import annotations

import datetime
import json
import os
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def save_record(name: str, args, loadavg_before, data: dict) -> dict:
    """The record ``{benchmark, date, machine, git_commit, git_dirty, loadavg_before,
    loadavg_after, args, **data}``, written to ``benchmarks/results/<name>-<date>[-<tag>].json``
    unless ``args.no_write`` (``args``: the parsed arguments, with ``tag`` and ``no_write``).
    Prints the path written; returns the record."""
    from fe2_dolfinx.provenance import git_commit, git_dirty, machine_info
    rec = {"benchmark": name, "date": datetime.datetime.now().isoformat(timespec="seconds"),
           "machine": machine_info(), "git_commit": git_commit(), "git_dirty": git_dirty(),
           "loadavg_before": loadavg_before, "loadavg_after": os.getloadavg(),
           "args": vars(args), **data}
    if not args.no_write:
        tag = f"-{args.tag}" if args.tag else ""
        day = datetime.date.today().isoformat()
        out = ROOT / "benchmarks" / "results" / f"{name}-{day}{tag}.json"
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(rec, indent=1) + "\n")
        print(f"wrote {out.relative_to(ROOT)}")
    return rec

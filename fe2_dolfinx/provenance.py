"""Provenance shared by every user-facing run and benchmark: machine, git commit, date.

Standard library only (numpy/scipy versions are read only if those modules are already
importable), so both the micro side and the macro side can use it. Not collective.
"""
from __future__ import annotations

import datetime
import os
import platform
import subprocess
from pathlib import Path

__all__ = ["cpu_name", "machine_info", "git_commit", "git_dirty", "utc_now"]

_ROOT = Path(__file__).resolve().parents[1]


def cpu_name() -> str:
    """The CPU model from /proc/cpuinfo (or platform.processor())."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def machine_info() -> dict:
    """Platform, CPU, core count, Python/numpy/scipy versions and BLAS thread settings."""
    info = {"platform": platform.platform(), "machine": platform.machine(), "cpu": cpu_name(),
            "cpu_count": os.cpu_count(), "node": platform.node(),
            "python": platform.python_version(),
            "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
            "openblas_num_threads": os.environ.get("OPENBLAS_NUM_THREADS")}
    for mod in ("numpy", "scipy"):
        try:
            info[mod] = __import__(mod).__version__
        except ImportError:                      # pragma: no cover - both come from apt
            info[mod] = None
    return info


def git_commit() -> str | None:
    """The project's git commit: ``$FE2_GIT_COMMIT`` (set in the container), else
    ``git rev-parse HEAD`` of the checkout this package lives in, else None."""
    if os.environ.get("FE2_GIT_COMMIT"):
        return os.environ["FE2_GIT_COMMIT"]
    try:
        p = subprocess.run(["git", "-C", str(_ROOT), "rev-parse", "HEAD"], capture_output=True,
                           text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return (p.stdout.strip() or None) if p.returncode == 0 else None


def git_dirty() -> bool | None:
    """True when tracked files of the checkout differ from :func:`git_commit` (the code that
    ran is not exactly that commit's); None where unknown (no git, or ``$FE2_GIT_COMMIT``)."""
    if os.environ.get("FE2_GIT_COMMIT"):
        return None
    try:
        p = subprocess.run(["git", "-C", str(_ROOT), "status", "--porcelain",
                            "--untracked-files=no"], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return bool(p.stdout.strip()) if p.returncode == 0 else None


def utc_now() -> str:
    """The current UTC time, ISO 8601."""
    return datetime.datetime.now(datetime.timezone.utc).isoformat()

"""Robustness probes (bad input, untrusted files, a failing rank): shared helpers.

Every test here runs with a hang guard: if it has not finished after ``FE2_HANG_TIMEOUT``
seconds (default 120; each takes seconds), :mod:`faulthandler` writes every thread's stack to
``$TMPDIR/fe2-hang-rank<R>.log`` (headed by the test's name; pytest captures the terminal's
stderr) and ends the process with exit code 1. Under ``mpirun -n 2`` (the Makefile's MPI
stage) mpirun then stops the other rank, so a rank left waiting in a collective fails the
stage at once instead of hanging until the stage's own timeout.

Fixtures:
    work        an empty folder (the same on every rank) made the current directory; the probe
                checks that nothing was written in it but what it expects
                (``robust_helpers.new_files``).
    fe2         run ``fe2 ...`` in-process (every rank under mpirun): returns (exit code,
                stderr text, which holds rank 0's log).

Shared scenes and helpers: ``robust_helpers.py`` (a module of its own name: two files named
conftest cannot both be imported by name).
"""
from __future__ import annotations

import faulthandler
import os
import tempfile

import pytest

HANG_TIMEOUT = float(os.environ.get("FE2_HANG_TIMEOUT", "120"))


def _hang_log():
    rank = next((os.environ[k] for k in ("OMPI_COMM_WORLD_RANK", "PMIX_RANK", "PMI_RANK")
                 if os.environ.get(k, "").isdigit()), "0")
    return open(os.path.join(tempfile.gettempdir(), f"fe2-hang-rank{rank}.log"), "w")


@pytest.fixture(autouse=True)
def hang_guard(request):
    """Fail (exit 1, stacks written) instead of hanging: see the module docstring."""
    log = _hang_log()
    log.write(f"{request.node.nodeid}: still running after {HANG_TIMEOUT:g} s; stacks:\n")
    log.flush()
    faulthandler.dump_traceback_later(HANG_TIMEOUT, exit=True, file=log)
    yield
    faulthandler.cancel_dump_traceback_later()
    log.close()


@pytest.fixture
def work(tmp_out, monkeypatch):
    """``tmp_out`` as the current directory (the same folder on every rank)."""
    monkeypatch.chdir(tmp_out)
    return tmp_out


@pytest.fixture
def fe2(capsys):
    """Run the ``fe2`` command in-process; returns (exit code, stderr)."""
    from fe2_dolfinx.cli import main

    def run(*argv):
        capsys.readouterr()
        rc = main([str(a) for a in argv])
        err = capsys.readouterr().err
        return rc, err
    return run



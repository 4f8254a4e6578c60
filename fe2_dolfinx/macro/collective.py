"""Raising together: local work followed by a collective call, on every rank or none.

A Python exception on one rank between two collective calls (a bug in a user's micro model, a
full disk on rank 0) leaves the other ranks waiting in the next collective for ever: under
``mpirun`` the job hangs instead of failing. :func:`together` runs the local work, then lets
every rank learn whether any rank raised (one small ``allgather``), and raises on all of them:
the rank that raised re-raises its own exception (type and traceback kept), the others raise
:class:`~fe2_dolfinx.errors.RankError` naming it.
"""
from __future__ import annotations

from contextlib import contextmanager

from ..errors import RankError


@contextmanager
def together(comm, what: str):
    """Context manager: the block's exception, if any, is raised on every rank of ``comm``.

    Args:
        comm: the communicator of the collective calls that follow the block.
        what: what the block does, for the message ("micro model evaluation").

    Collective: one ``allgather`` of a short string when the block ends (raised or not).
    Exceptions that are not ``Exception`` (KeyboardInterrupt, SystemExit) are not caught.
    """
    err = None
    try:
        yield
    except Exception as exc:      # noqa: BLE001 -- re-raised below, on every rank
        err = exc
    msgs = comm.allgather(None if err is None else f"{type(err).__name__}: {err}")
    if err is not None:
        raise err
    bad = [(r, m) for r, m in enumerate(msgs) if m is not None]
    if bad:
        ranks = ", ".join(str(r) for r, _ in bad)
        raise RankError(f"{what} raised on rank {ranks} ({bad[0][1]}); rank {comm.rank} stops "
                        f"with it")

"""Raising together: local work followed by a collective call, on every rank or none.

A Python exception on one rank between two collective calls (a bug in a user's micro model, a
full disk on rank 0, a malformed mesh file read by rank 0 alone) leaves the other ranks waiting
in the next collective for ever: under ``mpirun`` the job hangs instead of failing.
:func:`together` runs the local work, then lets every rank learn whether any rank raised (one
small ``allgather``), and raises on all of them: the rank that raised re-raises its own
exception (type and traceback kept). The others raise

* the same :class:`~fe2_dolfinx.errors.InputError` (same class, same message) when the first
  rank that raised raised an ``InputError`` (ranks that raised an InputError of their own
  raise the first one too): bad input (a malformed ``.msh`` read on rank 0, a checkpoint that
  does not match the mesh near one rank's points) is the same clear error on every rank,
  whichever rank found it; a rank whose own exception is not an InputError re-raises it;
* :class:`~fe2_dolfinx.errors.RankError` naming the rank and its exception otherwise (a bug,
  an I/O failure: the other ranks did nothing wrong).
"""
from __future__ import annotations

from contextlib import contextmanager

from .. import errors as _errors
from ..errors import InputError, RankError

__all__ = ["together", "agree"]


def _portable(err: Exception):
    """``err`` as plain strings every rank can rebuild: an InputError travels as (class name,
    message); a subclass not defined in :mod:`fe2_dolfinx.errors` (a plug-in's own) is rebuilt
    as the nearest class defined there."""
    if not isinstance(err, InputError):
        return None
    cls = next(c for c in type(err).__mro__ if getattr(_errors, c.__name__, None) is c)
    return (cls.__name__, str(err))


@contextmanager
def together(comm, what: str):
    """Context manager: the block's exception, if any, is raised on every rank of ``comm``.

    Args:
        comm: the communicator of the collective calls that follow the block.
        what: what the block does, for the message ("micro model evaluation").

    Collective: one ``allgather`` of a short record when the block ends (raised or not).
    Exceptions that are not ``Exception`` (KeyboardInterrupt, SystemExit) are not caught.
    """
    err = None
    try:
        yield
    except Exception as exc:      # noqa: BLE001 -- re-raised below, on every rank
        err = exc
    rec = None if err is None else (f"{type(err).__name__}: {err}", _portable(err))
    msgs = comm.allgather(rec)                 # strings only: nothing can fail to unpickle
    if err is not None and not isinstance(err, InputError):
        raise err                              # a bug or an I/O failure: this rank's own
    bad = [(r, m) for r, m in enumerate(msgs) if m is not None]
    if not bad:
        return
    first, (text, portable) = bad[0]
    if portable is not None:                   # the first failing rank's clear input error
        if err is not None and first == comm.rank:
            raise err
        name, message = portable
        raise getattr(_errors, name)(message) from err
    if err is not None:
        raise err
    ranks = ", ".join(str(r) for r, _ in bad)
    raise RankError(f"{what} raised on rank {ranks} ({text}); rank {comm.rank} stops with it")


def agree(comm, message: str | None, cls=InputError) -> None:
    """Raise ``cls`` with the first rank's message on every rank if any rank has one.

    For checks whose verdict is local (a point of this rank's part of the mesh has no
    counterpart in a checkpoint): every rank passes its own finding (None: all good) and all
    raise the same error, or none does. Collective: one ``allgather``.
    """
    msgs = comm.allgather(message)
    first = next((m for m in msgs if m is not None), None)
    if first is not None:
        raise cls(first)

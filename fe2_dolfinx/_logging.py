"""Logging set-up for the ``fe2`` command line (standard library only).

Library code never configures logging; it logs through ``logging.getLogger(__name__)``. The CLI
calls :func:`setup_logging` once. Rules:

* Rank-aware. The MPI rank and size are read from the launcher's environment variables
  (``OMPI_COMM_WORLD_RANK``, ``PMI_RANK``, ``PMIX_RANK``, ...), so this module never imports
  mpi4py (importing it would initialise MPI). In a run with more than one rank only rank 0 logs
  at INFO; the other ranks log warnings only, unless ``-v`` is given. Records carry a
  ``[rank r/n]`` prefix when there is more than one rank.
* Verbosity: ``-q`` warnings only; default INFO for ``fe2_dolfinx``; ``-v`` DEBUG for
  ``fe2_dolfinx`` (and INFO on every rank); ``-vv`` also lets INFO/DEBUG of other libraries through.
* The form compiler's build chatter (``INFO:root:running build_ext`` from ffcx/cffi/setuptools,
  which also call ``logging.basicConfig`` and change the root level) is kept out: third-party
  records below WARNING are dropped by a filter on our handler unless ``-vv``, and
  :func:`silence_build_chatter` turns down any handler such libraries install themselves.
"""
from __future__ import annotations

import logging
import os
import sys

__all__ = [
    "mpi_rank",
    "mpi_size",
    "setup_logging",
    "silence_build_chatter",
    "PACKAGE_LOGGER",
]

PACKAGE_LOGGER = "fe2_dolfinx"

_RANK_VARS = ("OMPI_COMM_WORLD_RANK", "PMIX_RANK", "PMI_RANK", "MV2_COMM_WORLD_RANK", "SLURM_PROCID")
_SIZE_VARS = ("OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "MV2_COMM_WORLD_SIZE", "SLURM_NTASKS")

#: Loggers of libraries that chat at INFO while compiling forms.
_CHATTY_LOGGERS = ("ffcx", "FFCX", "UFL", "ufl", "basix", "dolfinx", "cffi", "setuptools", "distutils")


def _env_int(names: tuple[str, ...], default: int) -> int:
    for name in names:
        value = os.environ.get(name)
        if value is not None:
            try:
                return int(value)
            except ValueError:
                continue
    return default


def mpi_rank() -> int:
    """This process's rank in the MPI world, from the launcher's environment (0 if not under MPI)."""
    return _env_int(_RANK_VARS, 0)


def mpi_size() -> int:
    """The MPI world size, from the launcher's environment (1 if not under MPI)."""
    return max(1, _env_int(_SIZE_VARS, 1))


class _Fe2Handler(logging.StreamHandler):
    """Marker class, so that :func:`setup_logging` can find and replace its own handler."""


class _LevelFilter(logging.Filter):
    """Our loggers pass at ``own_level``; everybody else's at ``other_level``."""

    def __init__(self, own_level: int, other_level: int) -> None:
        super().__init__()
        self.own_level = own_level
        self.other_level = other_level

    def filter(self, record: logging.LogRecord) -> bool:
        name = record.name
        ours = name == PACKAGE_LOGGER or name.startswith(PACKAGE_LOGGER + ".") or name == "__main__"
        return record.levelno >= (self.own_level if ours else self.other_level)


def _levels(verbosity: int, quiet: bool, rank: int) -> tuple[int, int]:
    """(level for fe2_dolfinx loggers, level for other libraries) on this rank."""
    if quiet:
        return logging.WARNING, logging.WARNING
    if rank == 0:
        own = logging.DEBUG if verbosity >= 1 else logging.INFO
    else:
        own = {0: logging.WARNING, 1: logging.INFO}.get(verbosity, logging.DEBUG)
    other = logging.INFO if verbosity == 2 else (logging.DEBUG if verbosity >= 3 else logging.WARNING)
    return own, other


def setup_logging(verbosity: int = 0, quiet: bool = False, stream=None) -> logging.Handler:
    """Configure the root logger for a CLI run; safe to call more than once.

    Args:
        verbosity: number of ``-v`` flags.
        quiet: ``-q`` given (wins over ``verbosity``).
        stream: where records go (default ``sys.stderr``).

    Returns:
        The installed handler.
    """
    rank, size = mpi_rank(), mpi_size()
    own, other = _levels(verbosity, quiet, rank)
    root = logging.getLogger()
    for h in list(root.handlers):
        if isinstance(h, _Fe2Handler):
            root.removeHandler(h)
    handler = _Fe2Handler(stream if stream is not None else sys.stderr)
    prefix = f"[rank {rank}/{size}] " if size > 1 else ""
    fmt = "%(levelname)s %(name)s: %(message)s" if verbosity >= 1 else "%(message)s"
    handler.setFormatter(logging.Formatter(prefix + fmt))
    handler.addFilter(_LevelFilter(own, other))
    root.addHandler(handler)
    # The filter decides; the logger levels only need to let records reach it. Set the package
    # logger explicitly because setuptools may raise the root level during a JIT compile.
    root.setLevel(min(own, other))
    logging.getLogger(PACKAGE_LOGGER).setLevel(own)
    logging.captureWarnings(True)
    silence_build_chatter(verbosity)
    return handler


def silence_build_chatter(verbosity: int = 0) -> None:
    """Keep the form compiler's INFO chatter ("running build_ext") off the terminal.

    Call after importing dolfinx/ffcx as well (they may add handlers of their own): every root
    handler that is not ours is set to WARNING, and the chatty library loggers are set to
    WARNING unless ``verbosity >= 2``.
    """
    if verbosity >= 2:
        return
    root = logging.getLogger()
    for h in root.handlers:
        if not isinstance(h, _Fe2Handler):
            h.setLevel(logging.WARNING)
    for name in _CHATTY_LOGGERS:
        logging.getLogger(name).setLevel(logging.WARNING)

"""The ``fe2`` command line: ``fe2 [-v|-q] <command> ...``.

Subcommands live in modules of this package, one each, listed in :data:`SUBCOMMAND_MODULES`.
A subcommand module exposes::

    def add_parser(subparsers) -> None:
        p = subparsers.add_parser("name", help="one line", description="...")
        p.add_argument(...)
        p.set_defaults(func=run)          # run(args: argparse.Namespace) -> int exit code

Rules for subcommand modules:

* Import dolfinx, petsc4py, mpi4py inside ``func``, not at module level, so that ``fe2 --help``
  and ``fe2 doctor`` work (and report) when the FEniCSx stack is missing or broken.
* Raise :class:`fe2_dolfinx.errors.InputError` for bad user input: it is printed as
  ``fe2: error: <message>`` with exit code 2 (traceback only with ``-v``). Other
  :class:`~fe2_dolfinx.errors.FE2Error` give exit code 1 the same way.
* Do not define ``-v``/``-q``: the global ones are also accepted after the subcommand name.

A module in the list that does not exist yet is skipped silently. A module that exists but fails
to import (e.g. a missing dependency) is registered as a stub whose command reports the error.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import sys
import traceback
from typing import Callable, Sequence

from .. import __version__
from .._logging import mpi_rank, setup_logging
from ..errors import FE2Error, InputError

__all__ = ["main", "build_parser", "SUBCOMMAND_MODULES"]

log = logging.getLogger(__name__)

#: Subcommand modules, in help order (each ``fe2_dolfinx.cli.<name>`` with ``add_parser``).
SUBCOMMAND_MODULES: list[str] = ["doctor", "network", "rve", "run", "dns", "study", "check_model"]

_GLOBAL_FLAGS = ("-v", "--verbose", "-q", "--quiet")


def _add_global_options(parser: argparse.ArgumentParser, *, suppress: bool) -> None:
    """-v/-q on the main parser (real defaults) or on a subparser (SUPPRESS: keep main's value)."""
    default_v = argparse.SUPPRESS if suppress else 0
    default_q = argparse.SUPPRESS if suppress else False
    parser.add_argument(
        "-v", "--verbose", action="count", default=default_v,
        help="more output (repeatable: -v debug messages and all ranks, -vv other libraries too)",
    )
    parser.add_argument(
        "-q", "--quiet", action="store_true", default=default_q, help="warnings and errors only"
    )


def _import_subcommand(fullname: str):
    """The module, None if it does not exist, or the ImportError it raised."""
    try:
        return importlib.import_module(fullname)
    except ModuleNotFoundError as exc:
        if exc.name == fullname:
            return None  # not written yet: skip silently
        return exc
    except ImportError as exc:
        return exc


def _stub(name: str, exc: BaseException) -> Callable[..., None]:
    def add_parser(subparsers) -> None:
        p = subparsers.add_parser(name, help=f"(unavailable: {exc})", add_help=True)
        p.add_argument("rest", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)

        def func(args: argparse.Namespace) -> int:
            print(f"fe2: error: command '{name}' is unavailable: {type(exc).__name__}: {exc}\n"
                  "fe2: run `fe2 doctor` to see what is missing", file=sys.stderr)
            return 1

        p.set_defaults(func=func)

    return add_parser


def build_parser(modules: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The argument parser with every available subcommand registered."""
    parser = argparse.ArgumentParser(
        prog="fe2",
        description="fe2-dolfinx: two-scale (FE²) finite elements for fibril-network materials.",
    )
    parser.add_argument("--version", action="version", version=f"fe2-dolfinx {__version__}")
    _add_global_options(parser, suppress=False)
    subparsers = parser.add_subparsers(dest="command", metavar="<command>")
    for name in SUBCOMMAND_MODULES if modules is None else modules:
        fullname = f"{__name__}.{name}"
        mod = _import_subcommand(fullname)
        if mod is None:
            continue
        if isinstance(mod, BaseException):
            log.debug("subcommand module %s failed to import: %r", fullname, mod)
            add = _stub(name, mod)
        else:
            add = getattr(mod, "add_parser")
        before = set(subparsers.choices)
        add(subparsers)
        for sub in set(subparsers.choices) - before:
            try:
                _add_global_options(subparsers.choices[sub], suppress=True)
            except argparse.ArgumentError:
                pass  # the subcommand defines -v or -q itself; only the global ones apply
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``fe2`` with ``argv`` (default ``sys.argv[1:]``); returns the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version, usage errors
        return int(exc.code) if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    verbose = getattr(args, "verbose", 0) or 0
    quiet = bool(getattr(args, "quiet", False))
    setup_logging(verbose, quiet)
    func = getattr(args, "func", None)
    if func is None:
        parser.print_help(sys.stderr)
        return 2
    try:
        rc = func(args)
    except InputError as exc:
        if verbose:
            traceback.print_exc()
        print(f"fe2: error: {exc}", file=sys.stderr)
        return 2
    except FE2Error as exc:
        if verbose:
            traceback.print_exc()
        print(f"fe2: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        if mpi_rank() == 0:
            print("fe2: interrupted", file=sys.stderr)
        return 130
    return 0 if rc is None else int(rc)

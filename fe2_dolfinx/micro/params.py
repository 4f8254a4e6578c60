"""Type and range checks of plain (TOML/JSON) model parameters, for the registry's factories.

A scene's region ``params`` arrive as TOML values. Converting them with ``float()`` / ``int()``
ran ``K = true`` as 1.0 and truncated ``fibrils = 40.7`` to 40 and ``seed = 1.5`` to 1: silent
wrong answers. Each checker here accepts only a value of the right kind within its range and
otherwise raises :class:`~fe2_dolfinx.errors.InputError` naming the key, what was expected and
what came ("K: expected a finite number >= 0, got True"). Standard library only.
"""
from __future__ import annotations

import math
from numbers import Integral, Real

from ..errors import InputError

__all__ = ["real", "integer", "flag", "choice", "table"]


def real(key: str, v, lo: float = -math.inf, hi: float = math.inf, *, lo_open: bool = False,
         hi_open: bool = False) -> float:
    """``v`` as a float: a finite number (not a boolean) in the given range."""
    if isinstance(v, bool) or not isinstance(v, Real) or not math.isfinite(float(v)):
        raise InputError(f"{key}: expected a finite number, got {v!r}")
    x = float(v)
    if x < lo or x > hi or (lo_open and x == lo) or (hi_open and x == hi):
        rng = f"{'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
        raise InputError(f"{key}: expected a number in {rng}, got {v!r}")
    return x


def integer(key: str, v, lo: int | None = None, hi: int | None = None) -> int:
    """``v`` as an int: an integer (not a boolean, not a float such as 40.7 or 40.0)."""
    if isinstance(v, bool) or not isinstance(v, Integral):
        raise InputError(f"{key}: expected an integer, got {v!r}")
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        rng = f"[{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}]"
        raise InputError(f"{key}: expected an integer in {rng}, got {v!r}")
    return int(v)


def flag(key: str, v) -> bool:
    """``v`` as a bool: only true or false (``bool("no")`` would be True)."""
    if not isinstance(v, bool):
        raise InputError(f"{key}: expected true or false, got {v!r}")
    return v


def choice(key: str, v, choices) -> str:
    """``v``, one of the given strings."""
    if not isinstance(v, str) or v not in choices:
        raise InputError(f"{key}: expected one of {list(choices)}, got {v!r}")
    return v


def table(key: str, v) -> dict:
    """``v`` as a dict (a TOML table); None gives an empty one."""
    if v is None:
        return {}
    if not isinstance(v, dict):
        raise InputError(f"{key}: expected a table, got {v!r}")
    return dict(v)

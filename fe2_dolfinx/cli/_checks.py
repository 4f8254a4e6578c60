"""Value checks shared by the subcommands: each raises InputError naming the option, what was
expected and what came."""
from __future__ import annotations

from ..errors import InputError


def check_int(name: str, text, *, minimum: int) -> int:
    """``text`` as a base-10 integer ≥ ``minimum``."""
    try:
        v = int(str(text), 10)
    except ValueError:
        v = None
    if v is None or v < minimum:
        what = "a positive integer" if minimum == 1 else f"an integer >= {minimum}"
        raise InputError(f"{name}: expected {what}, got {text}")
    return v

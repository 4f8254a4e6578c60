"""The run's configuration as frozen dataclasses: one place for each default and each check.

:class:`LoadPath` (load stepping), :class:`StallRule` (the convergence test's stall rule) and
:class:`SNESOptions` (the PETSc defaults of the macro Newton solver) are what
:class:`~fe2_dolfinx.macro.solver.MacroSolver` takes; the scene schema
(:mod:`fe2_dolfinx.scenes.schema`) builds its ``[load]`` and ``[solver]`` tables from their
fields, so a default or a range is written here once. Each field's check is its ``check``
metadata, a callable ``check(where, value) -> value`` raising
:class:`~fe2_dolfinx.errors.InputError` that names the key, what was expected and what came.

Standard library only: importable without dolfinx or PETSc.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields

from .errors import InputError

__all__ = ["LoadPath", "StallRule", "SNESOptions", "number", "integer", "one_of", "flag",
           "loads", "check_fields", "STALL_REASON"]

#: the reason recorded for a step accepted by the stall rule (not a PETSc reason)
STALL_REASON = "CONVERGED_STALL"


# ---------------------------------------------------------------------- checks
def number(lo: float = -math.inf, hi: float = math.inf, *, lo_open: bool = False):
    """A check: a finite number (not a boolean) in [lo, hi] (``(lo, hi]`` with ``lo_open``)."""
    def check(where, v):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise InputError(f"{where}: expected a finite number, got {v!r}")
        if v < lo or v > hi or (lo_open and v == lo):
            raise InputError(f"{where}: expected a number in {'(' if lo_open else '['}{lo}, "
                             f"{hi}], got {v!r}")
        return float(v)
    return check


def integer(lo: int | None = None, hi: int | None = None):
    """A check: an integer (not a boolean, not a float) in [lo, hi]."""
    def check(where, v):
        if isinstance(v, bool) or not isinstance(v, int):
            raise InputError(f"{where}: expected an integer, got {v!r}")
        if lo is not None and v < lo:
            raise InputError(f"{where}: expected an integer >= {lo}, got {v!r}")
        if hi is not None and v > hi:
            raise InputError(f"{where}: expected an integer <= {hi}, got {v!r}")
        return int(v)
    return check


def one_of(*choices: str):
    """A check: one of the given strings."""
    def check(where, v):
        if not isinstance(v, str):
            raise InputError(f"{where}: expected a string, got {v!r}")
        if v not in choices:
            raise InputError(f"{where}: expected one of {list(choices)}, got {v!r}")
        return v
    return check


def flag(where, v):
    """A check: true or false only."""
    if not isinstance(v, bool):
        raise InputError(f"{where}: expected true or false, got {v!r}")
    return v


def loads(where, v):
    """A check: loads strictly between 0 and 1 (a list or tuple), returned sorted as a tuple."""
    if not isinstance(v, (list, tuple)):
        raise InputError(f"{where}: expected a list of loads in (0, 1), got {v!r}")
    out = []
    for i, x in enumerate(v):
        x = number()(f"{where}[{i}]", x)
        if not 0.0 < x < 1.0:
            raise InputError(f"{where}[{i}]: expected a load in (0, 1) (the target itself is "
                             f"always reached), got {x!r}")
        out.append(x)
    return tuple(sorted(out))


def _f(default, check, **kw):
    """A dataclass field with its check in the metadata."""
    return field(default=default, metadata={"check": check}, **kw)


def check_fields(obj, where: str) -> None:
    """Run every field's check on a frozen dataclass instance, storing the checked values."""
    for f in fields(obj):
        check = f.metadata.get("check")
        if check is not None:
            object.__setattr__(obj, f.name, check(f"{where}.{f.name}", getattr(obj, f.name)))


_FRACTION = number(0.0, 1.0, lo_open=True)


# ---------------------------------------------------------------------- the dataclasses
@dataclass(frozen=True)
class LoadPath:
    """Load stepping parameters (fractions of the full load, lam in [0, 1]).

    Attributes:
        initial_step: first increment of lam.
        min_step: smallest increment before giving up.
        max_step: largest increment.
        growth: factor applied to the increment after an easy step.
        grow_below: a step is easy if SNES needed at most this many iterations.
        cutback: factor applied to the increment after a failed step.
        max_cutbacks: consecutive cut-backs allowed before giving up.
        hold_after_cutback: after a step that converged only after cut-backs, keep its increment
            for the next step instead of growing it: the failure showed the larger increment is
            too far, and trying it again at once costs another failed sweep (on the full-size
            scene-3 mixed sample from 24 % on, without it a failed attempt came before almost
            every step). Growth resumes after the next easy step.
        predictor: initial guess of a step. ``"extrapolate"`` (default): linear in lam from the
            last two converged states (a secant: it follows the stiffening of a network better
            than the tangent and costs nothing), the tangent predictor for the first step;
            ``"tangent"``: one linear solve with the tangent at the last converged state for
            the grip increment (one tangent sweep + one LU per step); ``"quadratic"``:
            Lagrange extrapolation through the last three converged states (the secant until
            three are known; the quadratic part at most as large as the linear part; costs
            nothing; ``docs/macro.md``); ``"previous"``: the last
            converged state with the new grip values (the whole grip move then lands in the
            first element column, which a network RVE may not survive).
        stops: loads in (0, 1) the path lands on exactly: an increment that would pass the next
            stop is shortened to end on it (the increment itself is kept for the step after).
            For outputs wanted at given strains (the paper's Fig. 7 at 10 / 20 / 30 %); without
            stops a snapshot is taken at the first step at or past its load.

    Raises:
        InputError (a ValueError): a value out of range, or not
            ``min_step <= initial_step <= max_step``.
    """

    initial_step: float = _f(0.1, _FRACTION)
    min_step: float = _f(1e-4, _FRACTION)
    max_step: float = _f(1.0, _FRACTION)
    growth: float = _f(1.5, number(1.0, 10.0))
    grow_below: int = _f(4, integer(0, 10_000))
    cutback: float = _f(0.5, number(0.0, 1.0, lo_open=True))
    max_cutbacks: int = _f(8, integer(0, 10_000))
    hold_after_cutback: bool = _f(True, flag)
    predictor: str = _f("extrapolate", one_of("tangent", "extrapolate", "quadratic", "previous"))
    stops: tuple = _f((), loads)

    def __post_init__(self):
        check_fields(self, "LoadPath")
        if not self.min_step <= self.initial_step <= self.max_step:
            raise InputError(f"LoadPath: expected min_step <= initial_step <= max_step, got "
                             f"{self.min_step}, {self.initial_step}, {self.max_step}")
        if not self.cutback < 1.0:
            raise InputError(f"LoadPath.cutback: expected a factor < 1, got {self.cutback}")


@dataclass(frozen=True)
class StallRule:
    """The macro convergence test's stall rule (ours, not PETSc's).

    From Newton iteration ``its`` on, ``|R| <= rtol |R0|`` is accepted too (reason
    :data:`STALL_REASON` in the step record); ``rtol = 0`` switches it off. With network RVEs
    near buckling, points switch between equilibria from one macro iterate to the next and the
    residual saw-tooths at a floor instead of falling (scene 3 at 11 × 11 / 550 fibrils: a floor
    of 1e-6 … 4e-6 |R0| from iteration 6 on, and DIVERGED_MAX_IT with cut-backs without the
    rule); 1e-5 sits above that floor. A residual of 1e-5 |R0| changes the grip reactions by
    about that much: 1e-8 of the grip force there.

    Attributes:
        rtol: relative residual accepted after ``its`` iterations (in [0, 1)).
        its: the first iteration at which the rule applies (>= 1).
    """

    rtol: float = _f(1e-5, number(0.0, 1.0))
    its: int = _f(5, integer(1, 10_000))

    def __post_init__(self):
        check_fields(self, "StallRule")
        if not self.rtol < 1.0:
            raise InputError(f"StallRule.rtol: expected a number < 1, got {self.rtol}")


_TOL = number(0.0, 1.0)


@dataclass(frozen=True)
class SNESOptions:
    """The macro Newton solver's PETSc defaults (option names without the prefix).

    ``snes_linesearch_max_it`` small: each try is one micro sweep. ``snes_rtol`` 1e-9 is about
    sqrt(eps)·1e-1, well below any engineering need but reachable with the consistent tangent;
    ``snes_stol = 0`` switches the step-length test off. MUMPS LU for the linear solves. The
    scene's ``[solver]`` table offers these keys with these defaults (its checks of type names
    are the scene schema's PETSc allow-list, and PETSc's own before a run).
    """

    snes_type: str = "newtonls"
    snes_linesearch_type: str = "bt"
    snes_linesearch_max_it: int = _f(4, integer(1, 1000))
    snes_rtol: float = _f(1e-9, _TOL)
    snes_atol: float = _f(1e-10, number(0.0, 1e300))
    snes_stol: float = _f(0.0, _TOL)
    snes_max_it: int = _f(20, integer(1, 10_000))
    ksp_type: str = "preonly"
    pc_type: str = "lu"
    pc_factor_mat_solver_type: str = "mumps"

    def __post_init__(self):
        check_fields(self, "SNESOptions")

    def as_dict(self) -> dict:
        """The options as a plain dict (name -> value, without prefix)."""
        return asdict(self)

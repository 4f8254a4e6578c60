"""A scene's PETSc options checked against PETSc itself, before a run and by ``fe2 run --check``.

The scene schema (:mod:`fe2_dolfinx.scenes.schema`) admits only allow-listed option keys with
values of the right kind; whether PETSc knows a type name (``snes_type = "newtonlz"``), offers
a factorisation package (``pc_factor_mat_solver_type = "mumpz"``) or accepts the combination
is PETSc's to say. A misspelled type used to pass ``--check`` and crash the run at its first
solve; here every option is tried on a 2 × 2 problem first, and the first one PETSc refuses is
named in an :class:`~fe2_dolfinx.errors.InputError`.

Not collective: the trial objects live on ``COMM_SELF``, and every rank reaches the same
verdict from the same options.
"""
from __future__ import annotations

import itertools

from ..errors import InputError
from ._compat import PETSc

__all__ = ["check_petsc_options"]

#: types that need code objects (a Python class or a shell context): never from a scene
_CODE_TYPES = ("python", "shell")
_count = itertools.count()


def _known(enum) -> list[str]:
    return sorted({v for k, v in vars(enum).items()
                   if not k.startswith("_") and isinstance(v, str) and v not in _CODE_TYPES})


def _reason(exc: Exception) -> str:
    """The last line of a PETSc error (its own words), without the stack."""
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    last = lines[-1] if lines else str(exc)
    return last.split("] ", 1)[-1]


def _check_type(where: str, key: str, value: str, cls, kind: str) -> None:
    if value in _CODE_TYPES:
        raise InputError(f"{where}.{key}: the {kind} type {value!r} needs code objects, which a "
                         f"scene cannot give; expected another type")
    obj = cls().create(PETSc.COMM_SELF)
    try:
        obj.setType(value)
    except PETSc.Error:
        raise InputError(f"{where}.{key}: PETSc has no {kind} type {value!r}; expected one of "
                         f"{_known(cls.Type)} (or a type of an installed package)") from None
    finally:
        obj.destroy()


def _trial(options: dict, mat_type: str) -> None:
    """Solve a 2 × 2 linear system with SNES under ``options`` (raises PETSc.Error)."""
    prefix = f"fe2check{next(_count)}_"
    opts = PETSc.Options()
    for k, v in options.items():
        opts[prefix + k] = v
    A = PETSc.Mat().create(PETSc.COMM_SELF)
    snes = PETSc.SNES().create(PETSc.COMM_SELF)
    try:
        A.setSizes([2, 2])
        A.setType(mat_type)
        A.setPreallocationNNZ(2)
        A.setValues([0, 1], [0, 1], [[4.0, 1.0], [1.0, 3.0]])
        A.assemble()
        b, x = A.createVecLeft(), A.createVecRight()
        b.set(1.0)

        def residual(snes_, X, Fv):
            A.mult(X, Fv)
            Fv.axpy(-1.0, b)

        def jacobian(snes_, X, J, P):
            return None

        snes.setOptionsPrefix(prefix)
        snes.setFunction(residual, A.createVecLeft())
        snes.setJacobian(jacobian, A)
        snes.setFromOptions()
        snes.solve(None, x)
    finally:
        snes.destroy()
        A.destroy()
        for k in options:
            opts.delValue(prefix + k)


def check_petsc_options(options: dict, *, where: str = "scene.solver",
                        parallel: bool = False) -> None:
    """Raise :class:`InputError` naming the first option PETSc refuses.

    Args:
        options: PETSc options without the prefix (as ``Scene.snes_options()`` gives them:
            monitors as None).
        where: the scene table, for the message.
        parallel: the run has several ranks: the trial matrix is ``mpiaij`` (a factorisation
            package that works on one process only is refused then).

    Not collective (``COMM_SELF`` objects); monitors and views are not run in the trial.
    """
    opts = dict(options)
    for key, cls, kind in (("snes_type", PETSc.SNES, "SNES"), ("ksp_type", PETSc.KSP, "KSP"),
                           ("pc_type", PETSc.PC, "PC")):
        if key in opts:
            _check_type(where, key, str(opts[key]), cls, kind)
    quiet = {k: v for k, v in opts.items() if v is not None}      # no monitor output
    mat_type = "mpiaij" if parallel else "seqaij"
    try:
        _trial(quiet, mat_type)
        return
    except PETSc.Error as exc:
        whole = _reason(exc)
    # name the option: the first one PETSc refuses with the types alone
    types = {k: quiet[k] for k in ("snes_type", "ksp_type", "pc_type") if k in quiet}
    for k, v in quiet.items():
        try:
            _trial({**types, k: v}, mat_type)
        except PETSc.Error as exc:
            raise InputError(f"{where}.{k}: PETSc refuses {k} = {v!r} with "
                             f"{', '.join(f'{a} = {b!r}' for a, b in types.items()) or 'the defaults'}"
                             f" ({_reason(exc)})") from None
    raise InputError(f"{where}: PETSc refuses these options together: "
                     f"{', '.join(f'{a} = {b!r}' for a, b in quiet.items())} ({whole})")

"""``fe2 doctor``: report the environment fe2-dolfinx runs in, and what is missing.

Prints the versions that matter (Python, dolfinx, ufl, basix, ffcx, PETSc and petsc4py with the
direct solvers PETSc offers, the MPI library and mpi4py, numpy, scipy, gmsh, meshio, ...), the
JIT cache location, the MPI rank count, the project's git commit and the micro models a scene
can name (built-in, and those installed plug-ins declare, with their package and version). Under ``mpirun -n 2`` every
rank runs the checks and rank 0 prints. Exits with 1 when something required is missing, naming
the Debian package that provides it (``dolfinx missing: apt-get install python3-dolfinx``).

Every import here is done inside the checks, so the command works (and reports) when the
FEniCSx stack is absent or broken.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

from .. import __version__
from .._logging import mpi_rank, mpi_size, silence_build_chatter

__all__ = ["add_parser", "collect", "Check", "DIRECT_SOLVERS"]

#: The direct (LU/Cholesky) solver packages probed in PETSc, in order of preference.
DIRECT_SOLVERS = ("mumps", "superlu_dist", "superlu", "umfpack", "cholmod")
#: The direct solver the macro solver uses by default (warn if absent).
PREFERRED_SOLVER = "mumps"


@dataclass
class Check:
    """One line of the report."""

    name: str
    ok: bool
    version: str = ""
    detail: str = ""
    required: bool = True
    apt: str = ""  # the Debian package that provides it
    deb_version: str = ""  # that package's installed Debian version, if known
    error: str = ""

    def problem(self) -> str:
        how = f": apt-get install {self.apt}" if self.apt else ""
        why = f" ({self.error})" if self.error else ""
        return f"{self.name} missing{how}{why}"


@dataclass
class Report:
    checks: list[Check] = field(default_factory=list)
    info: dict[str, Any] = field(default_factory=dict)

    def add(self, check: Check) -> Check:
        self.checks.append(check)
        return check

    @property
    def problems(self) -> list[Check]:
        return [c for c in self.checks if not c.ok and c.required]

    @property
    def warnings(self) -> list[Check]:
        return [c for c in self.checks if not c.ok and not c.required]


# name, module, apt package, required, version getter (module -> str) or None for __version__
_PY_COMPONENTS: list[tuple[str, str, str, bool, Callable[[Any], str] | None]] = [
    ("numpy", "numpy", "python3-numpy", True, None),
    ("scipy", "scipy", "python3-scipy", True, None),
    ("mpi4py", "mpi4py", "python3-mpi4py", True, None),
    ("petsc4py", "petsc4py", "python3-petsc4py", True, None),
    ("ufl", "ufl", "python3-ufl", True, None),
    ("basix", "basix", "python3-basix", True, None),
    ("ffcx", "ffcx", "python3-ffcx", True, None),
    ("dolfinx", "dolfinx", "python3-dolfinx", True, None),
    ("gmsh", "gmsh", "python3-gmsh", True, None),
    ("meshio", "meshio", "python3-meshio", True, None),
    ("matplotlib", "matplotlib", "python3-matplotlib", True, None),
    ("h5py", "h5py", "python3-h5py", False, None),
    ("tqdm", "tqdm", "python3-tqdm", False, None),
    ("pytest", "pytest", "python3-pytest", False, None),
    ("hypothesis", "hypothesis", "python3-hypothesis", False, None),
]

# The Debian package whose version is shown next to each module (the one that ships it).
_DEB_OF = {
    "numpy": "python3-numpy", "scipy": "python3-scipy", "mpi4py": "python3-mpi4py",
    "petsc4py": "python3-petsc4py-real", "ufl": "python3-ufl", "basix": "python3-basix",
    "ffcx": "python3-ffcx", "dolfinx": "python3-dolfinx-real", "gmsh": "python3-gmsh",
    "meshio": "python3-meshio", "matplotlib": "python3-matplotlib", "h5py": "python3-h5py",
    "tqdm": "python3-tqdm", "pytest": "python3-pytest", "hypothesis": "python3-hypothesis",
    "PETSc": "libpetsc-real3.18", "MPI": "openmpi-bin",
}


def _deb_versions(packages: list[str]) -> dict[str, str]:
    """Installed Debian versions of ``packages`` (empty where unknown or not Debian)."""
    if not shutil.which("dpkg-query"):
        return {}
    try:
        out = subprocess.run(
            ["dpkg-query", "-W", "-f=${Package}\t${Version}\t${db:Status-Abbrev}\n", *packages],
            capture_output=True, text=True, timeout=20, check=False,
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return {}
    versions = {}
    for line in out.splitlines():
        parts = line.split("\t")
        if len(parts) == 3 and parts[2].startswith("ii"):
            versions[parts[0].split(":")[0]] = parts[1]
    return versions


def _import(name: str):
    import importlib

    return importlib.import_module(name)


def _module_version(mod) -> str:
    v = getattr(mod, "__version__", "")
    return str(v)


def _gmsh_version(mod) -> str:
    # gmsh.__version__ is the API version (4.8.0 for the 4.8.4 library); ask the library.
    try:
        started = False
        is_init = getattr(mod, "isInitialized", None)
        if not (is_init and is_init()):
            mod.initialize([], readConfigFiles=False)
            started = True
        try:
            return mod.option.getString("General.Version")
        finally:
            if started:
                mod.finalize()
    except Exception:  # noqa: BLE001 - report the API version instead
        return _module_version(mod)


def _python_check(report: Report) -> None:
    ok = sys.version_info >= (3, 11)
    report.add(Check(
        "Python", ok, platform.python_version(), detail=sys.executable,
        apt="python3", error="" if ok else "fe2-dolfinx needs Python >= 3.11 (Debian 12's python3)",
    ))
    report.info["python"] = {
        "version": platform.python_version(), "executable": sys.executable,
        "prefix": sys.prefix, "base_prefix": sys.base_prefix,
        "venv": sys.prefix != sys.base_prefix,
    }


def _module_checks(report: Report) -> dict[str, Any]:
    mods: dict[str, Any] = {}
    for name, modname, apt, required, getter in _PY_COMPONENTS:
        try:
            mod = _import(modname)
        except Exception as exc:  # noqa: BLE001 - ImportError, OSError from a missing .so, ...
            err = f"{type(exc).__name__}: {exc}"
            if name == "dolfinx" and sys.base_prefix != "/usr":
                err += (f"; this Python ({sys.executable}) does not see Debian's packages: use "
                        "/usr/bin/python3 or a venv made from it with --system-site-packages")
            report.add(Check(name, False, required=required, apt=apt, error=err))
            continue
        mods[name] = mod
        if name == "gmsh":
            version = _gmsh_version(mod)
        else:
            version = getter(mod) if getter else _module_version(mod)
        report.add(Check(name, True, version, detail=str(Path(getattr(mod, "__file__", "") or "").parent),
                         required=required, apt=apt))
    silence_build_chatter()
    return mods


def _probe_direct_solver(PETSc, solver: str) -> tuple[bool, str]:
    """Factor and solve a 2x2 SPD system with ``solver`` on COMM_SELF."""
    A = ksp = None
    try:
        A = PETSc.Mat().createAIJ([2, 2], nnz=2, comm=PETSc.COMM_SELF)
        A.setValues([0, 1], [0, 1], [[2.0, 1.0], [1.0, 2.0]])
        A.assemble()
        ksp = PETSc.KSP().create(PETSc.COMM_SELF)
        ksp.setOperators(A)
        ksp.setType("preonly")
        pc = ksp.getPC()
        pc.setType("cholesky" if solver == "cholmod" else "lu")
        pc.setFactorSolverType(solver)
        ksp.setUp()
        b = A.createVecLeft()
        b.set(3.0)
        x = A.createVecRight()
        ksp.solve(b, x)
        err = max(abs(v - 1.0) for v in x.getArray())  # exact solution (1, 1)
        if not err < 1e-12:  # a 2x2 SPD solve is exact to a few ulp
            return False, f"wrong answer (error {err:.1e})"
        return True, ""
    except Exception as exc:  # noqa: BLE001 - PETSc.Error: solver type not available
        return False, str(exc)
    finally:
        if ksp is not None:
            ksp.destroy()
        if A is not None:
            A.destroy()


def _petsc_checks(report: Report, mods: dict[str, Any]) -> None:
    if "petsc4py" not in mods:
        report.add(Check("PETSc", False, apt="python3-petsc4py", error="petsc4py not importable"))
        return
    try:
        import petsc4py

        petsc4py.init(sys.argv[:1])
        from petsc4py import PETSc
    except Exception as exc:  # noqa: BLE001
        report.add(Check("PETSc", False, apt="python3-petsc4py", error=f"{type(exc).__name__}: {exc}"))
        return
    version = ".".join(str(v) for v in PETSc.Sys.getVersion())
    config = petsc4py.get_config()
    scalar = "complex" if "complex" in str(PETSc.ScalarType) else "real"
    report.add(Check("PETSc", True, version, detail=f"{scalar}, {config.get('PETSC_DIR', '')}",
                     apt="python3-petsc4py"))
    available, unavailable, configured = [], {}, {}
    PETSc.Sys.pushErrorHandler("ignore")  # an unknown solver type must not print a trace
    try:
        for solver in DIRECT_SOLVERS:
            ok, why = _probe_direct_solver(PETSc, solver)
            (available.append(solver) if ok else unavailable.__setitem__(solver, why))
            has = getattr(PETSc.Sys, "hasExternalPackage", None)
            if has is not None:
                try:
                    configured[solver] = bool(has(solver))
                except Exception:  # noqa: BLE001
                    pass
    finally:
        PETSc.Sys.popErrorHandler()
    report.info["petsc"] = {
        "version": version, "scalar": scalar, "int_type": str(PETSc.IntType.__name__),
        "petsc_dir": config.get("PETSC_DIR", ""), "petsc_arch": config.get("PETSC_ARCH", ""),
        "direct_solvers": available, "direct_solvers_unavailable": unavailable,
        "hasExternalPackage": configured,
    }
    report.add(Check(
        "direct solvers", PREFERRED_SOLVER in available, " ".join(available) or "none",
        detail=("not available: " + " ".join(unavailable)) if unavailable else "",
        required=False, apt="libpetsc-real3.18-dev",
        error="" if PREFERRED_SOLVER in available else f"PETSc has no {PREFERRED_SOLVER} (the default LU solver)",
    ))


def _mpi_checks(report: Report, mods: dict[str, Any]) -> None:
    launched = mpi_size()
    size = launched
    if "mpi4py" in mods:
        try:
            from mpi4py import MPI

            comm = MPI.COMM_WORLD
            size = comm.Get_size()
            total = comm.allreduce(1)  # a collective: every rank takes part
            library = MPI.Get_library_version().replace("\x00", "").splitlines()[0].strip()
            std = ".".join(str(v) for v in MPI.Get_version())
            short = library.split(",")[0]
            report.add(Check("MPI", True, short, detail=f"MPI standard {std}; {library}", apt="openmpi-bin"))
            report.info["mpi"] = {"library": library, "standard": std, "size": size,
                                  "allreduce_ok": total == size}
        except Exception as exc:  # noqa: BLE001
            report.add(Check("MPI", False, apt="openmpi-bin", error=f"{type(exc).__name__}: {exc}"))
    mismatch = launched > 1 and size != launched
    report.add(Check(
        "MPI ranks", not mismatch, str(size), required=True, apt="openmpi-bin",
        error=(f"the launcher started {launched} processes but MPI sees {size}: mpirun and "
               "mpi4py use different MPI libraries (use Debian's openmpi-bin)") if mismatch else "",
    ))
    report.info["ranks"] = size
    mpirun = shutil.which("mpirun")
    report.add(Check("mpirun", mpirun is not None, detail=mpirun or "", apt="openmpi-bin",
                     error="" if mpirun else "not on PATH"))


def _jit_checks(report: Report, mods: dict[str, Any]) -> None:
    cache = None
    if "dolfinx" in mods:
        try:
            import dolfinx.jit

            cache = Path(dolfinx.jit.get_parameters()["cache_dir"])
        except Exception:  # noqa: BLE001
            cache = None
    if cache is None:
        base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
        cache = Path(base) / "fenics"
    n = len(list(cache.glob("*.so"))) if cache.is_dir() else 0
    state = f"{n} compiled modules" if cache.is_dir() else "not created yet"
    report.add(Check("JIT cache", True, str(cache), detail=state, required=False))
    report.info["jit_cache"] = {"path": str(cache), "exists": cache.is_dir(), "modules": n}
    cc = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
    report.add(Check("C compiler", cc is not None, detail=cc or "", apt="gcc",
                     error="" if cc else "the form compiler's JIT needs a C compiler"))


def _model_checks(report: Report) -> None:
    """The micro models a scene can name: built-ins and installed plug-ins (entry points of
    ``fe2_dolfinx.micro_models``), each plug-in loaded once to see that it imports."""
    try:
        from ..micro import registry
    except Exception as exc:  # noqa: BLE001 - numpy/scipy missing: reported above
        report.add(Check("micro models", False, required=False, error=f"{type(exc).__name__}: {exc}"))
        return
    models = registry.list_models()
    builtin = [p for p in models if p.source == "built-in"]
    report.add(Check("micro models", True, " ".join(p.name for p in builtin),
                     detail=f"built-in ({builtin[0].package} {builtin[0].version})" if builtin else "",
                     required=False))
    info = []
    for p in models:
        if p.source == "built-in":
            info.append({**p.as_dict(), "loads": True})
            continue
        try:
            registry.load_factory(p.name)
            err = ""
        except Exception as exc:  # noqa: BLE001 - a broken plug-in is a warning, not a crash
            err = str(exc)
        info.append({**p.as_dict(), "loads": not err, "error": err})
        report.add(Check(f"model {p.name}", not err, f"{p.package} {p.version}",
                         detail=f"{p.target} ({p.source})", required=False, error=err))
    for p in registry.shadowed_plugins():
        report.add(Check(f"model {p.name}", False, f"{p.package} {p.version}", detail=p.target,
                         required=False, error="not used: a built-in model has this name"))
    report.info["micro_models"] = info
    report.info["micro_model_group"] = registry.ENTRY_POINT_GROUP


def _micro_backend_checks(report: Report) -> None:
    """The micro engine's backend: compiled (numba) or the numpy reference, and whether
    numba's on-disk cache holds this package's kernels (warm: no compile at the first call)."""
    from ..micro.backend import backend_report
    b = backend_report()
    report.info["micro_backend"] = b
    if b["numba"]:
        detail = (f"numba {b['numba']}, cache {'warm' if b['cache_warm'] else 'cold (the first '}"
                  f"{'' if b['cache_warm'] else 'run compiles the kernels)'}: {b['cache_dir']}")
        report.add(Check("micro backend", True, b["default"], detail=detail, required=False))
    else:
        report.add(Check("micro backend", False, b["default"], apt="python3-numba", required=False,
                         error=f"numba not importable ({b.get('error')}): the numpy reference "
                               "runs (slower)"))


def _git_info() -> dict[str, Any]:
    root = Path(__file__).resolve().parents[2]
    info: dict[str, Any] = {"root": str(root), "commit": os.environ.get("FE2_GIT_COMMIT") or None,
                            "dirty": None}
    if not (root / ".git").exists() or not shutil.which("git"):
        return info  # an installed copy (e.g. the container, which sets FE2_GIT_COMMIT)
    try:
        def git(*a: str) -> str:
            return subprocess.run(["git", "-C", str(root), *a], capture_output=True, text=True,
                                  timeout=10, check=True).stdout.strip()

        info["commit"] = git("rev-parse", "HEAD")
        info["dirty"] = bool(git("status", "--porcelain", "--untracked-files=no"))
    except (OSError, subprocess.SubprocessError):
        pass
    return info


def collect() -> Report:
    """Run every check on this rank. Collective under MPI (one allreduce)."""
    report = Report()
    report.info["fe2_dolfinx"] = {"version": __version__, **_git_info()}
    _python_check(report)
    mods = _module_checks(report)
    _petsc_checks(report, mods)
    _mpi_checks(report, mods)
    _jit_checks(report, mods)
    _model_checks(report)
    _micro_backend_checks(report)
    debs = _deb_versions(sorted(set(_DEB_OF.values())))
    for c in report.checks:
        c.deb_version = debs.get(_DEB_OF.get(c.name, ""), "")
    return report


def _format(report: Report) -> str:
    fe2 = report.info["fe2_dolfinx"]
    if fe2.get("commit"):
        where = f"git {fe2['commit'][:12]}{' (modified)' if fe2.get('dirty') else ''}"
    else:
        where = "git commit unknown"
    lines = [f"fe2-dolfinx {fe2['version']}  {where}  ({fe2['root']})"]
    for c in report.checks:
        if c.ok:
            status = c.version
        else:
            status = "MISSING" if c.required else "missing (optional)"
        extra = []
        if c.deb_version:
            extra.append(f"[{_DEB_OF[c.name]} {c.deb_version}]")
        if c.detail:
            extra.append(c.detail)
        if not c.ok and c.error:
            extra.append(c.error)
        lines.append(f"  {c.name:<15} {status:<12} {'  '.join(extra)}".rstrip())
    if report.problems:
        pkgs = sorted({c.apt for c in report.problems if c.apt})
        lines.append(f"status: {len(report.problems)} problem(s); fix with: apt-get install "
                     f"{' '.join(pkgs)}  (or run scripts/bootstrap.sh)")
    else:
        lines.append("status: ok" + (f" ({len(report.warnings)} warning(s))" if report.warnings else ""))
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    report = collect()
    rc = 1 if report.problems else 0
    if mpi_rank() == 0:
        for c in report.problems + report.warnings:
            print(("" if c.required else "warning: ") + c.problem(), file=sys.stderr)
        if args.json:
            record = {"ok": rc == 0, **report.info,
                      "checks": [asdict(c) for c in report.checks],
                      "problems": [c.problem() for c in report.problems],
                      "warnings": [c.problem() for c in report.warnings]}
            print(json.dumps(record, indent=2, default=str))
        else:
            print(_format(report))
        sys.stdout.flush()
    return rc


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "doctor", help="report versions, solvers, MPI and what is missing",
        description=__doc__.split("\n\n")[0] + " Exit code 1 if something required is missing.",
    )
    p.add_argument("--json", action="store_true", help="print a machine-readable record")
    p.set_defaults(func=run)

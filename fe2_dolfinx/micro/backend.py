"""Which implementation of the network micro engine runs: compiled (numba) or reference (numpy).

The network RVE's hot path (assembly of forces and stiffness, the factorisations of K_ii, the
triangular solves) exists twice:

* ``"numba"`` (default): kernels compiled with numba (:mod:`.kernels`, :mod:`.ldl`), writing
  straight into the fixed sparse pattern of each topology, and a batched LDLᵀ (LU for the
  non-symmetric chord model) that shares one symbolic analysis between all points;
* ``"numpy"``: the reference implementation in numpy/scipy (vectorised assembly, SuperLU).

Both give the same forces, stiffness, stresses and tangents to round-off (``tests/micro/
test_backends.py``). Where numba cannot be imported the reference runs, and a message says so
once. ``FE2_MICRO_BACKEND`` (environment) overrides the default.

The compiled kernels are cached on disk (numba ``cache=True``) so that later processes load them
instead of compiling (about 0.1-0.5 s instead of a few seconds). The cache folder must be
writable, also from a read-only install (a non-root container): it is ``NUMBA_CACHE_DIR`` when
set, else ``$XDG_CACHE_HOME/fe2_dolfinx/numba`` (``~/.cache/...``), else a folder in the
temporary directory. numba writes cache files to a temporary name and renames them (atomic), so
two ranks compiling at once is safe.

Pure standard library plus (optionally) numba; never imports dolfinx, petsc4py or mpi4py.
"""
from __future__ import annotations

import logging
import os
import tempfile
from pathlib import Path

from ..errors import InputError

log = logging.getLogger(__name__)

__all__ = ["BACKENDS", "default_backend", "resolve_backend", "numba_available", "cache_dir",
           "backend_report"]

BACKENDS = ("numba", "numpy")

_numba_state: dict = {}


def _writable(d: Path) -> bool:
    try:
        d.mkdir(parents=True, exist_ok=True)
        probe = d / f".probe-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
        return True
    except OSError:
        return False


def cache_dir() -> Path:
    """The folder of numba's on-disk cache (created; see the module docstring)."""
    env = os.environ.get("NUMBA_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    for d in (Path(base) / "fe2_dolfinx" / "numba",
              Path(tempfile.gettempdir()) / f"fe2_dolfinx-numba-{os.getuid()}"):
        if _writable(d):
            return d
    return Path(tempfile.mkdtemp(prefix="fe2_dolfinx-numba-"))


def numba_available() -> bool:
    """Whether numba imports (the first call sets its cache folder, see :func:`cache_dir`)."""
    if "ok" not in _numba_state:
        d = cache_dir()
        os.environ.setdefault("NUMBA_CACHE_DIR", str(d))
        try:
            import numba  # noqa: F401
            from numba.core import config
            # numba reads NUMBA_CACHE_DIR when it is imported; it may have been imported before
            config.CACHE_DIR = str(d)
            _numba_state.update(ok=True, version=numba.__version__, cache_dir=str(d))
        except Exception as exc:        # ImportError, or a numba that fails to initialise
            _numba_state.update(ok=False, error=f"{type(exc).__name__}: {exc}")
    return bool(_numba_state["ok"])


def default_backend() -> str:
    """``FE2_MICRO_BACKEND`` if set, else ``"numba"`` where numba imports, else ``"numpy"``."""
    env = os.environ.get("FE2_MICRO_BACKEND")
    if env:
        return resolve_backend(env)
    return resolve_backend("auto")


def resolve_backend(name: str | None) -> str:
    """The backend that runs for a requested name (``"auto"``/None: the default).

    ``"numba"`` where numba cannot be imported resolves to ``"numpy"``, with one warning per
    process naming the import error.

    Raises:
        InputError: an unknown name.
    """
    if name is None or name == "auto":
        env = os.environ.get("FE2_MICRO_BACKEND")
        name = env if env and env != "auto" else "numba"
    if name not in BACKENDS:
        raise InputError(f"backend: expected one of {list(BACKENDS) + ['auto']}, got {name!r}")
    if name == "numba" and not numba_available():
        if not _numba_state.get("warned"):
            log.warning("numba is not available (%s): the micro engine runs its numpy reference "
                        "implementation (slower). Install Debian's python3-numba for the "
                        "compiled one.", _numba_state.get("error"))
            _numba_state["warned"] = True
        return "numpy"
    return name


def _cache_warm() -> bool:
    """Whether numba's cache holds up-to-date compiled code of the main kernels (their index
    files exist and match the source files' stamps), without compiling anything."""
    from . import kernels, ldl
    try:
        return all(bool(f._cache._cache_file._load_index())      # {} when absent or stale
                   for f in (kernels.assemble, kernels.step_scale, ldl._numeric,
                             ldl._numeric_fused, ldl._solve, ldl._numeric_lanes,
                             ldl._solve_lanes, ldl._row_pairs))
    except Exception:       # a numba without these internals: judge by the files alone
        d = Path(_numba_state["cache_dir"])
        return any(d.rglob("*kernels*.nbi")) and any(d.rglob("*ldl*.nbi"))


def backend_report() -> dict:
    """What ``fe2 doctor`` shows: the default backend, numba's version, its cache folder and
    whether the cache holds this package's compiled kernels (warm) — without compiling."""
    out = {"default": default_backend(), "numba": None, "cache_dir": None, "cache_warm": False}
    if numba_available():
        out["numba"] = _numba_state["version"]
        out["cache_dir"] = _numba_state["cache_dir"]
        out["cache_warm"] = _cache_warm()
    else:
        out["error"] = _numba_state.get("error")
    return out


def warm_up() -> float:
    """Compile (or load from the cache) every kernel, on a small network: both rotation
    models, tangents, Q and H. Returns the seconds it took. Not collective."""
    import time

    import numpy as np

    from .generate import generate_network
    from .clean import clean_network
    from .laws import AngularSpring
    from .protocol import Kinematics, Want
    from .rve import NetworkRVE

    from .ldl import FEW_LANES

    t0 = time.perf_counter()
    net, _ = clean_network(generate_network(30, 0.0, 0.0, 1), merge_tol=1e-3)
    many = FEW_LANES + 1
    F = np.array([np.diag([1.02, 0.99])] * many)
    H = np.zeros((many, 2, 2, 2))
    H[:, 0, 0, 1] = H[:, 0, 1, 0] = 0.01
    for rotation in ("energy", "chord"):
        m = NetworkRVE(net, angular=AngularSpring(K=0.05), rotation=rotation, backend="numba",
                       averaging_length=0.1)
        # FEW_LANES + 1 points: the vectorised loops of the factorisation and the solves;
        # 1 point: the few-points kernels (one point at a time)
        for n in (many, 1):
            m.evaluate(Kinematics(F[:n], H[:n]), m.initial_state(n), Want(tangent=True, Q=True))
    return time.perf_counter() - t0


def main(argv=None) -> int:
    """``python -m fe2_dolfinx.micro.backend [--warm]``: print the backend report (after
    compiling the kernels into the cache with ``--warm``)."""
    import argparse
    import json
    ap = argparse.ArgumentParser(description="The micro engine's backend and numba cache.")
    ap.add_argument("--warm", action="store_true", help="compile the kernels into the cache")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    if args.warm:
        if not numba_available():
            print(f"numba not available ({_numba_state.get('error')}): nothing to compile")
        elif _cache_warm():
            print("numba cache already warm")
        else:
            print(f"compiled the micro kernels in {warm_up():.1f} s")
    print(json.dumps(backend_report(), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

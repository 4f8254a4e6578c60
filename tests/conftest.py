"""Shared fixtures and MPI-aware test set-up (standard library + pytest only).

This file must import neither dolfinx nor mpi4py at module level: ``tests/micro`` runs without
them. MPI facts are read from the launcher's environment (``OMPI_COMM_WORLD_SIZE``, ...).

Fixtures:
    repo_root           the repository root (Path).
    shared_networks_dir the shared network files: ``$FE2_SHARED/data/networks`` (or
                        ``$FE2_SHARED`` itself if it holds them), else ``<repo>/../shared/data/networks``;
                        the test is skipped if neither exists.
    tmp_out             an empty output folder, the same path on every rank under mpirun.
    mpi_size            the MPI world size (1 when not under mpirun), without importing mpi4py.
    comm                ``mpi4py.MPI.COMM_WORLD`` (skips if mpi4py is missing).
    load_benchmark      ``load_benchmark(name)``: the script ``benchmarks/<name>.py`` imported
                        as a module (the benchmarks are scripts, not a package).

Markers (declared in pyproject.toml): ``slow`` (deselected by default), ``mpi`` (also run
under ``mpirun -n 2`` by ``make test``; must pass at any rank count), ``serial`` (skipped
automatically when the MPI world has more than one rank).
"""
from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]

_RANK_VARS = ("OMPI_COMM_WORLD_RANK", "PMIX_RANK", "PMI_RANK")
_SIZE_VARS = ("OMPI_COMM_WORLD_SIZE", "PMI_SIZE")


def _env_int(names, default):
    for name in names:
        if os.environ.get(name, "").isdigit():
            return int(os.environ[name])
    return default


def mpi_world_size() -> int:
    """MPI world size from the launcher's environment (1 when not launched by mpirun)."""
    return max(1, _env_int(_SIZE_VARS, 1))


def mpi_world_rank() -> int:
    """MPI rank from the launcher's environment (0 when not launched by mpirun)."""
    return _env_int(_RANK_VARS, 0)


@pytest.hookimpl(tryfirst=True)
def pytest_configure(config):
    # Under mpirun every rank is its own pytest process: give each rank its own basetemp, so
    # they do not race on /tmp/pytest-of-<user>/pytest-N (and its clean-up).
    if mpi_world_size() > 1 and not config.option.basetemp:
        config.option.basetemp = str(Path(tempfile.gettempdir())
                                     / f"pytest-fe2-mpi{os.getppid()}-rank{mpi_world_rank()}")


def pytest_collection_modifyitems(config, items):
    if mpi_world_size() > 1:
        skip = pytest.mark.skip(reason=f"marked serial; this run has {mpi_world_size()} MPI ranks")
        for item in items:
            if "serial" in item.keywords:
                item.add_marker(skip)


def pytest_report_header(config):
    return (f"fe2-dolfinx tests: python {sys.executable}, MPI ranks {mpi_world_size()} "
            f"(this is rank {mpi_world_rank()})")


@pytest.fixture
def load_benchmark():
    """``load(name)`` imports ``benchmarks/<name>.py`` as the module ``name``."""
    import importlib.util

    def load(name: str):
        path = REPO_ROOT / "benchmarks" / f"{name}.py"
        spec = importlib.util.spec_from_file_location(name, path)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        return mod
    return load


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO_ROOT


@pytest.fixture(scope="session")
def shared_networks_dir() -> Path:
    candidates = []
    env = os.environ.get("FE2_SHARED")
    if env:
        candidates += [Path(env) / "data" / "networks", Path(env)]
    candidates.append(REPO_ROOT.parent / "shared" / "data" / "networks")
    for path in candidates:
        if path.is_dir() and any(path.glob("*.npz")):
            return path
    pytest.skip("shared network data not found (looked in: "
                + ", ".join(str(p) for p in candidates) + "; set FE2_SHARED)")


@pytest.fixture(scope="session")
def mpi_size() -> int:
    return mpi_world_size()


@pytest.fixture(scope="session")
def comm():
    MPI = pytest.importorskip("mpi4py.MPI")
    return MPI.COMM_WORLD


@pytest.fixture
def tmp_out(tmp_path, request):
    """An empty output folder; under mpirun the same folder on all ranks (collective)."""
    if mpi_world_size() == 1:
        out = tmp_path / "out"
        out.mkdir()
        return out
    from mpi4py import MPI  # only under mpirun, where the macro stack is present

    world = MPI.COMM_WORLD
    path = None
    if world.rank == 0:
        path = tempfile.mkdtemp(prefix=f"fe2-{request.node.name[:40]}-".replace("/", "_"),
                                dir=str(tmp_path))
    path = world.bcast(path, root=0)
    return Path(path)

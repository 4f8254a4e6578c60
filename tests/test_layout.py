"""The repository layout and packaging promised by the README (issue 2)."""
from __future__ import annotations

import os
import re
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def pyproject() -> dict:
    return tomllib.loads((REPO / "pyproject.toml").read_text())


def test_top_level_layout():
    for name in ("pyproject.toml", "README.md", "Dockerfile", "Makefile", ".dockerignore"):
        assert (REPO / name).is_file(), name
    for name in ("fe2_dolfinx", "fe2_dolfinx/micro", "fe2_dolfinx/cli", "tests/micro", "tests/macro",
                 "scripts", "docs"):
        assert (REPO / name).is_dir(), name


def test_package_metadata(pyproject):
    proj = pyproject["project"]
    assert proj["name"] == "fe2-dolfinx"
    assert proj["requires-python"] == ">=3.11"
    assert proj["scripts"]["fe2"] == "fe2_dolfinx.cli:main"
    # Everything comes from apt: pip must never pull numpy, petsc4py, mpi4py (or anything else).
    assert proj.get("dependencies", []) == []
    data = pyproject["tool"]["setuptools"]["package-data"]["fe2_dolfinx"]
    assert "scenes/*.toml" in data


def test_pytest_markers(pyproject):
    ini = pyproject["tool"]["pytest"]["ini_options"]
    names = {m.split(":")[0] for m in ini["markers"]}
    assert {"slow", "mpi", "serial"} <= names
    assert '-m "not slow"' in ini["addopts"]
    assert ini["testpaths"] == ["tests"]


def test_ci_runs_the_readme_test_command():
    ci = REPO / ".ci" / "run"
    assert ci.is_file() and os.access(ci, os.X_OK)
    readme = (REPO / "README.md").read_text()
    assert "make test" in readme and "make demo" in readme
    assert "exec make test" in ci.read_text()
    assert re.search(r"^## Commands$", readme, re.M), "README needs the '## Commands' section"


def test_dockerfile_installs_from_apt_without_network():
    text = (REPO / "Dockerfile").read_text()
    assert re.search(r"^FROM debian:bookworm\s*$", text, re.M)
    assert "pip install --break-system-packages --no-deps --no-build-isolation" in text
    assert "scripts/bootstrap.sh" in text and "scripts/demo.sh" in text
    ignored = (REPO / ".dockerignore").read_text().split()
    assert ".venv" in ignored and ".git" in ignored


def test_bootstrap_never_pip_installs_the_stack():
    text = (REPO / "scripts" / "bootstrap.sh").read_text()
    commands = [c for c in text.replace("\\\n", " ").splitlines()
                if "pip install" in c and not c.lstrip().startswith("#")]
    assert commands, "bootstrap.sh should install the project with pip"
    for cmd in commands:
        assert "--no-deps" in cmd and "--no-build-isolation" in cmd, cmd
    assert "dpkg-query" in text and "--system-site-packages" in text
    for pkg in ("python3-dolfinx", "python3-petsc4py", "python3-mpi4py", "python3-gmsh",
                "python3-meshio", "python3-pytest", "openmpi-bin"):
        assert pkg in text, pkg

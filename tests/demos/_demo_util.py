"""Shared by the demo tests: load a demo script as a module, and a clean subprocess env."""
from __future__ import annotations

import importlib.util
import os
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def load_demo(name: str):
    """Import ``demos/<name>.py`` as a module (to call its functions in-process)."""
    path = REPO / "demos" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def demo_env() -> dict:
    """The environment for running a demo as a serial subprocess: no MPI launcher variables
    (the child must not think it is a rank of the parent's mpirun), the repo on the path, Agg."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("OMPI_", "PMI", "PMIX_"))}
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO), env.get("PYTHONPATH")]))
    env["MPLBACKEND"] = "Agg"
    return env

"""The micro side must not import FEniCSx or MPI, and ``import fe2_dolfinx`` must not import macro.

Checked in fresh subprocesses, so nothing this pytest process has imported counts. Every module
under ``fe2_dolfinx.micro`` is found with ``pkgutil.walk_packages``, so new modules are covered.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
FORBIDDEN = ("dolfinx", "ufl", "basix", "ffcx", "petsc4py", "mpi4py")

# Makes every FORBIDDEN import fail, as on a machine without the FEniCSx stack.
_BLOCKER = textwrap.dedent(f"""
    import importlib.abc, sys
    class _Block(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in {FORBIDDEN!r}:
                raise ModuleNotFoundError(f"blocked for this test: {{name}}", name=name)
            return None
    sys.meta_path.insert(0, _Block())
""")


def _run(code: str, block: bool) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("OMPI_", "PMI", "PMIX_"))}
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO), env.get("PYTHONPATH")]))
    src = (_BLOCKER if block else "") + textwrap.dedent(code)
    proc = subprocess.run([sys.executable, "-c", src], capture_output=True, text=True, env=env,
                          cwd=str(REPO), timeout=120)
    assert proc.returncode == 0, f"subprocess failed:\n{proc.stdout}\n{proc.stderr}"
    return json.loads(proc.stdout.strip().splitlines()[-1])


_IMPORT_ALL_MICRO = """
    import importlib, json, pkgutil, sys
    import fe2_dolfinx
    after_top = sorted(m for m in sys.modules if m == "fe2_dolfinx.macro" or m.startswith("fe2_dolfinx.macro."))
    import fe2_dolfinx.micro as micro
    names = [micro.__name__]
    for info in pkgutil.walk_packages(micro.__path__, micro.__name__ + "."):
        importlib.import_module(info.name)
        names.append(info.name)
    forbidden = sorted(m for m in sys.modules if m.split(".")[0] in {forbidden!r})
    print(json.dumps({{"modules": names, "forbidden": forbidden, "macro_after_top": after_top}}))
"""


@pytest.mark.parametrize("block", [False, True], ids=["stack-present", "stack-blocked"])
def test_micro_imports_no_fenics_or_mpi(block):
    res = _run(_IMPORT_ALL_MICRO.format(forbidden=FORBIDDEN), block=block)
    assert "fe2_dolfinx.micro" in res["modules"]
    assert res["forbidden"] == [], (
        f"importing {res['modules']} pulled in {res['forbidden']}: the micro side must use "
        "numpy/scipy only")


def test_top_level_import_does_not_import_macro():
    res = _run(_IMPORT_ALL_MICRO.format(forbidden=FORBIDDEN), block=False)
    assert res["macro_after_top"] == [], f"`import fe2_dolfinx` imported {res['macro_after_top']}"


def test_cli_and_logging_import_without_fenics():
    """``fe2 --help`` and the doctor must work on a machine without the stack (to report it)."""
    res = _run("""
        import json, sys
        import fe2_dolfinx._logging, fe2_dolfinx.errors
        from fe2_dolfinx.cli import build_parser
        build_parser()
        from fe2_dolfinx.cli import doctor
        forbidden = sorted(m for m in sys.modules if m.split(".")[0] in %r)
        print(json.dumps({"forbidden": forbidden}))
    """ % (FORBIDDEN,), block=False)
    assert res["forbidden"] == []


@pytest.mark.slow
@pytest.mark.skipif(os.environ.get("FE2_TEST_STACK_BLOCKED") == "1", reason="already inside the blocked run")
def test_micro_tests_pass_without_fenics(tmp_path):
    """Run tests/micro in a subprocess where dolfinx & co. cannot be imported."""
    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text(_BLOCKER)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("OMPI_", "PMI", "PMIX_"))}
    env["PYTHONPATH"] = os.pathsep.join([str(site), str(REPO)])
    env["FE2_TEST_STACK_BLOCKED"] = "1"
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-m", "not slow",
         str(REPO / "tests" / "micro")],
        capture_output=True, text=True, env=env, cwd=str(REPO), timeout=1800)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]

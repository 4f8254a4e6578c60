"""numba's on-disk cache: a writable folder found for a read-only install, and two processes
compiling into an empty cache at once (two MPI ranks at a cold start) both succeed."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

from fe2_dolfinx.micro import backend as B


def test_cache_dir_is_writable_even_when_home_is_not(tmp_path, monkeypatch):
    """A non-root container with a read-only home: the cache goes to the temporary folder.
    (The read-only folder is simulated: as root every folder is writable.)"""
    ro = tmp_path / "ro"
    real = B._writable
    monkeypatch.setattr(B, "_writable", lambda d: False if str(d).startswith(str(ro)) else real(d))
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(ro))
    d = B.cache_dir()
    assert not str(d).startswith(str(ro)) and os.access(d, os.W_OK)


def test_cache_dir_follows_the_environment(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "nb"))
    assert B.cache_dir() == tmp_path / "nb"
    monkeypatch.delenv("NUMBA_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert B.cache_dir() == tmp_path / "xdg" / "fe2_dolfinx" / "numba"


@pytest.mark.slow
@pytest.mark.skipif(not B.numba_available(), reason="numba not importable")
def test_two_processes_compile_into_one_empty_cache_at_once(tmp_path):
    """Both compile every kernel at the same time (as two ranks at a cold start); numba writes
    each cache file to a temporary name and renames it, so both finish, and a third process
    then finds the cache warm."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    cmd = [sys.executable, "-m", "fe2_dolfinx.micro.backend", "--warm"]
    procs = [subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                              text=True) for _ in range(2)]
    outs = [p.communicate(timeout=600)[0] for p in procs]
    assert all(p.returncode == 0 for p in procs), outs
    assert any("compiled the micro kernels" in o for o in outs), outs
    third = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert third.returncode == 0 and "already warm" in third.stdout, third.stdout
    assert Path(tmp_path / "cache").is_dir()

"""Run records say which code ran: the commit, and whether tracked files differed from it."""
import subprocess

from fe2_dolfinx import provenance


def test_git_dirty_follows_the_checkout(tmp_path, monkeypatch):
    """A clean throw-away repository reads clean; a modified tracked file reads dirty; an
    untracked file does not count; with the container's $FE2_GIT_COMMIT it is unknown."""
    def git(*a):
        subprocess.run(["git", "-C", str(tmp_path), *a], check=True, capture_output=True)
    git("init", "-q")
    (tmp_path / "f.py").write_text("x = 1\n")
    git("add", "f.py")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "one")
    monkeypatch.setattr(provenance, "_ROOT", tmp_path)
    monkeypatch.delenv("FE2_GIT_COMMIT", raising=False)
    assert provenance.git_dirty() is False and len(provenance.git_commit()) == 40
    (tmp_path / "new.py").write_text("y = 2\n")
    assert provenance.git_dirty() is False
    (tmp_path / "f.py").write_text("x = 2\n")
    assert provenance.git_dirty() is True
    monkeypatch.setenv("FE2_GIT_COMMIT", "abc")
    assert provenance.git_dirty() is None and provenance.git_commit() == "abc"

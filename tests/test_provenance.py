"""git_commit names the checkout's commit, flags a tree that differs from it, and says when there is none."""

import subprocess

from pepc_warp.provenance import git_commit


def _git(repo, *args):
    cmd = ["git", "-c", "user.name=t", "-c", "user.email=t@t", "-c", "commit.gpgsign=false", *args]
    return subprocess.run(cmd, cwd=repo, capture_output=True, text=True, check=True).stdout.strip()


def test_git_commit_is_the_head_and_flags_changed_files(tmp_path):
    _git(tmp_path, "init", "-q")
    (tmp_path / "a.py").write_text("x = 1\n")
    _git(tmp_path, "add", "a.py")
    _git(tmp_path, "commit", "-q", "-m", "one")
    head = _git(tmp_path, "rev-parse", "--short=7", "HEAD")
    assert git_commit(tmp_path) == head
    (tmp_path / "a.py").write_text("x = 2\n")  # a copy whose files moved on past its history
    assert git_commit(tmp_path) == f"{head}-dirty"


def test_git_commit_outside_a_repository(tmp_path, monkeypatch):
    monkeypatch.setenv("GIT_CEILING_DIRECTORIES", str(tmp_path.parent))  # no repository above counts either
    assert git_commit(tmp_path) == "unknown"

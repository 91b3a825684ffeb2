"""``code_version``'s commit, read from ``.git`` without running git: in a clone, in a
worktree on a branch and in a detached worktree (whose ``.git`` is a file)."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from nesytamp.perception.checkpoint import git_commit

pytestmark = pytest.mark.skipif(shutil.which("git") is None, reason="needs the git CLI")


def _git(cwd: Path, *args: str) -> str:
    env = {"GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@t", "GIT_COMMITTER_NAME": "t",
           "GIT_COMMITTER_EMAIL": "t@t", "PATH": "/usr/bin:/bin"}  # fmt: skip
    done = subprocess.run(["git", *args], cwd=cwd, env=env, check=True, capture_output=True)
    return done.stdout.decode().strip()


def test_the_commit_of_a_clone_and_of_its_worktrees(tmp_path: Path) -> None:
    repo = tmp_path / "repo"
    repo.mkdir()
    _git(repo, "init", "-q", "-b", "main")
    (repo / "f").write_text("1")
    _git(repo, "add", "f")
    _git(repo, "commit", "-q", "-m", "one")
    first = _git(repo, "rev-parse", "HEAD")
    (repo / "f").write_text("2")
    _git(repo, "commit", "-q", "-am", "two")
    assert git_commit(repo) == _git(repo, "rev-parse", "HEAD")
    _git(repo, "worktree", "add", "-q", "-b", "side", str(tmp_path / "side"), first)
    _git(repo, "worktree", "add", "-q", "--detach", str(tmp_path / "detached"), first)
    assert (tmp_path / "side" / ".git").is_file()
    assert git_commit(tmp_path / "side") == first  # its branch ref is in the common directory
    assert git_commit(tmp_path / "detached") == first
    assert git_commit(tmp_path) is None

"""The pre-commit hook (.pre-commit-hooks.yaml) used by another repository, for real.

This repository, at its current working-tree state (uncommitted changes included), is
copied into a temporary git repository and committed there; a second temporary repository
uses it as a hook repository (``repo: <path>``, ``rev: <commit>``) and runs the real
``pre-commit`` tool, which builds the hook's virtualenv by installing ppme from that copy.
A clean program must pass and a bad one must fail with ppme-lint's findings.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PRE_COMMIT = Path(sys.executable).parent / "pre-commit"

pytestmark = [
    pytest.mark.slow,
    pytest.mark.timeout(1200),
    pytest.mark.skipif(shutil.which("git") is None, reason="needs git"),
]

GIT_ENV = {
    "GIT_AUTHOR_NAME": "ppme tests",
    "GIT_AUTHOR_EMAIL": "tests@ppme.invalid",
    "GIT_COMMITTER_NAME": "ppme tests",
    "GIT_COMMITTER_EMAIL": "tests@ppme.invalid",
    "GIT_CONFIG_NOSYSTEM": "1",
}


def git(*args, cwd, env):
    return subprocess.run(["git", "-c", "commit.gpgsign=false", "-c", "init.defaultBranch=main", *args],
                          cwd=cwd, env=env, check=True, capture_output=True, text=True).stdout


def working_tree_files() -> list[str]:
    """Tracked and untracked files that .gitignore does not exclude, as they are now."""
    out = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
                         cwd=ROOT, check=True, capture_output=True).stdout.decode()
    return sorted({f for f in out.split("\0") if f and (ROOT / f).is_file()})


def bad_program() -> str:
    """A bad example the default selection reports (A-family examples need --select A)."""
    from ppme_analysis.cli import lint

    for path in sorted((ROOT / "examples" / "bad").glob("*.ppme")):
        if path.name[0] != "A" and lint.failing(lint.lint_source(path.read_bytes(), str(path)).diagnostics):
            return path.read_text(encoding="utf-8")
    return "module broken\nparam x: [m] = (1 +\n"  # a syntax error, whatever the rules are


def test_pre_commit_hook_passes_a_clean_file_and_fails_a_bad_one(tmp_path):
    assert PRE_COMMIT.exists(), "pre-commit is a test dependency"
    env = dict(os.environ, **GIT_ENV, PRE_COMMIT_HOME=str(tmp_path / "pre-commit-home"))

    hook_repo = tmp_path / "ppme"
    for rel in working_tree_files():
        dst = hook_repo / rel
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / rel, dst)
    git("init", "-q", ".", cwd=hook_repo, env=env)
    git("add", "-A", cwd=hook_repo, env=env)
    git("commit", "-q", "-m", "ppme working tree", cwd=hook_repo, env=env)
    rev = git("rev-parse", "HEAD", cwd=hook_repo, env=env).strip()

    project = tmp_path / "project"
    project.mkdir()
    git("init", "-q", ".", cwd=project, env=env)
    (project / ".pre-commit-config.yaml").write_text(
        f"repos:\n- repo: {hook_repo}\n  rev: {rev}\n  hooks:\n  - id: ppme-lint\n", encoding="utf-8")
    shutil.copy(ROOT / "examples" / "gray_scott.ppme", project / "good.ppme")
    (project / "notes.txt").write_text("not a ppme file: the hook must not see it (bad = bad)\n")
    git("add", "-A", cwd=project, env=env)

    clean = subprocess.run([str(PRE_COMMIT), "run", "--all-files"], cwd=project, env=env,
                           capture_output=True, text=True, timeout=1100)
    assert clean.returncode == 0, clean.stdout + clean.stderr
    assert "ppme-lint" in clean.stdout and "Passed" in clean.stdout

    (project / "bad.ppme").write_text(bad_program(), encoding="utf-8")
    git("add", "-A", cwd=project, env=env)
    bad = subprocess.run([str(PRE_COMMIT), "run", "--all-files"], cwd=project, env=env,
                         capture_output=True, text=True, timeout=600)
    assert bad.returncode == 1, bad.stdout + bad.stderr
    assert "Failed" in bad.stdout
    findings = [l for l in bad.stdout.splitlines() if l.startswith("bad.ppme:")]
    assert findings, bad.stdout
    assert not any(l.startswith("good.ppme:") for l in bad.stdout.splitlines())

"""The type checker over qpmpc/ ([tool.mypy] in pyproject.toml), and the pre-commit hooks.

Both skip with one line when their tool is not installed (both are in the ``test`` extra).
mypy keeps its incremental cache in ``.mypy_cache`` (a cold run is ~9 s of CPU, a warm one ~2 s).
"""

import importlib.util
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.skipif(importlib.util.find_spec("mypy") is None, reason="mypy not installed")
def test_mypy_is_clean_over_the_configured_tree():
    """``mypy`` with the project's configuration: files = qpmpc, every module checked (no
    ``ignore_errors`` override: only third-party imports without stubs are excused)."""
    assert "ignore_errors" not in (ROOT / "pyproject.toml").read_text()
    r = subprocess.run(
        [sys.executable, "-m", "mypy"], cwd=ROOT, capture_output=True, text=True, timeout=600
    )
    assert r.returncode == 0, r.stdout[-6000:] + r.stderr[-2000:]
    assert "Success: no issues found" in r.stdout


def _pre_commit() -> str | None:
    return shutil.which("pre-commit") or shutil.which(
        "pre-commit", path=str(Path(sys.executable).parent)
    )


@pytest.mark.skipif(_pre_commit() is None, reason="pre-commit not installed")
@pytest.mark.skipif(
    not (ROOT / ".git").exists(), reason="not a git checkout (pre-commit needs one)"
)
def test_pre_commit_config_is_valid_and_its_hooks_pass(tmp_path):
    """The config validates; the read-only hook runs through pre-commit on every tracked file;
    the formatter hook's entry is checked with ``--check`` (run as a hook it would rewrite)."""
    env = {**os.environ, "PRE_COMMIT_HOME": str(tmp_path / "pre-commit")}
    pc = _pre_commit()
    run = [pc, "validate-config", ".pre-commit-config.yaml"]
    r = subprocess.run(run, cwd=ROOT, capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    run = [pc, "run", "ruff-check", "--all-files"]
    r = subprocess.run(run, cwd=ROOT, capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]
    ruff = shutil.which("ruff") or shutil.which("ruff", path=str(Path(sys.executable).parent))
    assert ruff is not None
    r = subprocess.run([ruff, "format", "--check", "."], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]

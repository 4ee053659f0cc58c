"""Project hygiene: ruff clean, and every public API object documented."""

import inspect
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import qpmpc

ROOT = Path(__file__).resolve().parents[1]


def test_public_api_has_docstrings():
    missing = [
        n for n in qpmpc.__all__ if not inspect.getdoc(getattr(qpmpc, n)) and not n.isupper()
    ]
    assert not missing, f"public objects without a docstring: {missing}"


def test_ruff_clean():
    ruff = shutil.which("ruff") or shutil.which("ruff", path=str(Path(sys.executable).parent))
    if ruff is None:
        pytest.skip("ruff not installed (pip install -e '.[test]')")
    r = subprocess.run(
        [ruff, "check", "qpmpc", "tests", "bench"], cwd=ROOT, capture_output=True, text=True
    )
    assert r.returncode == 0, r.stdout + r.stderr

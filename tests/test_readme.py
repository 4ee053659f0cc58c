"""The README's promises: its Python examples run and CI runs its test command verbatim."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
PY_BLOCKS = re.findall(r"```python\n(.*?)```", README, flags=re.S)


def test_api_example_runs(capsys):
    exec(compile(PY_BLOCKS[0], "README.md", "exec"), {})
    assert "solved" in capsys.readouterr().out


def test_every_readme_python_block_runs():
    """The API example above is the README's only Python block; the others live in docs/ and
    run in tests/test_docs.py. Any block added here runs too."""
    assert PY_BLOCKS
    for i, block in enumerate(PY_BLOCKS[1:], start=1):
        exec(compile(block, f"README.md block {i}", "exec"), {})


def test_ci_runs_the_readme_test_command():
    quick = README.split("## Quickstart", 1)[1]
    blocks = re.findall(r"```bash\n(.*?)```", quick, flags=re.S)
    test_cmd = blocks[1].strip()
    assert "pytest" in test_cmd and "\n" not in test_cmd
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert test_cmd in ci
    assert "qpmpc simulate" in blocks[0] and "--plot" in blocks[0] and "--json" in blocks[0]

"""The README's promises: its Python examples print what it says they print (``tests/
doc_output.py``) and CI runs its test command verbatim."""

import re
from pathlib import Path

import pytest
from doc_output import check_output, examples, run_example

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
EXAMPLES = examples(README)


def test_the_readme_has_its_api_example_with_its_output():
    assert EXAMPLES, "no ```python block in README.md"
    assert "TrackingMPC" in EXAMPLES[0][1] and EXAMPLES[0][2] is not None


@pytest.mark.parametrize(
    ("line", "code", "expected"), EXAMPLES, ids=[f"line {e[0]}" for e in EXAMPLES]
)
def test_every_readme_python_block_prints_its_documented_output(line, code, expected):
    """Every block runs; one that prints is followed by the ```output block it must print."""
    out = run_example(code, f"README.md line {line}")
    if "print(" in code:
        assert expected is not None, f"README.md line {line}: a block that prints needs ```output"
    if expected is not None:
        check_output(out, expected)


def test_ci_runs_the_readme_test_command():
    quick = README.split("## Quickstart", 1)[1]
    blocks = re.findall(r"```bash\n(.*?)```", quick, flags=re.S)
    test_lines = blocks[1].strip().splitlines()
    assert "pytest" in test_lines[-1]
    # .ci/run is the README's test lines, verbatim and in order, after its shell preamble
    ci = [ln for ln in (ROOT / ".ci" / "run").read_text().splitlines() if ln and ln[0] != "#"]
    assert ci[:2] == ["set -euo pipefail", 'cd "$(dirname "$0")/.."']
    assert ci[2:] == test_lines
    assert "qpmpc simulate" in blocks[0] and "--plot" in blocks[0] and "--json" in blocks[0]

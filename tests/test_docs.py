"""The examples in docs/ run, as the README's do (each ```python block, in a fresh namespace)."""

import re
from pathlib import Path

import pytest

DOCS = Path(__file__).resolve().parents[1] / "docs"
#: A block that mentions one of these needs the optional extra that provides the module.
EXTRAS = {
    "NonlinearMPC": "casadi",
    "bullet": "pybullet",
    "sweep": "dask",
    "animate": "PIL",
    "codegen": "qpmpc.codegen",
}


def _blocks():
    for path in sorted(DOCS.glob("*.md")):
        for i, block in enumerate(re.findall(r"```python\n(.*?)```", path.read_text(), re.S)):
            yield pytest.param(block, id=f"{path.name}:{i}")


@pytest.mark.parametrize("block", list(_blocks()))
def test_docs_example_runs(block, tmp_path, monkeypatch):
    for word, module in EXTRAS.items():
        if word in block:
            pytest.importorskip(module)
    monkeypatch.chdir(tmp_path)  # examples that write files write them here
    exec(compile(block, "docs example", "exec"), {})

"""The README's promises: its Python example runs and CI runs its test command verbatim."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def _blocks(lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", README, flags=re.S)


def test_python_example_runs(capsys):
    code = _blocks("python")[0]
    exec(compile(code, "README.md", "exec"), {})
    out = capsys.readouterr().out
    assert "solved" in out


def test_ci_runs_the_readme_test_command():
    quick = README.split("## Quickstart", 1)[1]
    blocks = re.findall(r"```bash\n(.*?)```", quick, flags=re.S)
    test_cmd = blocks[1].strip()
    assert "pytest" in test_cmd and "\n" not in test_cmd
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert test_cmd in ci
    assert "qpmpc simulate" in blocks[0] and "--plot" in blocks[0] and "--json" in blocks[0]

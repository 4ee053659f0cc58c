"""Docs that cannot go stale: every Python name and repository path that README.md, docs/*.md
and the comments of the C templates name must exist.

What is checked (outside ```python blocks, which tests/test_docs.py runs):

* dotted names ``qpmpc.a.b.C``: the longest prefix that imports as a module, then each further
  part as an attribute; the last part may also be an attribute of a class of that module (a
  method named through its module, as in ``mpc.qp.solve``);
* the same names relative to the package, ``mpc.layout.QPLayout`` (a first part that is a
  subpackage, e.g. ``model``, ``mpc``; ``terminal.md`` and the like are file names, not names);
* repository paths ``qpmpc/...``, ``tests/...``, ``bench/...``, ``docs/...``, ``codegen/...``,
  ``.ci/...`` (globs must match a file, ``{a,b}`` expands to both), relative Markdown links, and
  bare ``name.py`` files (some tracked file must have that name).

Prose is not flagged: a name needs a dot followed by an identifier (``qpmpc.`` at the end of a
sentence is not a name) and a path one of the top-level directories followed by ``/``.
"""

from __future__ import annotations

import functools
import importlib
import inspect
import itertools
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SUBPACKAGES = ("core", "model", "mpc", "terminal", "plants", "run", "codegen", "cli")
#: Extensions that make ``terminal.md`` a file name rather than a module name.
FILE_EXTENSIONS = {"md", "json", "py", "txt", "csv", "toml", "png", "c", "h", "in", "so", "npz"}
_ID = r"[A-Za-z_]\w*"
QPMPC_NAME = re.compile(rf"(?<![\w./-])qpmpc(?:\.{_ID})+")
RELATIVE_NAME = re.compile(rf"(?<![\w./-])(?:{'|'.join(SUBPACKAGES)})(?:\.{_ID})+")
REPO_PATH = re.compile(r"(?<![\w./-])(?:qpmpc|tests|bench|docs|codegen|\.ci)/[\w./*{},-]*[\w*}/]")
BARE_PY = re.compile(r"(?<![\w./-])\w+\.py(?![\w/])")
LINK = re.compile(r"\]\(([^)\s]+)\)")


def _sources() -> list[Path]:
    templates = sorted((ROOT / "codegen" / "templates").glob("*.in"))
    return [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), *templates]


def _blank(text: str) -> str:
    """``text`` with everything but its line breaks blanked (line numbers are kept)."""
    return re.sub(r"[^\n]", " ", text)


def _checked_text(path: Path, text: str) -> str:
    """What is checked of the file ``path`` holding ``text``, with its line numbers: a
    template's comments; a Markdown page without its Python examples (run by the docs tests,
    where ``run.metrics`` is a variable)."""
    if path.name.endswith((".c.in", ".h.in")):
        comment = re.compile(r"/\*.*?\*/|//[^\n]*", re.S)
        out, end = [], 0
        for m in comment.finditer(text):
            out += [_blank(text[end : m.start()]), m.group()]
            end = m.end()
        return "".join([*out, _blank(text[end:])])
    if path.suffix == ".in":  # Makefile, CMake: '#' comments
        return "\n".join(ln if ln.lstrip().startswith("#") else "" for ln in text.split("\n"))
    return re.sub(r"```python\n.*?```", lambda m: _blank(m.group()), text, flags=re.S)


def resolve(dotted: str) -> str | None:
    """``None`` if the dotted ``qpmpc...`` name exists, else what is missing."""
    parts = dotted.split(".")
    for i in range(len(parts), 0, -1):
        name = ".".join(parts[:i])
        try:
            obj = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name is not None and (exc.name == name or name.startswith(exc.name + ".")):
                continue  # this prefix is not a module of ours; try a shorter one
            # a module of ours that needs a missing optional package: its file must exist, its
            # attributes cannot be checked here
            rel = Path(*name.split("."))
            ok = (ROOT / rel).with_suffix(".py").is_file() or (ROOT / rel / "__init__.py").is_file()
            return None if ok else f"no module {name!r}"
        break
    else:
        return f"no module {parts[0]!r}"
    module = obj
    for j, attr in enumerate(parts[i:], start=i):
        if hasattr(obj, attr):
            obj = getattr(obj, attr)
            continue
        last = j == len(parts) - 1
        if last and inspect.ismodule(obj) and obj is module:
            classes = [c for _, c in inspect.getmembers(obj, inspect.isclass)]
            if any(c.__module__ == obj.__name__ and hasattr(c, attr) for c in classes):
                return None
        return f"{'.'.join(parts[:j])} has no {attr!r}"
    return None


def _expand(pattern: str) -> list[str]:
    """``a/{b,c}.py`` -> ``["a/b.py", "a/c.py"]``."""
    pieces = re.split(r"\{([^{}]*)\}", pattern)
    options = [[p] if k % 2 == 0 else p.split(",") for k, p in enumerate(pieces)]
    return ["".join(choice) for choice in itertools.product(*options)]


def path_exists(path: str, base: Path = ROOT) -> bool:
    """Whether every expansion of ``path`` (relative to ``base``) names a file or directory
    (globs: at least one)."""
    for p in _expand(path.rstrip("/")):
        if "*" in p:
            if not any(base.glob(p)):
                return False
        elif not (base / p).exists():
            return False
    return True


@functools.cache
def _tracked_names() -> frozenset[str]:
    """Names of the ``.py`` files of the repository's own directories."""
    dirs = ("qpmpc", "tests", "bench", "codegen", "docs")
    return frozenset(p.name for d in dirs for p in (ROOT / d).rglob("*.py"))


def _line(text: str, pos: int) -> int:
    return text[:pos].count("\n") + 1


def stale_references(path: Path, text: str | None = None) -> list[str]:
    """Every name or path of the file ``path`` (its ``text``, default: read it) that does not
    exist, as ``file:line: what``."""
    text = _checked_text(path, path.read_text() if text is None else text)
    where = path.relative_to(ROOT)
    bad = []
    for m in QPMPC_NAME.finditer(text):
        why = resolve(m.group())
        if why:
            bad.append(f"{where}:{_line(text, m.start())}: {m.group()} ({why})")
    for m in RELATIVE_NAME.finditer(text):
        if m.group().rpartition(".")[2] in FILE_EXTENSIONS:
            continue
        why = resolve("qpmpc." + m.group())
        if why:
            bad.append(f"{where}:{_line(text, m.start())}: {m.group()} ({why})")
    for m in REPO_PATH.finditer(text):
        if not path_exists(m.group()):
            bad.append(f"{where}:{_line(text, m.start())}: no file {m.group()}")
    names = _tracked_names()
    for m in BARE_PY.finditer(text):
        if m.group() not in names:
            bad.append(f"{where}:{_line(text, m.start())}: no file named {m.group()}")
    for m in LINK.finditer(text):
        target = m.group(1).split("#", 1)[0]
        if target and "://" not in target and not target.startswith("mailto:"):
            if not path_exists(target, path.parent):
                bad.append(f"{where}:{_line(text, m.start())}: broken link {m.group(1)}")
    return bad


@pytest.mark.parametrize("path", _sources(), ids=lambda p: str(p.relative_to(ROOT)))
def test_every_name_and_path_in_the_docs_exists(path):
    bad = stale_references(path)
    assert not bad, "stale names or paths:\n" + "\n".join(bad)


def test_the_checks_fail_on_stale_names_and_not_on_prose():
    # renamed or misplaced modules, a missing attribute, a missing method
    for name in (
        "qpmpc.qp_layout",
        "qpmpc.terminal_cache",
        "qpmpc.terminal.providers.verify",
        "qpmpc.mpc.layout.QPLayot",
        "qpmpc.mpc.qp.no_such_method",
    ):
        assert resolve(name) is not None, name
    for name in (
        "qpmpc.mpc.layout.QPLayout",
        "qpmpc.mpc.qp.solve",
        "qpmpc.simulate",
        "qpmpc.terminal.verify",
        "qpmpc.model.models.SERIES_BELOW",
    ):
        assert resolve(name) is None, name
    assert not path_exists("codegen/binding.py") and path_exists("qpmpc/codegen/binding.py")
    assert path_exists("tests/test_*.py") and not path_exists("tests/test_nothing_*.py")
    assert path_exists("qpmpc/{mpc,run}/") and not path_exists("qpmpc/{mpc,flat}/")
    probe = (
        "Built by qpmpc. The run. Model and mpc are words; see https://x.org/docs/a.md, "
        "`campaign.toml`, `terminal.md` and [the CLI](cli.md).\n"
        "Stale: `qpmpc.qp_layout`, `mpc.qp_layout`, `tests/test_gone.py`, `gone_module.py`, "
        "[gone](gone.md).\n"
        "```python\nrun.metrics['cost']  # a variable in an example\n```\n"
    )
    bad = stale_references(ROOT / "docs" / "probe.md", probe)  # links relative to docs/
    assert [b.split(": ", 1)[1].split(" (")[0] for b in bad] == [
        "qpmpc.qp_layout",
        "mpc.qp_layout",
        "no file tests/test_gone.py",
        "no file named gone_module.py",
        "broken link gone.md",
    ]
    assert all(b.startswith("docs/probe.md:2:") for b in bad)

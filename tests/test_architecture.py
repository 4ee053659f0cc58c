"""The house: subpackages import only downward (docs/architecture.md), no import cycles, and
each subpackage says what it owns. Read from the source with ``ast`` (nothing is imported)."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "qpmpc"

#: What each subpackage may import (besides itself).
ALLOWED = {
    "core": set(),
    "model": {"core"},
    "terminal": {"core", "model"},
    "plants": {"core", "model"},
    "mpc": {"core", "model", "terminal"},
    "codegen": {"core", "model", "terminal", "mpc"},
    "run": {"core", "model", "terminal", "mpc", "plants", "codegen"},
    "cli": {"core", "model", "terminal", "mpc", "plants", "codegen", "run"},
}


def _modules() -> dict[str, Path]:
    return {
        ".".join(p.relative_to(ROOT.parent).with_suffix("").parts): p
        for p in ROOT.rglob("*.py")
        if "_data" not in p.parts
    }


def _imports(mod: str, path: Path) -> list[tuple[str, bool]]:
    """``(imported qpmpc module, at module level)`` of ``mod``, type-checking-only ones left out."""
    tree = ast.parse(path.read_text())
    pkg = mod.split(".") if path.name == "__init__.py" else mod.split(".")[:-1]
    out: list[tuple[str, bool]] = []

    def visit(node, top: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and "TYPE_CHECKING" in ast.unparse(child.test):
                continue
            if isinstance(child, ast.ImportFrom):
                if child.level:
                    base = pkg[: len(pkg) - (child.level - 1)]
                    name = ".".join(base + ([child.module] if child.module else []))
                else:
                    name = child.module or ""
                if name.startswith("qpmpc"):
                    out.append((name, top))
            elif isinstance(child, ast.Import):
                out.extend((a.name, top) for a in child.names if a.name.startswith("qpmpc"))
            visit(child, top and not isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)))

    visit(tree, True)
    return out


def _part(mod: str) -> str | None:
    parts = mod.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in ALLOWED else None


def test_subpackages_import_only_downward():
    bad = []
    for mod, path in _modules().items():
        me = _part(mod)
        if me is None:
            continue
        for name, _ in _imports(mod, path):
            other = _part(name)
            if other is not None and other != me and other not in ALLOWED[me]:
                bad.append(f"{mod} imports {name}")
    assert not bad, "\n".join(bad)


def test_no_import_cycles_at_module_level():
    mods = _modules()
    graph = {m: set() for m in mods}
    for mod, path in mods.items():
        for name, top in _imports(mod, path):
            if top and name in mods and name != mod:
                graph[mod].add(name)
    # a package's __init__ re-exporting its own modules is not a cycle of design
    for m in graph:
        graph[m] = {n for n in graph[m] if not (mods[m].name == "__init__.py" and n.startswith(m))}
    state: dict[str, int] = {}
    stack: list[str] = []

    def dfs(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for n in graph[m]:
            if state.get(n) == 1:
                raise AssertionError("import cycle: " + " -> ".join(stack[stack.index(n) :] + [n]))
            if n not in state:
                dfs(n)
        stack.pop()
        state[m] = 2

    for m in graph:
        if m not in state:
            dfs(m)


def test_every_subpackage_says_what_it_owns_and_may_import():
    for part in ALLOWED:
        doc = ast.get_docstring(ast.parse((ROOT / part / "__init__.py").read_text())) or ""
        assert len(doc) > 80 and "import" in doc, part


def test_modules_and_functions_stay_small():
    """No module over 500 lines, no function over 80 lines."""
    long_modules, long_functions = [], []
    for mod, path in _modules().items():
        text = path.read_text()
        if text.count("\n") > 500:
            long_modules.append(mod)
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > 80:
                    long_functions.append(f"{mod}.{node.name} ({n})")
    assert not long_modules, long_modules
    assert not long_functions, long_functions


_IMPORT_ERRORS = {"ImportError", "ModuleNotFoundError", "Exception", "BaseException"}


def _catches_import_errors(handler: ast.ExceptHandler) -> bool:
    if handler.type is None:  # bare except
        return True
    types = handler.type.elts if isinstance(handler.type, ast.Tuple) else [handler.type]
    return any(ast.unparse(t).rpartition(".")[2] in _IMPORT_ERRORS for t in types)


def _own_imports(node: ast.AST) -> list[str]:
    """Imports of project modules anywhere under ``node``: relative ones, ``qpmpc...``, and
    ``importlib.import_module`` / ``__import__`` of a relative or ``qpmpc`` name."""
    out = []
    for n in ast.walk(node):
        if isinstance(n, ast.ImportFrom) and (n.level or (n.module or "").startswith("qpmpc")):
            out.append(ast.unparse(n))
        elif isinstance(n, ast.Import) and any(a.name.startswith("qpmpc") for a in n.names):
            out.append(ast.unparse(n))
        elif isinstance(n, ast.Call) and ast.unparse(n.func) in (
            "importlib.import_module",
            "import_module",
            "__import__",
        ):
            arg = n.args[0] if n.args else None
            if isinstance(arg, ast.Constant) and str(arg.value).startswith(("qpmpc", ".")):
                out.append(ast.unparse(n))
    return out


def import_fallbacks(source: str) -> list[str]:
    """``line: import`` of every project import inside a ``try`` whose handler swallows an
    import error (``ImportError``, ``ModuleNotFoundError``, ``Exception``, bare): a renamed or
    broken module of our own must fail loudly, not fall back (the dead ``..terminal_cache``
    import made every campaign report 0 terminal builds)."""
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Try) and any(_catches_import_errors(h) for h in node.handlers):
            for stmt in node.body:
                out += [f"{stmt.lineno}: {imp}" for imp in _own_imports(stmt)]
    return out


def test_no_import_error_fallback_around_our_own_modules():
    bad = {
        str(path.relative_to(ROOT.parent)): found
        for path in ROOT.rglob("*.py")
        if (found := import_fallbacks(path.read_text()))
    }
    assert not bad, f"project imports guarded by an import-error fallback: {bad}"


def test_the_import_fallback_check_finds_the_old_bug_and_spares_optional_packages():
    old_bug = (
        "def _terminal_builds():\n    try:\n        from .. import terminal_cache\n"
        "    except ImportError:  # pragma: no cover\n        return 0\n"
    )
    assert import_fallbacks(old_bug) == ["3: from .. import terminal_cache"]
    for src in (
        "try:\n    import qpmpc.run.sweep as s\nexcept (OSError, ModuleNotFoundError):\n    s = 0",
        "try:\n    x = importlib.import_module('qpmpc.x')\nexcept Exception:\n    pass\n",
        "try:\n    from qpmpc.cli import main\nexcept:\n    main = None\n",
    ):
        assert len(import_fallbacks(src)) == 1, src
    for src in (
        "try:\n    import distributed\nexcept ImportError:\n    distributed = None\n",
        "try:\n    from numpy._core.umath import clip\nexcept ImportError:\n    clip = None\n",
        "try:\n    from .sweep_plots import plot\nexcept QpmpcError:\n    plot = None\n",
        "try:\n    import casadi\nexcept ImportError:\n    from ..core import E\n    raise E",
    ):
        assert import_fallbacks(src) == [], src

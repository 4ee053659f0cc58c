"""Start-up of the command line and of ``import qpmpc`` (issue 21): ``qpmpc --help`` loads no
numpy, SciPy, OSQP or matplotlib (its time is then Python's start-up plus argparse; the suite
never asserts a time), and the public names still import, lazily, as before."""

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

import qpmpc

REPO = Path(__file__).resolve().parents[1]
HEAVY = ("numpy", "scipy", "osqp", "matplotlib", "casadi", "pybullet", "dask")


def _loaded_after(code: str) -> dict:
    """Run ``code`` in a fresh interpreter; report which heavy packages it loaded."""
    probe = (
        "import json, sys\n"
        f"{code}\n"
        f"print(json.dumps(sorted({{m.split('.')[0] for m in sys.modules}} & set({HEAVY!r}))))"
    )
    res = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr[-2000:]
    return {"heavy": json.loads(res.stdout.strip().splitlines()[-1]), "out": res.stdout}


def test_top_level_help_loads_no_numerical_package():
    code = "from qpmpc.cli import main\ntry:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
    got = _loaded_after(code)
    assert got["heavy"] == [], f"`qpmpc --help` imported {got['heavy']}"
    for command in ("simulate", "paper", "verify-terminal", "codegen", "sweep", "scenarios"):
        assert command in got["out"], f"{command} missing from `qpmpc --help`"


def test_import_qpmpc_is_lazy_and_the_names_still_import():
    assert _loaded_after("import qpmpc")["heavy"] == []
    got = _loaded_after("from qpmpc import MPCConfig, TrackingMPC, simulate\nprint(MPCConfig)")
    assert "numpy" in got["heavy"] and "MPCConfig" in got["out"]


def test_every_public_name_resolves_and_the_lazy_table_matches_the_typed_imports():
    """``_LAZY`` (what runs) and the ``TYPE_CHECKING`` imports (what type checkers see) name
    the same objects from the same modules."""
    tree = ast.parse((REPO / "qpmpc" / "__init__.py").read_text(encoding="utf-8"))
    block = next(n for n in tree.body if isinstance(n, ast.If))
    typed = {
        a.name: "." * n.level + (n.module or "")
        for n in block.body
        if isinstance(n, ast.ImportFrom)
        for a in n.names
    }
    assert typed == qpmpc._LAZY
    assert set(qpmpc.__all__) == set(qpmpc._LAZY)
    for name in qpmpc.__all__:
        obj = getattr(qpmpc, name)
        assert getattr(obj, "__name__", name) == name or not hasattr(obj, "__module__")
    with pytest.raises(AttributeError, match="no attribute 'NoSuchName'"):
        qpmpc.NoSuchName  # noqa: B018
    assert qpmpc.mpc.controller.TrackingMPC is qpmpc.TrackingMPC


def test_star_import_gives_every_public_name():
    namespace: dict = {}
    exec("from qpmpc import *", namespace)
    assert set(qpmpc.__all__) <= set(namespace)


@pytest.mark.parametrize("command", ["simulate", "codegen", "paper", "verify-terminal"])
def test_the_command_that_runs_gets_its_full_parser_the_others_a_name(command):
    from qpmpc.cli.main import build_parser

    parser = build_parser(command)
    sub = next(a for a in parser._actions if a.dest == "command")
    full = {n for n, p in sub.choices.items() if any(a.option_strings for a in p._actions)}
    assert full == {command}
    assert set(sub.choices) == set(build_parser()._actions[-1].choices)


# verify-terminal is not here: its modes come from qpmpc.terminal, whose package imports SciPy.
@pytest.mark.parametrize("command", ["simulate", "codegen", "paper", "sweep"])
def test_subcommand_help_loads_no_solver(command):
    """A subcommand's ``--help`` reads the registries' names only: numpy at most, no SciPy,
    OSQP, CasADi or PyBullet."""
    code = (
        "from qpmpc.cli import main\n"
        f"try:\n    main([{command!r}, '--help'])\nexcept SystemExit:\n    pass\n"
    )
    heavy = set(_loaded_after(code)["heavy"])
    assert heavy <= {"numpy"}, f"`qpmpc {command} --help` imported {sorted(heavy)}"

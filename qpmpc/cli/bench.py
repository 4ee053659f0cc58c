"""``qpmpc bench``: run the benchmark suite of the source checkout (``bench/``, the same as
``python -m bench``).

The suite lives in the repository, not in the installed package (it compares against solvers
and baselines that are not qpmpc's business to ship). This subcommand runs it when the qpmpc
being run is the checkout's own (an editable install, or a run from the checkout): the suite is
loaded from ``<checkout>/bench`` by file location, so nothing is put on ``sys.path`` and no
other directory's ``bench`` can be picked up. From any other install it says in one line what it
needs (exit code 2). The suite's flags live with the suite (``bench/options.py``).
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
from pathlib import Path

from .common import CLIError

COMMAND = "bench"
HELP = "run the benchmark suite of the checkout (bench/)"

#: What to do when the suite is not there (one line).
NEEDS = (
    "`qpmpc bench` runs the benchmark suite of a source checkout (bench/ is not part of the "
    "installed package): clone the repository, `pip install -e '.[bench]'` there, then "
    "`qpmpc bench --quick` (or `python -m bench --quick` in the clone)"
)


def find_suite() -> Path | None:
    """The checkout holding this very package and ``bench/__main__.py``, else ``None``."""
    root = Path(__file__).resolve().parents[2]  # qpmpc/cli/bench.py -> the checkout
    pkg = root / "qpmpc" / "__init__.py"
    if (root / "bench" / "__main__.py").is_file() and (root / "pyproject.toml").is_file():
        try:
            if pkg.samefile(Path(__file__).resolve().parents[1] / "__init__.py"):
                return root
        except OSError:
            return None
    return None


def load_suite(root: Path, module: str = "__main__"):
    """``bench.<module>`` of the checkout ``root``, loaded by file location (``bench`` is
    registered in ``sys.modules`` as that checkout's package; ``sys.path`` is left alone)."""
    pkg = sys.modules.get("bench")
    where = str(root / "bench")
    if pkg is None or [str(Path(p)) for p in getattr(pkg, "__path__", [])] != [where]:
        spec = importlib.util.spec_from_file_location(
            "bench", root / "bench" / "__init__.py", submodule_search_locations=[where]
        )
        if spec is None or spec.loader is None:
            raise CLIError(f"cannot load the benchmark suite from {where}")
        pkg = importlib.util.module_from_spec(spec)
        sys.modules["bench"] = pkg
        spec.loader.exec_module(pkg)
    return importlib.import_module(f"bench.{module}")


def add_parser(subparsers) -> None:
    """Register ``qpmpc bench``."""
    p = subparsers.add_parser(
        COMMAND,
        help=HELP,
        description="The real-time loop benchmark suite (same as `python -m bench`); results "
        "go to --out DIR (default ./bench-results, never the tracked bench/results/ unless "
        "named).",
    )
    root = find_suite()
    if root is not None:  # the flags come with the suite
        load_suite(root, "options").add_arguments(p)
    else:  # no suite: take any arguments, and run() says what it needs
        p.prefix_chars = "\0"
        p.add_argument("rest", nargs="*", help=argparse.SUPPRESS)
    p.set_defaults(func=run)


def run(args) -> int:
    """Run the suite; exit code 2 with one line when there is no checkout to run."""
    root = find_suite()
    if root is None:
        print(f"qpmpc: error: {NEEDS}", file=sys.stderr)
        return 2
    suite = load_suite(root)
    return int(suite.run_suite(args, prog="qpmpc"))

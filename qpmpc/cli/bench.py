"""``qpmpc bench``: run the checkout's benchmark suite (``bench/``, same as ``python -m bench``).

The suite lives in the source tree, not in the installed package; this subcommand finds it next
to the package (an editable install or a run from the checkout) or in the working directory.
The suite's flags live with the suite (``bench/options.py``), so the package never imports
the checkout except to run it.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path


def find_suite() -> Path | None:
    """The checkout root holding ``bench/__main__.py``: next to the package, else the cwd."""
    here = Path(__file__).resolve().parents[2]  # qpmpc/cli/bench.py -> the checkout
    for root in (here, Path.cwd()):
        if (root / "bench" / "__main__.py").is_file():
            return root
    return None


def add_parser(subparsers) -> None:
    """Register ``qpmpc bench``."""
    p = subparsers.add_parser(
        "bench",
        help="run the benchmark suite of the checkout (bench/)",
        description="The real-time loop benchmark suite (same as `python -m bench`).",
    )
    root = find_suite()
    if root is not None:  # the flags come with the suite
        _options(root).add_arguments(p)
    else:  # no suite: take any arguments, and run() says how to get it
        p.prefix_chars = "\0"
        p.add_argument("rest", nargs="*", help=argparse.SUPPRESS)
    p.set_defaults(func=run)


def _options(root: Path):
    if str(root) not in sys.path:
        sys.path.insert(0, str(root))
    return importlib.import_module("bench.options")


def run(args) -> int:
    """Run the suite; exit code 2 with one line when there is no checkout to run."""
    root = find_suite()
    if root is None:
        print(
            "qpmpc: error: the benchmark suite is not installed with the package; run it from "
            "a source checkout: `python -m bench --quick` in the repository root",
            file=sys.stderr,
        )
        return 2
    if str(root) not in sys.path:
        sys.path.insert(0, str(root))
    suite = importlib.import_module("bench.__main__")
    return int(suite.run_suite(args, prog="qpmpc"))

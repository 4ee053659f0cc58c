"""``qpmpc bench``: run the checkout's benchmark suite (``bench/``, same as ``python -m bench``).

The suite lives in the source tree, not in the installed package; this subcommand finds it next
to the package (an editable install or a run from the checkout) or in the working directory.
The suite's options are defined here (:func:`add_arguments`) so that both entry points take the
same flags.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path

#: Cases of the suite, in run order.
CASES = ("reference", "controllers", "horizon", "loop", "backends", "startup")
#: Controller keys (``plain-osqp`` always runs: it is the baseline).
CONTROLLER_NAMES = (
    "mpc",
    "mpc-default",
    "mpc-previous",
    "nmpc",
    "plain-osqp",
    "generated",
    "generated-c",
)


def _csv(kind):
    def conv(s: str):
        try:
            return [kind(x) for x in s.split(",") if x.strip()]
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected a comma-separated list, got {s!r}"
            ) from None

    return conv


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The suite's flags (shared by ``python -m bench`` and ``qpmpc bench``)."""
    p.add_argument("--quick", action="store_true", help="short mode (about 2 minutes)")
    p.add_argument("--name", help="results name (default: quick or full)")
    p.add_argument("--out", metavar="DIR", help="results directory (default: bench/results)")
    p.add_argument("--json", metavar="FILE", help="also write the JSON document here")
    p.add_argument("--cases", type=_csv(str), help=f"subset of: {','.join(CASES)}")
    p.add_argument("--controllers", type=_csv(str), help=f"subset of: {','.join(CONTROLLER_NAMES)}")
    p.add_argument("--scenario", default="figure8", help="scenario of the controller cases")
    p.add_argument("--steps", type=int, help="timed steps per controller (after the warm-up)")
    p.add_argument("--warmup", type=int, help="discarded steps before timing")
    p.add_argument("--nmpc-steps", type=int, help="timed steps of the NMPC")
    p.add_argument("--horizons", type=_csv(int), help="horizons of the scaling case")
    p.add_argument("--loop-ticks", type=int, help="ticks per fixed-rate loop case")
    p.add_argument("--qps", type=int, help="recorded QPs for the backend case")
    p.add_argument("--block", type=int, default=50, help="steps per turn when interleaving")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")


def find_suite() -> Path | None:
    """The checkout root holding ``bench/__main__.py``: next to the package, else the cwd."""
    here = Path(__file__).resolve().parent.parent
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
    add_arguments(p)
    p.set_defaults(func=run)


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

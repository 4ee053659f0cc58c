"""The suite's flags, shared by ``python -m bench`` and ``qpmpc bench``."""

from __future__ import annotations

import argparse

#: Cases of the suite, in run order (``instructions`` runs only when asked: ``--instructions``
#: or ``--cases instructions``).
CASES = ("reference", "controllers", "horizon", "loop", "backends", "startup", "instructions")
#: Cases of a run without ``--cases``.
DEFAULT_CASES = CASES[:-1]
#: Default results directory: outside the tracked tree (git-ignored when under a checkout).
DEFAULT_OUT = "bench-results"
#: Controller keys (``plain-osqp`` always runs: it is the baseline).
CONTROLLER_NAMES = (
    "mpc",
    "mpc-default",
    "mpc-previous",
    "nmpc",
    "plain-osqp",
    "generated",
    "generated-c",
    "plain-osqp-precomputed",
    "nmpc-plain",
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
    p.add_argument(
        "--out",
        metavar="DIR",
        help=f"results directory (default: ./{DEFAULT_OUT}; the committed figures are rewritten "
        "only with --out bench/results)",
    )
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
    p.add_argument(
        "--cpu",
        type=int,
        help="pin the interleaved controllers to this CPU (default: not pinned)",
    )
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument(
        "--instructions",
        action="store_true",
        help="instruction counts per step under valgrind's callgrind (C and Python step, split "
        "by function group); alone unless --cases is given",
    )
    p.add_argument("--instr-steps", type=int, help="counted steps per instruction case")
    p.add_argument("--instr-warmup", type=int, help="steps before counting")
    p.add_argument("--instr-scenarios", type=_csv(str), help="scenarios of the instruction case")
    p.add_argument(
        "--instr-terminals",
        type=_csv(str),
        help="terminals of the instruction case (default,grid,none)",
    )
    p.add_argument(
        "--instr-kinds", type=_csv(str), help="steps of the instruction case: c,python (both)"
    )
    p.add_argument(
        "--instr-work",
        metavar="DIR",
        help="keep the instruction case's C projects and callgrind outputs here (default: a "
        "temporary directory, removed)",
    )

"""``qpmpc verify-terminal``: check terminal ingredients by sampling and simulation.

Exit code 0 when the ingredients pass every check, 1 when some point fails (e.g. always for
``--mode paper``), 2 on bad arguments.
"""

from __future__ import annotations

import argparse

from .common import CLIError, Progress, checked_float_arg, choice, int_arg, output_file
from .progress import Phase

COMMAND = "verify-terminal"
HELP = "check a terminal set, law and cost by sampling and simulating the nonlinear map"

#: Largest ``--samples``.
MAX_SAMPLES = 1_000_000
#: Largest ``samples * (10 s / dt)``: sampled points times the steps each is simulated for.
MAX_POINT_STEPS = 1_000_000_000
#: Simulated time of each sample [s] (the verifier's ``horizon_s``).
_CHECK_SECONDS = 10.0


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``verify-terminal`` on ``subparsers``."""
    from ..terminal.verify import MODES

    p = subparsers.add_parser(
        COMMAND,
        help=HELP,
        description=(
            "Sample the terminal set (lqr: the certified polytope the MPC uses for this twist; "
            "paper: the paper's region Omega, corrected), apply the terminal law with the exact "
            "error map, and count points that leave the set, leave U, or violate "
            "V_f(p+) - V_f(p) + dt*l(p, u) <= 0, after one sample and within 10 s. "
            "Exit 0 if certified, 1 if not."
        ),
    )
    num = checked_float_arg
    p.add_argument(
        "--mode",
        default="lqr",
        help=f"one of: {', '.join(MODES)} (default lqr: the certified polytope; paper: the "
        "paper's region, which fails)",
    )
    p.add_argument(
        "--v-r",
        type=num("--v-r", True, allow_zero=True),
        required=True,
        help="reference speed [m/s]",
    )
    p.add_argument(
        "--w-r", type=num("--w-r", False), required=True, help="reference turn rate [rad/s]"
    )
    p.add_argument("--v-max", type=num("--v-max", True), default=0.5, help="[m/s], default 0.5")
    p.add_argument("--w-max", type=num("--w-max", True), default=1.0, help="[rad/s], default 1")
    p.add_argument("--dt", type=num("--dt", True), default=0.1, help="[s], default 0.1")
    p.add_argument(
        "--samples",
        type=int_arg("--samples", 1, MAX_SAMPLES),
        default=10_000,
        help="uniform samples of the set (default 10000)",
    )
    p.add_argument(
        "--json", metavar="OUT.json", help="write the full report as JSON (default: none)"
    )
    p.add_argument("--no-progress", action="store_true", help="never show progress on stderr")
    p.set_defaults(func=run)
    return p


def _check(args) -> None:
    """Choices, output path and the size of the check, before any work."""
    from ..terminal.verify import MODES

    choice("--mode", args.mode, MODES)
    output_file("--json", args.json, (".json",))
    steps = _CHECK_SECONDS / args.dt
    if not args.samples * steps <= MAX_POINT_STEPS:  # also catches an overflow to inf
        raise CLIError(
            f"--samples {args.samples} x {steps:.4g} steps of --dt {args.dt:g} s over "
            f"{_CHECK_SECONDS:g} s = {args.samples * steps:.4g} point-steps; at most "
            f"{MAX_POINT_STEPS:.0e} (fewer samples or a larger --dt)"
        )


def run(args) -> int:
    """Run the verification; print the summary; 0 if certified, else 1."""
    from ..run.report import write_json
    from ..terminal.verify import verify_terminal

    _check(args)
    what = "the certified set of the twist's cell" if args.mode == "lqr" else "the paper's region"
    bar = Progress("verify-terminal: simulating the samples", enabled=not args.no_progress)
    with Phase(f"verify-terminal: building and sampling {what}", enabled=not args.no_progress):
        rep = verify_terminal(
            args.mode,
            args.v_r,
            args.w_r,
            args.v_max,
            args.w_max,
            args.dt,
            samples=args.samples,
            progress=bar,
        )
    print(rep.summary())
    if args.json:
        print(f"  wrote {write_json(rep.to_dict(), args.json)}")
    return 0 if rep.certified else 1


__all__ = ["COMMAND", "HELP", "MAX_SAMPLES", "add_parser", "run"]

"""``qpmpc verify-terminal``: check terminal ingredients by sampling and simulation (issue 3).

Exit code 0 when the ingredients pass every check, 1 when some point fails (e.g. always for
``--mode paper``), 2 on bad arguments.
"""

from __future__ import annotations

import argparse
import math

from .report import write_json
from .verify import MODES, verify_terminal


def _num(name: str, positive: bool, allow_zero: bool = False):
    def conv(s: str) -> float:
        try:
            v = float(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {s!r}") from None
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"{name} must be finite, got {s!r}")
        if positive and (v < 0 or (v == 0 and not allow_zero)):
            what = ">= 0" if allow_zero else "> 0"
            raise argparse.ArgumentTypeError(f"{name} must be {what}, got {s!r}")
        return v

    return conv


def _samples(s: str) -> int:
    try:
        v = int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--samples must be an integer, got {s!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"--samples must be >= 1, got {v}")
    return v


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``verify-terminal`` on ``subparsers``."""
    p = subparsers.add_parser(
        "verify-terminal",
        help="check a terminal set, law and cost by sampling and simulating the nonlinear map",
        description=(
            "Sample the terminal set (lqr: the certified polytope the MPC uses for this twist; "
            "paper: the paper's region Omega, corrected), apply the terminal law with the exact "
            "error map, and count points that leave the set, leave U, or violate "
            "V_f(p+) - V_f(p) + dt*l(p, u) <= 0, after one sample and within 10 s. "
            "Exit 0 if certified, 1 if not."
        ),
    )
    p.add_argument("--mode", default="lqr", help=f"one of: {', '.join(MODES)} (default lqr)")
    p.add_argument("--v-r", type=_num("--v-r", True, allow_zero=True), required=True,
                   help="reference speed [m/s]")  # fmt: skip
    p.add_argument("--w-r", type=_num("--w-r", False), required=True,
                   help="reference turn rate [rad/s]")  # fmt: skip
    p.add_argument("--v-max", type=_num("--v-max", True), default=0.5, help="[m/s], default 0.5")
    p.add_argument("--w-max", type=_num("--w-max", True), default=1.0, help="[rad/s], default 1")
    p.add_argument("--dt", type=_num("--dt", True), default=0.1, help="[s], default 0.1")
    p.add_argument("--samples", type=_samples, default=10_000,
                   help="uniform samples of the set (default 10000)")  # fmt: skip
    p.add_argument("--json", metavar="OUT.json", help="write the full report as JSON")
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    """Run the verification; print the summary; 0 if certified, else 1."""
    from .cli import CLIError

    if args.mode not in MODES:
        raise CLIError(f"--mode must be one of {', '.join(MODES)}, got {args.mode!r}")
    rep = verify_terminal(
        args.mode, args.v_r, args.w_r, args.v_max, args.w_max, args.dt, samples=args.samples
    )
    print(rep.summary())
    if args.json:
        print(f"  wrote {write_json(rep.to_dict(), args.json)}")
    return 0 if rep.certified else 1

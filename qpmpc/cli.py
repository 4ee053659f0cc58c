"""The ``qpmpc`` command line. Bad arguments exit with code 2 and a one-line message.

Further subcommands live in their own modules listed in :data:`EXTRA_COMMANDS`; each exposes
``add_parser(subparsers)`` which registers a parser with ``set_defaults(func=run)``, where
``run(args) -> int``.
"""

from __future__ import annotations

import argparse
import importlib
import math
import sys
import time

from .config import TERMINAL_PRESETS, MPCConfig
from .errors import QpmpcError
from .factory import CONTROLLERS, PLANTS, build_controller, build_plant
from .references import SampledReference
from .report import run_summary, run_to_dict, write_json
from .scenarios import SCENARIOS, get_scenario

#: Modules adding subcommands (``add_parser(subparsers)``); missing ones are skipped.
EXTRA_COMMANDS: list[str] = ["qpmpc.cli_paper", "qpmpc.cli_verify"]


class CLIError(Exception):
    """A usage error: printed as one line, exit code 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2 (argparse's default prints usage too)
        raise CLIError(message)


def _float(name: str, positive: bool = True):
    def conv(s: str) -> float:
        try:
            v = float(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {s!r}") from None
        if not math.isfinite(v) or (positive and v <= 0):
            raise argparse.ArgumentTypeError(f"{name} must be a finite number > 0, got {s!r}")
        return v

    return conv


def _int_pos(name: str):
    def conv(s: str) -> int:
        try:
            v = int(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer, got {s!r}") from None
        if v < 1:
            raise argparse.ArgumentTypeError(f"{name} must be >= 1, got {v}")
        return v

    return conv


def _pose(s: str) -> tuple[float, float, float]:
    parts = s.split(",")
    try:
        vals = tuple(float(p) for p in parts)
    except ValueError:
        vals = ()
    if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
        raise argparse.ArgumentTypeError(
            f"--initial-pose must be three finite numbers X,Y,THETA, got {s!r}"
        )
    return vals  # type: ignore[return-value]


class Progress:
    """A progress bar on stderr that appears only once a run has lasted ``after`` seconds."""

    def __init__(self, label: str, enabled: bool = True, after: float = 2.0) -> None:
        self.label, self.enabled, self.after = label, enabled, after
        self.t0 = time.monotonic()
        self.shown = False
        self._last = 0.0
        self.tty = sys.stderr.isatty()

    def __call__(self, k: int, total: int) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if now - self.t0 < self.after or (
            now - self._last < (0.1 if self.tty else 5.0) and k < total
        ):
            return
        self._last = now
        self.shown = True
        frac = k / total
        eta = (now - self.t0) * (1 - frac) / max(frac, 1e-9)
        bar = "#" * int(30 * frac)
        msg = f"{self.label} [{bar:<30}] {k}/{total} ({100 * frac:3.0f}%, eta {eta:4.1f} s)"
        sys.stderr.write(("\r" + msg) if self.tty else (msg + "\n"))
        if k >= total and self.tty:
            sys.stderr.write("\n")
        sys.stderr.flush()


def _add_simulate(sub) -> None:
    p = sub.add_parser(
        "simulate",
        help="closed-loop simulation: summary table, optional JSON and PNG",
        description="Run a controller in closed loop on a scenario or a CSV reference.",
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--scenario", help=f"one of: {', '.join(SCENARIOS)}")
    src.add_argument("--reference", metavar="FILE.csv", help="CSV with header t,x,y,theta,v,omega")
    p.add_argument("--controller", default="mpc", help=f"one of: {', '.join(CONTROLLERS)}")
    p.add_argument("--plant", default="kinematic", help=f"one of: {', '.join(PLANTS)}")
    p.add_argument("--terminal", default=None, help=f"one of: {', '.join(TERMINAL_PRESETS)}")
    p.add_argument("--horizon", type=_int_pos("--horizon"))
    p.add_argument("--dt", type=_float("--dt"))
    p.add_argument("--duration", type=_float("--duration"))
    p.add_argument("--initial-pose", type=_pose, metavar="X,Y,THETA")
    p.add_argument("--v-max", type=_float("--v-max"))
    p.add_argument("--w-max", type=_float("--w-max"))
    p.add_argument(
        "--linearization",
        choices=("reference", "previous"),
        help="where the MPC linearizes (default: reference)",
    )
    p.add_argument(
        "--nmpc-backend",
        choices=("casadi", "scipy"),
        help="NLP solver of --controller nmpc (default: casadi; scipy needs nothing extra)",
    )
    p.add_argument("--json", metavar="OUT.json")
    p.add_argument("--plot", metavar="OUT.png")
    p.add_argument("--no-progress", action="store_true", help="never show the progress bar")
    from .cli_paper import add_dynamic_arguments

    add_dynamic_arguments(p)
    p.set_defaults(func=_run_simulate)
    return p


def _builder_options(args) -> dict:
    """Extra builder options from ``simulate`` flags (``options["mpc"]``: TrackingMPC kwargs)."""
    mpc: dict = {}
    if args.linearization is not None:
        mpc["linearization"] = args.linearization
    nmpc: dict = {}
    if args.nmpc_backend is not None:
        nmpc["backend"] = args.nmpc_backend
    from .cli_paper import dynamic_options

    return {"mpc": mpc, "nmpc": nmpc, "dynamic": dynamic_options(args)}


def _run_simulate(args) -> int:
    if args.controller not in CONTROLLERS:
        raise CLIError(
            f"--controller must be one of {', '.join(CONTROLLERS)}, got {args.controller!r}"
        )
    if args.plant not in PLANTS:
        raise CLIError(f"--plant must be one of {', '.join(PLANTS)}, got {args.plant!r}")
    if args.terminal is not None and args.terminal not in TERMINAL_PRESETS:
        raise CLIError(
            f"--terminal must be one of {', '.join(TERMINAL_PRESETS)}, got {args.terminal!r}"
        )
    if args.scenario is not None:
        if args.scenario not in SCENARIOS:
            raise CLIError(f"unknown scenario {args.scenario!r}; known: {', '.join(SCENARIOS)}")
        scen = get_scenario(args.scenario)
        reference = scen.reference()
        cfg_kw = dict(scen.config)
        pose0, duration = scen.pose0, scen.duration
        label = f"scenario {scen.name}"
    else:
        reference = SampledReference.from_csv(args.reference)
        cfg_kw = {}
        first = reference.at([reference.t_start])[0]
        pose0 = (first[0], first[1], first[2])
        duration = max(reference.t_end - reference.t_start, 1.0)
        label = f"reference {args.reference}"
    for key, val in (
        ("horizon", args.horizon),
        ("dt", args.dt),
        ("v_max", args.v_max),
        ("w_max", args.w_max),
    ):
        if val is not None:
            cfg_kw[key] = val
    if args.initial_pose is not None:
        pose0 = args.initial_pose
    if args.duration is not None:
        duration = args.duration
    if args.terminal is not None:
        config = MPCConfig.from_terminal(args.terminal, **cfg_kw)
    else:
        config = MPCConfig(**cfg_kw)
    options = _builder_options(args)
    if args.controller == "mpc":
        options["mpc"]["prepare_terminal"] = False  # done below, with a progress bar
    controller = build_controller(args.controller, config, reference, options)
    terminal = getattr(controller, "terminal", None)
    if hasattr(terminal, "prepare"):
        terminal.prepare(
            reference.twist_samples(),
            progress=Progress("certified terminal sets", enabled=not args.no_progress),
        )
    plant = build_plant(args.plant, options)
    from .simulation import simulate

    t_start = getattr(reference, "t_start", 0.0) if args.scenario is None else 0.0
    prog = Progress(f"{args.controller}", enabled=not args.no_progress)
    result = simulate(
        controller, reference, pose0, duration, plant=plant, t0=t_start, progress=prog
    )
    print(run_summary(result, f"{label}, controller {args.controller}, plant {args.plant}"))
    if args.json:
        doc = run_to_dict(
            result,
            scenario=args.scenario,
            reference_file=args.reference,
            controller=args.controller,
            plant=args.plant,
            horizon=config.horizon,
        )
        print(f"  wrote {write_json(doc, args.json)}")
    if args.plot:
        from .plotting import plot_run

        print(f"  wrote {plot_run(result, args.plot, title=label)}")
    return 0


def _run_scenarios(args) -> int:
    for s in SCENARIOS.values():
        print(f"{s.name}\t{s.description}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="qpmpc", description="Linearized QP MPC for differential-drive tracking.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    sc = sub.add_parser("scenarios", help="list the named scenarios")
    sc.set_defaults(func=_run_scenarios)
    _add_simulate(sub)
    for mod_name in EXTRA_COMMANDS:
        importlib.import_module(mod_name).add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``qpmpc`` console script; returns the exit code."""
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        return int(args.func(args) or 0)
    except CLIError as exc:
        print(f"qpmpc: error: {exc}", file=sys.stderr)
        return 2
    except QpmpcError as exc:
        print(f"qpmpc: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("qpmpc: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

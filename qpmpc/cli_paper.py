"""``qpmpc paper`` (the paper's two simulation cases and Figures 2-3) and the ``simulate`` flags
of the dynamic plant (``--disturbance``, ``--inner``, ...)."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from .cli import CLIError, Progress, _float
from .config import TERMINAL_PRESETS
from .dynamics import DISTURBANCES
from .inner import INNER_CONTROLLERS
from .report import run_summary, summary_table, write_json


def _two(name: str, positive: bool = False):
    def conv(s: str) -> tuple[float, float]:
        parts = s.split(",")
        try:
            vals = tuple(float(p) for p in parts)
        except ValueError:
            vals = ()
        if len(vals) == 1:
            vals = (vals[0], vals[0])
        ok = len(vals) == 2 and all(math.isfinite(v) for v in vals)
        if ok and positive:
            ok = all(v > 0 for v in vals)
        if not ok:
            need = " > 0" if positive else ""
            raise argparse.ArgumentTypeError(
                f"{name} must be two finite numbers{need} A,B, got {s!r}"
            )
        return vals  # type: ignore[return-value]

    return conv


def _seed(s: str) -> int:
    try:
        return int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--disturbance-seed must be an integer, got {s!r}"
        ) from None


# ---------------------------------------------------------------------------------- simulate flags
_DYN_FLAGS = (
    "disturbance",
    "disturbance_amplitude",
    "disturbance_seed",
    "inner",
    "inner_rate",
    "model_error",
)


def add_dynamic_arguments(p: argparse.ArgumentParser) -> None:
    """Add the dynamic-plant flags to ``simulate`` (used only with ``--plant dynamic``)."""
    g = p.add_argument_group("dynamic plant (only with --plant dynamic)")
    g.add_argument(
        "--disturbance",
        choices=DISTURBANCES,
        help="disturbance on (v, w): sin = A*sin(0.1 t) (default), constant = A, "
        "random = seeded, bounded by A, none",
    )
    g.add_argument(
        "--disturbance-amplitude",
        type=_two("--disturbance-amplitude"),
        metavar="FV,FW",
        help="amplitude A [N, N m] (default 2,0.5)",
    )
    g.add_argument(
        "--disturbance-seed",
        type=_seed,
        metavar="N",
        help="seed of the random disturbance (default 0)",
    )
    g.add_argument(
        "--inner",
        choices=INNER_CONTROLLERS,
        help="inner velocity loop: smc (integral sliding mode, default) or pd",
    )
    g.add_argument(
        "--inner-rate",
        type=_float("--inner-rate"),
        metavar="HZ",
        help="inner-loop rate (default 1000; dt * rate must be an integer)",
    )
    g.add_argument(
        "--model-error",
        type=_two("--model-error", positive=True),
        metavar="MASS,INERTIA",
        help="scales of the inner law's nominal mass and inertia (default 0.8,1.2)",
    )


def dynamic_options(args) -> dict:
    """``options["dynamic"]`` for :func:`qpmpc.cascade.build_dynamic_plant` from the flags."""
    given = {k: getattr(args, k, None) for k in _DYN_FLAGS}
    given = {k: v for k, v in given.items() if v is not None}
    if given and getattr(args, "plant", "dynamic") != "dynamic":
        flags = ", ".join("--" + k.replace("_", "-") for k in given)
        raise CLIError(f"{flags}: only valid with --plant dynamic")
    out: dict = {}
    rename = {"disturbance_amplitude": "amplitude", "disturbance_seed": "seed"}
    for k, v in given.items():
        out[rename.get(k, k)] = v
    return out


# ---------------------------------------------------------------------------------- paper
def add_parser(subparsers) -> None:
    """Register ``qpmpc paper``."""
    p = subparsers.add_parser(
        "paper",
        help="the paper's two cases through the MPC + inner-loop cascade: Figures 2-3 and JSON",
        description="Run the paper's section-4 cases (v_r = 0.015 m/s, w_r = 0 and 0.04 rad/s, "
        "reference from (0, 0, pi/3), Q = 0.5 I, P = 0.2 I, k1 = 2, k2 = 1) through the cascade "
        "with the sin(0.1 t) disturbance; write figure2_trajectories.png, "
        "figure3_controls.png and paper.json into --out.",
    )
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.add_argument(
        "--duration",
        type=_float("--duration"),
        default=160.0,
        help="simulated time per case [s] (default 160: one reference circle)",
    )
    p.add_argument(
        "--disturbance-amplitude",
        type=_two("--disturbance-amplitude"),
        default=(2.0, 0.5),
        metavar="FV,FW",
        help="amplitude of sin(0.1 t) on (v, w) [N, N m] (default 2,0.5)",
    )
    p.add_argument(
        "--inner",
        choices=INNER_CONTROLLERS,
        default="smc",
        help="inner velocity loop (default smc)",
    )
    p.add_argument(
        "--inner-rate",
        type=_float("--inner-rate"),
        default=1000.0,
        metavar="HZ",
        help="inner-loop rate (default 1000; a whole multiple of 1/dt)",
    )
    p.add_argument(
        "--model-error",
        type=_two("--model-error", positive=True),
        default=(0.8, 1.2),
        metavar="MASS,INERTIA",
        help="nominal-model scales (default 0.8,1.2)",
    )
    p.add_argument(
        "--terminal",
        default=None,
        help=f"terminal preset, one of: {', '.join(TERMINAL_PRESETS)} "
        "(default: the configuration's default)",
    )
    p.add_argument(
        "--no-kinematic", action="store_true", help="skip the ideal-kinematic comparison runs"
    )
    p.add_argument("--no-progress", action="store_true", help="never show the progress bar")
    p.set_defaults(func=run)


def run(args) -> int:
    """Run both cases, print a summary, write the figures and the JSON."""
    from .paper_figures import (
        PAPER_CASES,
        PaperSettings,
        paper_document,
        plot_figure2,
        plot_figure3,
        run_paper_case,
    )
    from .plotting import _pyplot

    if args.terminal is not None and args.terminal not in TERMINAL_PRESETS:
        raise CLIError(
            f"--terminal must be one of {', '.join(TERMINAL_PRESETS)}, got {args.terminal!r}"
        )
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise CLIError(f"--out must be a directory, got the file {str(out)!r}")
    _pyplot()  # fail early (exit 2) when matplotlib is missing
    settings = PaperSettings(
        duration=args.duration,
        amplitude=tuple(args.disturbance_amplitude),
        inner=args.inner,
        inner_rate=args.inner_rate,
        model_error=tuple(args.model_error),
        terminal=args.terminal,
        kinematic=not args.no_kinematic,
    )
    # Validate the settings (config, inner rate vs dt) before the long runs.
    for case in PAPER_CASES:
        dt = settings.config(case).dt
        n = dt * settings.inner_rate
        if abs(n - round(n)) > 1e-6 * max(1.0, n) or round(n) < 1:
            raise CLIError(
                f"--inner-rate {settings.inner_rate:g} Hz must be a whole multiple of "
                f"1/dt = {1 / dt:g} Hz"
            )
    results, kinematic = {}, {}
    for case in PAPER_CASES:
        prog = Progress(f"paper {case}", enabled=not args.no_progress)
        res = run_paper_case(case, settings, "dynamic", progress=prog)
        results[case] = res
        print(
            run_summary(
                res,
                f"paper {case} ({PAPER_CASES[case]}), MPC + {settings.inner} "
                f"cascade, sin(0.1 t) disturbance",
            )
        )
        if settings.kinematic:
            kinematic[case] = run_paper_case(case, settings, "kinematic")
            km = kinematic[case].metrics
            print(
                summary_table(
                    [
                        (
                            "ideal kinematic plant",
                            f"final position error {km['final_position_error'] * 100:.3f} cm, "
                            f"cost {km['cost']:.6g}",
                        ),
                    ]
                )
            )
    out.mkdir(parents=True, exist_ok=True)
    f2 = plot_figure2(results, kinematic, out / "figure2_trajectories.png")
    f3 = plot_figure3(results, out / "figure3_controls.png")
    js = write_json(paper_document(results, kinematic, settings), out / "paper.json")
    for f in (f2, f3, js):
        print(f"  wrote {f}")
    return 0


__all__ = ["add_dynamic_arguments", "add_parser", "dynamic_options", "run"]

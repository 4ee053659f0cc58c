"""``qpmpc paper``: the paper's two simulation cases through the cascade, Figures 2-3 and JSON.

The dynamic-plant flags of ``simulate`` live in :mod:`qpmpc.cli.dynamic` (re-exported here).
"""

from __future__ import annotations

from pathlib import Path

from .common import (
    CLIError,
    Progress,
    check_run_size,
    choice,
    float_arg,
    output_dir,
    output_file,
    pair_arg,
    require_matplotlib,
)
from .dynamic import add_dynamic_arguments, dynamic_options
from .progress import Phase, prepare_terminal_sets

COMMAND = "paper"
HELP = "the paper's two cases through the MPC + inner-loop cascade: Figures 2-3 and JSON"
#: Files ``paper`` writes into ``--out``.
OUTPUT_FILES = ("figure2_trajectories.png", "figure3_controls.png", "paper.json")


def add_parser(subparsers) -> None:
    """Register ``qpmpc paper``."""
    from ..core.config import TERMINAL_PRESETS
    from ..plants.inner import INNER_CONTROLLERS

    p = subparsers.add_parser(
        COMMAND,
        help=HELP,
        description="Run the paper's section-4 cases (v_r = 0.015 m/s, w_r = 0 and 0.04 rad/s, "
        "reference from (0, 0, pi/3), Q = 0.5 I, P = 0.2 I, k1 = 2, k2 = 1) through the cascade "
        "with the sin(0.1 t) disturbance; write figure2_trajectories.png, "
        "figure3_controls.png and paper.json into --out.",
    )
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.add_argument(
        "--duration",
        type=float_arg("--duration"),
        default=160.0,
        help="simulated time per case [s] (default 160: one reference circle)",
    )
    p.add_argument(
        "--disturbance-amplitude",
        type=pair_arg("--disturbance-amplitude"),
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
        type=float_arg("--inner-rate"),
        default=1000.0,
        metavar="HZ",
        help="inner-loop rate (default 1000; a whole multiple of 1/dt)",
    )
    p.add_argument(
        "--model-error",
        type=pair_arg("--model-error", positive=True),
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
    p.add_argument("--no-progress", action="store_true", help="never show progress on stderr")
    p.set_defaults(func=run)


def _settings(args):
    """The validated :class:`~qpmpc.run.paper_figures.PaperSettings` of the flags."""
    from ..core.config import TERMINAL_PRESETS
    from ..run.paper_figures import PAPER_CASES, PaperSettings

    choice("--terminal", args.terminal, TERMINAL_PRESETS)
    out = Path(args.out)
    output_dir("--out", out)
    for name in OUTPUT_FILES:
        output_file("--out", str(out / name), (Path(name).suffix,))
    require_matplotlib()  # fail early (exit 2) when matplotlib is missing
    settings = PaperSettings(
        duration=args.duration,
        amplitude=tuple(args.disturbance_amplitude),
        inner=args.inner,
        inner_rate=args.inner_rate,
        model_error=tuple(args.model_error),
        terminal=args.terminal,
        kinematic=not args.no_kinematic,
    )
    for case in PAPER_CASES:
        config = settings.config(case)
        dt = config.dt
        n = dt * settings.inner_rate
        if abs(n - round(n)) > 1e-6 * max(1.0, n) or round(n) < 1:
            raise CLIError(
                f"--inner-rate {settings.inner_rate:g} Hz must be a whole multiple of "
                f"1/dt = {1 / dt:g} Hz"
            )
        check_run_size(settings.duration, dt, config.horizon, settings.inner_rate)
    return settings


def _run_case(case: str, settings, progress: bool):
    """The cascade run of ``case`` (printed) and its kinematic comparison run (or ``None``)."""
    from ..run.paper_figures import PAPER_CASES, run_paper_case
    from ..run.report import run_summary, summary_table

    def prepare(controller, reference) -> None:
        prepare_terminal_sets(controller, reference, progress)

    prog = Progress(f"paper {case}", enabled=progress)
    res = run_paper_case(case, settings, "dynamic", progress=prog, prepare=prepare)
    print(
        run_summary(
            res,
            f"paper {case} ({PAPER_CASES[case]}), MPC + {settings.inner} "
            f"cascade, sin(0.1 t) disturbance",
        )
    )
    if not settings.kinematic:
        return res, None
    kin_prog = Progress(f"paper {case}, ideal kinematic plant", enabled=progress)
    kin = run_paper_case(case, settings, "kinematic", progress=kin_prog, prepare=prepare)
    km = kin.metrics
    row = (
        "ideal kinematic plant",
        f"final position error {km['final_position_error'] * 100:.3f} cm, cost {km['cost']:.6g}",
    )
    print(summary_table([row]))
    return res, kin


def run(args) -> int:
    """Run both cases, print a summary, write the figures and the JSON."""
    from ..run.paper_figures import PAPER_CASES, paper_document, plot_figure2, plot_figure3
    from ..run.report import write_json

    settings = _settings(args)
    results, kinematic = {}, {}
    for case in PAPER_CASES:
        res, kin = _run_case(case, settings, not args.no_progress)
        results[case] = res
        if kin is not None:
            kinematic[case] = kin
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with Phase("writing the figures", enabled=not args.no_progress):
        f2 = plot_figure2(results, kinematic, out / OUTPUT_FILES[0])
        f3 = plot_figure3(results, out / OUTPUT_FILES[1])
    js = write_json(paper_document(results, kinematic, settings), out / OUTPUT_FILES[2])
    for f in (f2, f3, js):
        print(f"  wrote {f}")
    return 0


__all__ = [
    "COMMAND",
    "HELP",
    "OUTPUT_FILES",
    "add_dynamic_arguments",
    "add_parser",
    "dynamic_options",
    "run",
]

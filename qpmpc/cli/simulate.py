"""``qpmpc simulate``: a closed-loop run on a scenario or a CSV reference; summary table,
optional JSON and PNG.

Every check (choices, output paths, the reference file, the run's size) happens before the run.
"""

from __future__ import annotations

import sys

from ..core.config import TERMINAL_PRESETS, MPCConfig, SolverSettings
from ..run.animate import add_animate_argument, animate_requested, recording
from ..run.factory import CONTROLLERS, PLANTS, build_controller, build_plant
from ..run.report import run_summary, run_to_dict, terminal_warning, write_json
from ..run.scenarios import SCENARIOS, get_scenario
from .bullet import add_arguments as add_bullet_arguments
from .bullet import bullet_options
from .common import (
    MAX_HORIZON,
    MAX_STEPS,
    CLIError,
    Progress,
    add_strict_argument,
    check_run_size,
    choice,
    float_arg,
    int_arg,
    output_file,
    pose_arg,
    read_reference,
    require_matplotlib,
)
from .dynamic import DEFAULT_INNER_RATE, add_dynamic_arguments, dynamic_options


def add_parser(subparsers):
    """Register ``qpmpc simulate``."""
    p = subparsers.add_parser(
        "simulate",
        help="closed-loop simulation: summary table, optional JSON and PNG",
        description="Run a controller in closed loop on a scenario or a CSV reference.",
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--scenario", help=f"one of: {', '.join(SCENARIOS)}")
    src.add_argument("--reference", metavar="FILE.csv", help="CSV with header t,x,y,theta,v,omega")
    add_strict_argument(p)
    p.add_argument("--controller", default="mpc", help=f"one of: {', '.join(CONTROLLERS)}")
    p.add_argument("--plant", default="kinematic", help=f"one of: {', '.join(PLANTS)}")
    p.add_argument("--terminal", default=None, help=f"one of: {', '.join(TERMINAL_PRESETS)}")
    p.add_argument(
        "--horizon", type=int_arg("--horizon"), help=f"prediction horizon N (<= {MAX_HORIZON})"
    )
    p.add_argument("--dt", type=float_arg("--dt"), help="sample time [s]")
    p.add_argument(
        "--duration",
        type=float_arg("--duration"),
        help=f"simulated time [s] (default: the scenario's or the CSV's; <= {MAX_STEPS} steps)",
    )
    p.add_argument(
        "--initial-pose", type=pose_arg, metavar="X,Y,THETA", help="robot start [m, m, rad]"
    )
    p.add_argument("--v-max", type=float_arg("--v-max"), help="speed bound [m/s]")
    p.add_argument("--w-max", type=float_arg("--w-max"), help="turn-rate bound [rad/s]")
    p.add_argument(
        "--rescue",
        metavar="SOLVER",
        help="a qpsolvers solver (e.g. clarabel) that re-solves QPs OSQP cannot finish before "
        "the controller falls back (needs qpmpc[rescue]; milliseconds per rescue)",
    )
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
    p.add_argument("--json", metavar="OUT.json", help="write the run as JSON")
    p.add_argument("--plot", metavar="OUT.png", help="write a figure of the run (matplotlib)")
    p.add_argument("--no-progress", action="store_true", help="never show the progress bar")
    p.add_argument("--no-terminal-cache", action="store_true",
                   help="keep the certified terminal sets in memory only")  # fmt: skip
    add_dynamic_arguments(p)
    add_bullet_arguments(p)
    add_animate_argument(p)
    p.set_defaults(func=run)
    return p


def builder_options(args) -> dict:
    """Extra builder options from ``simulate`` flags (``options["mpc"]``: TrackingMPC kwargs)."""
    mpc: dict = {}
    if args.linearization is not None:
        mpc["linearization"] = args.linearization
    nmpc: dict = {}
    if args.nmpc_backend is not None:
        nmpc["backend"] = args.nmpc_backend
    dyn, bullet = dynamic_options(args), bullet_options(args)
    return {"mpc": mpc, "nmpc": nmpc, "dynamic": dyn, "bullet": bullet}


def _check_flags(args) -> None:
    """Choices and output paths, before anything is read or run."""
    choice("--controller", args.controller, CONTROLLERS)
    choice("--plant", args.plant, PLANTS)
    choice("--terminal", args.terminal, TERMINAL_PRESETS)
    if args.scenario is not None and args.scenario not in SCENARIOS:
        raise CLIError(f"unknown scenario {args.scenario!r}; known: {', '.join(SCENARIOS)}")
    output_file("--json", args.json, (".json",))
    output_file("--plot", args.plot, (".png",))
    if args.plot:
        require_matplotlib()


def _source(args) -> tuple:
    """``(reference, config kwargs, pose0, duration [s], label)`` of the scenario or CSV."""
    if args.scenario is not None:
        scen = get_scenario(args.scenario)
        return (
            scen.reference(),
            dict(scen.config),
            scen.pose0,
            scen.duration,
            f"scenario {scen.name}",
        )
    reference = read_reference(args.reference, args.strict)
    first = reference.at([reference.t_start])[0]
    pose0 = (first[0], first[1], first[2])
    duration = max(reference.t_end - reference.t_start, 1.0)
    return reference, {}, pose0, duration, f"reference {args.reference}"


def _config(args, cfg_kw: dict) -> MPCConfig:
    for key in ("horizon", "dt", "v_max", "w_max"):
        val = getattr(args, key)
        if val is not None:
            cfg_kw[key] = val
    if args.rescue is not None:
        cfg_kw["solver"] = SolverSettings(rescue=args.rescue)
    if args.terminal is not None:
        return MPCConfig.from_terminal(args.terminal, **cfg_kw)
    return MPCConfig(**cfg_kw)


def _build(args, config: MPCConfig, reference, options: dict):
    """The controller (terminal sets prepared with a progress bar) and the plant."""
    if args.controller == "mpc":
        options["mpc"]["prepare_terminal"] = False  # done below, with a progress bar
    controller = build_controller(args.controller, config, reference, options)
    terminal = getattr(controller, "terminal", None)
    if args.no_terminal_cache and hasattr(terminal, "use_store"):
        terminal.use_store(None)
    if hasattr(terminal, "prepare"):
        terminal.prepare(
            reference.twist_samples(),
            progress=Progress("certified terminal sets", enabled=not args.no_progress),
        )
    return controller, build_plant(args.plant, options)


def _write_outputs(args, result, config: MPCConfig, label: str) -> None:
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
        from ..run.plotting import plot_run

        print(f"  wrote {plot_run(result, args.plot, title=label)}")
        if "wheel_speed" in result.extras:  # the Husky: wheel speeds, torques, slip
            from ..run.bullet_figures import plot_wheels

            print(f"  wrote {plot_wheels(result, args.plot)}")


def run(args) -> int:
    """Run the simulation, print the summary, write the outputs; 0 on success."""
    _check_flags(args)
    options = builder_options(args)
    reference, cfg_kw, pose0, duration, label = _source(args)
    config = _config(args, cfg_kw)
    if args.initial_pose is not None:
        pose0 = args.initial_pose
    if args.duration is not None:
        duration = args.duration
    inner_rate = None
    if args.plant == "dynamic":
        inner_rate = args.inner_rate or DEFAULT_INNER_RATE
    check_run_size(duration, config.dt, config.horizon, inner_rate)
    controller, plant = _build(args, config, reference, options)
    controller = recording(controller, animate_requested(args))
    from ..run.simulation import simulate

    t_start = getattr(reference, "t_start", 0.0) if args.scenario is None else 0.0
    prog = Progress(f"{args.controller}", enabled=not args.no_progress)
    result = simulate(
        controller, reference, pose0, duration, plant=plant, t0=t_start, progress=prog
    )
    print(run_summary(result, f"{label}, controller {args.controller}, plant {args.plant}"))
    warning = terminal_warning(result.terminal)
    if warning:
        print(warning, file=sys.stderr)
    _write_outputs(args, result, config, label)
    if args.animate:
        print(f"  wrote {controller.animate(result, args.animate)}")
    return 0


__all__ = ["add_parser", "builder_options", "run"]

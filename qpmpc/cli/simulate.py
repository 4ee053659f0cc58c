"""``qpmpc simulate``: a closed-loop run on a scenario or a CSV reference; summary table,
optional JSON and PNG.

Every check (choices, output paths, the reference file, the run's size) happens before the run.
"""

from __future__ import annotations

import sys

from . import generated as prebuilt
from .bullet import add_arguments as add_bullet_arguments
from .bullet import bullet_options, resolve_inner_alias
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
from .progress import Phase, prepare_terminal_sets

COMMAND = "simulate"
HELP = "closed-loop simulation: summary table, optional JSON and PNG"


def add_parser(subparsers):
    """Register ``qpmpc simulate``."""
    from ..run.animate import add_animate_argument
    from ..run.factory import CONTROLLERS, PLANTS
    from ..run.scenarios import SCENARIOS

    p = subparsers.add_parser(
        COMMAND,
        help=HELP,
        description="Run a controller in closed loop on a scenario or a CSV reference. "
        "Defaults not written below come from the scenario (see `qpmpc scenarios`) or, for a "
        "CSV reference, from MPCConfig's defaults.",
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--scenario", help=f"one of: {', '.join(SCENARIOS)}")
    src.add_argument("--reference", metavar="FILE.csv", help="CSV with header t,x,y,theta,v,omega")
    add_strict_argument(p)
    p.add_argument(
        "--controller", default="mpc", help=f"one of: {', '.join(CONTROLLERS)} (default mpc)"
    )
    p.add_argument(
        "--plant",
        default="kinematic",
        help=f"one of: {', '.join(PLANTS)} (default kinematic; bullet builds the MPC with the "
        "Husky's Q = diag(2, 2, 0.5), docs/bullet.md; a --generated one keeps its own)",
    )
    prebuilt.add_argument(p)
    _add_controller_arguments(p)
    p.add_argument(
        "--json", metavar="OUT.json", help="write the run as JSON (docs/cli.md; default: none)"
    )
    p.add_argument(
        "--plot", metavar="OUT.png", help="write a figure of the run (matplotlib; default: none)"
    )
    p.add_argument("--no-progress", action="store_true", help="never show progress on stderr")
    add_dynamic_arguments(p)
    add_bullet_arguments(p)
    add_animate_argument(p)
    p.set_defaults(func=run)
    return p


def _add_controller_arguments(p) -> None:
    """The flags of the controller, its horizon, bounds and terminal ingredients."""
    # Imported here: `qpmpc --help` builds no subcommand parser and loads no numpy.
    from ..core.config import DEFAULT_LINEARIZATION
    from .flags import config_help, terminal_help

    p.add_argument("--terminal", default=None, help=terminal_help())
    p.add_argument(
        "--terminal-twists",
        default=None,
        help="where the certified terminal sets exist: 'reference' (the twists of this "
        "reference) or 'grid' (every twist of the input box; built once per configuration and "
        "cached) (default reference)",
    )
    p.add_argument(
        "--horizon",
        type=int_arg("--horizon"),
        help=config_help("--horizon", f"<= {MAX_HORIZON}"),
    )
    p.add_argument("--dt", type=float_arg("--dt"), help=config_help("--dt"))
    p.add_argument(
        "--duration",
        type=float_arg("--duration"),
        help=f"simulated time [s] (default: the scenario's, or the CSV's time span, at least "
        f"1 s; <= {MAX_STEPS} steps)",
    )
    p.add_argument(
        "--initial-pose",
        type=pose_arg,
        metavar="X,Y,THETA",
        help="robot start [m, m, rad] (default: the scenario's, or the CSV's first pose)",
    )
    p.add_argument("--v-max", type=float_arg("--v-max"), help=config_help("--v-max"))
    p.add_argument("--w-max", type=float_arg("--w-max"), help=config_help("--w-max"))
    p.add_argument(
        "--rescue",
        metavar="SOLVER",
        help="a qpsolvers solver (e.g. clarabel) that re-solves QPs OSQP cannot finish before "
        "the controller falls back (needs qpmpc[rescue]; milliseconds per rescue; default none)",
    )
    p.add_argument(
        "--linearization",
        choices=("reference", "previous"),
        help="where the MPC linearizes: the reference, or RTI around the shifted previous plan "
        "(cold start: the reference; within 0.05 %% of the NMPC's cost from large initial errors) "
        f"(default: {DEFAULT_LINEARIZATION})",
    )
    p.add_argument(
        "--nmpc-backend",
        choices=("casadi", "scipy"),
        help="NLP solver of --controller nmpc (default: casadi; scipy needs nothing extra)",
    )
    p.add_argument(
        "--no-terminal-cache",
        action="store_true",
        help="keep the certified terminal sets in memory only (default: also on disk)",
    )


def builder_options(args) -> dict:
    """Extra builder options from ``simulate`` flags (``options["mpc"]``: TrackingMPC keywords;
    ``--linearization`` goes into the config)."""
    mpc: dict = {}
    nmpc: dict = {}
    if args.nmpc_backend is not None:
        nmpc["backend"] = args.nmpc_backend
    resolve_inner_alias(args)
    dyn, bullet = dynamic_options(args), bullet_options(args)
    return {"mpc": mpc, "nmpc": nmpc, "dynamic": dyn, "bullet": bullet}


def _check_flags(args) -> None:
    """Choices and output paths, before anything is read or run."""
    from ..core.config import TERMINAL_PRESETS, TERMINAL_TWISTS
    from ..run.animate import animate_requested
    from ..run.factory import CONTROLLERS, PLANTS
    from ..run.scenarios import SCENARIOS

    choice("--controller", args.controller, CONTROLLERS)
    choice("--plant", args.plant, PLANTS)
    choice("--terminal", args.terminal, TERMINAL_PRESETS)
    choice("--terminal-twists", args.terminal_twists, TERMINAL_TWISTS)
    if args.scenario is not None and args.scenario not in SCENARIOS:
        raise CLIError(f"unknown scenario {args.scenario!r}; known: {', '.join(SCENARIOS)}")
    output_file("--json", args.json, (".json",))
    output_file("--plot", args.plot, (".png",))
    if args.plot:
        require_matplotlib()
    animate_requested(args)  # the --animate suffix and its packages, before the run


def _source(args) -> tuple:
    """``(reference, config kwargs, pose0, duration [s], label)`` of the scenario or CSV."""
    from ..run.scenarios import get_scenario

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


def _config(args, cfg_kw: dict):
    """The validated :class:`~qpmpc.core.config.MPCConfig` of the scenario and the flags."""
    from ..core.config import MPCConfig, SolverSettings

    for key in ("horizon", "dt", "v_max", "w_max"):
        val = getattr(args, key)
        if val is not None:
            cfg_kw[key] = val
    if args.rescue is not None:
        cfg_kw["solver"] = SolverSettings(rescue=args.rescue)
    if args.terminal_twists is not None:
        cfg_kw["terminal_twists"] = args.terminal_twists
    if args.linearization is not None:
        cfg_kw["linearization"] = args.linearization
    if args.terminal is not None:
        return MPCConfig.from_terminal(args.terminal, **cfg_kw)
    return MPCConfig(**cfg_kw)


def _build(args, config, reference, options: dict, t0: float, duration: float, project=None):
    """The plant, then the controller on the reference it must track on that plant (the
    Husky's tracked point for a reference of its base; terminal sets prepared with a progress
    bar)."""
    from ..run.factory import build_controller, build_plant
    from ..run.simulation import controller_reference

    with Phase(f"building the {args.plant} plant", enabled=not args.no_progress):
        plant = build_plant(args.plant, options)  # the Husky calibrates itself: seconds
    reference = controller_reference(reference, plant, config, t0, duration)
    if args.controller == "mpc":
        options["mpc"]["prepare_terminal"] = False  # done below, with a progress bar
    if project is not None:
        with Phase("loading the generated controller", enabled=not args.no_progress):
            return prebuilt.load_build(project, config, reference), plant
    controller = build_controller(args.controller, config, reference, options)
    use_store = getattr(getattr(controller, "terminal", None), "use_store", None)
    if args.no_terminal_cache and use_store is not None:
        use_store(None)
    prepare_terminal_sets(controller, reference, not args.no_progress)
    return controller, plant


def _write_outputs(args, result, config, title: str) -> None:
    from ..run.report import run_to_dict, write_json

    quiet = args.no_progress
    if args.json:
        doc = run_to_dict(
            result,
            scenario=args.scenario,
            reference_file=args.reference,
            controller=args.controller,
            plant=args.plant,
            horizon=config.horizon,
        )
        doc["config"] = config.to_dict()  # the whole description, linearization options too
        print(f"  wrote {write_json(doc, args.json)}")
    if args.plot:
        from ..run.plotting import plot_run

        with Phase(f"writing {args.plot}", enabled=not quiet):
            print(f"  wrote {plot_run(result, args.plot, title=title)}")
        if "wheel_speed" in result.extras:  # the Husky: wheel speeds, torques, slip
            from ..run.bullet_figures import plot_wheels

            with Phase("writing the wheel figure", enabled=not quiet):
                print(f"  wrote {plot_wheels(result, args.plot)}")


def run(args) -> int:
    """Run the simulation, print the summary, write the outputs; 0 on success."""
    from ..run.animate import animate_requested, recording
    from ..run.report import run_summary, terminal_warning
    from ..run.simulation import simulate

    _check_flags(args)
    project = prebuilt.open_build(args)
    options = builder_options(args)
    reference, cfg_kw, pose0, duration, label = _source(args)
    if args.plant == "bullet" and project is None:  # a prebuilt controller keeps its weights
        from ..plants.bullet_tuning import husky_config

        cfg_kw = husky_config(cfg_kw)
    config = _config(args, cfg_kw)
    if project is not None:
        config = prebuilt.check_build(project, config, args)
    if args.initial_pose is not None:
        pose0 = args.initial_pose
    if args.duration is not None:
        duration = args.duration
    inner_rate = None
    if args.plant == "dynamic":
        inner_rate = args.inner_rate or DEFAULT_INNER_RATE
    check_run_size(duration, config.dt, config.horizon, inner_rate)
    t_start = getattr(reference, "t_start", 0.0) if args.scenario is None else 0.0
    controller, plant = _build(args, config, reference, options, t_start, duration, project)
    controller = recording(controller, animate_requested(args))

    prog = Progress(f"{args.controller}", enabled=not args.no_progress)
    result = simulate(
        controller, reference, pose0, duration, plant=plant, t0=t_start, progress=prog
    )
    title = f"{label}: controller {args.controller}, plant {args.plant}"
    print(run_summary(result, f"{label}, controller {args.controller}, plant {args.plant}"))
    warning = terminal_warning(result.terminal)
    if warning:
        print(warning, file=sys.stderr)
    _write_outputs(args, result, config, title)
    if args.animate:
        frames = Progress(f"writing {args.animate} (frames)", enabled=not args.no_progress)
        print(f"  wrote {controller.animate(result, args.animate, title=title, progress=frames)}")
    return 0


__all__ = ["COMMAND", "HELP", "add_parser", "builder_options", "run"]

"""``qpmpc codegen``: write (and optionally build) the embedded-C controller of a scenario or a
CSV reference. Takes the controller flags of ``simulate``; bad arguments exit with code 2."""

from __future__ import annotations

from ..core.config import TERMINAL_PRESETS, MPCConfig
from .common import (
    CLIError,
    add_strict_argument,
    check_run_size,
    float_arg,
    int_arg,
    read_reference,
)


def add_parser(subparsers):
    """Register ``codegen``."""
    p = subparsers.add_parser(
        "codegen", help="generate the embedded-C controller (OSQP's solver + our step)"
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--scenario", help="scenario name (see `qpmpc scenarios`)")
    src.add_argument("--reference", metavar="FILE.csv", help="CSV with header t,x,y,theta,v,omega")
    add_strict_argument(p)
    p.add_argument("--terminal", default=None, help=f"one of: {', '.join(TERMINAL_PRESETS)}")
    p.add_argument("--horizon", type=int_arg("--horizon"))
    p.add_argument("--dt", type=float_arg("--dt"))
    p.add_argument("--v-max", type=float_arg("--v-max"))
    p.add_argument("--w-max", type=float_arg("--w-max"))
    p.add_argument("--duration", type=float_arg("--duration"),
                   help="run length [s] whose sample-time twists the tables cover")  # fmt: skip
    p.add_argument("--linearization", choices=("reference", "previous"), default="reference",
                   help="where the MPC linearizes: the reference, or RTI around the shifted "
                   "previous plan")  # fmt: skip
    p.add_argument("--osqp-parameters", choices=("auto", "matrices", "vectors"), default="auto",
                   help="OSQP's embedded mode: 'vectors' (fixed matrices, no factorization code) "
                   "fits a constant twist without terminal rows; auto picks")  # fmt: skip
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.add_argument("--prefix", default="qpmpc", help="C identifier prefixed to every symbol")
    p.add_argument("--build", action="store_true", help="also compile (shared library, driver)")
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    """Generate (and build) the project; print what was written."""
    from ..codegen import build, generate
    from ..codegen.generate import check_output_dir, check_prefix
    from ..mpc.controller import TrackingMPC
    from ..run.scenarios import SCENARIOS, get_scenario

    check_prefix(args.prefix)
    check_output_dir(args.out)
    if args.terminal is not None and args.terminal not in TERMINAL_PRESETS:
        raise CLIError(f"unknown terminal option {args.terminal!r}")
    if args.scenario is not None:
        if args.scenario not in SCENARIOS:
            raise CLIError(f"unknown scenario {args.scenario!r}; known: {', '.join(SCENARIOS)}")
        scen = get_scenario(args.scenario)
        reference, cfg_kw, duration = scen.reference(), dict(scen.config), scen.duration
    else:
        reference = read_reference(args.reference, args.strict)
        cfg_kw, duration = {}, max(reference.t_end - reference.t_start, 1.0)
    for key in ("horizon", "dt", "v_max", "w_max"):
        if getattr(args, key) is not None:
            cfg_kw[key] = getattr(args, key)
    cfg = (
        MPCConfig.from_terminal(args.terminal, **cfg_kw)
        if args.terminal is not None
        else MPCConfig(**cfg_kw)
    )
    if args.duration is not None:
        duration = args.duration
    check_run_size(duration, cfg.dt, cfg.horizon)
    mpc = TrackingMPC(cfg, reference, linearization=args.linearization)
    project = generate(
        mpc, args.out, prefix=args.prefix, duration=duration, parameters=args.osqp_parameters
    )
    print(
        f"generated {project.directory} (prefix {project.prefix}, OSQP "
        f"{project.manifest['osqp_parameters']}, digest {project.digest[:12]})"
    )
    if args.build:
        lib = build(project, driver=True)
        print(f"built {lib} and {project.driver}")
    return 0

"""``qpmpc codegen``: write (and optionally build) the embedded-C controller of a scenario or a
CSV reference. Takes the controller flags of ``simulate``; bad arguments exit with code 2."""

from __future__ import annotations

from .common import (
    CLIError,
    add_strict_argument,
    check_run_size,
    choice,
    float_arg,
    int_arg,
    read_reference,
)
from .progress import Phase, prepare_terminal_sets

COMMAND = "codegen"
HELP = "generate the embedded-C controller (OSQP's solver + our step)"


def add_parser(subparsers):
    """Register ``codegen``."""
    # Imported here: `qpmpc --help` builds no subcommand parser and loads no numpy.
    from ..core.config import DEFAULT_LINEARIZATION
    from ..run.scenarios import SCENARIOS
    from .flags import config_help, terminal_help

    p = subparsers.add_parser(
        COMMAND,
        help=HELP,
        description="Write a self-contained C99 project for the controller of a scenario or a "
        "CSV reference: OSQP's generated solver, our step (PREFIX_step.c/.h), the constant "
        "tables (models, certified terminal sets) and a build script; --build also compiles "
        "the shared library and the test driver. See docs/codegen.md.",
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--scenario", help=f"named scenario, one of: {', '.join(SCENARIOS)}")
    src.add_argument(
        "--reference", metavar="FILE.csv", help="CSV reference with header t,x,y,theta,v,omega"
    )
    add_strict_argument(p)
    p.add_argument("--terminal", default=None, help=terminal_help())
    p.add_argument(
        "--terminal-twists",
        default=None,
        help="where the tables have certified terminal sets: 'grid' (every twist of the input "
        "box, any path at run time) or 'reference' (the twists of this reference; smaller "
        "tables for a path known at generation) (default grid)",
    )
    p.add_argument("--horizon", type=int_arg("--horizon"), help=config_help("--horizon"))
    p.add_argument("--dt", type=float_arg("--dt"), help=config_help("--dt"))
    p.add_argument("--v-max", type=float_arg("--v-max"), help=config_help("--v-max"))
    p.add_argument("--w-max", type=float_arg("--w-max"), help=config_help("--w-max"))
    p.add_argument(
        "--duration",
        type=float_arg("--duration"),
        help="run length [s] whose sample-time twists the tables cover (default: the "
        "scenario's duration, or the CSV's time span, at least 1 s)",
    )
    p.add_argument(
        "--linearization",
        choices=("reference", "previous"),
        default="reference",
        help="where the MPC linearizes: the reference, or RTI around the shifted previous plan "
        f"(default reference; the Python default is {DEFAULT_LINEARIZATION}, which the "
        "generated C supports too: RTI costs the C step about +47 %% instructions on the circle)",
    )
    p.add_argument(
        "--osqp-parameters",
        choices=("auto", "matrices", "vectors"),
        default="auto",
        help="OSQP's embedded mode: 'vectors' (fixed matrices, no factorization code) fits a "
        "constant twist without terminal rows, 'matrices' updates them every step; auto picks "
        "vectors where it fits (default auto)",
    )
    p.add_argument(
        "--out",
        required=True,
        metavar="DIR",
        help="output directory of the C project (created if needed; its files are replaced)",
    )
    p.add_argument(
        "--prefix",
        default="qpmpc",
        help="C identifier prefixed to every symbol and file name (default qpmpc)",
    )
    p.add_argument(
        "--build",
        action="store_true",
        help="also compile the shared library and the test driver (system cc, -O2)",
    )
    _add_embedded_args(p)
    p.add_argument(
        "--no-progress",
        action="store_true",
        help="never show the progress bar of the terminal-set build",
    )
    p.set_defaults(func=run)
    return p


def _add_embedded_args(p) -> None:
    """``--max-iter``, ``--precision``, ``--firmware BOARD`` and ``--firmware-steps N``."""
    p.add_argument(
        "--max-iter",
        type=int_arg("--max-iter"),
        default=None,
        help="OSQP iterations per QP solve after which the C step falls back (its default; "
        "PREFIX_set_max_iter changes it at run time) (default: 96, derived from the measured "
        "iteration distribution, or the configuration's max_iter if smaller)",
    )
    p.add_argument(
        "--precision",
        choices=("double", "single"),
        default="double",
        help="real type of the generated C: 'single' writes float tables and float arithmetic "
        "(OSQP's float build) for FPUs without doubles, e.g. Cortex-M4F (default double)",
    )
    p.add_argument(
        "--firmware",
        metavar="BOARD",
        default=None,
        help="also write and build the bare-metal test firmware for QEMU's BOARD (mps2-an500: "
        "Cortex-M7, mps2-an386: Cortex-M4F; needs arm-none-eabi-gcc with newlib) into "
        "DIR/firmware and print its arm-none-eabi-size (default: no firmware)",
    )
    p.add_argument(
        "--firmware-steps",
        type=int_arg("--firmware-steps"),
        default=300,
        help="closed-loop steps of the firmware run (default 300)",
    )


def _terminal_twists(flag: str | None) -> str:
    """``--terminal-twists``, validated; the default is ``grid`` when the C generator emits the
    grid (``qpmpc.codegen.generate.TERMINAL_TWISTS``, it does), else ``reference``."""
    import importlib

    from ..core.config import TERMINAL_TWISTS

    generator = importlib.import_module("..codegen.generate", __package__)

    choice("--terminal-twists", flag, TERMINAL_TWISTS)
    supported = getattr(generator, "TERMINAL_TWISTS", ("reference",))
    if flag is None:
        return "grid" if "grid" in supported else "reference"
    if flag not in supported:
        raise CLIError(f"--terminal-twists {flag} is not supported by the C generator yet")
    return flag


def run(args) -> int:
    """Generate (and build) the project; print what was written."""
    from ..codegen import build, generate
    from ..codegen.generate import check_output_dir, check_prefix
    from ..core.config import TERMINAL_PRESETS, MPCConfig
    from ..mpc.controller import TrackingMPC
    from ..run.scenarios import SCENARIOS, get_scenario

    check_prefix(args.prefix)
    twists = _terminal_twists(args.terminal_twists)
    _check_firmware(args.firmware)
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
    cfg_kw["terminal_twists"] = twists
    cfg_kw["linearization"] = args.linearization
    cfg = (
        MPCConfig.from_terminal(args.terminal, **cfg_kw)
        if args.terminal is not None
        else MPCConfig(**cfg_kw)
    )
    if args.duration is not None:
        duration = args.duration
    check_run_size(duration, cfg.dt, cfg.horizon)
    mpc = TrackingMPC(cfg, reference, prepare_terminal=False)
    prepare_terminal_sets(mpc, reference, not args.no_progress)
    with Phase("generating the C project", enabled=not args.no_progress):
        project = generate(
            mpc,
            args.out,
            prefix=args.prefix,
            duration=duration,
            parameters=args.osqp_parameters,
            precision=args.precision,
            max_iter=args.max_iter,
        )
    print(
        f"generated {project.directory} (prefix {project.prefix}, OSQP "
        f"{project.manifest['osqp_parameters']}, iteration cap {project.manifest['max_iter']}, "
        f"digest {project.digest[:12]})"
    )
    if args.build:
        with Phase("compiling (library and driver)", enabled=not args.no_progress):
            lib = build(project, driver=True)
        print(f"built {lib} and {project.driver}")
    if args.firmware is not None:
        pose0 = scen.pose0 if args.scenario is not None else tuple(reference.at([0.0])[0, :3])
        _firmware(project, reference, args, pose0)
    return 0


def _check_firmware(board: str | None) -> None:
    """``--firmware BOARD``: a known board and its toolchain, before any work."""
    if board is None:
        return
    from ..codegen.firmware import BOARDS, arm_tools, missing_tools

    choice("--firmware", board, tuple(BOARDS))
    if arm_tools() is None:
        raise CLIError(f"--firmware: {missing_tools()}")


def _firmware(project, reference, args, pose0) -> None:
    """Write and build the firmware; print its size and how to run it."""
    import json

    from ..codegen.firmware import build_firmware, firmware_size, qemu_command, write_firmware

    with Phase("building the firmware", enabled=not args.no_progress):
        fw = write_firmware(project, reference, args.firmware_steps, pose0, board=args.firmware)
        build_firmware(fw)
    size = firmware_size(fw.elf)
    (fw.directory / "size.json").write_text(json.dumps(size, indent=2) + "\n")
    print(
        f"firmware {fw.elf} ({args.firmware}): flash {size['flash']} bytes (text {size['text']}, "
        f"data {size['data']}), RAM {size['ram_total']} bytes (data {size['data']}, bss "
        f"{size['bss']}, stack {size['stack']})"
    )
    print("run: " + " ".join(qemu_command(fw)))

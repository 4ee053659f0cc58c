"""The ``qpmpc`` command line. Bad arguments exit with code 2 and a one-line message.

Each subcommand lives in its own module listed in :data:`COMMANDS` (built in) or
:data:`EXTRA_COMMANDS` (plug-ins); a module exposes ``add_parser(subparsers)``, which registers
a parser with ``set_defaults(func=run)``, where ``run(args) -> int``. A listed module that is not
installed is skipped. Subcommand modules import their helpers from :mod:`qpmpc.cli.common`,
never from this module, so imports run one way.

Start-up: a module that also defines ``COMMAND`` (its name) and ``HELP`` (its one-line help)
and imports nothing heavy at module level is registered by name only unless it is the command
being run, so ``qpmpc --help`` loads no numpy, SciPy or OSQP (tests/test_cli_startup.py).
"""

from __future__ import annotations

import argparse
import importlib
import sys

from ..core.errors import QpmpcError
from .common import CLIError, Parser, Progress

#: Built-in subcommand modules, in the order ``--help`` lists them.
COMMANDS: list[str] = ["qpmpc.cli.scenarios", "qpmpc.cli.simulate"]
#: Further subcommand modules (``add_parser(subparsers)``); missing ones are skipped.
EXTRA_COMMANDS: list[str] = [
    "qpmpc.cli.paper",
    "qpmpc.cli.verify",
    "qpmpc.cli.codegen",
    "qpmpc.cli.sweep",
    "qpmpc.cli.bench",
]


def _register(sub, mod_name: str, command: str | None) -> None:
    """Register ``mod_name``'s subcommand: in full when it is ``command`` (or ``command`` is
    None), else by name and help only, when the module says both (``COMMAND``, ``HELP``)."""
    try:
        module = importlib.import_module(mod_name)
    except ModuleNotFoundError as exc:
        if exc.name == mod_name:  # a plug-in that is not there (yet): skip it
            return
        raise
    name, text = getattr(module, "COMMAND", None), getattr(module, "HELP", None)
    if command is None or name is None or text is None or name == command:
        module.add_parser(sub)
    else:  # listed in `qpmpc --help`; its own parser is built only when it runs
        sub.add_parser(name, help=text, add_help=False)


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The ``qpmpc`` parser with every registered subcommand (``command``: build only that
    subcommand's full parser, the others by name and help; ``None``: all in full)."""
    parser = Parser(prog="qpmpc", description="Linearized QP MPC for differential-drive tracking.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    sub.required = True
    for mod_name in COMMANDS + EXTRA_COMMANDS:
        _register(sub, mod_name, command)
    return parser


def _command_in(argv: list[str]) -> str:
    """The subcommand word of ``argv`` (the first word that is not an option), or ``""``."""
    return next((a for a in argv if not a.startswith("-")), "")


def _fail(message: str) -> int:
    text = " ".join(str(message).split())  # one line, whatever the message holds
    print(f"qpmpc: error: {text}", file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``qpmpc`` console script; returns the exit code."""
    try:
        argv = sys.argv[1:] if argv is None else list(argv)
        parser = build_parser(_command_in(argv))
        args = parser.parse_args(argv)
        return int(args.func(args) or 0)
    except (CLIError, QpmpcError) as exc:
        return _fail(str(exc))
    except OSError as exc:  # e.g. disk full or permissions while writing an output
        where = f" {exc.filename!r}" if exc.filename else ""
        return _fail(f"{exc.strerror or exc}{where}")
    except MemoryError:
        return _fail("out of memory (shorten the run: --duration, --horizon, --samples)")
    except KeyboardInterrupt:
        print("qpmpc: interrupted", file=sys.stderr)
        return 130


__all__ = ["COMMANDS", "EXTRA_COMMANDS", "CLIError", "Progress", "build_parser", "main"]

if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

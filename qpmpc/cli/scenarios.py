"""``qpmpc scenarios``: list the named scenarios, one ``name<TAB>description`` per line."""

from __future__ import annotations

COMMAND = "scenarios"
HELP = "list the named scenarios"


def add_parser(subparsers) -> None:
    """Register ``qpmpc scenarios``."""
    p = subparsers.add_parser(COMMAND, help=HELP, description="List the named scenarios.")
    p.set_defaults(func=run)


def run(args) -> int:
    """Print the scenarios."""
    from ..run.scenarios import SCENARIOS

    for s in SCENARIOS.values():
        print(f"{s.name}\t{s.description}")
    return 0


__all__ = ["COMMAND", "HELP", "add_parser", "run"]

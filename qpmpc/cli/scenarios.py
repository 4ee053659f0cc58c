"""``qpmpc scenarios``: list the named scenarios, one ``name<TAB>description`` per line."""

from __future__ import annotations

from ..run.scenarios import SCENARIOS


def add_parser(subparsers) -> None:
    """Register ``qpmpc scenarios``."""
    p = subparsers.add_parser("scenarios", help="list the named scenarios")
    p.set_defaults(func=run)


def run(args) -> int:
    """Print the scenarios."""
    for s in SCENARIOS.values():
        print(f"{s.name}\t{s.description}")
    return 0


__all__ = ["add_parser", "run"]

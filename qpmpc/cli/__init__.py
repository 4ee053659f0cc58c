"""The command line ``qpmpc``: one module per subcommand, shared helpers in ``common``.

May import: everything; nothing imports it.
"""

from .main import build_parser, main

__all__ = ["build_parser", "main"]

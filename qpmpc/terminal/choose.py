"""Which terminal provider a configuration asks for.

Above both :mod:`qpmpc.terminal.providers` and :mod:`qpmpc.terminal.grid_provider` (which builds
on the first), so that neither imports the other back; the grid modules load only when a config
asks for the grid.
"""

from __future__ import annotations

from ..core.config import MPCConfig
from ..core.errors import ConfigError
from .providers import (
    CertifiedTerminalProvider,
    PaperRegionProvider,
    TerminalProvider,
)


def make_terminal_provider(config: MPCConfig) -> TerminalProvider:
    """The provider for ``config.terminal_set`` (and ``config.terminal_twists``)."""
    if config.terminal_set == "none":
        return TerminalProvider(config)
    if config.terminal_set == "lqr":
        if config.terminal_twists == "grid":
            from .grid_provider import GridTerminalProvider

            return GridTerminalProvider(config)
        return CertifiedTerminalProvider(config)
    if config.terminal_set == "paper":
        return PaperRegionProvider(config)
    raise ConfigError(f"unknown terminal_set {config.terminal_set!r}")

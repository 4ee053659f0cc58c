"""Terminal ingredients of the MPC: cost ``V_f = p' P_f p`` and polyhedral set ``{H p <= h}``.

A :class:`TerminalProvider` hands the QP the ingredients for the reference twist at the horizon
end. It has a *fixed* number of rows ``n_rows`` so that the QP's sparsity never changes; a
provider with ``n_rows = 0`` imposes no terminal set.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import MPCConfig
from .errors import ConfigError
from .lqr import LQRCache


@dataclass
class TerminalIngredients:
    """``P_f (3, 3)``: terminal cost ``p' P_f p``; ``H (m, 3)``, ``h (m,)``: set ``H p <= h``;
    ``K (2, 3)`` or ``None``: local terminal law ``u_e = K p`` behind the set."""

    P_f: np.ndarray
    H: np.ndarray
    h: np.ndarray
    K: np.ndarray | None = None


class TerminalProvider:
    """Base provider: terminal cost from the config, no terminal set (``n_rows = 0``)."""

    n_rows: int = 0

    def __init__(self, config: MPCConfig) -> None:
        self.config = config
        self._empty_H = np.zeros((0, 3))
        self._empty_h = np.zeros(0)
        self._paper_Pf = 0.5 * np.eye(3)
        self._lqr = (
            LQRCache(config.dt, config.Q, config.P, v_floor=0.05 * config.v_max)
            if config.terminal_cost == "lqr"
            else None
        )

    def ingredients(
        self, v_r: float, w_r: float, p_hint: np.ndarray | None = None
    ) -> TerminalIngredients:
        """Ingredients for the twist ``(v_r, w_r)`` at the horizon end.

        ``p_hint (3,)`` is the shifted previous terminal state (providers whose set is a union of
        pieces choose the piece from it); may be ``None`` on the first step.
        """
        if self._lqr is not None:
            sol = self._lqr.get(v_r, w_r)
            return TerminalIngredients(sol.P_f, self._empty_H, self._empty_h, sol.K)
        return TerminalIngredients(self._paper_Pf, self._empty_H, self._empty_h, None)

    def reset(self) -> None:
        """Forget per-run state (e.g. the piece chosen last step)."""


def make_terminal_provider(config: MPCConfig) -> TerminalProvider:
    """The provider for ``config.terminal_set``."""
    if config.terminal_set == "none":
        return TerminalProvider(config)
    raise ConfigError(f"terminal_set {config.terminal_set!r} is not available yet")

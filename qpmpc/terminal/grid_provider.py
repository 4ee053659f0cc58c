"""``terminal_twists="grid"``: the certified-set provider backed by the grid over the input box.

Owns the choice of construction settings for the grid (:data:`GRID_SET_PARAMS`), the
process-wide grids and LQR tables, and :class:`GridTerminalProvider`: the same activation,
padding and report as :class:`~qpmpc.terminal.providers.CertifiedTerminalProvider` (it is one),
with the sets taken from a :class:`~qpmpc.terminal.grid.TerminalGrid` (every twist of the
covered box, whatever the reference) and the cost-only ingredients (no set: twist below
``GridParams.v_min_frac v_max``, beyond ``v_top``/``w_top``, or a cell without a set) from the
bilinear DARE table :class:`~qpmpc.model.lqr.LQRGrid` on the same box.
"""

from __future__ import annotations

import numpy as np

from ..core.config import MPCConfig
from ..model.lqr import LQRGrid
from .cell import SetParams
from .grid import TerminalGrid, mirror_symmetric
from .grid_layout import GridParams
from .providers import FROM_ENV, CertifiedTerminalProvider
from .store import TerminalSetStore

__all__ = ["GRID_SET_PARAMS", "GridTerminalProvider", "shared_grid", "shared_lqr_grid"]

#: Construction settings of the grid's sets (docs/terminal.md, "Grid", measured there): the
#: defaults except three. ``alpha = 2``: a set must hold for every twist of a cell, and with
#: the default 1.25 the decrease fails for cells a few hundredths of a rad/s wide; with 2 the
#: same cells certify with sets 10-100 times larger. ``tau_min = 0.5`` s: the shape polytope of
#: the closed loop's Euler map over 0.5 s has 9-17 rows instead of 40-64 for the same or a
#: larger certified volume. ``max_rows = 24``: every row costs the QP work in every ADMM
#: iteration and a table entry.
GRID_SET_PARAMS = SetParams(alpha=2.0, tau_min=0.5, max_rows=24)

_GRIDS: dict[tuple, TerminalGrid] = {}
_LQR: dict[tuple, LQRGrid] = {}


def _key(config: MPCConfig, *extra) -> tuple:
    c = config
    return (float(c.dt), c.Q.tobytes(), c.P.tobytes(), float(c.v_max), float(c.w_max), *extra)


def shared_grid(
    config: MPCConfig, params: SetParams, grid: GridParams, store: TerminalSetStore | None
) -> TerminalGrid:
    """The process-wide :class:`TerminalGrid` of these settings and store (not built yet)."""
    key = _key(config, params, grid, None if store is None else (str(store.root), store.version))
    g = _GRIDS.get(key)
    if g is None:
        c = config
        g = _GRIDS[key] = TerminalGrid(c.dt, c.Q, c.P, c.v_max, c.w_max, params, grid, store)
    return g


def shared_lqr_grid(config: MPCConfig, grid: GridParams) -> LQRGrid:
    """The process-wide :class:`LQRGrid` (gains and DARE costs) of this configuration."""
    mirror = grid.mirror and mirror_symmetric(config.Q, config.P)
    key = _key(config, grid.lqr_v_nodes, grid.lqr_w_nodes, mirror)
    t = _LQR.get(key)
    if t is None:
        c = config
        t = _LQR[key] = LQRGrid(
            c.dt, c.Q, c.P, c.v_max, c.w_max, grid.lqr_v_nodes, grid.lqr_w_nodes, mirror=mirror
        )
    return t


class GridTerminalProvider(CertifiedTerminalProvider):
    """Certified sets for every twist of the covered box (``config.terminal_twists="grid"``).

    ``params`` (default :data:`GRID_SET_PARAMS`) and ``grid`` (default :class:`GridParams`)
    fix the sets; ``store`` as for :class:`CertifiedTerminalProvider`. :meth:`prepare` builds
    (or loads) the whole grid whatever the twists; a lookup before that builds it too.
    ``fallback_lqr`` is the :class:`LQRGrid` whose ``P_f`` the cost-only ingredients use.
    """

    def __init__(
        self,
        config: MPCConfig,
        params: SetParams | None = None,
        grid: GridParams | None = None,
        activate_below: float = 0.5,
        deactivate_above: float = 2.0,
        store: TerminalSetStore | None | str = FROM_ENV,
    ) -> None:
        self.grid_params = grid or GridParams()
        super().__init__(config, params or GRID_SET_PARAMS, activate_below, deactivate_above, store)
        self.fallback_lqr = shared_lqr_grid(config, self.grid_params)
        # What the cost-only ingredients read (LQRGrid has LQRCache's get()).
        self._fallback = self.fallback_lqr  # type: ignore[assignment]

    def use_store(self, store: TerminalSetStore | None) -> None:
        """Take the grid of this configuration kept in ``store`` (``None``: memory only)."""
        self._grid = shared_grid(self.config, self.params, self.grid_params, store)
        # The base class reads the lookup/certified_sets/stats interface the grid shares.
        self.cache = self._grid  # type: ignore[assignment]
        self._last_twist = (np.nan, np.nan, None)

    @property
    def grid(self) -> TerminalGrid:
        """The :class:`TerminalGrid` the sets come from."""
        return self._grid

    @property
    def max_set_rows(self) -> int:
        """Most rows of any set of the grid (the terminal rows a QP must carry for any path)."""
        self._grid.build()
        return max((len(cs.h) for cs in self._grid.certified_sets()), default=0)

    def prepare(self, twists: np.ndarray | None = None, progress=None) -> None:
        """Build or load the whole grid (``twists`` are not needed: every twist is covered).
        ``progress(k, n)``, if given, is called after each cell."""
        self._grid.build(progress=progress)

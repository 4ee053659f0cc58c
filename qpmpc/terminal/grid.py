"""Certified terminal sets for every twist of the input box: the grid, built once and stored.

Owns the construction order and the refinement of the grid of :mod:`qpmpc.terminal.grid_layout`
and the lookup the provider calls. Every cell's set is made by
:func:`~qpmpc.terminal.search.build_certified_set` (certified for every twist of the cell's
box), warm-started from its neighbour in a fixed order (row by row from the slowest, column by
column from ``w = 0`` outwards; the previous column, else the same column of the row below), so
the grid does not depend on what was built before it. A coarse row with a cell that cannot be
certified is rebuilt at the next level (twice the sub-rows and columns) up to
``GridParams.max_level``; cells that still fail have no set (the provider then gives the
terminal cost alone and says so).

With ``GridParams.mirror`` and mirror-symmetric weights (``S Q S = Q``, ``S_u P S_u = P`` with
``S = diag(1, -1, -1)``, ``S_u = diag(1, -1)``) only the cells of ``w >= 0`` are built: the error
dynamics are invariant under ``(ye, the, w_r, w) -> -(ye, the, w_r, w)``, so the set of the
mirrored cell is ``{H S p <= h}`` with ``K S_u K S`` ... exactly (:func:`mirror_set`).

Cells are kept in the :class:`~qpmpc.terminal.store.TerminalSetStore` (one file per built cell,
keyed by the set configuration plus :class:`GridParams`), so the grid is built once per
configuration.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable

import numpy as np

from .cache import CacheStats
from .cell import CertifiedSet, SetParams, TwistCell
from .grid_layout import GridLayout, GridParams, GridRow
from .search import build_certified_set
from .store import SUBDIVIDED, TerminalSetStore

__all__ = ["TerminalGrid", "mirror_set", "mirror_symmetric"]

#: A warm-started set smaller than this fraction of its neighbour's box volume is also built
#: from scratch (:meth:`TerminalGrid._construct`).
COLD_RETRY_BELOW = 0.05

S3 = np.diag([1.0, -1.0, -1.0])
S2 = np.diag([1.0, -1.0])


def mirror_symmetric(Q: np.ndarray, P: np.ndarray) -> bool:
    """Whether the stage cost is invariant under the mirror ``(ye, the, w) -> -(ye, the, w)``."""
    Q, P = np.asarray(Q, float), np.asarray(P, float)
    return bool(np.array_equal(S3 @ Q @ S3, Q) and np.array_equal(S2 @ P @ S2, P))


def mirror_set(cs: CertifiedSet, cell: TwistCell) -> CertifiedSet:
    """The set of the mirrored twist cell ``cell`` (``w -> -w``): ``p -> S p``, ``K -> S_u K S``,
    ``P_f -> S P_f S``; volume, extent, scale and the rest unchanged."""
    return CertifiedSet(
        H=cs.H @ S3,
        h=cs.h.copy(),
        K=S2 @ cs.K @ S3,
        P_f=S3 @ cs.P_f @ S3,
        vertices=cs.vertices @ S3,
        cell=cell,
        scale=cs.scale,
        box=cs.box.copy(),
        lam=cs.lam,
        rho=cs.rho,
        volume=cs.volume,
        extent=cs.extent.copy(),
        build_time_s=0.0,
        checked=cs.checked,
        tau=cs.tau,
    )


Progress = Callable[[int, int], None]


class TerminalGrid:
    """The certified sets of every cell of the grid for one configuration.

    ``dt`` [s]; ``Q (3, 3)``, ``P (2, 2)``; ``v_max`` [m/s], ``w_max`` [rad/s]; ``params``: the
    set construction (:class:`SetParams`), ``grid``: the resolution (:class:`GridParams`);
    ``store``: where built cells are kept (``None``: memory only). Nothing is built until
    :meth:`build` (or the first :meth:`lookup`).

    After :meth:`build`: :attr:`layout` (levels set), :attr:`entries` ``{(level, fine row,
    column): CertifiedSet | None}`` for every cell of the final grid (both signs of ``w``),
    :attr:`stats` (a :class:`CacheStats`: ``builds``, ``disk_loaded``, ``uncertified`` ...).
    """

    def __init__(
        self,
        dt: float,
        Q: np.ndarray,
        P: np.ndarray,
        v_max: float,
        w_max: float,
        params: SetParams | None = None,
        grid: GridParams | None = None,
        store: TerminalSetStore | None = None,
    ) -> None:
        self.dt, self.Q, self.P = float(dt), np.asarray(Q, float), np.asarray(P, float)
        self.v_max, self.w_max = float(v_max), float(w_max)
        self.params = params or SetParams()
        self.grid = grid or GridParams()
        self.store = store
        self.mirrored = self.grid.mirror and mirror_symmetric(self.Q, self.P)
        base = TerminalSetStore.config_key(dt, Q, P, v_max, w_max, self.params)
        self._config = json.dumps(
            {"sets": json.loads(base), "grid": self.grid.key(), "mirrored": self.mirrored},
            sort_keys=True,
            separators=(",", ":"),
        )
        self.layout = GridLayout(v_max, w_max, self.grid)
        self.entries: dict[tuple[int, int, int], CertifiedSet | None] = {}
        self.stats = CacheStats()
        self.built = False
        self.build_time_s = 0.0

    # ------------------------------------------------------------------ build
    def planned_cells(self) -> int:
        """Cells to resolve at level 0 (the count the progress callback starts from)."""
        return sum(self._count(i, 0) for i in range(self.layout.n_coarse))

    def _count(self, coarse: int, level: int) -> int:
        """Cells built for coarse row ``coarse`` at ``level``."""
        n = sum(r.n_half for r in self.layout.rows(coarse, level))
        return n if self.mirrored else 2 * n

    def build(self, progress: Progress | None = None) -> TerminalGrid:
        """Resolve every cell (disk, else construction); idempotent. ``progress(k, n)`` after
        each cell (``n`` grows when a row is refined)."""
        if self.built:
            return self
        t0 = time.perf_counter()
        total = [self.planned_cells(), 0]
        below: dict[int, CertifiedSet] = {}  # column -> set of the row below (warm starts)
        for i in range(self.layout.n_coarse):
            for level in range(self.grid.max_level + 1):
                if level > 0:  # the cells of the refined row come on top
                    total[0] += self._count(i, level)
                ok, got, boxes = self._build_coarse_row(i, level, below, progress, total)
                if ok or level == self.grid.max_level:
                    self.layout.set_level(i, level)
                    self.entries.update(got)
                    below = boxes
                    break
        self.built = True
        self.build_time_s = time.perf_counter() - t0
        return self

    def _columns(self, row: GridRow) -> list[int]:
        half = list(range(row.n_half))
        if self.mirrored:
            return half
        return [c for j in half for c in (j, -1 - j)]

    def _build_coarse_row(self, i, level, below, progress, total):
        """Resolve the cells of coarse row ``i`` at ``level``; ``(all certified, entries,
        sets of its top sub-row by column)``."""
        got: dict[tuple[int, int, int], CertifiedSet | None] = {}
        ok = True
        last = level == self.grid.max_level
        boxes: dict[int, CertifiedSet] = {}
        for row in self.layout.rows(i, level):
            boxes = {}
            prev = None
            for col in self._columns(row):
                key = (level, row.index, col)
                near = prev if prev is not None else below.get(col)
                cs = self._resolve(key, self.layout.cell(row, col), near, last)
                got[key] = cs
                if self.mirrored:
                    mcol = -1 - col
                    mcell = self.layout.cell(row, mcol)
                    got[(level, row.index, mcol)] = None if cs is None else mirror_set(cs, mcell)
                if cs is None:
                    ok = False
                else:
                    boxes[col] = cs
                    if col >= 0:
                        prev = cs
                total[1] += 1
                if progress is not None:
                    progress(total[1], max(total))
            below = boxes
        return ok, got, boxes

    def _resolve(self, key, cell: TwistCell, near, last: bool) -> CertifiedSet | None:
        """One cell from the store, else built (and saved)."""
        st = self.stats
        st.lookups += 1
        if self.store is not None:
            status, entry = self.store.load(self._config, key, cell, self.params.max_rows)
            if status == "hit":
                st.disk_loaded += 1
                st.levels[key[0]] = st.levels.get(key[0], 0) + 1
                return entry if isinstance(entry, CertifiedSet) else None
            if status.startswith("rejected:"):
                reason = status.split(":", 1)[1]
                st.disk_rejected[reason] = st.disk_rejected.get(reason, 0) + 1
        t0 = time.perf_counter()
        cs = self._construct(cell, near)
        el = time.perf_counter() - t0
        st.builds += 1
        st.build_time_s += el
        st.max_build_time_s = max(st.max_build_time_s, el)
        st.levels[key[0]] = st.levels.get(key[0], 0) + 1
        if cs is None and last:
            st.uncertified += 1
        if self.store is not None:
            entry = cs if cs is not None else (None if last else SUBDIVIDED)
            if self.store.save(self._config, key, entry):
                st.disk_saved += 1
            else:
                st.disk_errors += 1
        return cs

    def _construct(self, cell: TwistCell, near: CertifiedSet | None) -> CertifiedSet | None:
        """The set of ``cell``: warm-started from the box of its neighbour ``near``, and also
        from scratch when that fails or gives less than :data:`COLD_RETRY_BELOW` of the
        neighbour's volume; the larger of the two (the warm search is local and, across a cell edge,
        can stall in a poor optimum: sets of 1e-9 m^2 rad next to 1e-3 were seen)."""
        args = (cell, self.dt, self.Q, self.P, self.v_max, self.w_max, self.params)
        if near is None:
            return build_certified_set(*args)
        warm = build_certified_set(*args, box0=near.box)
        if warm is not None and warm.volume >= COLD_RETRY_BELOW * near.volume:
            return warm
        cold = build_certified_set(*args)
        if warm is None or (cold is not None and cold.volume > warm.volume):
            return cold
        return warm

    # ------------------------------------------------------------------ lookup
    def lookup(self, v_r: float, w_r: float) -> CertifiedSet | None:
        """The set certified for the cell of ``(v_r, w_r)`` [m/s, rad/s]; ``None`` outside the
        covered box or in a cell without a set. Builds the grid on first use."""
        if not self.built:
            self.build()
        hit = self.layout.index(float(v_r), float(w_r))
        if hit is None:
            return None
        row, col = hit
        return self.entries.get((row.level, row.index, col))

    def certified_sets(self) -> list[CertifiedSet]:
        """Every certified set of the grid (both signs of ``w``)."""
        return [e for e in self.entries.values() if e is not None]

    def cells(self) -> dict[tuple[int, int, int], CertifiedSet]:
        """``{(level, fine row, column): set}`` of every certified cell."""
        return {k: e for k, e in self.entries.items() if e is not None}

    def final_cells(self) -> list[tuple[tuple[int, int, int], TwistCell, CertifiedSet | None]]:
        """``(key, cell box, set or None)`` of every cell of the final grid, in table order
        (coarse rows from the slowest, sub-rows, columns from ``-w_max`` to ``w_max``)."""
        out = []
        for i in range(self.layout.n_coarse):
            for row in self.layout.rows(i):
                for col in range(-row.n_half, row.n_half):
                    key = (row.level, row.index, col)
                    out.append((key, self.layout.cell(row, col), self.entries.get(key)))
        return out

"""In-memory cache of certified terminal sets on a grid of reference-twist cells.

Owns the cell keying (which cell a twist falls in, how a cell that cannot be certified is split),
the build-on-first-use policy, the process-wide caches shared by controllers with the same
settings, and the counters a run report needs. Persistence is delegated to an explicit
:class:`~qpmpc.terminal.store.TerminalSetStore` passed in (``None``: memory only); a cell is
looked for in memory, then on disk, then built by :func:`~qpmpc.terminal.search.
build_certified_set` and written back.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from .cell import CertifiedSet, SetParams, TwistCell
from .search import build_certified_set
from .store import SUBDIVIDED, TerminalSetStore

__all__ = ["CacheStats", "CertifiedSetCache", "shared_builds", "shared_cache"]


@dataclass
class CacheStats:
    """Counters of a :class:`CertifiedSetCache`.

    ``lookups``; ``builds``: cells constructed in this process (certified or not);
    ``uncertified``: cells that failed at the finest level; ``build_time_s``,
    ``max_build_time_s`` [s]; ``levels``: cells resolved per subdivision level;
    ``disk_loaded``: cells read from the store; ``disk_rejected``: files ignored and rebuilt,
    by reason (``corrupt``, ``key``, ``version``, ``invalid``); ``disk_saved``; ``disk_errors``:
    writes that failed (the cell is kept in memory only).
    """

    lookups: int = 0
    builds: int = 0
    uncertified: int = 0
    build_time_s: float = 0.0
    max_build_time_s: float = 0.0
    levels: dict = field(default_factory=dict)
    disk_loaded: int = 0
    disk_rejected: dict = field(default_factory=dict)
    disk_saved: int = 0
    disk_errors: int = 0


class CertifiedSetCache:
    """Certified sets on a grid of twist cells, built (or loaded) on first use and kept.

    Level-0 cells are ``[e^(i D), e^((i+1) D)]`` in ``v`` (``D = v_log_step``) times
    ``[j dw, (j+1) dw]`` in ``w`` with ``dw = w_step_rel * v_lo`` (slow references have slower
    closed loops and need narrower ``w`` cells). A cell that cannot be certified is split into
    four halves, up to ``max_level`` times. A set is certified for *every* twist of its cell.

    Parameters
    ----------
    dt : float
        Sample time [s].
    Q, P : ndarray
        Stage weights ``(3, 3)`` and ``(2, 2)``.
    v_max, w_max : float
        Input bounds [m/s], [rad/s].
    params : SetParams, optional
        Construction tuning.
    store : TerminalSetStore, optional
        On-disk store to read cells from and write them to; ``None`` keeps them in memory only.
    """

    def __init__(
        self,
        dt: float,
        Q: np.ndarray,
        P: np.ndarray,
        v_max: float,
        w_max: float,
        params: SetParams | None = None,
        store: TerminalSetStore | None = None,
    ) -> None:
        self.dt, self.Q, self.P = float(dt), np.asarray(Q, float), np.asarray(P, float)
        self.v_max, self.w_max = float(v_max), float(w_max)
        self.params = params or SetParams()
        self.store = store
        self._config = TerminalSetStore.config_key(dt, Q, P, v_max, w_max, self.params)
        self._cells: dict[tuple[int, int, int], object] = {}
        self.stats = CacheStats()

    def _key(self, v: float, w: float, level: int) -> tuple[int, int, int]:
        """Cell index ``(level, i, j)`` of the twist ``(v, w)`` (``v > 0``)."""
        D = self.params.v_log_step
        lv = math.log(v)
        dw = self.params.w_step_rel * math.exp(math.floor(lv / D) * D) / (1 << level)
        return (level, math.floor(lv * (1 << level) / D), math.floor(w / dw))

    def cell(self, key: tuple[int, int, int]) -> TwistCell:
        """The twist box of cell ``key``."""
        level, i, j = key
        D = self.params.v_log_step
        Dl = D / (1 << level)
        i0 = math.floor(i / (1 << level))  # the level-0 cell that contains this one
        dw = self.params.w_step_rel * math.exp(i0 * D) / (1 << level)
        return TwistCell(math.exp(i * Dl), math.exp((i + 1) * Dl), j * dw, (j + 1) * dw)

    def lookup(self, v_r: float, w_r: float) -> CertifiedSet | None:
        """The set certified for a cell containing ``(v_r, w_r)``; ``None`` if there is none."""
        self.stats.lookups += 1
        prm = self.params
        if not (prm.v_min <= v_r < self.v_max and abs(w_r) < self.w_max):
            return None
        # The keys of :meth:`_key` for every level, with the level-independent part done once
        # (the same expressions, evaluated in the same order).
        D = prm.v_log_step
        lv = math.log(v_r)
        dw0 = prm.w_step_rel * math.exp(math.floor(lv / D) * D)
        cells = self._cells
        for level in range(prm.max_level + 1):
            scale = 1 << level
            key = (level, math.floor(lv * scale / D), math.floor(w_r / (dw0 / scale)))
            entry = cells.get(key, self)  # ``self`` marks "not resolved yet"
            if entry is self:
                entry = self._resolve(key)
            if entry is SUBDIVIDED:
                continue
            return entry  # type: ignore[return-value]
        return None

    _NEAR = sorted(
        ((di, dj) for di in range(-2, 3) for dj in range(-2, 3) if (di, dj) != (0, 0)),
        key=lambda d: d[0] ** 2 + d[1] ** 2,
    )

    def _neighbour_box(self, key: tuple[int, int, int]) -> np.ndarray | None:
        """Box of the nearest certified cell of the same level (two cells around at most)."""
        lv, i, j = key
        for di, dj in self._NEAR:
            e = self._cells.get((lv, i + di, j + dj))
            if isinstance(e, CertifiedSet):
                return e.box
        return None

    def _resolve(self, key: tuple[int, int, int]) -> object:
        """Entry of ``key`` from the store, else built (and saved); kept in memory."""
        cell, st = self.cell(key), self.stats
        if self.store is not None:
            status, entry = self.store.load(self._config, key, cell, self.params.max_rows)
            if status == "hit":
                st.disk_loaded += 1
                st.levels[key[0]] = st.levels.get(key[0], 0) + 1
                self._cells[key] = entry
                return entry
            if status.startswith("rejected:"):
                reason = status.split(":", 1)[1]
                st.disk_rejected[reason] = st.disk_rejected.get(reason, 0) + 1
        entry = self._build(key, cell)
        if self.store is not None:
            if self.store.save(self._config, key, entry):
                st.disk_saved += 1
            else:
                st.disk_errors += 1
        return entry

    def _build(self, key: tuple[int, int, int], cell: TwistCell) -> object:
        t0 = time.perf_counter()
        cs = build_certified_set(
            cell,
            self.dt,
            self.Q,
            self.P,
            self.v_max,
            self.w_max,
            self.params,
            box0=self._neighbour_box(key),
        )
        dt_build = time.perf_counter() - t0
        st = self.stats
        st.builds += 1
        st.build_time_s += dt_build
        st.max_build_time_s = max(st.max_build_time_s, dt_build)
        st.levels[key[0]] = st.levels.get(key[0], 0) + 1
        if cs is None:
            if key[0] < self.params.max_level:
                entry: object = SUBDIVIDED
            else:
                st.uncertified += 1
                entry = None
        else:
            entry = cs
        self._cells[key] = entry
        return entry

    def certified_sets(self) -> list[CertifiedSet]:
        """All certified sets resolved so far (built or loaded)."""
        return [e for e in self._cells.values() if isinstance(e, CertifiedSet)]

    def cells(self) -> dict[tuple[int, int, int], CertifiedSet]:
        """``{cell key (level, i, j): set}`` of every certified cell resolved so far."""
        return {k: e for k, e in self._cells.items() if isinstance(e, CertifiedSet)}


_SHARED: dict[tuple, CertifiedSetCache] = {}


def shared_cache(
    dt: float,
    Q: np.ndarray,
    P: np.ndarray,
    v_max: float,
    w_max: float,
    params: SetParams | None = None,
    store: TerminalSetStore | None = None,
) -> CertifiedSetCache:
    """A process-wide :class:`CertifiedSetCache` for these settings and store (controllers with
    the same weights, bounds and sample time share their sets)."""
    prm = params or SetParams()
    key = (
        float(dt),
        np.asarray(Q, float).tobytes(),
        np.asarray(P, float).tobytes(),
        float(v_max),
        float(w_max),
        prm,
        None if store is None else (str(store.root), store.version),
    )
    c = _SHARED.get(key)
    if c is None:
        c = _SHARED[key] = CertifiedSetCache(dt, Q, P, v_max, w_max, prm, store)
    return c


def shared_builds() -> int:
    """Cells built (certified or not) in this process by every cache of :func:`shared_cache`
    (cells loaded from the on-disk store are not builds)."""
    return sum(c.stats.builds for c in _SHARED.values())

"""Constant tables of the generated C controller, taken from a configured TrackingMPC.

Terminal ingredients: the certified cells that the controller's terminal provider built (keyed
like :meth:`~qpmpc.terminal.cache.CertifiedSetCache.lookup`: per level a cell is a set, "no
set", or subdivided), the DARE terminal cost on the twists the reference visits (rounded like
:class:`~qpmpc.model.lqr.LQRCache`), and the LQR gain of the fallback law on the same twists.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..model.lqr import LQRCache
from ..mpc.layout import fill_rows
from ..mpc.layout import terminal_cost_entries as hess_entries  # the one formula

SUBDIVIDED = -1  # cell split into finer ones
NO_SET = -2  # finest cell without a certified set


@dataclass
class TwistTable:
    """``keys (n, 2)`` int: twist rounded to ``resolution``; ``values (n, k)`` float; sorted."""

    resolution: float
    keys: np.ndarray
    values: np.ndarray


@dataclass
class CellTables:
    """Certified cells: ``keys (n, 3)`` (level, i, j) sorted, ``entry (n,)`` (set index,
    :data:`SUBDIVIDED` or :data:`NO_SET`); per set ``H (s, m, 3)``, ``h (s, m)`` filled to the
    QP's ``m`` rows by repeating the set's own (as the Python QP does:
    :meth:`~qpmpc.mpc.layout.QPLayout.padded_rows`), ``Hh (s, m, 3)`` = ``H / h`` (gauge rows,
    the first ``rows`` count), ``rows (s,)``, ``pf (s, 6)``."""

    keys: np.ndarray
    entry: np.ndarray
    H: np.ndarray
    h: np.ndarray
    Hh: np.ndarray
    rows: np.ndarray
    pf: np.ndarray
    params: Any = None
    sets: list = field(default_factory=list)


def twist_grid(mpc, duration: float | None) -> np.ndarray:
    """Twists ``(K, 2)`` the controller meets: with ``duration`` [s], those at every sample
    time and horizon end of a run of that length from ``t = 0``; without, the reference's
    twist samples (its whole span or period)."""
    ref, cfg = mpc.reference, mpc.config
    if duration is not None:
        k = int(np.ceil(duration / cfg.dt)) + cfg.horizon + 2
        return ref.at(cfg.dt * np.arange(k))[:, 3:5]
    return np.asarray(ref.twist_samples(), float).reshape(-1, 2)


def sample_time_twists(mpc, duration: float | None, limit: int = 400) -> np.ndarray:
    """Twists ``(K, 2)`` at the sample times of a run of ``duration`` [s] (the fallback law's
    twists); without a duration, every ``max(1, n // limit)``-th of the reference's ``n`` twist
    samples (all of them up to ``limit``, else between ``limit`` and ``2 limit - 1``)."""
    ref, cfg = mpc.reference, mpc.config
    if duration is not None:
        return ref.at(cfg.dt * np.arange(int(np.ceil(duration / cfg.dt)) + 1))[:, 3:5]
    tw = np.asarray(ref.twist_samples(), float).reshape(-1, 2)
    return tw[:: max(1, len(tw) // limit)]


def lqr_table(cache: LQRCache, twists: np.ndarray, what: str) -> TwistTable:
    """``what = "K"`` (gain, 6 values row-major) or ``"P_f"`` (6 Hessian entries) for every
    rounded twist; values from ``cache`` itself, so they equal what Python uses."""
    res = cache.resolution
    keys = np.unique(np.round(twists / res).astype(np.int64), axis=0)
    vals = []
    for kv, kw in keys:
        sol = cache.get(kv * res, kw * res)
        vals.append(sol.K.reshape(-1) if what == "K" else hess_entries(sol.P_f))
    return TwistTable(res, keys, np.array(vals).reshape(len(keys), 6))


def cell_tables(
    provider, twists: np.ndarray, terminal_cost: str, m: int | None = None, slots: bool = False
) -> CellTables:
    """Tables of the certified cells that ``provider`` (a CertifiedTerminalProvider) resolves
    for ``twists``, rows filled to ``m`` (default: the most rows of a tabulated set; with
    ``slots``, the QP's ``m`` terminal rows are slot rows: filled to the larger of the two);
    ``P_f`` per set is the set's own (``terminal_cost="lqr"``) or ``I/2``."""
    cache = provider.cache
    prm = cache.params
    entries: dict[tuple[int, int, int], int] = {}
    sets: list = []
    index: dict[int, int] = {}
    for v, w in np.unique(np.asarray(twists, float), axis=0):
        v, w = float(v), float(w)
        if not (prm.v_min <= v < cache.v_max and abs(w) < cache.w_max):
            continue
        cs = cache.lookup(v, w)
        cells = cache.cells()
        final = prm.max_level
        if cs is not None:
            final = next(
                lv for lv in range(prm.max_level + 1) if cells.get(cache._key(v, w, lv)) is cs
            )
            if id(cs) not in index:
                index[id(cs)] = len(sets)
                sets.append(cs)
        for lv in range(final):
            entries[cache._key(v, w, lv)] = SUBDIVIDED
        entries[cache._key(v, w, final)] = index[id(cs)] if cs is not None else NO_SET
    keys = np.array(sorted(entries), dtype=np.int64).reshape(-1, 3)
    entry = np.array([entries[tuple(k)] for k in keys], dtype=np.int64)
    most = max((len(cs.h) for cs in sets), default=0)
    m = most if m is None else max(int(m), most) if slots else int(m)
    if m < most:
        raise ValueError(f"a tabulated set has {most} rows, more than the QP's {m}")
    s = max(len(sets), 1)
    width = max(m, 1)
    H = np.zeros((s, width, 3))
    h = np.ones((s, width))
    Hh = np.zeros((s, width, 3))
    rows = np.zeros(s, dtype=np.int64)
    pf = np.tile(hess_entries(0.5 * np.eye(3)), (s, 1))
    for i, cs in enumerate(sets):
        r = len(cs.h)
        fill = fill_rows(r, m)
        H[i, :m], h[i, :m] = cs.H[fill], cs.h[fill]
        Hh[i, :r] = cs.H / cs.h[:, None]
        rows[i] = r
        if terminal_cost == "lqr":
            pf[i] = hess_entries(cs.P_f)
    return CellTables(keys, entry, H, h, Hh, rows, pf, prm, sets)

"""The cells of the terminal-set grid over the input box: axis maps and arithmetic cell index.

Owns the geometry only (no construction): which twist cell a reference twist falls in, computed
with a few ``log``/``asinh`` and one ``floor`` per axis (no search), and the box of each cell.

*Axes.* Rows are uniform in ``g(v) = ln(v / (v_max - v))`` between ``v_lo = v_min_frac v_max``
and ``v_hi = v_top v_max`` (geometric in ``v`` for slow twists, geometric in the headroom
``v_max - v`` near the bound, where the law's room, hence a set's extent, shrinks with it).
A row ``r`` (speeds ``[a_r, b_r]``) has columns uniform in
``eta_r(w) = sign(w) [asinh(|w| / a_r) + ln(w_max / (w_max - |w|))]`` over
``|w| <= w_top w_max``: about ``a_r`` wide at ``w = 0`` (a slow reference needs narrow cells in
``w`` there), proportional to ``|w|`` further out and to the headroom ``w_max - |w|`` near the
bound. The column count per row is even, so ``w = 0`` is an edge and the cells of ``w < 0`` are
the mirror images of those of ``w >= 0`` (``j -> n - 1 - j``).

*Refinement.* A coarse row ``i`` at level ``L`` is split into ``2^L`` sub-rows (uniform in
``g``) with ``2^L`` times the columns; the level is chosen per coarse row by the construction
(:mod:`qpmpc.terminal.grid`). The index of a twist stays arithmetic: coarse row, then sub-row,
then column.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from ..core.errors import ConfigError
from .cell import TwistCell

__all__ = ["GridLayout", "GridParams", "GridRow", "eta", "g_speed"]

#: Each cell box is widened by this much [m/s, rad/s] on every side before it is certified, so
#: that a twist on an edge that the forward maps put in the neighbouring cell by rounding is
#: still inside the certified box.
EDGE_PAD = 1e-9


@dataclass(frozen=True)
class GridParams:
    """Resolution of the grid (part of the disk key of its cells).

    ``v_min_frac``: no cells below ``v_min_frac v_max`` (the linearization loses
    controllability as ``v_r -> 0`` and the law's room ``v >= 0`` with it); ``v_top``,
    ``w_top``: cells up to ``v_top v_max`` and ``|w| <= w_top w_max`` (no set can keep the law
    inside ``U`` with the twist on the bound); ``row_step``: row height in ``g``;
    ``col_step``: column width in ``eta``; ``max_level``: how often a coarse row with a cell that
    cannot be certified is refined; ``mirror``: build the cells of ``w >= 0`` only and mirror
    them when ``Q`` and ``P`` allow it (no ``xe``-``ye``, ``xe``-``the`` or ``v``-``w``
    coupling); ``lqr_v_nodes``, ``lqr_w_nodes``: nodes of the LQR/DARE tables
    (:class:`~qpmpc.model.lqr.LQRGrid`) on ``v >= 0.05 v_max`` and ``w >= 0``.
    """

    v_min_frac: float = 0.1
    v_top: float = 0.98
    w_top: float = 0.98
    row_step: float = 0.8
    col_step: float = 1.0
    max_level: int = 2
    mirror: bool = True
    lqr_v_nodes: int = 8
    lqr_w_nodes: int = 8

    def __post_init__(self) -> None:
        for name in ("v_min_frac", "v_top", "w_top", "row_step", "col_step"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError(f"GridParams.{name} must be a finite number, got {v!r}")
            if v <= 0:
                raise ConfigError(f"GridParams.{name} must be > 0, got {v!r}")
        if not (self.v_min_frac < self.v_top < 1.0 and self.w_top < 1.0):
            raise ConfigError(
                "GridParams needs 0 < v_min_frac < v_top < 1 and 0 < w_top < 1, got "
                f"{self.v_min_frac!r}, {self.v_top!r}, {self.w_top!r}"
            )
        for name, lo in (("max_level", 0), ("lqr_v_nodes", 2), ("lqr_w_nodes", 2)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise ConfigError(f"GridParams.{name} must be an integer >= {lo}, got {v!r}")
        if not isinstance(self.mirror, bool):
            raise ConfigError(f"GridParams.mirror must be True or False, got {self.mirror!r}")

    def key(self) -> dict:
        """Exact text of every field a set depends on (for the disk key; not the LQR nodes)."""
        return {k: repr(v) for k, v in asdict(self).items() if not k.startswith("lqr_")}


def g_speed(v, v_max: float):
    """Row coordinate ``ln(v / (v_max - v))`` of speeds ``0 < v < v_max``."""
    return np.log(v) - np.log(v_max - v)


def eta(w, scale: float, w_max: float):
    """Column coordinate of turn rates ``|w| < w_max`` for the row scale ``scale`` [m/s]:
    ``sign(w) [asinh(|w| / scale) + ln(w_max / (w_max - |w|))]`` (odd, increasing)."""
    a = np.abs(w)
    return np.sign(w) * (np.arcsinh(a / scale) + np.log(w_max) - np.log(w_max - a))


def _eta_inverse(y: float, scale: float, w_max: float) -> float:
    """``w >= 0`` with ``eta(w) = y >= 0`` (bisection to rounding)."""
    lo, hi = 0.0, w_max
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid in (lo, hi):
            break
        if float(eta(mid, scale, w_max)) < y:
            lo = mid
        else:
            hi = mid
    return lo


@dataclass(frozen=True)
class GridRow:
    """One (sub-)row: speeds ``[v_lo, v_hi]`` [m/s], column scale ``scale`` [m/s] (its
    ``v_lo``), ``n_half`` columns on ``w >= 0`` of width ``col_step`` in ``eta``, edges
    ``w_edges (n_half + 1,)`` [rad/s] from 0 to ``w_top w_max``."""

    level: int
    index: int
    v_lo: float
    v_hi: float
    scale: float
    n_half: int
    col_step: float
    w_edges: np.ndarray


class GridLayout:
    """The cell geometry for bounds ``v_max`` [m/s], ``w_max`` [rad/s] and ``params``.

    ``n_coarse`` coarse rows of height ``row_step_exact`` in ``g`` from ``g_lo``; per coarse
    row a refinement level (:meth:`set_level`, 0 until told). :meth:`index` maps a twist to
    ``(level, fine row, column)`` with ``column`` in ``[-n_half, n_half)`` (negative: ``w <
    0``), or ``None`` outside the covered box.
    """

    def __init__(self, v_max: float, w_max: float, params: GridParams) -> None:
        self.v_max, self.w_max, self.params = float(v_max), float(w_max), params
        self.v_lo = params.v_min_frac * self.v_max
        self.v_hi = params.v_top * self.v_max
        self.w_hi = params.w_top * self.w_max
        self.g_lo = float(g_speed(self.v_lo, self.v_max))
        g_hi = float(g_speed(self.v_hi, self.v_max))
        self.n_coarse = max(1, math.ceil((g_hi - self.g_lo) / params.row_step - 1e-9))
        self.row_step_exact = (g_hi - self.g_lo) / self.n_coarse
        self.levels = [0] * self.n_coarse
        self._rows: dict[tuple[int, int], GridRow] = {}

    def set_level(self, coarse: int, level: int) -> None:
        """Refinement level of coarse row ``coarse``."""
        self.levels[coarse] = int(level)

    def _v_at(self, gv: float) -> float:
        """Speed with ``g(v) = gv``."""
        return self.v_max / (1.0 + math.exp(-gv))

    def row(self, level: int, fine: int) -> GridRow:
        """Sub-row ``fine`` (``coarse * 2^level + sub``) at ``level`` (cached)."""
        key = (level, fine)
        r = self._rows.get(key)
        if r is None:
            n_sub = 1 << level
            coarse, sub = divmod(fine, n_sub)
            h = self.row_step_exact / n_sub
            g0 = self.g_lo + coarse * self.row_step_exact + sub * h
            v_lo = self.v_lo if fine == 0 else self._v_at(g0)
            last = coarse == self.n_coarse - 1 and sub == n_sub - 1
            v_hi = self.v_hi if last else self._v_at(g0 + h)
            e_max = float(eta(self.w_hi, v_lo, self.w_max))
            n_half = max(1, math.ceil(e_max / self.params.col_step - 1e-9)) << level
            step = e_max / n_half
            edges = [0.0] + [_eta_inverse(k * step, v_lo, self.w_max) for k in range(1, n_half)]
            edges.append(self.w_hi)
            r = GridRow(level, fine, v_lo, v_hi, v_lo, n_half, step, np.array(edges))
            self._rows[key] = r
        return r

    def rows(self, coarse: int, level: int | None = None) -> list[GridRow]:
        """The sub-rows of coarse row ``coarse`` at ``level`` (default: its current one)."""
        lv = self.levels[coarse] if level is None else level
        return [self.row(lv, (coarse << lv) + s) for s in range(1 << lv)]

    def cell(self, row: GridRow, column: int) -> TwistCell:
        """The twist box of ``column`` (``-n_half <= column < n_half``) of ``row``, widened by
        :data:`EDGE_PAD`."""
        j = column if column >= 0 else -1 - column
        w0, w1 = float(row.w_edges[j]), float(row.w_edges[j + 1])
        if column < 0:
            w0, w1 = -w1, -w0
        return TwistCell(row.v_lo - EDGE_PAD, row.v_hi + EDGE_PAD, w0 - EDGE_PAD, w1 + EDGE_PAD)

    def index(self, v: float, w: float) -> tuple[GridRow, int] | None:
        """``(row, column)`` of the twist ``(v, w)`` [m/s, rad/s], ``None`` outside the box
        ``[v_lo, v_hi] x [-w_hi, w_hi]``. Arithmetic: one ``g``, two floors, one ``eta``."""
        if not (self.v_lo <= v <= self.v_hi and -self.w_hi <= w <= self.w_hi):
            return None
        x = (math.log(v) - math.log(self.v_max - v) - self.g_lo) / self.row_step_exact
        coarse = min(max(int(math.floor(x)), 0), self.n_coarse - 1)
        lv = self.levels[coarse]
        sub = min(max(int(math.floor((x - coarse) * (1 << lv))), 0), (1 << lv) - 1)
        row = self.row(lv, (coarse << lv) + sub)
        a = abs(w)
        e = math.asinh(a / row.scale) + math.log(self.w_max) - math.log(self.w_max - a)
        j = min(int(math.floor(e / row.col_step)), row.n_half - 1)
        return row, (j if w >= 0.0 else -1 - j)

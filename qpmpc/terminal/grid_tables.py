"""The terminal grid as flat tables: what a code generator emits, and their size.

Owns the data interface of the grid for embedded targets (docs/terminal.md, "Grid tables") and a
reference implementation of the lookup those tables are meant for (:meth:`GridTables.lookup`,
the arithmetic a C step does: no search, no padding). Built from a built
:class:`~qpmpc.terminal.grid.TerminalGrid` and its :class:`~qpmpc.model.lqr.LQRGrid`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..model.lqr import LQRGrid
from .grid import S2, S3, TerminalGrid

__all__ = ["GridTables", "grid_tables", "smallest_int"]

#: Order of the 6 stored entries of a symmetric ``P_f``: ``P[i, j]`` for ``(i, j)`` in this list.
TRIU = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


def smallest_int(values) -> np.dtype:
    """The smallest of int8/uint8/int16/uint16/int32 that holds every value."""
    a = np.asarray(values, dtype=np.int64)
    lo, hi = (int(a.min()), int(a.max())) if a.size else (0, 0)
    for dt in (np.uint8, np.int8, np.uint16, np.int16, np.uint32, np.int32):
        info = np.iinfo(dt)
        if info.min <= lo and hi <= info.max:
            return np.dtype(dt)
    return np.dtype(np.int64)


def _triu(M: np.ndarray) -> np.ndarray:
    return np.array([M[i, j] for i, j in TRIU])


def _full(e: np.ndarray) -> np.ndarray:
    M = np.empty((3, 3))
    for k, (i, j) in enumerate(TRIU):
        M[i, j] = M[j, i] = e[k]
    return M


@dataclass
class GridTables:
    """Flat tables of a terminal grid (docs/terminal.md, "Grid tables").

    Scalars: ``v_max, w_max`` [m/s, rad/s], covered box ``v_lo <= v <= v_hi``, ``|w| <=
    w_hi``; rows: ``g_lo``, ``row_step``, ``n_coarse``; ``mirrored`` (cells of ``w >= 0``
    only). Per coarse row: ``coarse_level``, ``coarse_first`` (its first fine row). Per fine
    row: ``row_scale`` [m/s], ``row_col_step``, ``row_n_half``, ``row_cell0`` (its first cell).
    Per cell: ``cell_set`` (set index, -1: none). Per set: ``set_row0 (n_sets + 1,)`` offsets
    into the packed rows ``H (R, 3)``, ``h (R,)``; ``K (n_sets, 6)`` row-major, ``P_f
    (n_sets, 6)`` (:data:`TRIU`). LQR tables: ``lqr_x0, lqr_dx, lqr_y0, lqr_dy, lqr_scale``
    (nodes ``x = ln v``, ``y = asinh(w / lqr_scale)``), ``lqr_K (n_v, n_w, 6)``, ``lqr_P
    (n_v, n_w, 6)``.
    """

    v_max: float
    w_max: float
    v_lo: float
    v_hi: float
    w_hi: float
    g_lo: float
    row_step: float
    n_coarse: int
    mirrored: bool
    coarse_level: np.ndarray
    coarse_first: np.ndarray
    row_scale: np.ndarray
    row_col_step: np.ndarray
    row_n_half: np.ndarray
    row_cell0: np.ndarray
    cell_set: np.ndarray
    set_row0: np.ndarray
    H: np.ndarray
    h: np.ndarray
    K: np.ndarray
    P_f: np.ndarray
    lqr_x0: float
    lqr_dx: float
    lqr_y0: float
    lqr_dy: float
    lqr_scale: float
    lqr_K: np.ndarray
    lqr_P: np.ndarray
    lqr_mirrored: bool
    extra: dict = field(default_factory=dict)

    #: Arrays of reals (take ``real_size`` bytes per entry) and of indices (smallest int type).
    REALS = ("row_scale", "row_col_step", "H", "h", "K", "P_f", "lqr_K", "lqr_P")
    INDICES = ("coarse_level", "coarse_first", "row_n_half", "row_cell0", "cell_set", "set_row0")

    @property
    def n_sets(self) -> int:
        return len(self.set_row0) - 1

    @property
    def max_rows(self) -> int:
        """Most rows of one set (the terminal rows the QP carries)."""
        return int(np.diff(self.set_row0).max()) if self.n_sets else 0

    def nbytes(self, real_size: int = 8) -> dict[str, int]:
        """Bytes per table with reals of ``real_size`` bytes (8 double, 4 float) and the index
        arrays in their dtype; ``"total"`` sums them (scalars not counted)."""
        out = {n: int(getattr(self, n).size) * real_size for n in self.REALS}
        out.update({n: int(getattr(self, n).nbytes) for n in self.INDICES})
        out["total"] = sum(out.values())
        return out

    def lookup(self, v: float, w: float) -> tuple[int, bool]:
        """``(set index, mirror)`` of the twist ``(v, w)``: the arithmetic of a C step
        (-1 outside the box or in a cell without a set; ``mirror``: use ``p -> S p``)."""
        if not (self.v_lo <= v <= self.v_hi and -self.w_hi <= w <= self.w_hi):
            return -1, False
        x = (math.log(v) - math.log(self.v_max - v) - self.g_lo) / self.row_step
        i = min(max(int(math.floor(x)), 0), self.n_coarse - 1)
        lv = int(self.coarse_level[i])
        sub = min(max(int(math.floor((x - i) * (1 << lv))), 0), (1 << lv) - 1)
        r = int(self.coarse_first[i]) + sub
        a = abs(w)
        e = math.asinh(a / self.row_scale[r]) + math.log(self.w_max) - math.log(self.w_max - a)
        n_half = int(self.row_n_half[r])
        j = min(int(math.floor(e / self.row_col_step[r])), n_half - 1)
        if self.mirrored:
            return int(self.cell_set[int(self.row_cell0[r]) + j]), w < 0.0
        col = n_half + (j if w >= 0.0 else -1 - j)
        return int(self.cell_set[int(self.row_cell0[r]) + col]), False

    def set_arrays(self, k: int, mirror: bool = False) -> tuple[np.ndarray, ...]:
        """``H (m, 3)``, ``h (m,)``, ``K (2, 3)``, ``P_f (3, 3)`` of set ``k`` (mirrored)."""
        a, b = int(self.set_row0[k]), int(self.set_row0[k + 1])
        H, h, K, Pf = self.H[a:b], self.h[a:b], self.K[k].reshape(2, 3), _full(self.P_f[k])
        if mirror:
            H, K, Pf = H @ S3, S2 @ K @ S3, S3 @ Pf @ S3
        return H, h, K, Pf

    def lqr(self, v: float, w: float) -> tuple[np.ndarray, np.ndarray]:
        """``K (2, 3)``, ``P_f (3, 3)`` of the LQR tables at ``(v, w)`` (bilinear)."""
        n_v, n_w = self.lqr_K.shape[:2]
        vf = math.exp(self.lqr_x0)
        x = (math.log(min(max(v, vf), self.v_max)) - self.lqr_x0) / self.lqr_dx
        wc = abs(w) if self.lqr_mirrored else w
        wc = min(max(wc, -self.w_max), self.w_max)
        y = (math.asinh(wc / self.lqr_scale) - self.lqr_y0) / self.lqr_dy
        a = min(max(int(math.floor(x)), 0), n_v - 2)
        b = min(max(int(math.floor(y)), 0), n_w - 2)
        s, t = min(max(x - a, 0.0), 1.0), min(max(y - b, 0.0), 1.0)
        e = lambda T: (  # noqa: E731
            (1 - s) * (1 - t) * T[a, b]
            + (1 - s) * t * T[a, b + 1]
            + s * (1 - t) * T[a + 1, b]
            + s * t * T[a + 1, b + 1]
        )
        K, Pf = e(self.lqr_K).reshape(2, 3), _full(e(self.lqr_P))
        if self.lqr_mirrored and w < 0.0:
            K, Pf = S2 @ K @ S3, S3 @ Pf @ S3
        return K, Pf


def grid_tables(grid: TerminalGrid, lqr: LQRGrid) -> GridTables:
    """The tables of a (built) ``grid`` and its LQR table ``lqr``."""
    grid.build()
    lay = grid.layout
    coarse_first: list[int] = []
    rows: list = []
    cells: list = []
    sets: list = []
    for i in range(lay.n_coarse):
        coarse_first.append(len(rows))
        for row in lay.rows(i):
            cols = range(row.n_half) if grid.mirrored else range(-row.n_half, row.n_half)
            rows.append((row.scale, row.col_step, row.n_half, len(cells)))
            for col in cols:
                cs = grid.entries.get((row.level, row.index, col))
                cells.append(-1 if cs is None else len(sets))
                if cs is not None:
                    sets.append(cs)
    offsets = np.concatenate([[0], np.cumsum([len(cs.h) for cs in sets])]).astype(np.int64)
    H = np.vstack([cs.H for cs in sets]) if sets else np.zeros((0, 3))
    h = np.concatenate([cs.h for cs in sets]) if sets else np.zeros(0)
    n_v, n_w = lqr.K_nodes.shape[:2]
    ints = lambda a: np.asarray(a, dtype=smallest_int(a))  # noqa: E731
    return GridTables(
        v_max=lay.v_max,
        w_max=lay.w_max,
        v_lo=lay.v_lo,
        v_hi=lay.v_hi,
        w_hi=lay.w_hi,
        g_lo=lay.g_lo,
        row_step=lay.row_step_exact,
        n_coarse=lay.n_coarse,
        mirrored=grid.mirrored,
        coarse_level=ints(lay.levels),
        coarse_first=ints(coarse_first),
        row_scale=np.array([r[0] for r in rows]),
        row_col_step=np.array([r[1] for r in rows]),
        row_n_half=ints([r[2] for r in rows]),
        row_cell0=ints([r[3] for r in rows]),
        cell_set=ints(cells),
        set_row0=ints(offsets),
        H=H,
        h=h,
        K=np.array([cs.K.reshape(-1) for cs in sets]).reshape(-1, 6),
        P_f=np.array([_triu(cs.P_f) for cs in sets]).reshape(-1, 6),
        lqr_x0=float(lqr.x_nodes[0]),
        lqr_dx=float(lqr.x_nodes[1] - lqr.x_nodes[0]),
        lqr_y0=float(lqr.y_nodes[0]),
        lqr_dy=float(lqr.y_nodes[1] - lqr.y_nodes[0]),
        lqr_scale=lqr.v_floor,
        lqr_K=lqr.K_nodes.reshape(n_v, n_w, 6),
        lqr_P=np.array([[_triu(P) for P in row] for row in lqr.P_nodes]),
        lqr_mirrored=lqr.mirror,
    )

"""The terminal grid in the generated C (``terminal_twists="grid"``, ``TERM_MODE 3``).

Emits the :class:`~qpmpc.terminal.grid_tables.GridTables` of the controller's
:class:`~qpmpc.terminal.grid_provider.GridTerminalProvider` as packed tables (no padding rows,
no derived table: the gauge rows ``H / h`` and the Hessian entries ``2 P_f`` are computed in the
step; index arrays in the smallest integer type): the cell index (``grid_coarse_*``,
``grid_row_*``, ``grid_cell_set``), the sets (``set_row0`` offsets into the rows ``set_H``,
``set_h``; ``set_P_f``; packed as the reference cells' sets are), and the LQR grid (``lqr_K``,
``lqr_P``) that gives both the cost-only terminal cost and the fallback law's gain. The sets'
own laws ``K`` are not emitted (the C step never uses them). The C lookup is ``grid_lookup`` in
``step.c.in``, the arithmetic of :meth:`GridTables.lookup`.
"""

from __future__ import annotations

from ..terminal.grid_tables import GridTables, grid_tables
from .cformat import array, c_int_type, nbytes, num

#: Index tables of the grid, in file order.
INDEX_TABLES = ("coarse_level", "coarse_first", "row_n_half", "row_cell0", "cell_set", "set_row0")
#: Real tables of the grid: ``(name in C, GridTables attribute)``.
REAL_TABLES = (
    ("grid_row_scale", "row_scale"),
    ("grid_row_col_step", "row_col_step"),
    ("set_H", "H"),
    ("set_h", "h"),
    ("set_P_f", "P_f"),
    ("lqr_K", "lqr_K"),
    ("lqr_P", "lqr_P"),
)


def tables_of(provider) -> GridTables:
    """The grid tables of a :class:`GridTerminalProvider` (built or loaded from the store)."""
    return grid_tables(provider.grid, provider.fallback_lqr)


def defs(gt: GridTables) -> dict[str, str | int]:
    """Macros of the grid (``PREFIX_GRID_*``, ``PREFIX_LQR_*``)."""
    n_v, n_w = gt.lqr_K.shape[:2]
    return {
        "GRID_V_LO": num(gt.v_lo),
        "GRID_V_HI": num(gt.v_hi),
        "GRID_W_HI": num(gt.w_hi),
        "GRID_G_LO": num(gt.g_lo),
        "GRID_ROW_STEP": num(gt.row_step),
        "GRID_N_COARSE": int(gt.n_coarse),
        "GRID_MIRRORED": int(gt.mirrored),
        "GRID_N_SETS": int(gt.n_sets),
        "LQR_X0": num(gt.lqr_x0),
        "LQR_DX": num(gt.lqr_dx),
        "LQR_Y0": num(gt.lqr_y0),
        "LQR_DY": num(gt.lqr_dy),
        "LQR_V_FLOOR": num(gt.lqr_scale),
        "LQR_NV": int(n_v),
        "LQR_NW": int(n_w),
        "LQR_MIRRORED": int(gt.lqr_mirrored),
    }


def _index_name(n: str) -> str:
    """C name of an index table (the set offsets share the reference cells' name)."""
    return n if n == "set_row0" else f"grid_{n}"


def entries(gt: GridTables):
    """``(C type, C name, data)`` of every grid table."""
    out = [(c_int_type(getattr(gt, n)), _index_name(n), getattr(gt, n)) for n in INDEX_TABLES]
    out += [("double", c, getattr(gt, a)) for c, a in REAL_TABLES]
    return out


def declarations(prefix: str, gt: GridTables) -> list[str]:
    """``extern`` lines of the grid tables for ``PREFIX_data.h``."""
    return [f"extern const {t} {prefix}_{n}[{max(d.size, 1)}];" for t, n, d in entries(gt)]


def source(prefix: str, gt: GridTables) -> list[str]:
    """The grid tables for ``PREFIX_data.c``."""
    return [array(t, f"{prefix}_{n}", d) for t, n, d in entries(gt)]


def table_bytes(gt: GridTables, single: bool) -> dict[str, int]:
    """Bytes of each emitted grid table (reals 8 bytes, 4 in a single build)."""
    return {n: nbytes(t, d.size, single) for t, n, d in entries(gt)}

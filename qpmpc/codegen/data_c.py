"""The data files of the generated C (``PREFIX_data.h``, ``PREFIX_data.c``): the layout's index
maps and initial values, the terminal tables (reference cells and twist tables, or the grid of
:mod:`qpmpc.codegen.grid_emit`), and the bytes of each table."""

from __future__ import annotations

import numpy as np

from ..terminal.grid_tables import TRIU, smallest_int
from . import grid_emit, tables
from .cformat import C_INT, c_int_type, nbytes
from .cformat import array as _array
from .cformat import num as _num

#: The layout's index tables (one C type for all: ``PREFIX_index_t``, the smallest that fits).
INDEX_TABLES = ("idx_A", "idx_B", "idx_H", "idx_Pf", "shift_x", "shift_y")


#: The fixed scaling's factors: emitted only for a scaled build (the step reads them only then).
SCALING_TABLES = (
    "scale_Ax",
    "scale_hess",
    "scale_q",
    "scale_bounds",
    "scale_x",
    "scale_y",
    "unscale_x",
    "unscale_y",
)


def declarations(lay) -> list[tuple[str, str, int]]:
    """``(C type, name, length)`` of the layout tables, in file order (index tables typed
    ``index``: the typedef ``PREFIX_index_t``; no scaling factors in an unscaled build)."""
    out = [
        ("index", "idx_A", lay.N * 7),
        ("index", "idx_B", lay.N * 5),
        ("index", "idx_H", lay.m * 3),
        ("index", "idx_Pf", 6),
        ("index", "shift_x", lay.n),
        ("index", "shift_y", lay.n_con),
        ("double", "Ax0", lay.Ax0.size),
        ("double", "hess_x0", lay.hess_x0.size),
        ("double", "qvec0", lay.n),
        ("double", "lower0", lay.n_con),
        ("double", "upper0", lay.n_con),
        ("double", "P", 4),
        ("double", "pf_const", 6),
        ("double", "held0", lay.N * 2),
        ("double", "scale_Ax", lay.Ax0.size),
        ("double", "scale_hess", lay.hess_x0.size),
        ("double", "scale_q", lay.n),
        ("double", "scale_bounds", lay.n_con),
        ("double", "scale_x", lay.n),
        ("double", "scale_y", lay.n_con),
        ("double", "unscale_x", lay.n),
        ("double", "unscale_y", lay.n_con),
    ]
    return out if lay.scaled else [d for d in out if d[1] not in SCALING_TABLES]


def index_dtype(lay) -> np.dtype:
    """The smallest integer type of every layout index table."""
    return smallest_int(np.concatenate([np.ravel(getattr(lay, n)) for n in INDEX_TABLES]))


def packed_sets(cells: tables.CellTables) -> dict[str, np.ndarray]:
    """The reference cells' sets packed like the grid's: ``set_row0 (s + 1,)`` offsets into
    ``set_H (R, 3)``, ``set_h (R,)``; ``set_P_f (s, 6)`` (the entries of :data:`TRIU`)."""
    sets = cells.sets
    row0 = np.concatenate([[0], np.cumsum([len(cs.h) for cs in sets])]).astype(np.int64)
    return {
        "set_row0": row0.astype(smallest_int(row0)),
        "set_H": np.vstack([cs.H for cs in sets]) if sets else np.zeros((1, 3)),
        "set_h": np.concatenate([cs.h for cs in sets]) if sets else np.ones(1),
        "set_P_f": np.array([[cs.P_f[i, j] for i, j in TRIU] for cs in sets]).reshape(-1, 6),
    }


def _terminal_entries(tab: dict) -> list[tuple[str, str, np.ndarray, int]]:
    """``(C type, name, data, row width or 0)`` of the terminal tables."""
    out: list[tuple[str, str, np.ndarray, int]] = []
    if tab["grid"] is not None:
        return [(t, n, np.asarray(d), 0) for t, n, d in grid_emit.entries(tab["grid"])]
    for name, tt, vname in (("flqr", tab["fl"], "flqr_K"), ("dare", tab["dare"], "dare_pf")):
        out += [
            ("int", f"{name}_key", np.asarray(tt.keys).reshape(-1, 2), 2),
            ("double", vname, np.asarray(tt.values).reshape(-1, 6), 6),
        ]
    cells = tab["cells"]
    if cells is not None:
        keys = cells.keys if len(cells.keys) else np.array([[-1, 0, 0]])
        entry = cells.entry if len(cells.entry) else np.array([tables.NO_SET])
        etype = c_int_type(entry.astype(smallest_int(entry)))
        out += [("cell_key", "cell_key", np.asarray(keys), 0), (etype, "cell_entry", entry, 0)]
        for n, d in packed_sets(cells).items():
            out.append((c_int_type(d) if d.dtype.kind in "iu" else "double", n, d, 0))
    return out


def _scalars(tab: dict) -> list[tuple[str, int]]:
    """``const int`` counts of the keyed tables."""
    if tab["grid"] is not None:
        return []
    out = [("n_flqr", len(tab["fl"].keys)), ("n_dare", len(tab["dare"].keys))]
    if tab["cells"] is not None:
        out.append(("n_cells", len(tab["cells"].keys)))
    return out


def table_bytes(lay, tab: dict, single: bool) -> dict[str, int]:
    """Bytes of every table of ``PREFIX_data.c`` (reals 8 bytes, 4 in a single build; index
    arrays in their C type) and their ``"total"``."""
    types = _types(lay, tab)
    out = {n: nbytes(types.get(t, t), k, single) for t, n, k in declarations(lay)}
    for t, n, d, _ in _terminal_entries(tab):
        out[n] = nbytes(types.get(t, t), d.size, single)
    out["total"] = sum(out.values())
    return out


def _types(lay, tab: dict) -> dict[str, str]:
    """C types behind the typedef'd names ``index`` and ``cell_key``."""
    out = {"index": C_INT[index_dtype(lay).name]}
    if tab["cells"] is not None and len(tab["cells"].keys):
        out["cell_key"] = c_int_type(tab["cells"].keys.astype(smallest_int(tab["cells"].keys)))
    else:
        out["cell_key"] = "int8_t"
    return out


def _cname(prefix: str, t: str) -> str:
    return f"{prefix}_{t}_t" if t in ("index", "cell_key") else t


def _extern(prefix: str, t: str, n: str, d: np.ndarray, width: int) -> str:
    dims = f"[{max(len(d), 1)}][{width}]" if width else f"[{max(d.size, 1)}]"
    return f"extern const {_cname(prefix, t)} {prefix}_{n}{dims};"


def data_header(prefix: str, lay, tab: dict) -> str:
    """``PREFIX_data.h``: the macros, the index types and the declarations of every table."""
    P, defs = prefix.upper(), tab["defs"]
    h = [
        f"/* Tables of {prefix} (generated by qpmpc; do not edit). */",
        f"#ifndef {P}_DATA_H",
        f"#define {P}_DATA_H",
        "",
        "#include <stdint.h>",
        "",
    ]
    h += [f"#define {P}_{k} {v}" for k, v in defs.items()]
    h += [""] + [f"typedef {c} {prefix}_{t}_t;" for t, c in _types(lay, tab).items()]
    h += [_extern(prefix, t, n, np.zeros(max(k, 1)), 0) for t, n, k in declarations(lay)]
    h += [f"extern const int {prefix}_{n};" for n, _ in _scalars(tab)]
    h += [_extern(prefix, t, n, d, w) for t, n, d, w in _terminal_entries(tab)]
    h += ["", "#endif", ""]
    return "\n".join(h)


def _rows(ctype: str, name: str, arr: np.ndarray) -> str:
    fmt = _num if ctype == "double" else (lambda v: str(int(v)))
    arr = arr.reshape(max(len(arr), 1), -1) if arr.size else np.zeros((1, arr.shape[-1]))
    body = ",\n    ".join("{" + ", ".join(fmt(x) for x in row) + "}" for row in arr)
    return f"const {ctype} {name}[{len(arr)}][{arr.shape[1]}] = {{\n    {body}\n}};\n"


def data_source(prefix: str, lay, tab: dict) -> str:
    """``PREFIX_data.c``: the tables."""
    c = [
        f"/* Tables of {prefix} (generated by qpmpc from qpmpc.mpc.layout; do not edit). */",
        f'#include "{prefix}_data.h"',
        "",
    ]
    arrays = {
        "Ax0": tab["Ax0"],
        "held0": tab["held0"],
        "P": tab["P"],
        "pf_const": tables.hess_entries(0.5 * np.eye(3)),
        **{
            k: getattr(lay, k)
            for k in (*INDEX_TABLES, "hess_x0", "qvec0", "lower0", "upper0", *SCALING_TABLES)
        },
    }
    for t, n, _ in declarations(lay):
        c.append(_array(_cname(prefix, t), f"{prefix}_{n}", arrays[n]))
    c += [f"const int {prefix}_{n} = {k};" for n, k in _scalars(tab)]
    for t, n, d, w in _terminal_entries(tab):
        ct = _cname(prefix, t)
        c.append(_rows(ct, f"{prefix}_{n}", d) if w else _array(ct, f"{prefix}_{n}", d))
    return "\n".join(c) + "\n"

"""C text of the generated tables: numbers written exactly, arrays, C types of index arrays and
the byte count of every emitted table (``qpmpc_codegen.json``, ``table_bytes``)."""

from __future__ import annotations

import numpy as np

from .errors import CodegenError

#: C type of each integer dtype an index array may take (:func:`~qpmpc.terminal.grid_tables.
#: smallest_int`); reals are ``double`` (``float`` after the single-precision rewrite).
C_INT = {
    "uint8": "uint8_t",
    "int8": "int8_t",
    "uint16": "uint16_t",
    "int16": "int16_t",
    "uint32": "uint32_t",
    "int32": "int32_t",
    "int64": "int64_t",
}
_C_SIZE = {"double": 8, "int": 4, "long": 8, **{c: np.dtype(d).itemsize for d, c in C_INT.items()}}


def num(x: float) -> str:
    """``x`` as a C double literal that reads back exactly (``repr``)."""
    x = float(x)
    if not np.isfinite(x):
        raise CodegenError(f"non-finite constant {x!r} in the generated tables")
    r = repr(x)
    return r if ("." in r or "e" in r or "n" in r) else r + ".0"


def array(ctype: str, name: str, data, per_line: int = 6) -> str:
    """``const ctype name[n] = {...};`` of the flattened ``data`` (a one-entry zero array when
    empty: C99 has no empty arrays)."""
    flat = np.asarray(data).reshape(-1)
    if flat.size == 0:
        flat = np.zeros(1, dtype=flat.dtype)
    fmt = num if ctype == "double" else (lambda v: str(int(v)))
    items = [fmt(v) for v in flat]
    lines = [", ".join(items[i : i + per_line]) for i in range(0, len(items), per_line)]
    body = ",\n    ".join(lines)
    return f"const {ctype} {name}[{flat.size}] = {{\n    {body}\n}};\n"


def c_int_type(a: np.ndarray) -> str:
    """The C type of an integer array's dtype."""
    return C_INT[np.asarray(a).dtype.name]


def nbytes(ctype: str, count: int, single: bool) -> int:
    """Bytes of ``count`` entries of ``ctype`` (``double`` is 4 bytes in a single build)."""
    size = 4 if (single and ctype == "double") else _C_SIZE[ctype]
    return max(int(count), 1) * size

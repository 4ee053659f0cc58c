"""Parsing of reference CSV files (header ``t,x,y,theta,v,omega``) with errors naming file lines.

Accepted: UTF-8 with or without a byte-order mark, any column order, extra columns (ignored),
blank lines anywhere. Refused with :class:`~qpmpc.core.errors.ReferenceDataError`: unreadable,
binary or non-UTF-8 files, a missing column, short rows, cells that are not numbers or not finite
(``inf``/``nan`` in any spelling), and times that do not strictly increase.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np

from ..core.errors import ReferenceDataError

CSV_COLUMNS = ("t", "x", "y", "theta", "v", "omega")
#: Largest reference file read [bytes].
MAX_CSV_BYTES = 256 * 1024 * 1024


def _read_text(path: Path) -> str:
    try:
        with path.open("rb") as fh:  # bounded reads: also safe on devices and pipes
            raw = fh.read(1 << 16)
            if b"\x00" not in raw:
                raw += fh.read(MAX_CSV_BYTES + 1 - len(raw))
    except OSError as exc:
        raise ReferenceDataError(
            f"{path}: cannot read reference CSV: {exc.strerror or exc}"
        ) from None
    if b"\x00" in raw:
        raise ReferenceDataError(f"{path}: not a text CSV file (binary data, NUL bytes)")
    if len(raw) > MAX_CSV_BYTES:
        raise ReferenceDataError(f"{path}: a reference CSV may hold at most {MAX_CSV_BYTES} bytes")
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise ReferenceDataError(
            f"{path}: not a text CSV file (not UTF-8: byte {exc.start} on line {line})"
        ) from None


def _rows(path: Path, text: str) -> list[tuple[int, list[str]]]:
    """Non-blank rows with their 1-based file line numbers."""
    reader = csv.reader(io.StringIO(text, newline=""))
    out = []
    start = 1
    try:
        for row in reader:
            if any(cell.strip() for cell in row):
                out.append((start, row))
            start = reader.line_num + 1
    except csv.Error as exc:
        raise ReferenceDataError(f"{path}: row {reader.line_num}: malformed CSV: {exc}") from None
    return out


def _cell(path: Path, line: int, col: str, cell: str) -> float:
    cell = cell.strip()
    try:
        val = float(cell)
    except ValueError:
        raise ReferenceDataError(f"{path}: row {line}: {col}={cell!r} is not a number") from None
    if not math.isfinite(val):
        raise ReferenceDataError(f"{path}: row {line}: {col}={cell!r} is not finite")
    return val


def _check_times(path: Path, t: np.ndarray, lines: np.ndarray) -> None:
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        i = bad[0] + 1
        how = "repeats" if t[i] == t[i - 1] else "decreases"
        raise ReferenceDataError(
            f"{path}: row {lines[i]}: t {how} ({t[i - 1]!r} -> {t[i]!r}, row {lines[i - 1]}); "
            f"t must be increasing"
        )


def parse_reference_csv(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a reference CSV.

    Returns
    -------
    data : ndarray, shape (K, 6)
        Columns ``t [s], x [m], y [m], theta [rad], v [m/s], omega [rad/s]``, ``t`` increasing.
    lines : ndarray of int, shape (K,)
        The 1-based file line of each sample (for error messages).
    """
    path = Path(path)
    rows = _rows(path, _read_text(path))
    if not rows:
        raise ReferenceDataError(f"{path}: empty file; expected header {','.join(CSV_COLUMNS)}")
    header = [h.strip() for h in rows[0][1]]
    missing = [c for c in CSV_COLUMNS if c not in header]
    if missing:
        raise ReferenceDataError(
            f"{path}: missing column(s) {', '.join(missing)}; header must contain "
            f"{','.join(CSV_COLUMNS)} (got {','.join(header)})"
        )
    idx = [header.index(c) for c in CSV_COLUMNS]
    body = rows[1:]
    if not body:
        raise ReferenceDataError(f"{path}: no data rows after the header")
    data = np.empty((len(body), 6))
    lines = np.empty(len(body), dtype=int)
    for r, (line, row) in enumerate(body):
        if len(row) < len(header):
            raise ReferenceDataError(
                f"{path}: row {line}: {len(row)} fields, expected {len(header)}"
            )
        lines[r] = line
        for j, col in enumerate(idx):
            data[r, j] = _cell(path, line, CSV_COLUMNS[j], row[col])
    _check_times(path, data[:, 0], lines)
    return data, lines


__all__ = ["CSV_COLUMNS", "MAX_CSV_BYTES", "parse_reference_csv"]

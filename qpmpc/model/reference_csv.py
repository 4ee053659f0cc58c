"""Parsing of reference CSV files (header ``t,x,y,theta,v,omega``) with errors naming file lines.

Accepted: UTF-8 with or without a byte-order mark, any column order, extra columns (ignored),
blank lines anywhere. Refused with :class:`~qpmpc.core.errors.ReferenceDataError`: unreadable,
binary or non-UTF-8 files, a missing column, short rows, cells that are not numbers or not finite
(``inf``/``nan`` in any spelling), and times that do not strictly increase.

Poses that do not follow the ``v``, ``omega`` columns get a
:class:`~qpmpc.core.errors.ReferenceDataWarning` naming the first bad row (an error with
``strict``): each interval is driven as the unicycle drives it, the exact arc of a constant
twist, here the mean of the interval's two rows (the rule
:meth:`~qpmpc.model.references.SampledReference.from_twists` writes files with, so its CSVs agree
to rounding), from the row's pose; the end must lie within :data:`POSE_ATOL` + :data:`POSE_RTOL`
times the interval's motion of the next row's pose, in position [m] and heading [rad].
"""

from __future__ import annotations

import csv
import io
import math
import sys
import warnings
from pathlib import Path
from types import FrameType

import numpy as np

from ..core.errors import ReferenceDataError, ReferenceDataWarning
from .models import arc_displacement, wrap_angle

CSV_COLUMNS = ("t", "x", "y", "theta", "v", "omega")
#: Largest reference file read [bytes].
MAX_CSV_BYTES = 256 * 1024 * 1024
#: Pose-twist agreement per interval: absolute part [m, rad], covering poses and twists written
#: with 3 decimals (rounding moves an interval's end by up to ~1.5 mm / 1 mrad).
POSE_ATOL = 2e-3
#: Relative part, of the interval's motion (the larger of the driven and the written step, in
#: position and in heading): the mean-twist arc is second-order accurate, so a smooth reference
#: sampled finely agrees far better (a figure-eight of period 30 s, 0.4 m/s, sampled every
#: 1 s: 4 % of the step in position, 6 % in heading; every 0.1 s: 0.04 %, 0.07 %), while a
#: contradiction is of the order of the step itself (omega negated: 200 %; v = 0: 100 %; omega
#: in deg/s, v in cm/s, t in ms: 50-1000x).
POSE_RTOL = 0.1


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
            f"{path}: row {lines[i]}: t {how} ({float(t[i - 1])!r} -> {float(t[i])!r}, row "
            f"{lines[i - 1]}); "
            f"t must be increasing"
        )


def twist_pose_mismatch(data: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per interval of ``data (K, 6)`` (columns of :data:`CSV_COLUMNS`): ``(bad (K-1,) bool,
    position gap [m], heading gap [rad])`` between the next row's pose and the end of the exact
    arc of the interval's mean twist from the row's pose (module docstring)."""
    t, x, y, th, v, w = data.T
    h = np.diff(t)
    d = arc_displacement(0.5 * (v[:-1] + v[1:]) * h, 0.5 * (w[:-1] + w[1:]) * h, 1.0)
    c, s = np.cos(th[:-1]), np.sin(th[:-1])
    dx, dy = np.diff(x), np.diff(y)
    gap_p = np.hypot(
        x[:-1] + c * d[:, 0] - s * d[:, 1] - x[1:], y[:-1] + s * d[:, 0] + c * d[:, 1] - y[1:]
    )
    turn = wrap_angle(np.diff(th))
    gap_th = np.abs(wrap_angle(d[:, 2] - turn))
    step = np.maximum(np.hypot(d[:, 0], d[:, 1]), np.hypot(dx, dy))
    spin = np.maximum(np.abs(d[:, 2]), np.abs(turn))
    bad = (gap_p > POSE_ATOL + POSE_RTOL * step) | (gap_th > POSE_ATOL + POSE_RTOL * spin)
    return bad, gap_p, gap_th


def _outside_stacklevel(frame: FrameType | None) -> int:
    """The ``stacklevel`` of the first frame outside the qpmpc package for a
    :func:`warnings.warn` called in ``frame``: the warning names the code that read the file.
    (The frame is passed, not found as the caller's: a wrapper around this function, such as
    mutmut's, would otherwise be taken for the code outside.)"""
    package = Path(__file__).resolve().parents[1]
    level = 1
    while frame is not None and Path(frame.f_code.co_filename).resolve().is_relative_to(package):
        frame, level = frame.f_back, level + 1
    return level


def _check_twists(path: Path, data: np.ndarray, lines: np.ndarray, strict: bool) -> None:
    bad, gap_p, gap_th = twist_pose_mismatch(data)
    if not bad.any():
        return
    i = int(np.flatnonzero(bad)[0])
    more = int(bad.sum()) - 1
    msg = (
        f"{path}: row {lines[i + 1]}: the pose does not follow the v, omega columns: the arc of "
        f"the mean twist from row {lines[i]} ends {gap_p[i]:.3g} m and {gap_th[i]:.3g} rad away "
        f"(tolerance {POSE_ATOL:g} + {POSE_RTOL:g} x the step; check the units: t [s], v "
        f"[m/s], omega [rad/s])" + (f"; {more} more rows disagree" if more else "")
    )
    if strict:
        raise ReferenceDataError(msg)
    warnings.warn(msg, ReferenceDataWarning, stacklevel=_outside_stacklevel(sys._getframe()))


def parse_reference_csv(path: str | Path, strict: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Read a reference CSV; poses that do not follow the ``v``, ``omega`` columns warn
    (:class:`~qpmpc.core.errors.ReferenceDataWarning`, naming the code that called into qpmpc),
    or raise with ``strict``.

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
    _check_twists(path, data, lines, strict)
    return data, lines


__all__ = [
    "CSV_COLUMNS",
    "MAX_CSV_BYTES",
    "POSE_ATOL",
    "POSE_RTOL",
    "parse_reference_csv",
    "twist_pose_mismatch",
]

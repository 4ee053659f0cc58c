"""The generated C test/bench driver: its reference file and one run of it (argument lists,
no shell)."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import numpy as np

from .errors import CodegenError


def write_reference_bin(
    reference, dt: float, rows: int, path: str | os.PathLike, dtype: str = "<f8"
) -> Path:
    """Write ``rows`` reference samples at ``t = i dt`` in the driver's format (int32 count,
    then ``(rows, 5)`` reals: float64, or ``dtype="<f4"`` for a ``precision="single"`` build)."""
    data = np.ascontiguousarray(reference.at(dt * np.arange(rows)), dtype=dtype)
    path = Path(path)
    with path.open("wb") as f:
        f.write(np.int32(rows).tobytes())
        f.write(data.tobytes())
    return path


def run_driver(
    exe: str | os.PathLike,
    ref_bin: str | os.PathLike,
    steps: int,
    pose0,
    nan_every: int = 0,
    max_iter: int = 0,
    out: str | os.PathLike | None = None,
    wrapper: list[str] | None = None,
    env: dict | None = None,
    fault_every: int = 0,
    log: str | os.PathLike | None = None,
    dtype: str = "<f8",
) -> dict:
    """Run the driver; returns its summary (``steps``, ``fallbacks``, ``out_of_U``, ``p50_us``,
    ...) plus ``returncode``, ``stderr``, with ``out`` ``commands (steps, 2)`` and with ``log``
    ``log`` (a dict of per-step arrays, :data:`LOG_FIELDS`). ``fault_every > 0`` injects a
    fault every that many steps (NaN pose, infinite pose, teleport, bad window, solve capped
    at one iteration, in turn). ``dtype``: the build's reals (``"<f4"`` for single)."""
    cmd = [*(wrapper or []), str(exe), str(ref_bin), str(int(steps))]
    cmd += [repr(float(x)) for x in pose0] + [str(int(nan_every)), str(int(max_iter))]
    if out is not None or fault_every or log is not None:
        cmd.append(str(out) if out is not None else "-")
    if fault_every or log is not None:
        cmd += [str(int(fault_every)), str(log) if log is not None else "-"]
    res = subprocess.run(cmd, capture_output=True, text=True, check=False, env=env)
    lines = [ln for ln in res.stdout.splitlines() if ln.startswith("steps ")]
    if not lines:
        raise CodegenError(
            f"driver printed no summary (exit {res.returncode}): {res.stderr[-2000:]}"
        )
    tok = lines[-1].split()
    summary: dict = {}
    i = 0
    while i < len(tok):
        key = tok[i]
        if key == "final":
            summary["final"] = [float(x) for x in tok[i + 1 : i + 4]]
            i += 4
            continue
        val = tok[i + 1]
        summary[key] = float(val) if any(c in val for c in ".en") else int(val)
        i += 2
    summary["returncode"] = res.returncode
    summary["stderr"] = res.stderr
    if out is not None:
        summary["commands"] = np.fromfile(out, dtype=dtype).reshape(-1, 2).astype(float)
    if log is not None:
        rows = np.fromfile(log, dtype=dtype).reshape(-1, len(LOG_FIELDS)).astype(float)
        summary["log"] = read_log(rows)
    return summary


#: Columns of the driver's per-step log (and of the firmware's).
LOG_FIELDS = (
    "t",
    "x",
    "y",
    "theta",
    "v",
    "w",
    "status_val",
    "iterations",
    "fallback",
    "fallback_reason",
    "fallback_source",
)


def read_log(rows: np.ndarray) -> dict:
    """Per-step arrays of a log ``(K, 11)``: ``t (K,)``, ``pose (K, 3)``, ``command (K, 2)`` and
    the integer fields."""
    out = {"t": rows[:, 0], "pose": rows[:, 1:4], "command": rows[:, 4:6]}
    for i, name in enumerate(LOG_FIELDS[6:], start=6):
        out[name] = rows[:, i].astype(int)
    return out

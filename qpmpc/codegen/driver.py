"""The generated C test/bench driver: its reference file and one run of it (argument lists,
no shell)."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import numpy as np

from .errors import CodegenError


def write_reference_bin(reference, dt: float, rows: int, path: str | os.PathLike) -> Path:
    """Write ``rows`` reference samples at ``t = i dt`` in the driver's format (int32 count,
    then ``(rows, 5)`` float64)."""
    data = np.ascontiguousarray(reference.at(dt * np.arange(rows)), dtype="<f8")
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
) -> dict:
    """Run the driver; returns its summary (``steps``, ``fallbacks``, ``out_of_U``, ``p50_us``,
    ...) plus ``returncode``, ``stderr`` and, with ``out``, ``commands (steps, 2)``."""
    cmd = [*(wrapper or []), str(exe), str(ref_bin), str(int(steps))]
    cmd += [repr(float(x)) for x in pose0] + [str(int(nan_every)), str(int(max_iter))]
    if out is not None:
        cmd.append(str(out))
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
        summary["commands"] = np.fromfile(out, dtype="<f8").reshape(-1, 2)
    return summary

"""Start-up: the ``TrackingMPC`` constructor (terminal sets included), cold and from the on-disk
set cache, each in a fresh Python process (the in-process cell cache would hide the cost).

The cache directory is a new temporary one (``QPMPC_CACHE_DIR``): the first process starts cold
and fills it, the following ones start warm. When nothing is written there (no disk cache in this
checkout) only the cold figures are reported. The configuration is the scenario's with the
default linearization (RTI); the constructor's work (the terminal sets) does not depend on it.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

_CHILD = r"""
import json, sys, time
t0 = time.perf_counter()
from qpmpc import MPCConfig, TrackingMPC, get_scenario
t1 = time.perf_counter()
scen = get_scenario(sys.argv[1])
cfg = MPCConfig(**{**scen.config, "horizon": int(sys.argv[2])})
ref = scen.reference()
t2 = time.perf_counter()
mpc = TrackingMPC(cfg, ref)
t3 = time.perf_counter()
cache = getattr(mpc.terminal, "cache", None)
cells = None
for name in ("cells", "_cells"):
    if hasattr(cache, name):
        try:
            cells = len(getattr(cache, name))
        except TypeError:
            pass
print(json.dumps({"import_s": t1 - t0, "constructor_s": t3 - t2, "cells": cells}))
"""


def _child(scenario: str, horizon: int, cache_dir: Path) -> dict:
    env = {**os.environ, "QPMPC_CACHE_DIR": str(cache_dir)}
    env.pop("QPMPC_TERMINAL_CACHE", None)
    out = subprocess.run(
        [sys.executable, "-c", _CHILD, scenario, str(horizon)],
        env=env,
        capture_output=True,
        text=True,
        check=True,
        timeout=600,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def run(scenario: str, horizon: int, warm_repeats: int, log=print) -> dict:
    """``{"cold": {...}, "warm": {...} | None, "disk_cache": bool}`` [s]."""
    with tempfile.TemporaryDirectory(prefix="qpmpc-bench-cache-") as tmp:
        cache = Path(tmp)
        log(f"  cold start ({scenario}, N {horizon}) in a fresh process")
        cold = _child(scenario, horizon, cache)
        files = [p for p in cache.rglob("*") if p.is_file()]
        result = {"scenario": scenario, "horizon": horizon, "cold": cold, "warm": None}
        result["disk_cache"] = bool(files)
        result["cache_files"] = len(files)
        if files:
            log(f"  warm start x{warm_repeats} from {len(files)} cached file(s)")
            warm = [_child(scenario, horizon, cache) for _ in range(warm_repeats)]
            result["warm"] = {
                "constructor_s_median": float(np.median([w["constructor_s"] for w in warm])),
                "constructor_s_max": float(np.max([w["constructor_s"] for w in warm])),
                "import_s_median": float(np.median([w["import_s"] for w in warm])),
                "runs": warm,
            }
        else:
            log("  no on-disk set cache here: cold figures only")
    return result

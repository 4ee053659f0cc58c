"""Certified terminal sets over sample times and twists: coverage, size, construction time.

For every ``dt`` and every twist of a grid (``0.02 <= v_r <= 0.9 v_max``,
``|w_r| <= 0.9 w_max``), builds the cell's set (memory only, no disk store, one cache per ``dt``
visited in grid order, so neighbours are warm-started alike at every ``dt``) and reports whether
a set exists, its rows and extents, the ratio of its extents to those at ``dt = 0.1`` for the
same twist, and the wall and CPU time of every cell (max and mean; CPU time is the figure on a
shared machine). Then times the cold and warm (disk store) start of ``TrackingMPC`` on
``figure8``.

    python bench/bench_terminal_sets.py [--dts 0.01 0.02 0.05 0.1 0.25] [--json F]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time

import numpy as np

from qpmpc import Lemniscate, MPCConfig, TrackingMPC
from qpmpc.terminal.cache import CertifiedSetCache
from qpmpc.terminal.store import TerminalSetStore

V_MAX, W_MAX = 0.5, 1.0
Q, P = np.diag([0.5, 0.5, 0.5]), np.diag([0.2, 0.2])
VS = (0.02, 0.05, 0.1, 0.2, 0.3, 0.45)
WS = (-0.9, -0.5, -0.1, 0.0, 0.3, 0.7, 0.9)


def coverage(dts: list[float]) -> dict:
    out: dict = {"cells": [], "build_s": []}
    ext: dict = {}
    for dt in dts:
        cache = CertifiedSetCache(dt, Q, P, V_MAX, W_MAX)
        for v in VS:
            for w in WS:
                t0, c0 = time.perf_counter(), time.process_time()
                cs = cache.lookup(v, w)
                wall, cpu = time.perf_counter() - t0, time.process_time() - c0
                row = {
                    "dt": dt,
                    "v": v,
                    "w": w,
                    "certified": cs is not None,
                    "wall_s": wall,
                    "cpu_s": cpu,
                }
                out["build_s"].append(cpu)
                if cs is not None:
                    row.update(rows=len(cs.h), extent=cs.extent.tolist(), lam=cs.lam)
                    ext[(dt, v, w)] = cs.extent
                out["cells"].append(row)
                print(row, flush=True)
        out.setdefault("per_dt", []).append(
            {
                "dt": dt,
                "builds": cache.stats.builds,
                "total_s": cache.stats.build_time_s,
                "max_s": cache.stats.max_build_time_s,
                "mean_s": cache.stats.build_time_s / max(1, cache.stats.builds),
            }
        )
        print(out["per_dt"][-1], flush=True)
    for row in out["cells"]:
        ref = ext.get((0.1, row["v"], row["w"]))
        if row["certified"] and ref is not None:
            row["ratio_to_dt_0.1"] = (np.array(row["extent"]) / ref).tolist()
    cpu = np.array(out["build_s"])
    out["cell_cpu_s"] = {"max": float(cpu.max()), "mean": float(cpu.mean())}
    for dt in dts:
        r = [
            min(c["ratio_to_dt_0.1"])
            for c in out["cells"]
            if c["dt"] == dt and "ratio_to_dt_0.1" in c
        ]
        out.setdefault("min_extent_ratio", {})[str(dt)] = min(r) if r else None
    print("cell cpu", out["cell_cpu_s"], "min ratio", out["min_extent_ratio"], flush=True)
    return out


def startup() -> dict:
    ref = Lemniscate(30.0, 0.4)
    cfg = MPCConfig()
    with tempfile.TemporaryDirectory() as d:
        os.environ["QPMPC_CACHE_DIR"] = d
        os.environ.pop("QPMPC_TERMINAL_CACHE", None)
        res = {}
        for label in ("cold", "warm"):
            import qpmpc.terminal.cache as tc

            tc._SHARED.clear()  # a new process: no in-memory sets
            t0 = time.perf_counter()
            ctl = TrackingMPC(cfg, ref)
            res[label] = {
                "constructor_s": time.perf_counter() - t0,
                "cells": ctl.terminal.cells,
                "builds": ctl.terminal.cell_stats.builds,
                "disk_loaded": ctl.terminal.cell_stats.disk_loaded,
            }
            print(label, res[label], flush=True)
        store = TerminalSetStore(d)
        res["files"] = sum(1 for _ in store.root.rglob("*.npz"))
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dts", type=float, nargs="+", default=[0.01, 0.02, 0.05, 0.1, 0.25])
    ap.add_argument("--json")
    args = ap.parse_args()
    doc = {"machine": {"python": platform.python_version(), "cpus": os.cpu_count()}}
    dts = sorted(set(args.dts) | {0.1})
    doc["coverage"] = coverage(dts)
    doc["startup_figure8"] = startup()
    if args.json:
        with open(args.json, "w") as f:
            json.dump(doc, f, indent=1)


if __name__ == "__main__":
    main()

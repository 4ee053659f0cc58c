"""The terminal grid's resolution trade-off (docs/terminal.md, "Grid"): for each candidate
(row_step, col_step) of GridParams, the cells, how many certified, rows, table bytes, build time,
and the set volume met along figure8 and an S-curve; also the reference-mode sets for scale.

    python bench/bench_terminal_grid.py [--grids 0.6,0.75 0.8,1.0 ...] [--store DIR]

Builds into DIR (default: a temporary directory, i.e. a cold build) one process, one core.
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np

from qpmpc import Lemniscate, MPCConfig, SampledReference
from qpmpc.terminal import CertifiedTerminalProvider, TerminalSetStore
from qpmpc.terminal.grid_layout import GridParams
from qpmpc.terminal.grid_provider import GRID_SET_PARAMS, GridTerminalProvider
from qpmpc.terminal.grid_tables import grid_tables


def s_curve() -> SampledReference:
    t = np.arange(0.0, 40.0, 0.05)
    return SampledReference.from_twists(t, 0.3 + 0.05 * np.cos(0.2 * t), 0.6 * np.sin(0.25 * t))


def volumes(prov, twists) -> np.ndarray:
    out = []
    for v, w in twists:
        cs = prov.cache.lookup(float(v), float(w))
        out.append(0.0 if cs is None else cs.volume)
    return np.array(out)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--grids", nargs="*", default=["0.6,0.75", "0.8,1.0", "1.2,1.5"])
    ap.add_argument("--store", default=None)
    args = ap.parse_args()
    cfg = MPCConfig(terminal_twists="grid")
    refs = {
        "figure8": Lemniscate(30.0, 0.4).twist_samples()[::10],
        "s-curve": s_curve().twist_samples()[::10],
    }
    root = args.store or tempfile.mkdtemp(prefix="grid-bench-")
    store = TerminalSetStore(root)
    ref_prov = CertifiedTerminalProvider(cfg, store=store)
    for name, tw in refs.items():
        ref_prov.prepare(tw)
        vol = volumes(ref_prov, tw)
        print(
            f"reference mode on {name}: median set volume {np.median(vol):.2e}, "
            f"min {vol.min():.2e}, cells {ref_prov.cells}"
        )
    print(
        "row_step col_step | coarse cells built certified | max_rows stored_rows | "
        "bytes double float | build_s | median vol figure8 s-curve | min vol"
    )
    for g in args.grids:
        rs, cs = map(float, g.split(","))
        gp = GridParams(row_step=rs, col_step=cs)
        prov = GridTerminalProvider(cfg, params=GRID_SET_PARAMS, grid=gp, store=store)
        t0 = time.perf_counter()
        prov.prepare()
        el = time.perf_counter() - t0
        grid = prov.grid
        tab = grid_tables(grid, prov.fallback_lqr)
        fc = grid.final_cells()
        n_cert = sum(e is not None for _, _, e in fc)
        med = [np.median(volumes(prov, tw)) for tw in refs.values()]
        allv = [e.volume for _, _, e in fc if e is not None]
        print(
            f"{rs:8.2f} {cs:8.2f} | {grid.layout.n_coarse:6d} {len(fc):5d} {grid.stats.builds:5d} "
            f"{n_cert:9d} | {tab.max_rows:8d} {len(tab.h):11d} | {tab.nbytes(8)['total']:12d} "
            f"{tab.nbytes(4)['total']:5d} | {el:7.1f} | {med[0]:.2e} {med[1]:.2e} | "
            f"{min(allv):.2e}  levels {grid.layout.levels}"
        )


if __name__ == "__main__":
    main()

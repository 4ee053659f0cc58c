"""Horizon scaling: ``mpc-default`` (certified terminal set) at several horizons, interleaved."""

from __future__ import annotations

import numpy as np

from qpmpc import MPCConfig, TrackingMPC

from .case_controllers import scenario_setup
from .closed_loop import Run, interleave
from .stats import summary


def run(scenario: str, horizons: list[int], steps: int, warmup: int, block: int, log=print):
    """``[{"horizon", "p50_us", "p99_us", "max_us", "stages", "iterations_p50"}, ...]``."""
    runs = []
    for N in horizons:
        cfg_kw, reference, pose0 = scenario_setup(scenario, N)
        cfg = MPCConfig(**cfg_kw)
        runs.append(
            Run(
                f"N={N}",
                lambda c=cfg, r=reference: TrackingMPC(c.replace(linearization="reference"), r),
                steps + warmup,
                pose0,
            )
        )
    log(f"  horizons {', '.join(str(N) for N in horizons)} in turns")
    interleave(runs, cfg.dt, block=block, log=log)
    rows = []
    for N, r in zip(horizons, runs, strict=True):
        row = {"horizon": N, **summary(r.step_us, warmup)}
        row["steps_timed"] = row.pop("n")
        row["stages"] = {s: summary(a, warmup) for s, a in r.stage_us.items()}
        row["iterations_p50"] = float(np.median(r.iterations[warmup : r.k])) if r.k else None
        row["fallbacks"] = int(r.fallback[: r.k].sum())
        if r.error:
            row["error"] = r.error
        rows.append(row)
    return rows

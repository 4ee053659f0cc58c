"""Per-stage timing of TrackingMPC.step on figure8 for several horizons.

Runs the closed loop for ``--steps`` steps (after ``--warmup`` discarded ones) and reports median,
p99 and max per stage, for a terminal preset (``--terminal none``: paper cost, no set; ``lqr``:
the certified set, the default), with the reference linearization (named: the default is RTI
since 2026-12-20; the baseline is of the reference linearization). Baseline (``none`` only),
measured in the same run on the same states: the same QP rebuilt and set up from scratch every
step, solved cold (what a straightforward implementation does).

    python bench/bench_step.py [--horizons 10 20 40] [--steps 1200] [--terminal none|lqr] [--json F]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np

from qpmpc import Lemniscate, MPCConfig, TrackingMPC, simulate
from qpmpc.model.discretization import discretize_reference
from qpmpc.model.models import tracking_error
from qpmpc.mpc.qp import TrackingQP

STAGES = ("reference", "linearize", "qp_update", "solve", "post", "total")


def _stats(x: np.ndarray) -> dict:
    return {"p50": float(np.median(x)), "p99": float(np.percentile(x, 99)), "max": float(x.max())}


def _rebuild_baseline(cfg: MPCConfig, ref, poses: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Wall time [us] of build + setup + cold solve per step on the recorded states."""
    N, dt = cfg.horizon, cfg.dt
    out = np.empty(len(times))
    for i, (q, t) in enumerate(zip(poses, times, strict=True)):
        t0 = time.perf_counter_ns()
        r = ref.horizon(t, dt, N)
        A, B = discretize_reference(r[:N, 3], r[:N, 4], dt)
        qp = TrackingQP(N, dt, cfg.Q, cfg.P, settings=cfg.solver)  # no terminal rows
        qp.set_dynamics(A, B)
        qp.set_initial_error(tracking_error(q, r[0]))
        lo = np.stack([-r[:N, 3], -cfg.w_max - r[:N, 4]], axis=-1)
        hi = np.stack([cfg.v_max - r[:N, 3], cfg.w_max - r[:N, 4]], axis=-1)
        qp.set_input_box(lo, hi)
        qp.set_terminal(0.5 * np.eye(3))
        qp.solve()
        out[i] = (time.perf_counter_ns() - t0) * 1e-3
    return out


def run(horizons: list[int], steps: int, warmup: int, terminal: str) -> dict:
    ref = Lemniscate(period=30.0, peak_speed=0.4)
    results = {}
    for N in horizons:
        cfg = MPCConfig.from_terminal(terminal, horizon=N, linearization="reference")
        ctl = TrackingMPC(cfg, ref)  # builds the certified terminal sets up front
        sim = simulate(ctl, pose0=(-0.2, 0.2, 0.3), duration=(steps + warmup) * cfg.dt)
        sl = slice(warmup, None)
        row = {s: _stats(sim.stage_us[s][sl]) for s in STAGES[:-1]}
        row["total"] = _stats(sim.step_us[sl])
        row["iterations"] = _stats(sim.iterations[sl].astype(float))
        if terminal == "none":  # the baseline builds the same QP (paper cost, no terminal rows)
            base = _rebuild_baseline(cfg, ref, sim.pose[:-1][sl], sim.t[sl])
            row["rebuild_baseline"] = _stats(base)
            row["speedup_vs_rebuild_p50"] = row["rebuild_baseline"]["p50"] / row["total"]["p50"]
        row["fallbacks"] = int(sim.fallback[sl].sum())
        row["steps"] = int(sim.steps - warmup)
        results[N] = row
    return results


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizons", type=int, nargs="+", default=[10, 20, 40])
    ap.add_argument("--steps", type=int, default=1200)
    ap.add_argument("--warmup", type=int, default=50)
    ap.add_argument("--terminal", default="none", help="terminal preset (as the CLI's --terminal)")
    ap.add_argument("--json")
    a = ap.parse_args()
    if a.steps < 1 or a.warmup < 0:
        ap.error("--steps must be >= 1 and --warmup >= 0")
    res = run(a.horizons, a.steps, a.warmup, a.terminal)
    print(
        f"TrackingMPC.step on figure8, --terminal {a.terminal}, reference linearization, "
        f"{a.steps} steps after "
        f"{a.warmup} warm-up, "
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"{time.strftime('%Y-%m-%d')}"
    )
    print("times in microseconds: p50 / p99 / max")
    hdr = (
        f"{'N':>3} | "
        + " | ".join(f"{s:>20}" for s in STAGES)
        + f" | {'rebuild baseline':>20} | speedup | iters p50 | fallbacks"
    )
    print(hdr)
    print("-" * len(hdr))
    for N, row in res.items():
        cells = [
            f"{row[s]['p50']:6.0f} /{row[s]['p99']:6.0f} /{row[s]['max']:6.0f}" for s in STAGES
        ]
        b = row.get("rebuild_baseline", {"p50": np.nan, "p99": np.nan, "max": np.nan})
        print(
            f"{N:>3} | "
            + " | ".join(f"{c:>20}" for c in cells)
            + f" | {b['p50']:6.0f} /{b['p99']:6.0f} /{b['max']:6.0f}"
            + f" | {row.get('speedup_vs_rebuild_p50', np.nan):6.1f}x"
            + f" | {row['iterations']['p50']:9.0f} | {row['fallbacks']:9d}"
        )
    if a.json:
        with open(a.json, "w") as fh:
            json.dump({str(k): v for k, v in res.items()}, fh, indent=1)


if __name__ == "__main__":
    main()

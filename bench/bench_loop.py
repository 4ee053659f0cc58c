"""Wall-clock fixed-rate loop benchmark: tick jitter, compute time and overruns.

Runs :class:`qpmpc.run.loop.FixedRateLoop` with the wall clock (sleep to each tick, then spin the
last ``--spin-us``) on the ``circle`` scenario with the MPC at ``dt = period`` (N = 20), against
the kinematic plant and the dynamic cascade (1 kHz inner loop simulated inside each tick), with
the default linearization (RTI) named explicitly, and
prints median / p99 / max of

* jitter: how late each tick started [µs],
* compute: measurement to command (safe command + MPC step) [µs],

plus overruns (a tick's work, plant included, ending after the next tick was due), deadline
misses (command not ready by ``t_k + budget``: late solves, which get the safe command, plus
ticks that started so late that an in-budget compute still missed) and budget-capped solves
that hit their iteration cap. Usage::

    python bench/bench_loop.py [--ticks 500] [--periods 10,20] [--budget-frac 0.5] [--json F]

Timing depends on the machine and its load; these are measurements, never assertions.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the checkout, for bench.*
from bench.machine import cpu_model  # noqa: E402
from qpmpc import MPCConfig, TrackingMPC, get_scenario  # noqa: E402
from qpmpc.core.config import DEFAULT_LINEARIZATION  # noqa: E402
from qpmpc.plants.cascade import DynamicPlant
from qpmpc.run.loop import FixedRateLoop, WallClock


def _stats(a: np.ndarray) -> tuple[float, float, float]:
    a = a[np.isfinite(a)]
    return float(np.median(a)), float(np.percentile(a, 99)), float(a.max())


def run_case(period_ms: float, plant: str, ticks: int, budget_frac: float, spin_us: float) -> dict:
    scen = get_scenario("circle")
    period = period_ms * 1e-3
    cfg = MPCConfig(**{**scen.config, "dt": period, "linearization": DEFAULT_LINEARIZATION})
    ctrl = TrackingMPC(cfg, scen.reference())
    p = DynamicPlant() if plant == "dynamic" else None
    loop = FixedRateLoop(
        ctrl, plant=p, clock=WallClock(spin_us=spin_us), budget=budget_frac * period
    )
    res = loop.run(scen.pose0, steps=ticks)
    j, c = _stats(res.jitter_us), _stats(res.compute_us)
    return {
        "period_ms": period_ms,
        "plant": plant,
        "linearization": ctrl.linearization,
        "ticks": ticks,
        "budget_us": budget_frac * period * 1e6,
        "jitter_us": dict(zip(("p50", "p99", "max"), j, strict=True)),
        "compute_us": dict(zip(("p50", "p99", "max"), c, strict=True)),
        "plant_us_p50": float(np.nanmedian(res.stage_us["plant"])),
        "overruns": res.events["overruns"],
        "deadline_misses": res.metrics["deadline_misses"],
        "late_solves": res.events["late"],
        "late_starts": res.events["late_start"],
        "iteration_limit": res.events["iteration_limit"],
        "resyncs": res.events.get("resyncs", 0),
        "max_iter_p50": float(np.median(res.max_iter)),
        "final_position_error_m": res.metrics["final_position_error"],
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=500)
    ap.add_argument("--periods", default="10,20", help="loop periods [ms], comma-separated")
    ap.add_argument("--plants", default="kinematic,dynamic")
    ap.add_argument("--budget-frac", type=float, default=0.5, help="budget as a fraction of T")
    ap.add_argument("--spin-us", type=float, default=200.0)
    ap.add_argument("--json", metavar="OUT.json")
    args = ap.parse_args(argv)
    periods = [float(p) for p in args.periods.split(",")]
    plants = args.plants.split(",")
    rows = []
    for per in periods:
        for pl in plants:
            rows.append(run_case(per, pl, args.ticks, args.budget_frac, args.spin_us))
    head = (
        f"{'T [ms]':>6} {'plant':>9} {'ticks':>5} | {'jitter p50/p99/max [us]':>24} | "
        f"{'compute p50/p99/max [us]':>25} | {'plant':>6} | {'over':>4} {'miss':>4} "
        f"{'capped':>6} | {'max_iter':>8}"
    )
    print(
        f"# qpmpc wall-clock loop benchmark, {time.strftime('%Y-%m-%d %H:%M')}, "
        f"{cpu_model()}, {os.cpu_count()} CPUs, Linux {platform.release()}, "
        f"Python {platform.python_version()}, load avg {os.getloadavg()[0]:.2f}"
    )
    print(
        f"# spin {args.spin_us:g} us, budget {args.budget_frac:g} T, MPC N=20 on circle, "
        f"linearization {DEFAULT_LINEARIZATION}"
    )
    print(head)
    print("-" * len(head))
    for r in rows:
        j, c = r["jitter_us"], r["compute_us"]
        print(
            f"{r['period_ms']:>6g} {r['plant']:>9} {r['ticks']:>5} | "
            f"{j['p50']:>6.0f} / {j['p99']:>6.0f} / {j['max']:>6.0f}   | "
            f"{c['p50']:>6.0f} / {c['p99']:>6.0f} / {c['max']:>6.0f}    | "
            f"{r['plant_us_p50']:>6.0f} | {r['overruns']:>4} {r['deadline_misses']:>4} "
            f"{r['iteration_limit']:>6} | {r['max_iter_p50']:>8.0f}"
        )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(
                {"machine": platform.platform(), "date": time.strftime("%Y-%m-%d"), "rows": rows},
                f,
                indent=1,
            )
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The real-time loop: :class:`qpmpc.run.loop.FixedRateLoop` on the wall clock at 100 Hz and 50 Hz.

The MPC (default terminal set, N 20, the default linearization named explicitly: RTI, whose
cold starts solve several QPs within the loop's per-step iteration cap) runs at ``dt = T`` on
the ``circle`` scenario (one twist, so one certified cell per rate) against the kinematic plant
and the dynamic cascade, with a budget of ``budget_frac * T``. Reported per case: tick jitter,
compute time (measurement to command), deadline misses, overruns and budget-capped solves.
Sleeping to each tick makes a case take ``ticks * T`` of wall time.
"""

from __future__ import annotations

import numpy as np

from qpmpc import MPCConfig, TrackingMPC, get_scenario
from qpmpc.core.config import DEFAULT_LINEARIZATION
from qpmpc.plants.cascade import DynamicPlant
from qpmpc.run.loop import FixedRateLoop, WallClock

from .stats import summary


def run_case(rate_hz: float, plant: str, ticks: int, budget_frac: float, spin_us: float) -> dict:
    """One wall-clock loop run; figures of the ticks after the first 1 %."""
    scen = get_scenario("circle")
    period = 1.0 / rate_hz
    cfg = MPCConfig(**{**scen.config, "dt": period, "linearization": DEFAULT_LINEARIZATION})
    ctrl = TrackingMPC(cfg, scen.reference())
    loop = FixedRateLoop(
        ctrl,
        plant=DynamicPlant() if plant == "dynamic" else None,
        clock=WallClock(spin_us=spin_us),
        budget=budget_frac * period,
    )
    res = loop.run(scen.pose0, steps=ticks)
    warm = max(1, ticks // 100)
    row = {
        "rate_hz": rate_hz,
        "plant": plant,
        "linearization": ctrl.linearization,
        "ticks": ticks,
        "budget_us": budget_frac * period * 1e6,
        "jitter": summary(res.jitter_us, warm),
        "compute": summary(res.compute_us, warm),
        "deadline_misses": int(res.metrics["deadline_misses"]),
        "overruns": int(res.events.get("overruns", 0)),
        "late_solves": int(res.events.get("late", 0)),
        "late_starts": int(res.events.get("late_start", 0)),
        "iteration_limit": int(res.events.get("iteration_limit", 0)),
        "max_iter_p50": float(np.median(res.max_iter)),
        "stages": {s: summary(a, warm) for s, a in res.stage_us.items()},
    }
    return row


def run(rates: list[float], plants: list[str], ticks: dict, budget_frac: float, log=print):
    """All (rate, plant) cases; ``ticks[rate]`` ticks each."""
    rows = []
    for rate in rates:
        for plant in plants:
            n = ticks[rate]
            log(f"  {rate:g} Hz, {plant} plant, {n} ticks ({n / rate:.0f} s)")
            try:
                rows.append(run_case(rate, plant, n, budget_frac, 200.0))
            except Exception as exc:
                rows.append(
                    {"rate_hz": rate, "plant": plant, "error": f"{type(exc).__name__}: {exc}"}
                )
    return rows

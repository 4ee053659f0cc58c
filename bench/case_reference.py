"""The reference window: ``Reference.horizon(t, dt, N, out)`` per reference type [µs]."""

from __future__ import annotations

import time

import numpy as np

from qpmpc import ConstantTwist, Lemniscate, SampledReference

_ns = time.perf_counter_ns


def references() -> dict:
    """One reference of each kind (the sampled one on a uniform 0.05 s grid)."""
    t = np.arange(0.0, 40.0 + 0.025, 0.05)
    sampled = SampledReference.from_twists(
        t, 0.25 + 0.1 * np.sin(0.4 * t), 0.5 * np.sin(0.3 * t), (0.5, -0.2, 0.3)
    )
    return {
        "lemniscate": Lemniscate(30.0, 0.4),
        "constant-twist": ConstantTwist(0.3, 0.3),
        "sampled": sampled,
        "sampled-past-end": sampled,
    }


def run(calls: int, horizon: int = 20, dt: float = 0.1, rounds: int = 20) -> dict:
    """p50/p99/max of single ``horizon`` calls, the kinds taking turns in ``rounds`` rounds."""
    refs = references()
    out = np.empty((horizon + 1, 5))
    per = max(1, calls // rounds)
    samples = {k: [] for k in refs}
    for r in range(rounds):
        for name, ref in refs.items():
            base = 39.0 if name == "sampled-past-end" else 3.0
            for i in range(per):
                t = base + 1e-3 * ((r * per + i) % 500)
                t0 = _ns()
                ref.horizon(t, dt, horizon, out=out)
                samples[name].append((_ns() - t0) * 1e-3)
    res = {}
    for name, s in samples.items():
        a = np.asarray(s)
        res[name] = {
            "p50_us": float(np.median(a)),
            "p99_us": float(np.percentile(a, 99)),
            "max_us": float(a.max()),
            "n": int(a.size),
        }
    return {"horizon": horizon, "dt": dt, "kinds": res}

"""A long run (10^5 steps) of the controller: bounded memory, no growth in step time.

The configuration is the cheapest real one (N = 5, no terminal set, constant-twist circle) so
that 10^5 steps of the full ``TrackingMPC.step`` fit in the test budget; ``bench/soak.py`` runs
the default configuration too and records the figures in ``bench/results/soak.json``.
"""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from qpmpc.model.models import unicycle_step

_SOAK = Path(__file__).resolve().parents[1] / "bench" / "soak.py"

STEPS = 100_000
# Bounds from the figures measured in docs/reliability.md. A 500-step traced window leaves a
# small constant (tracemalloc's bookkeeping, caches); the bound is crossed by any per-step leak
# of about 20 B or more (test_the_soak_catches_a_leak_and_a_slow_down).
HEAP_BOUND = 10 * 1024
# 2 MiB over the last three quarters (75 000 steps) is under 28 B/step: catches any per-step
# leak outside the Python heap (e.g. the solver's C workspace) larger than that.
RSS_BOUND = 2 * 1024 * 1024
# Median CPU time per step. Against a fresh twin stepped interleaved in the last block (the
# machine's load affects both alike): a quarter more catches work that grows with the run.
# Last block over first block: only a guard against gross growth, since even CPU time per step
# follows the machine's load, which may change between the two.
TWIN_RATIO_BOUND = 1.25
TIME_RATIO_BOUND = 3.0


def _load_soak():
    spec = importlib.util.spec_from_file_location("qpmpc_bench_soak", _SOAK)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def run():
    soak = _load_soak()
    controller, twin, pose0, dt = soak.cheap_case()
    return soak.soak(controller, pose0, STEPS, dt, window=500, twin=twin)


def test_commands_stay_in_U_and_the_error_converges(run):
    assert run["steps"] == STEPS
    assert run["max_violation"] <= 0.0 and run["fallbacks"] == 0
    assert max(abs(e) for e in run["final_error"]) < 1e-6


def test_memory_does_not_grow(run):
    assert run["heap_first"] is not None and run["heap_last"] is not None
    assert run["heap_first"] < HEAP_BOUND and run["heap_last"] < HEAP_BOUND
    assert len(run["rss"]) == 4
    if run["rss"][0] == 0:
        pytest.skip("no /proc/self/statm: RSS not measured on this platform")
    assert run["rss_growth"] < RSS_BOUND


def test_step_time_does_not_grow(run):
    assert run["twin_ratio"] < TWIN_RATIO_BOUND
    assert run["time_ratio"] < TIME_RATIO_BOUND


def test_soak_plant_is_the_exact_unicycle():
    """The soak's scalar plant against :func:`qpmpc.model.models.unicycle_step` (to a few ulp)."""
    soak = _load_soak()
    rng = np.random.default_rng(3)
    for _ in range(300):
        q = rng.uniform(-3, 3, 3)
        v, w, dt = rng.uniform(0, 1), rng.uniform(-2, 2) * rng.choice([1, 1e-3]), 0.1
        a = q.copy()
        soak._advance(a, v, w, dt)
        b = unicycle_step(q, np.array([v, w]), dt)
        assert abs(a[0] - b[0]) < 2e-15 and abs(a[1] - b[1]) < 2e-15
        assert abs(math.remainder(a[2] - b[2], 2 * math.pi)) < 2e-15


class _Leaky:
    """A stand-in controller that leaks ``leak`` floats per step and does ``work(k)`` extra
    work: checks that the soak's measurements catch what they are meant to."""

    def __init__(self, leak: int = 0, slow_down: bool = False) -> None:
        self.config = type("C", (), {"v_max": 1.0, "w_max": 1.0})()
        self.kept: list = []
        self.leak, self.slow_down, self.k = leak, slow_down, 0
        self._res = type("R", (), {"u": np.array([0.1, 0.0]), "fallback": False})()
        self._res.error = np.zeros(3)

    def step(self, pose, t):
        self.k += 1
        self.kept.extend(float(i) + t for i in range(self.leak))
        n = 200 + (self.k // 4 if self.slow_down else 0)
        np.sum(np.arange(n) * 1.0)  # work that grows with the run when slow_down
        return self._res


def test_the_soak_catches_a_leak_and_a_slow_down():
    soak = _load_soak()
    ok = soak.soak(_Leaky(), (0, 0, 0), 20_000, 0.1, twin=_Leaky())
    assert ok["heap_last"] < HEAP_BOUND and ok["twin_ratio"] < TWIN_RATIO_BOUND
    leaky = soak.soak(_Leaky(leak=1), (0, 0, 0), 20_000, 0.1)
    assert leaky["heap_last"] > HEAP_BOUND
    slow = soak.soak(_Leaky(slow_down=True), (0, 0, 0), 20_000, 0.1, twin=_Leaky())
    assert slow["twin_ratio"] > TWIN_RATIO_BOUND

"""The clocks and the iteration budget of the fixed-rate loop, alone (qpmpc.run.loop_clocks).

``WallClock`` is driven by a scripted time source (its ``_ns`` and ``time.sleep`` replaced by a
counter that only moves when asked), so its tick grid, jitter and re-anchoring are checked
exactly and without asserting any real time; the loop around it is tested in test_loop.py.
"""

from __future__ import annotations

import math

import pytest

import qpmpc.run.loop_clocks as lc
from qpmpc.core.errors import ConfigError
from qpmpc.run.loop_clocks import IterationBudget, SimulatedClock, WallClock


class ScriptedTime:
    """``now`` [ns] that moves by ``tick`` ns per read and by exactly the requested time per
    ``sleep``; records the sleeps."""

    def __init__(self, now: int = 10**12, tick: int = 1000) -> None:
        self.now, self.tick, self.sleeps = now, tick, []

    def ns(self) -> int:
        self.now += self.tick
        return self.now

    def sleep(self, s: float) -> None:
        self.sleeps.append(s)
        self.now += int(round(s * 1e9))


@pytest.fixture
def clock_time(monkeypatch):
    st = ScriptedTime()
    monkeypatch.setattr(lc, "_ns", st.ns)
    monkeypatch.setattr(lc.time, "sleep", st.sleep)
    return st


def test_wall_clock_sleeps_to_each_tick_then_spins(clock_time):
    c = WallClock(spin_us=200.0)
    assert c.spin_ns == 200_000 and c.kind == "wall"
    c.start(0.1)
    assert c.period_ns == 100_000_000 and c.resyncs == 0
    start = c.t_start
    jitter = c.wait(3)  # early: sleep to 200 us before the tick, then spin past it
    target = start + 3 * 100_000_000
    (slept,) = clock_time.sleeps
    assert slept == pytest.approx((target - (start + 1000) - 200_000) * 1e-9, rel=1e-12)
    assert 0 <= jitter * 1e3 <= clock_time.tick  # the first read at or after the tick
    assert jitter == pytest.approx((c._tick_ns - target) * 1e-3)
    clock_time.now += 5_000_000  # 5 ms of work
    assert c.elapsed_in_tick_us(3, 0.0) == pytest.approx(5000.0 + 1.0)  # + one read of 1 us
    assert c.compute_us(3, 12, 1234.5) == 1234.5  # the measured time, whatever was solved


def test_wall_clock_is_late_without_sleeping_and_reanchors_after_a_whole_period(clock_time):
    c = WallClock(spin_us=0.0)
    c.start(0.1)
    start = c.t_start
    clock_time.now = start + 100_000_000 + 30_000_000  # 30 ms after tick 1: late
    assert c.wait(1) == pytest.approx(30_000.0 + 1.0)
    assert clock_time.sleeps == [] and c.resyncs == 0 and c.t_start == start
    clock_time.now = start + 2 * 100_000_000 + 100_000_000  # exactly one period after tick 2
    c.wait(2)  # one period and one read late: re-anchored, tick 2 is now
    assert c.resyncs == 1 and c.t_start == c._tick_ns - 2 * 100_000_000
    late = c._tick_ns
    assert c.wait(3) >= 0 and clock_time.sleeps  # tick 3 is one period after the late tick 2
    assert c._tick_ns - late == pytest.approx(100_000_000, abs=2 * clock_time.tick)
    clock_time.now += 5 * 100_000_000  # far behind again: a second re-anchoring
    c.wait(4)
    assert c.resyncs == 2
    c.start(0.1)
    assert c.resyncs == 0  # a new run counts its own
    c.start(2.0)
    assert c.period_ns == 2_000_000_000 and WallClock().resyncs == 0


def test_wall_clock_a_tick_exactly_one_period_late_is_not_reanchored(monkeypatch):
    st = ScriptedTime(tick=0)  # reads do not move the clock
    monkeypatch.setattr(lc, "_ns", st.ns)
    c = WallClock(spin_us=0.0)
    c.start(0.1)
    st.now = c.t_start + 2 * 100_000_000
    assert c.wait(1) == 100_000.0 and c.resyncs == 0  # late by exactly one period
    st.now += 1
    c.wait(1)
    assert c.resyncs == 1


def test_simulated_clock_charges_the_model():
    c = SimulatedClock(overhead_us=150.0, per_iter_us=5.0, extra_us={4: 800.0, "7": 1})
    assert c.kind == "simulated" and c.wait(3) == 0.0
    assert c.compute_us(0, 10, measured_us=9e9) == 200.0
    assert c.compute_us(0, None, measured_us=9e9) == 150.0  # no solve ran
    assert c.compute_us(4, 2, 0.0) == 960.0 and c.compute_us(7, 0, 0.0) == 151.0
    assert c.elapsed_in_tick_us(4, 123.0) == 123.0
    calls = SimulatedClock(0.0, 2.0, extra_us=lambda k: 10.0 * k)
    assert calls.compute_us(3, 4, 0.0) == 38.0
    d = SimulatedClock()  # documented defaults: 150 us + 5 us per iteration, nothing extra
    assert d.compute_us(9, 10, 0.0) == 200.0 and d.compute_us(9, None, 0.0) == 150.0
    assert WallClock().spin_ns == 200_000


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: SimulatedClock(overhead_us=-1.0), "overhead_us"),
        (lambda: SimulatedClock(per_iter_us=0.0), "per_iter_us"),
        (lambda: SimulatedClock(extra_us=[1, 2]), "extra_us must be None, a dict or a callable"),
        (lambda: WallClock(spin_us=-1.0), "spin_us"),
        (lambda: IterationBudget(0.0, 1.0, 1.0, cap=10), "budget_us"),
        (lambda: IterationBudget(1.0, -1.0, 1.0, cap=10), "overhead_us"),
        (lambda: IterationBudget(1.0, 1.0, 0.0, cap=10), "per_iter_us"),
        (lambda: IterationBudget(1.0, 1.0, 1.0, cap=10, margin=0.0), "margin"),
        (lambda: IterationBudget(1.0, 1.0, 1.0, cap=10, alpha=-0.1), "alpha"),
        (lambda: IterationBudget(math.inf, 1.0, 1.0, cap=10), "budget_us"),
    ],
)
def test_bad_settings_name_the_setting(make, match):
    with pytest.raises(ConfigError, match=rf"^{match}"):
        make()


def test_zero_is_allowed_where_documented():
    assert SimulatedClock(overhead_us=0.0).compute_us(0, None, 0.0) == 0.0
    assert WallClock(spin_us=0.0).spin_ns == 0
    assert IterationBudget(100.0, 0.0, 1.0, cap=1000).max_iter() == 80  # margin 0.8 default


def test_budget_defaults_and_update_guards():
    """Defaults ``margin = 0.8``, no adaptation, ``alpha = 0.1``; ``update`` ignores a step with
    no iteration or a non-finite timing (either one), and folds in one iteration."""
    ib = IterationBudget(1000.0, 200.0, 8.0, cap=400)
    assert ib.max_iter() == 75 and not ib.adapt
    ib.update(400.0, 100.0, 10)
    assert (ib.overhead_us, ib.per_iter_us) == (200.0, 8.0)  # adapt off
    ad = IterationBudget(1000.0, 200.0, 8.0, cap=400, adapt=True)
    for args in ((400.0, 100.0, 0), (math.nan, 100.0, 10), (400.0, math.inf, 10)):
        ad.update(*args)
        assert (ad.overhead_us, ad.per_iter_us) == (200.0, 8.0), args
    ad.update(300.0, 4.0, 1)  # one iteration: a short solve that may lower the estimate
    assert ad.overhead_us == pytest.approx(200.0 + 0.1 * 100.0)  # alpha 0.1
    assert ad.per_iter_us == pytest.approx(8.0 + 0.1 * (4.0 - 8.0))


def test_budget_overhead_clip_only_once_there_is_an_estimate():
    """A zero overhead estimate takes the first sample whole (no ``2 x 0`` clip); a positive one
    clips each sample to twice itself (a small one too: ``0.5`` clips ``10`` to ``1``)."""
    ib = IterationBudget(1000.0, 0.0, 8.0, cap=400, adapt=True, alpha=0.5)
    ib.update(300.0, 80.0, 10)
    assert ib.overhead_us == pytest.approx(150.0)
    small = IterationBudget(1000.0, 0.5, 8.0, cap=400, adapt=True, alpha=0.5)
    small.update(10.0, 80.0, 10)
    assert small.overhead_us == pytest.approx(0.5 + 0.5 * (1.0 - 0.5))

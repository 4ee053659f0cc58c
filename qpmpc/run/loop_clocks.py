"""Clocks and the iteration budget of the fixed-rate loop (docs/design.md §7).

:class:`SimulatedClock` charges a *modelled* compute time ``overhead_us + per_iter_us *
iterations + extra_us(k)`` and never sleeps, so runs are deterministic and late solves can be
forced; :class:`WallClock` measures real time, sleeps to each tick and records jitter.
:class:`IterationBudget` derives OSQP's ``max_iter`` from the time budget.
"""

from __future__ import annotations

import math
import time

from ..core.errors import ConfigError
from ..core.validation import non_negative, positive

_ns = time.perf_counter_ns


def _pos(name: str, value, allow_zero: bool = False) -> float:
    return non_negative(name, value) if allow_zero else positive(name, value)


# ---------------------------------------------------------------------------------- budget
class IterationBudget:
    """Derives OSQP's ``max_iter`` from a time budget.

    ``max_iter = floor((margin * budget_us - overhead_us) / per_iter_us)``, clipped to
    ``[1, cap]``. ``overhead_us`` is the non-solve part of a step (reference sampling,
    linearization, QP update, post-processing, safe-command preparation) plus nothing of the
    solve; ``per_iter_us`` is the solve time divided by the iteration count (which includes the
    solve's fixed cost, so it over-estimates for short solves: conservative).

    Estimates come from the clock (known exactly for :class:`SimulatedClock`) or from a
    calibration (:meth:`FixedRateLoop.calibrate`: a few cold solves of the first problem, the
    largest figures kept), then, if ``adapt``, follow each step's measured timings with an
    exponential moving average (weight ``alpha``). Two guards keep one bad sample from
    collapsing the cap: the per-iteration figure is only raised by solves of at least
    ``min_iter_sample`` iterations (short solves are dominated by the solve's fixed cost; they
    may still lower it, so a cap driven low can recover), and
    each sample is clipped to twice the current estimate (a preempted step is a scheduling event,
    not a per-iteration cost; it still counts as a deadline miss if it was late).
    """

    min_iter_sample = 10

    def __init__(
        self,
        budget_us: float,
        overhead_us: float,
        per_iter_us: float,
        cap: int,
        margin: float = 0.8,
        adapt: bool = False,
        alpha: float = 0.1,
    ) -> None:
        self.budget_us = _pos("budget_us", budget_us)
        self.overhead_us = _pos("overhead_us", overhead_us, allow_zero=True)
        self.per_iter_us = _pos("per_iter_us", per_iter_us)
        self.cap = int(cap)
        self.margin = _pos("margin", margin)
        self.adapt = bool(adapt)
        self.alpha = _pos("alpha", alpha)

    def max_iter(self) -> int:
        """Current iteration cap (>= 1; when even one iteration does not fit, 1: the step will
        be late and the safe command applied)."""
        n = (self.margin * self.budget_us - self.overhead_us) / self.per_iter_us
        return int(min(max(math.floor(n), 1), self.cap))

    def update(self, overhead_us: float, solve_us: float, iterations: int) -> None:
        """Fold one step's measured timings into the estimates (when ``adapt``)."""
        if (
            not self.adapt
            or iterations < 1
            or not (math.isfinite(overhead_us) and math.isfinite(solve_us))
        ):
            return
        a = self.alpha
        o = min(overhead_us, 2.0 * self.overhead_us) if self.overhead_us > 0 else overhead_us
        self.overhead_us += a * (o - self.overhead_us)
        sample = min(solve_us / iterations, 2.0 * self.per_iter_us)
        # A short solve over-estimates the per-iteration cost, so it may only lower the estimate
        # (otherwise a cap driven below min_iter_sample could never recover).
        if iterations >= self.min_iter_sample or sample < self.per_iter_us:
            self.per_iter_us += a * (sample - self.per_iter_us)


# ---------------------------------------------------------------------------------- clocks
class SimulatedClock:
    """Deterministic clock: never sleeps; a step's compute time is *modelled*.

    ``compute_us = overhead_us + per_iter_us * iterations + extra_us(k)`` for a step that ran the
    solver, ``overhead_us + extra_us(k)`` for one that did not (bad measurement). ``extra_us`` is
    a callable ``k -> µs``, a dict ``{k: µs}`` or ``None`` (0), e.g. to make chosen ticks late.
    """

    kind = "simulated"

    def __init__(self, overhead_us: float = 150.0, per_iter_us: float = 5.0, extra_us=None) -> None:
        self.overhead_us = _pos("overhead_us", overhead_us, allow_zero=True)
        self.per_iter_us = _pos("per_iter_us", per_iter_us)
        if extra_us is None:
            self._extra = lambda k: 0.0
        elif isinstance(extra_us, dict):
            table = {int(k): float(v) for k, v in extra_us.items()}
            self._extra = lambda k: table.get(k, 0.0)
        elif callable(extra_us):
            self._extra = extra_us
        else:
            raise ConfigError(f"extra_us must be None, a dict or a callable, got {extra_us!r}")

    def start(self, period_s: float) -> None:
        """Begin a run (nothing to do)."""

    def wait(self, k: int) -> float:
        """Wait for tick ``k``; returns its start jitter [µs] (always 0 here)."""
        return 0.0

    def compute_us(self, k: int, iterations: int | None, measured_us: float) -> float:
        """The compute time charged to tick ``k`` [µs] (``iterations=None``: no solve ran)."""
        it = 0 if iterations is None else iterations
        return self.overhead_us + self.per_iter_us * it + float(self._extra(k))

    def elapsed_in_tick_us(self, k: int, compute_us: float) -> float:
        """Time from the tick to the end of its work [µs] (for overrun detection)."""
        return compute_us


class WallClock:
    """Real time: sleeps to each tick (``time.sleep`` until ``spin_us`` before it, then spins).

    Ticks are on a fixed grid ``t_start + k T`` (no drift); when the loop falls more than one
    period behind, the grid is re-anchored at the current tick (counted in ``resyncs``).
    """

    kind = "wall"

    def __init__(self, spin_us: float = 200.0) -> None:
        self.spin_ns = int(_pos("spin_us", spin_us, allow_zero=True) * 1e3)
        self.resyncs = 0

    def start(self, period_s: float) -> None:
        self.period_ns = int(round(period_s * 1e9))
        self.t_start = _ns()
        self.resyncs = 0
        self._tick_ns = self.t_start

    def wait(self, k: int) -> float:
        target = self.t_start + k * self.period_ns
        now = _ns()
        if now < target:
            rest = target - now - self.spin_ns
            if rest > 0:
                time.sleep(rest * 1e-9)
            while _ns() < target:
                pass
            now = _ns()
        jitter = (now - target) * 1e-3
        if now - target > self.period_ns:
            self.t_start = now - k * self.period_ns  # re-anchor: later ticks relative to now
            self.resyncs += 1
        self._tick_ns = now
        return jitter

    def compute_us(self, k: int, iterations: int | None, measured_us: float) -> float:
        return measured_us

    def elapsed_in_tick_us(self, k: int, compute_us: float) -> float:
        return (_ns() - self._tick_ns) * 1e-3

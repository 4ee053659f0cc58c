"""Fixed-rate control loop with a per-step time budget (design.md §7).

Each tick ``k`` (time ``t_k = t0 + k T``) the loop

1. waits for the tick (wall clock: sleeps, then spins the last ``spin_us``; records the jitter,
   i.e. how late the tick started),
2. reads the measurement (optionally corrupted by a ``measurement`` hook, for fault injection),
3. prepares the *safe command* first with ``controller.fallback_command(t, pose)`` (design §7's
   policy: next input of the shifted previous plan, else the terminal law saturated to ``U``, else
   the feed-forward), so that something valid is ready whatever the solver does,
4. sets the solver's ``max_iter`` from the budget (see :class:`IterationBudget`) and steps the
   controller,
5. classifies the step into exactly one outcome and applies the command:

   - ``ok``: fresh solution on time;
   - ``late``: the step took longer than the budget (a *deadline miss*): the safe command is
     applied. The late solution is kept by the controller as its warm start and as the plan the
     next fallback shifts (it was computed from this tick's measurement, and in this blocking
     single-threaded loop it exists before the next tick starts);
   - ``iteration_limit``: OSQP stopped at a budget-derived ``max_iter`` (below the configured
     one) and the result failed the controller's gate: the controller's fallback (same policy)
     is applied;
   - ``solver_failure``: any other unusable solver status (controller's fallback applied);
   - ``unusable``: the solver said solved but the result failed the gate (non-finite, outside the
     box), or the command returned is not finite: fallback applied;
   - ``bad_measurement``: the pose was not finite (``InputError`` from ``step``): the safe command
     (computed without the pose: shifted plan, else feed-forward) is applied; the loop goes on.

   Every applied command is projected onto ``U`` (a no-op for valid commands);
6. advances the plant by ``T`` with the command held.

The run's ``metrics["deadline_misses"]`` counts every tick whose command was not ready by
``t_k + budget``: the ``late`` ones plus ``late_start`` ticks (wall clock: woken so late that even
an in-budget compute missed the deadline).

Clocks: :class:`SimulatedClock` charges a *modelled* compute time ``overhead_us + per_iter_us *
iterations + extra_us(k)`` and never sleeps, so runs are deterministic and late solves can be
forced (a budget below ``overhead_us + per_iter_us``, or ``extra_us`` on chosen ticks).
:class:`WallClock` measures real time, sleeps to each tick and records jitter and overruns (a
tick whose work, including the plant, ended after the next tick was due).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .controller import saturate, validate_pose
from .errors import ConfigError, InputError
from .metrics import percentiles_us
from .plants import KinematicPlant
from .qp import OSQP_MAX_ITER
from .result import STAGES
from .simulation import SimulationResult, summarize_run

_ns = time.perf_counter_ns

#: Outcomes of a tick, in the order of the ``outcome`` codes stored per step.
OUTCOMES = ("ok", "late", "iteration_limit", "solver_failure", "unusable", "bad_measurement")
_OK, _LATE, _ITER, _FAIL, _UNUSABLE, _BAD = range(len(OUTCOMES))
FALLBACK_SOURCES = ("shifted", "terminal_law", "feedforward")


def _pos(name: str, value, allow_zero: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be a number, got {value!r}") from None
    if isinstance(value, bool) or not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise ConfigError(
            f"{name} must be a finite number {'>=' if allow_zero else '>'} 0, got {value!r}"
        )
    return v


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


# ---------------------------------------------------------------------------------- result
@dataclass
class LoopResult(SimulationResult):
    """A :class:`~qpmpc.SimulationResult` plus the loop's records.

    ``outcome (K,)`` codes into :data:`OUTCOMES`; ``events``: count per outcome plus
    ``fallback_<source>`` counts, ``overruns``, ``late_start`` (ticks whose compute fit the
    budget but which started so late that the command still missed ``t_k + budget``; they keep
    their fresh command, which is no staler than the safe one) and ``saturated`` (commands that
    needed the final projection onto ``U``); ``jitter_us (K,)`` tick start lateness;
    ``compute_us (K,)`` the compute time the deadline was judged on (modelled or measured);
    ``max_iter (K,)`` the cap used; ``source`` (K list) the fallback source of each non-``ok``
    tick (``None`` for ``ok``); ``clock`` ``"simulated"`` or ``"wall"``; ``period``,
    ``budget_us``.
    """

    outcome: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int8))
    events: dict = field(default_factory=dict)
    jitter_us: np.ndarray = field(default_factory=lambda: np.zeros(0))
    compute_us: np.ndarray = field(default_factory=lambda: np.zeros(0))
    max_iter: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    source: list = field(default_factory=list)
    clock: str = "simulated"
    period: float = float("nan")
    budget_us: float = float("nan")

    def outcome_names(self) -> list[str]:
        """Outcome of every tick as a name."""
        return [OUTCOMES[i] for i in self.outcome]


# ---------------------------------------------------------------------------------- the loop
class FixedRateLoop:
    """Runs ``controller`` against ``plant`` at a fixed period with a per-step budget.

    Parameters
    ----------
    controller
        Anything with ``config`` (``dt``, bounds, weights), ``reference``, ``step(pose, t)``,
        ``fallback_command(t, pose)``; ``set_max_iter(n)`` is used when present.
    plant
        A plant (``reset``, ``advance``, optional ``log``/``metrics``); default kinematic.
    period : float
        Loop period ``T`` [s]; default ``controller.config.dt``.
    budget : float
        Compute budget per step [s]; default ``0.5 * period``.
    clock : "simulated", "wall", SimulatedClock or WallClock
        Default ``"simulated"`` (a :class:`SimulatedClock` with its default cost model).
    margin : float
        Fraction of the budget the iteration cap aims at.
    adapt : bool or None
        Follow measured timings in the iteration budget (default: True for the wall clock).
    measurement : callable or None
        ``measurement(k, t, pose) -> pose`` applied to the true pose before the controller sees
        it (fault injection: return NaNs to simulate a bad measurement).
    """

    def __init__(
        self,
        controller,
        plant=None,
        period: float | None = None,
        budget: float | None = None,
        clock="simulated",
        margin: float = 0.8,
        adapt: bool | None = None,
        measurement: Callable | None = None,
    ) -> None:
        self.controller = controller
        self.plant = plant if plant is not None else KinematicPlant()
        cfg = controller.config
        self.period = _pos("period", period if period is not None else cfg.dt)
        self.budget = _pos("budget", budget if budget is not None else 0.5 * self.period)
        if clock == "simulated":
            clock = SimulatedClock()
        elif clock == "wall":
            clock = WallClock()
        if not isinstance(clock, (SimulatedClock, WallClock)):
            raise ConfigError(f"clock must be 'simulated', 'wall' or a clock object, got {clock!r}")
        self.clock = clock
        self.margin = _pos("margin", margin)
        self.adapt = (clock.kind == "wall") if adapt is None else bool(adapt)
        if measurement is not None and not callable(measurement):
            raise ConfigError("measurement must be a callable (k, t, pose) -> pose")
        self.measurement = measurement
        solver = getattr(cfg, "solver", None)
        self._cap = int(getattr(solver, "max_iter", 4000))
        self._can_cap = hasattr(controller, "set_max_iter")
        if clock.kind == "simulated":
            est = (clock.overhead_us, clock.per_iter_us)
        else:
            est = (0.5 * self.budget * 1e6, 10.0)  # replaced by calibrate()
        self.iteration_budget = IterationBudget(
            self.budget * 1e6, est[0], est[1], self._cap, margin=self.margin, adapt=self.adapt
        )

    # ------------------------------------------------------------------ calibration
    def calibrate(self, pose0, t0: float = 0.0, repeats: int = 5) -> tuple[float, float]:
        """Measure the step overhead and per-iteration solve cost [µs] on the first problem.

        Runs one discarded warm-up step (first calls pay one-time costs: caches, the first
        factorization), then ``repeats`` cold steps from ``pose0`` at ``t0`` (the controller is
        reset before each and after the last), keeps the largest overhead and per-iteration
        figures and stores them in :attr:`iteration_budget`. Returns ``(overhead_us,
        per_iter_us)``.
        """
        ctrl = self.controller
        q = validate_pose(pose0)
        over, per = 0.0, 0.0
        if self._can_cap:
            ctrl.set_max_iter(self._cap)
        for i in range(max(1, int(repeats)) + 1):
            if hasattr(ctrl, "reset"):
                ctrl.reset()
            a = _ns()
            ctrl.fallback_command(t0, q)
            safe_us = (_ns() - a) * 1e-3
            res = ctrl.step(q, t0)
            if i == 0:
                continue  # warm-up
            tm = res.timings_us
            solve = tm.get("solve", 0.0)
            over = max(over, tm.get("total", 0.0) - solve + safe_us)
            if res.iterations > 0:
                per = max(per, solve / res.iterations)
        if hasattr(ctrl, "reset"):
            ctrl.reset()
        ib = self.iteration_budget
        ib.overhead_us = over
        ib.per_iter_us = per if per > 0 else ib.per_iter_us
        return ib.overhead_us, ib.per_iter_us

    # ------------------------------------------------------------------ run
    def run(
        self,
        pose0=(0.0, 0.0, 0.0),
        duration: float = 10.0,
        t0: float = 0.0,
        steps: int | None = None,
        progress: Callable[[int, int], None] | None = None,
    ) -> LoopResult:
        """Run ``K = steps`` (default ``round(duration / period)``) ticks from ``pose0`` at t0."""
        ctrl, plant, clock = self.controller, self.plant, self.clock
        cfg = ctrl.config
        T = self.period
        if steps is None:
            dur = _pos("duration", duration)
            K = max(1, int(round(dur / T)))
        else:
            if isinstance(steps, bool) or int(steps) != steps or steps < 1:
                raise ConfigError(f"steps must be an integer >= 1, got {steps!r}")
            K = int(steps)
        q0 = validate_pose(pose0)
        if clock.kind == "wall" and self.adapt:
            self.calibrate(q0, t0)
        plant.reset(q0, t0)
        if hasattr(ctrl, "reset"):
            ctrl.reset()
        v_max, w_max = cfg.v_max, cfg.w_max
        budget_us = self.budget * 1e6
        period_us = T * 1e6
        ib = self.iteration_budget

        t = t0 + T * np.arange(K)
        pose = np.empty((K + 1, 3))
        command = np.empty((K, 2))
        outcome = np.zeros(K, dtype=np.int8)
        iters = np.zeros(K, dtype=np.int64)
        cap_k = np.zeros(K, dtype=np.int64)
        slack = np.zeros(K, dtype=bool)
        jitter = np.zeros(K)
        compute = np.zeros(K)
        overrun = np.zeros(K, dtype=bool)
        step_us = np.full(K, np.nan)
        stage_us = {s: np.full(K, np.nan) for s in (*STAGES, "safe", "plant")}
        counts = dict.fromkeys(OUTCOMES, 0)
        sources: list[str | None] = [None] * K
        src_counts = dict.fromkeys(FALLBACK_SOURCES, 0)
        saturated = 0
        late_start = 0
        cur_cap = -1
        pose[0] = q0
        clock.start(T)
        for k in range(K):
            tk = float(t[k])
            jitter[k] = clock.wait(k)
            a = _ns()
            meas = pose[k] if self.measurement is None else self.measurement(k, tk, pose[k].copy())
            u_safe, src_safe = ctrl.fallback_command(tk, meas)
            b = _ns()
            stage_us["safe"][k] = (b - a) * 1e-3
            if self._can_cap:
                n_cap = ib.max_iter()
                if n_cap != cur_cap:
                    ctrl.set_max_iter(n_cap)
                    cur_cap = n_cap
                cap_k[k] = n_cap
            try:
                res = ctrl.step(meas, tk)
            except InputError:
                res = None
            c = _ns()
            measured = (c - a) * 1e-3
            if res is None:
                code, u, src = _BAD, u_safe, src_safe
                compute[k] = clock.compute_us(k, None, measured)
            else:
                iters[k] = res.iterations
                slack[k] = res.slack_active
                tm = res.timings_us
                for s in STAGES:
                    if s in tm:
                        stage_us[s][k] = tm[s]
                step_us[k] = tm.get("total", np.nan)
                compute[k] = clock.compute_us(k, res.iterations, measured)
                u = res.u
                if compute[k] > budget_us:
                    code, u, src = _LATE, u_safe, src_safe
                elif res.fallback:
                    reason = res.fallback_reason or ""
                    if res.status_val == OSQP_MAX_ITER and self._can_cap and cap_k[k] < self._cap:
                        code = _ITER
                    elif reason.startswith("solver status"):
                        code = _FAIL
                    else:
                        code = _UNUSABLE
                    src = res.fallback_source or "feedforward"
                elif not (math.isfinite(u[0]) and math.isfinite(u[1])):
                    code, u, src = _UNUSABLE, u_safe, src_safe
                else:
                    code, src = _OK, None
                if self.adapt:
                    ib.update(measured - tm.get("solve", 0.0), tm.get("solve", 0.0), res.iterations)
            uk = command[k]
            uk[0], uk[1] = u[0], u[1]
            v0, w0 = uk[0], uk[1]
            saturate(uk, v_max, w_max)
            if uk[0] != v0 or uk[1] != w0:
                saturated += 1
            outcome[k] = code
            counts[OUTCOMES[code]] += 1
            if code != _LATE and jitter[k] + compute[k] > budget_us:
                late_start += 1  # computed in budget, but the tick itself started too late
            if src is not None and code != _OK:
                src_counts[src] = src_counts.get(src, 0) + 1
                sources[k] = src
            d = _ns()
            pose[k + 1] = plant.advance(uk, tk, T)
            stage_us["plant"][k] = (_ns() - d) * 1e-3
            overrun[k] = clock.elapsed_in_tick_us(k, compute[k]) > period_us
            if progress is not None:
                progress(k + 1, K)

        fallback = outcome != _OK
        failures = np.isin(outcome, (_ITER, _FAIL, _UNUSABLE))
        ref, error, metrics, timing = summarize_run(
            ctrl.reference,
            cfg,
            plant,
            t,
            T,
            pose,
            command,
            fallback,
            failures,
            counts["late"] + late_start,
            step_us,
            stage_us,
        )
        metrics["bad_measurements"] = counts["bad_measurement"]
        metrics["overruns"] = int(overrun.sum())
        events = dict(counts)
        events.update({f"fallback_{s}": n for s, n in src_counts.items()})
        events["overruns"] = int(overrun.sum())
        events["late_start"] = late_start
        events["saturated"] = saturated
        if isinstance(clock, WallClock):
            events["resyncs"] = clock.resyncs
        timing["compute"] = percentiles_us(compute)
        timing["jitter"] = percentiles_us(jitter)
        extras = dict(plant.log()) if hasattr(plant, "log") else {}
        extras["loop_events"] = events
        extras["outcome"] = [OUTCOMES[i] for i in outcome]
        extras["jitter_us"] = jitter
        extras["compute_us"] = compute
        extras["max_iter"] = cap_k
        extras["fallback_source"] = sources
        return LoopResult(
            t=t,
            pose=pose,
            reference=ref,
            command=command,
            error=error,
            fallback=fallback,
            solver_failure=failures,
            iterations=iters,
            slack_active=slack,
            step_us=step_us,
            stage_us={s: a for s, a in stage_us.items() if np.any(np.isfinite(a))},
            dt=T,
            v_max=v_max,
            w_max=w_max,
            metrics=metrics,
            timing_us=timing,
            extras=extras,
            outcome=outcome,
            events=events,
            jitter_us=jitter,
            compute_us=compute,
            max_iter=cap_k,
            source=sources,
            clock=clock.kind,
            period=T,
            budget_us=budget_us,
        )


__all__ = [
    "FALLBACK_SOURCES",
    "OUTCOMES",
    "FixedRateLoop",
    "IterationBudget",
    "LoopResult",
    "SimulatedClock",
    "WallClock",
]

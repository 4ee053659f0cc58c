"""Fixed-rate control loop with a per-step time budget (docs/design.md §7).

Each tick ``k`` (time ``t_k = t0 + k T``) the loop

1. waits for the tick (wall clock: sleeps, then spins the last ``spin_us``; records the jitter,
   i.e. how late the tick started),
2. reads the measurement (optionally corrupted by a ``measurement`` hook, for fault injection),
3. prepares the *safe command* first with ``controller.fallback_command(t, pose)`` (design §7's
   policy: next input of the shifted previous plan, else the terminal law saturated to ``U``, else
   the feed-forward), so that something valid is ready whatever the solver does,
4. sets the solver's ``max_iter`` from the budget (see :class:`IterationBudget`; for the whole
   step, over all its QP solves, where the controller can bound that) and steps the controller,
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

from ..core.errors import ConfigError, InputError
from ..core.protocols import Controller, Plant, require
from ..core.result import STAGES, FallbackReason, FallbackSource, SolverStatus
from ..core.validation import integer
from ..model.measurement import validate_pose
from ..model.metrics import percentiles_us
from ..model.references import Reference
from ..model.saturation import saturate
from ..plants.kinematic import KinematicPlant
from .loop_clocks import IterationBudget, SimulatedClock, WallClock, _pos
from .simulation import RunRecord, SimulationResult, finish_run, start_run, terminal_summary

_ns = time.perf_counter_ns

#: Outcomes of a tick, in the order of the ``outcome`` codes stored per step.
OUTCOMES = ("ok", "late", "iteration_limit", "solver_failure", "unusable", "bad_measurement")
_OK, _LATE, _ITER, _FAIL, _UNUSABLE, _BAD = range(len(OUTCOMES))
FALLBACK_SOURCES = tuple(s.value for s in FallbackSource)
_SOLVER_FAILURES = (FallbackReason.SOLVER_STATUS, FallbackReason.SOLVER_ERROR)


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
        ``fallback_command(t, pose)``; ``set_max_iter(n)`` is used when present, and
        ``set_step_iteration_budget(n)`` (the cap for a whole step of several QP solves) too.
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
        require(self.plant, Plant, "plant")
        require(controller, Controller, "controller")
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
        # A generated controller's build has its own cap (qpmpc.codegen.iteration_cap).
        self._cap = int(getattr(controller, "max_iter_default", cfg.solver.max_iter))
        self._can_cap = bool(controller.iteration_cap)
        # A controller that solves several QPs in a step (RTI's cold start, SQP) takes the cap
        # for the whole step when it can (TrackingMPC.set_step_iteration_budget).
        self._step_budget = getattr(controller, "set_step_iteration_budget", None)
        if isinstance(clock, SimulatedClock):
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
            self._set_cap(self._cap)
        for i in range(max(1, int(repeats)) + 1):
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
        reference=None,
    ) -> LoopResult:
        """Run ``K = steps`` (default ``round(duration / period)``) ticks from ``pose0`` at t0.

        As in :func:`~qpmpc.simulate`: ``reference`` (what the metrics measure against) defaults
        to the controller's (or the base reference it was built from by
        :func:`~qpmpc.run.simulation.controller_reference`); on a plant with two points (the
        Husky) ``pose0`` is the pose of the point the reference describes, the first measured
        pose is the plant's ``start_pose()`` and the metrics are of the base by default."""
        if steps is None:
            K = max(1, int(round(_pos("duration", duration) / self.period)))
        else:
            K = integer("steps", steps, minimum=1)
        q0 = validate_pose(pose0)
        reference, start = start_run(self.controller, reference, self.plant, q0, t0)
        if self.clock.kind == "wall" and self.adapt:
            self.calibrate(start, t0)  # leaves the controller reset, the plant untouched
        rec = _Ticks(K, t0, self.period, start)
        rec.reference = reference
        self._cur_cap = -1
        self.clock.start(self.period)
        for k in range(K):
            self._tick(rec, k)
            if progress is not None:
                progress(k + 1, K)
        return self._result(rec)

    def _tick(self, rec: _Ticks, k: int) -> None:
        """One tick: wait, measure, safe command, cap, step, classify, apply, advance."""
        ctrl, clock = self.controller, self.clock
        tk = float(rec.t[k])
        rec.jitter[k] = clock.wait(k)
        a = _ns()
        pose = rec.pose[k]
        meas = pose if self.measurement is None else self.measurement(k, tk, pose.copy())
        u_safe, src_safe = ctrl.fallback_command(tk, meas)
        rec.stage_us["safe"][k] = (_ns() - a) * 1e-3
        if self._can_cap:
            n_cap = self.iteration_budget.max_iter()
            if n_cap != self._cur_cap:
                self._set_cap(n_cap)
                self._cur_cap = n_cap
            rec.cap[k] = n_cap
        try:
            res = ctrl.step(meas, tk)
        except InputError:
            res = None
        measured = (_ns() - a) * 1e-3
        if res is None:
            code, u, src = _BAD, u_safe, src_safe
            rec.compute[k] = clock.compute_us(k, None, measured)
        else:
            code, u, src = self._classify(rec, k, res, measured, u_safe, src_safe)
        rec.apply(k, code, u, src, self.controller.config, self.budget * 1e6)
        d = _ns()
        rec.pose[k + 1] = self.plant.advance(rec.command[k], tk, self.period)
        rec.stage_us["plant"][k] = (_ns() - d) * 1e-3
        rec.overrun[k] = clock.elapsed_in_tick_us(k, rec.compute[k]) > self.period * 1e6

    def _set_cap(self, n: int) -> None:
        """OSQP's iterations of one step at most ``n`` (per solve where the controller cannot
        bound a whole step)."""
        self.controller.set_max_iter(n)
        if self._step_budget is not None:
            self._step_budget(n)

    def _classify(self, rec: _Ticks, k: int, res, measured: float, u_safe, src_safe):
        """``(outcome code, command, fallback source)`` of a step that returned ``res``."""
        rec.record_step(k, res)
        rec.compute[k] = self.clock.compute_us(k, res.iterations, measured)
        u = res.u
        if rec.compute[k] > self.budget * 1e6:
            code, u, src = _LATE, u_safe, src_safe
        elif res.fallback:
            capped = self._can_cap and rec.cap[k] < self._cap
            if res.solver_status == SolverStatus.MAX_ITER and capped:
                code = _ITER
            elif res.fallback_reason in _SOLVER_FAILURES:
                code = _FAIL
            else:
                code = _UNUSABLE
            src = res.fallback_source or FallbackSource.FEEDFORWARD
        elif not (math.isfinite(u[0]) and math.isfinite(u[1])):
            code, u, src = _UNUSABLE, u_safe, src_safe
        else:
            code, src = _OK, None
        if self.adapt:
            solve = res.timings_us.get("solve", 0.0)
            self.iteration_budget.update(measured - solve, solve, res.iterations)
        return code, u, src

    def _result(self, rec: _Ticks) -> LoopResult:
        """The :class:`LoopResult` of the recorded ticks."""
        ctrl, T = self.controller, self.period
        cfg = ctrl.config
        fallback = rec.outcome != _OK
        failures = np.isin(rec.outcome, (_ITER, _FAIL, _UNUSABLE))
        run = RunRecord(
            rec.t,
            T,
            rec.pose,
            rec.command,
            fallback,
            failures,
            rec.counts["late"] + rec.late_start,
            rec.step_us,
            rec.stage_us,
        )
        reference = rec.reference if rec.reference is not None else ctrl.reference
        ref, error, metrics, timing, extras = finish_run(ctrl, reference, self.plant, run)
        n_over = int(rec.overrun.sum())
        metrics["bad_measurements"] = rec.counts["bad_measurement"]
        metrics["overruns"] = n_over
        events = dict(rec.counts)
        events.update({f"fallback_{s}": n for s, n in rec.src_counts.items()})
        events.update(overruns=n_over, late_start=rec.late_start, saturated=rec.saturated)
        if isinstance(self.clock, WallClock):
            events["resyncs"] = self.clock.resyncs
        timing["compute"] = percentiles_us(rec.compute)
        timing["jitter"] = percentiles_us(rec.jitter)
        extras.update(
            loop_events=events,
            outcome=[OUTCOMES[i] for i in rec.outcome],
            jitter_us=rec.jitter,
            compute_us=rec.compute,
            max_iter=rec.cap,
            fallback_source=rec.sources,
        )
        return LoopResult(
            t=rec.t,
            pose=rec.pose,
            reference=ref,
            command=rec.command,
            error=error,
            fallback=fallback,
            solver_failure=failures,
            iterations=rec.iters,
            slack_active=rec.slack,
            step_us=rec.step_us,
            stage_us={s: a for s, a in rec.stage_us.items() if np.any(np.isfinite(a))},
            dt=T,
            v_max=cfg.v_max,
            w_max=cfg.w_max,
            metrics=metrics,
            timing_us=timing,
            extras=extras,
            terminal=terminal_summary(
                ctrl, rec.certified, rec.imposed, rec.slack, rec.cuts, rec.cuts_exhausted
            ),
            outcome=rec.outcome,
            events=events,
            jitter_us=rec.jitter,
            compute_us=rec.compute,
            max_iter=rec.cap,
            source=rec.sources,
            clock=self.clock.kind,
            period=T,
            budget_us=self.budget * 1e6,
        )


class _Ticks:
    """Preallocated per-tick records of one run of ``K`` ticks."""

    def __init__(self, K: int, t0: float, T: float, q0: np.ndarray) -> None:
        self.t = t0 + T * np.arange(K)
        self.pose = np.empty((K + 1, 3))
        self.pose[0] = q0
        self.command = np.empty((K, 2))
        self.outcome = np.zeros(K, dtype=np.int8)
        self.iters = np.zeros(K, dtype=np.int64)
        self.cap = np.zeros(K, dtype=np.int64)
        self.slack = np.zeros(K, dtype=bool)
        self.certified = np.zeros(K, dtype=bool)
        self.imposed = np.zeros(K, dtype=bool)
        self.cuts = np.zeros(K, dtype=np.int64)  # cut rounds of the slot rows per tick
        self.cuts_exhausted = np.zeros(K, dtype=bool)
        self.jitter = np.zeros(K)
        self.compute = np.zeros(K)
        self.overrun = np.zeros(K, dtype=bool)
        self.step_us = np.full(K, np.nan)
        self.stage_us = {s: np.full(K, np.nan) for s in (*STAGES, "safe", "plant")}
        self.counts = dict.fromkeys(OUTCOMES, 0)
        self.sources: list[str | None] = [None] * K
        self.src_counts = dict.fromkeys(FALLBACK_SOURCES, 0)
        self.saturated = 0
        self.late_start = 0
        self.reference: Reference | None = None  # what the metrics measure against (the run's)

    def record_step(self, k: int, res) -> None:
        """What the controller reported at tick ``k``."""
        self.iters[k] = res.iterations
        self.slack[k] = res.slack_active
        self.certified[k] = res.terminal_certified
        self.imposed[k] = res.terminal_imposed
        self.cuts[k], self.cuts_exhausted[k] = res.terminal_cut_rounds, res.terminal_cuts_exhausted
        tm = res.timings_us
        for s in STAGES:
            if s in tm:
                self.stage_us[s][k] = tm[s]
        self.step_us[k] = tm.get("total", np.nan)

    def apply(self, k: int, code: int, u, src, cfg, budget_us: float) -> None:
        """Project the command onto ``U`` and count the tick's outcome and fallback source."""
        uk = self.command[k]
        uk[0], uk[1] = u[0], u[1]
        v0, w0 = uk[0], uk[1]
        saturate(uk, cfg.v_max, cfg.w_max)
        if uk[0] != v0 or uk[1] != w0:
            self.saturated += 1
        self.outcome[k] = code
        self.counts[OUTCOMES[code]] += 1
        if code != _LATE and self.jitter[k] + self.compute[k] > budget_us:
            self.late_start += 1  # computed in budget, but the tick itself started too late
        if src is not None and code != _OK:
            src = str(src)
            self.src_counts[src] = self.src_counts.get(src, 0) + 1
            self.sources[k] = src


__all__ = [
    "FALLBACK_SOURCES",
    "OUTCOMES",
    "FixedRateLoop",
    "IterationBudget",
    "LoopResult",
    "SimulatedClock",
    "WallClock",
]

"""The fixed-rate loop: budgets that force late solves, injected bad measurements, unusable
results, the iteration budget, determinism of the simulated clock, and a short wall-clock run
(timing asserted only loosely: ticks cannot start early)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from qpmpc import MPCConfig, TrackingMPC, get_scenario
from qpmpc.core.errors import ConfigError, InputError
from qpmpc.core.result import FallbackReason, FallbackSource, SolverStatus, StepResult
from qpmpc.model.metrics import input_violation
from qpmpc.model.saturation import saturate
from qpmpc.plants.cascade import DynamicPlant
from qpmpc.run.loop import (
    FALLBACK_SOURCES,
    OUTCOMES,
    FixedRateLoop,
    IterationBudget,
    SimulatedClock,
    WallClock,
)

SCEN = get_scenario("circle")


def _mpc(**kw):
    """MPC with the LQR terminal cost and no terminal set: the loop is controller-agnostic, and
    this choice never needs a fallback on this scenario, so every non-ok tick is one we forced
    (the project's default terminal may change)."""
    return TrackingMPC(
        MPCConfig.from_terminal("lqr-cost", **{**SCEN.config, **kw}), SCEN.reference()
    )


def _check_accounting(res, K):
    """Every tick has exactly one outcome; counts match; every applied command is in U."""
    assert res.outcome.shape == (K,)
    assert sum(res.events[o] for o in OUTCOMES) == K
    for i, o in enumerate(OUTCOMES):
        assert res.events[o] == int(np.sum(res.outcome == i))
    n_fallback = K - res.events["ok"]
    assert sum(res.events[f"fallback_{s}"] for s in FALLBACK_SOURCES) == n_fallback
    assert res.metrics["fallbacks"] == n_fallback
    assert res.metrics["deadline_misses"] == res.events["late"] + res.events["late_start"]
    if res.clock == "simulated":
        assert res.events["late_start"] == 0  # ticks start on time by construction
    assert input_violation(res.command, res.v_max, res.w_max) == 0.0
    assert np.all(np.isfinite(res.command))


class Recorder:
    """Wraps a controller and records each step's plan (to check the shifted fallback)."""

    def __init__(self, inner):
        self.inner = inner
        self.config = inner.config
        self.reference = inner.reference
        self.terminal = inner.terminal
        self.iteration_cap = inner.iteration_cap
        self.plans: dict[int, np.ndarray] = {}

    def reset(self):
        self.inner.reset()
        self.plans.clear()

    def set_max_iter(self, n):
        self.inner.set_max_iter(n)

    def fallback_command(self, t, pose=None):
        return self.inner.fallback_command(t, pose)

    def step(self, pose, t):
        res = self.inner.step(pose, t)
        if not res.fallback:
            self.plans[int(round(t / self.config.dt))] = res.predicted_inputs.copy()
        return res


def test_budget_below_any_solve_makes_every_tick_late():
    clock = SimulatedClock(overhead_us=100.0, per_iter_us=10.0)
    loop = FixedRateLoop(_mpc(), clock=clock, budget=50e-6)  # < overhead + 1 iteration
    res = loop.run(SCEN.pose0, 10.0)
    K = 100
    _check_accounting(res, K)
    assert res.events["late"] == K
    assert np.all(res.max_iter == 1)  # not even one iteration fits: cap at the minimum
    # First tick: no plan yet, so the terminal law; later ticks shift the last usable plan.
    assert res.outcome_names()[0] == "late"
    assert res.events["fallback_lqr_law"] >= 1
    assert res.events["fallback_feedforward"] == 0  # the pose was always finite


def test_forced_late_ticks_apply_the_shifted_previous_plan():
    late = {10: 1e6, 11: 1e6, 25: 1e6}  # extra modelled µs on chosen ticks
    ctrl = Recorder(_mpc())
    loop = FixedRateLoop(ctrl, clock=SimulatedClock(150.0, 5.0, extra_us=late), budget=0.01)
    res = loop.run(SCEN.pose0, 5.0)
    _check_accounting(res, 50)
    assert [k for k, o in enumerate(res.outcome_names()) if o != "ok"] == [10, 11, 25]
    assert res.events["late"] == 3 and res.events["fallback_shifted"] == 3
    assert res.metrics["deadline_misses"] == 3
    cfg = ctrl.config
    for k in (10, 11, 25):
        # The late solve of tick 10 is kept as the plan tick 11 shifts (documented policy).
        expect = saturate(ctrl.plans[k - 1][1].copy(), cfg.v_max, cfg.w_max)
        np.testing.assert_allclose(res.command[k], expect, rtol=0, atol=1e-12)
    # Overruns: the 1 s of extra compute exceeds the 0.1 s period.
    assert res.events["overruns"] == 3


def test_simulated_clock_is_deterministic():
    def run():
        clk = SimulatedClock(150.0, 5.0, extra_us=lambda k: 1e5 if k % 7 == 3 else 0.0)
        return FixedRateLoop(_mpc(), clock=clk, budget=0.01).run(SCEN.pose0, 4.0)

    a, b = run(), run()
    np.testing.assert_array_equal(a.command, b.command)
    np.testing.assert_array_equal(a.outcome, b.outcome)
    assert a.events["late"] == len([k for k in range(40) if k % 7 == 3])


def test_injected_bad_measurements_never_stop_the_loop():
    bad_ticks = set(range(3, 300, 7)) | {0}

    def corrupt(k, t, pose):
        if k in bad_ticks:
            pose[k % 3] = np.nan if k % 2 else np.inf
        return pose

    loop = FixedRateLoop(_mpc(), measurement=corrupt)
    res = loop.run(SCEN.pose0, SCEN.duration)
    _check_accounting(res, 300)
    assert res.events["bad_measurement"] == len(bad_ticks)
    assert res.metrics["bad_measurements"] == len(bad_ticks)
    names = res.outcome_names()
    assert all(names[k] == "bad_measurement" for k in bad_ticks)
    # Tick 0 has no plan and no pose: feed-forward. Later bad ticks shift the previous plan
    # (the terminal law needs a pose).
    assert res.source[0] == "feedforward"
    assert all(res.source[k] == "shifted" for k in bad_ticks - {0})
    assert res.metrics["final_position_error"] < 0.02  # still tracks (measured ~1e-5 m)


def test_accounting_with_the_default_controller():
    """Whatever the project's default terminal ingredients do (some solves may fail), every
    tick is classified once, counted, and commanded inside U."""
    ctrl = TrackingMPC(MPCConfig(**SCEN.config), SCEN.reference())
    clock = SimulatedClock(150.0, 5.0, extra_us={4: 1e6, 9: 1e6})
    res = FixedRateLoop(ctrl, clock=clock, budget=0.01).run(SCEN.pose0, 3.0)
    _check_accounting(res, 30)
    assert res.outcome_names()[4] == "late" and res.outcome_names()[9] == "late"


def test_iteration_cap_from_budget():
    clock = SimulatedClock(overhead_us=100.0, per_iter_us=10.0)
    # One QP solve per step: the cap is per solve (RTI's cold start makes up to
    # cold_start_iterations solves on its first step, each capped).
    ctl = _mpc(linearization="reference")
    loop = FixedRateLoop(ctl, clock=clock, budget=400e-6, margin=1.0)
    assert loop.iteration_budget.max_iter() == 30  # floor((400 - 100) / 10)
    res = loop.run(SCEN.pose0, 5.0)
    _check_accounting(res, 50)
    assert np.all(res.max_iter == 30)
    assert res.iterations.max() <= 30
    assert res.events["late"] == 0  # the cap keeps every modelled step inside the budget
    assert np.all(res.compute_us <= 400.0)


def test_tight_iteration_cap_is_counted_as_iteration_limit():
    clock = SimulatedClock(overhead_us=100.0, per_iter_us=10.0)
    loop = FixedRateLoop(_mpc(), clock=clock, budget=160e-6, margin=1.0)  # cap = 6
    res = loop.run(SCEN.pose0, 5.0)
    _check_accounting(res, 50)
    assert loop.iteration_budget.max_iter() == 6
    assert res.events["iteration_limit"] > 0
    assert res.events["late"] == 0
    assert res.metrics["solver_failures"] == res.events["iteration_limit"]


class ScriptedController:
    """Returns scripted results to exercise every outcome class."""

    terminal = None
    iteration_cap = False

    def set_max_iter(self, max_iter):
        pass

    def __init__(self, cfg, ref):
        self.config, self.reference = cfg, ref
        self.k = 0

    def reset(self):
        self.k = 0

    def fallback_command(self, t, pose=None):
        return np.array([0.1, 0.0]), "feedforward"

    def step(self, pose, t):
        k, self.k = self.k, self.k + 1
        tm = {"total": 50.0, "solve": 20.0}
        if k == 0:
            return StepResult(u=np.array([0.2, 0.1]), status="solved", iterations=5, timings_us=tm)
        if k == 1:  # a "solved" result whose command is garbage
            return StepResult(
                u=np.array([np.nan, 0.0]), status="solved", iterations=5, timings_us=tm
            )
        if k == 2:
            return StepResult(
                u=np.array([0.05, 0.0]),
                status="primal infeasible",
                status_val=-3,
                iterations=40,
                timings_us=tm,
                fallback=True,
                fallback_reason=FallbackReason.SOLVER_STATUS,
                solver_status=SolverStatus.FAILED,
                fallback_source=FallbackSource.LQR_LAW,
            )
        if k == 3:
            return StepResult(
                u=np.array([0.05, 0.0]),
                status="solved",
                iterations=40,
                timings_us=tm,
                fallback=True,
                fallback_reason=FallbackReason.NON_FINITE,
                fallback_source=FallbackSource.SHIFTED,
            )
        if k == 4:  # outside U: projected
            return StepResult(u=np.array([5.0, -7.0]), status="solved", iterations=5, timings_us=tm)
        raise InputError("pose must be finite")


def test_every_outcome_class_is_counted():
    cfg = MPCConfig(**SCEN.config)
    ctrl = ScriptedController(cfg, SCEN.reference())
    res = FixedRateLoop(ctrl).run(SCEN.pose0, steps=6)
    assert res.outcome_names() == [
        "ok",
        "unusable",
        "solver_failure",
        "unusable",
        "ok",
        "bad_measurement",
    ]
    _check_accounting(res, 6)
    assert res.events["saturated"] == 1
    np.testing.assert_allclose(res.command[4], [cfg.v_max, -cfg.w_max])
    np.testing.assert_allclose(res.command[1], [0.1, 0.0])  # the safe command
    assert res.events["fallback_lqr_law"] == 1 and res.events["fallback_shifted"] == 1
    assert res.metrics["solver_failures"] == 3


def test_iteration_budget_formula_and_adaptation():
    ib = IterationBudget(1000.0, 200.0, 8.0, cap=400, margin=0.8, adapt=True, alpha=0.5)
    assert ib.max_iter() == 75  # floor((800 - 200) / 8)
    ib.update(overhead_us=400.0, solve_us=100.0, iterations=10)  # per-iteration 10 µs
    assert ib.overhead_us == pytest.approx(300.0)
    assert ib.per_iter_us == pytest.approx(9.0)
    assert ib.max_iter() == 55  # floor((800 - 300) / 9)
    ib.update(overhead_us=300.0, solve_us=500.0, iterations=5)  # short solve: cannot raise it
    assert ib.per_iter_us == pytest.approx(9.0)
    ib.update(overhead_us=1e5, solve_us=1e5, iterations=50)  # preempted: samples clipped at 2x
    assert ib.overhead_us == pytest.approx(450.0)
    assert ib.per_iter_us == pytest.approx(13.5)
    ib.update(overhead_us=450.0, solve_us=20.0, iterations=4)  # short but cheap: may lower it
    assert ib.per_iter_us == pytest.approx(0.5 * (13.5 + 5.0))
    assert IterationBudget(100.0, 500.0, 8.0, cap=400).max_iter() == 1
    assert IterationBudget(1e6, 0.0, 1.0, cap=400).max_iter() == 400
    with pytest.raises(ConfigError):
        IterationBudget(0.0, 1.0, 1.0, cap=10)


def test_loop_drives_the_cascade():
    res = FixedRateLoop(_mpc(), plant=DynamicPlant()).run(SCEN.pose0, 3.0)
    _check_accounting(res, 30)
    assert "max_velocity_tracking_error" in res.metrics
    assert res.extras["velocity"].shape == (31, 2)
    assert res.extras["loop_events"] == res.events


def test_bad_settings():
    with pytest.raises(ConfigError, match="period"):
        FixedRateLoop(_mpc(), period=0.0)
    with pytest.raises(ConfigError, match="clock"):
        FixedRateLoop(_mpc(), clock="gps")
    with pytest.raises(ConfigError, match="steps"):
        FixedRateLoop(_mpc()).run(SCEN.pose0, steps=0)


def test_wall_clock_short_run():
    period, K = 0.02, 12
    ctrl = _mpc(dt=period)
    loop = FixedRateLoop(ctrl, clock=WallClock(spin_us=100.0), budget=0.015)
    t0 = time.perf_counter()
    res = loop.run(SCEN.pose0, steps=K)
    elapsed = time.perf_counter() - t0
    _check_accounting(res, K)
    # Ticks are never early: tick K-1 starts at least (K-1) periods after tick 0.
    assert elapsed >= (K - 1) * period
    assert np.all(res.jitter_us >= 0)
    assert np.all(np.isfinite(res.compute_us)) and np.all(res.compute_us > 0)
    assert res.clock == "wall" and "jitter" in res.timing_us
    assert loop.iteration_budget.per_iter_us > 0  # calibrated
    assert np.all(res.max_iter >= 1)


class TimedController(ScriptedController):
    """Scripted timings: ``total``/``solve`` [us] and iterations per call; counts resets and
    caps; ``status`` / ``fallback`` per call index for the outcome classes."""

    iteration_cap = True

    def __init__(self, cfg, ref, timings, script=None):
        super().__init__(cfg, ref)
        self.timings, self.script = list(timings), script or {}
        self.calls, self.resets, self.caps = 0, 0, []

    def reset(self):
        super().reset()
        self.resets += 1

    def set_max_iter(self, n):
        self.caps.append(n)

    def step(self, pose, t):
        i, self.calls = self.calls, self.calls + 1
        total, solve, iters = self.timings[min(i, len(self.timings) - 1)]
        kw = self.script.get(i, {})
        return StepResult(
            u=np.array([0.2, 0.1]),
            status="solved",
            iterations=iters,
            timings_us={"total": total, "solve": solve},
            **kw,
        )


def test_calibrate_keeps_the_largest_figures_after_a_discarded_warm_up():
    cfg = MPCConfig(**SCEN.config)
    timings = [
        (9e6, 9e6, 1),
        (300.0, 100.0, 10),
        (500.0, 150.0, 30),
        (250.0, 200.0, 8),
        (260.0, 0.0, 0),
        (280.0, 90.0, 9),
        (300.0, 120.0, 40),
    ]
    ctrl = TimedController(cfg, SCEN.reference(), timings)
    loop = FixedRateLoop(ctrl, clock=WallClock(), budget=0.01)
    over, per = loop.calibrate(SCEN.pose0, repeats=5)
    assert ctrl.calls == 6 and ctrl.resets == 7  # warm-up + 5, reset before each and after
    assert ctrl.caps == [cfg.solver.max_iter]  # calibrated at the configured cap
    # overhead = total - solve (+ the safe command, measured: tiny), largest of the 5
    assert 350.0 <= over < 350.0 + 1e3
    assert per == pytest.approx(25.0)  # 200 / 8: the largest per-iteration figure
    assert (loop.iteration_budget.overhead_us, loop.iteration_budget.per_iter_us) == (over, per)
    zero = TimedController(cfg, SCEN.reference(), [(100.0, 0.0, 0)])
    loop = FixedRateLoop(zero, clock=WallClock(), budget=0.01)
    before = loop.iteration_budget.per_iter_us
    assert loop.calibrate(SCEN.pose0, repeats=2)[1] == before  # no iteration: keeps its figure


class LateClock(SimulatedClock):
    """A simulated clock whose ticks start ``late_us`` late on chosen ticks."""

    def __init__(self, late: dict, **kw):
        super().__init__(**kw)
        self.late = late

    def wait(self, k):
        return self.late.get(k, 0.0)


def test_a_tick_that_starts_late_misses_its_deadline_but_keeps_its_fresh_command():
    cfg = MPCConfig(**SCEN.config)
    ctrl = TimedController(cfg, SCEN.reference(), [(50.0, 20.0, 5)])
    clock = LateClock({2: 9900.0, 4: 100.0}, overhead_us=150.0, per_iter_us=5.0)
    res = FixedRateLoop(ctrl, clock=clock, budget=0.01).run(SCEN.pose0, steps=6)
    # tick 2: 9.9 ms late + 175 us of compute > 10 ms budget; tick 4: 100 us late, in budget
    assert res.outcome_names() == ["ok"] * 6 and res.events["late_start"] == 1
    assert res.metrics["deadline_misses"] == 1
    np.testing.assert_allclose(res.command[2], [0.2, 0.1])  # fresh, not the safe one
    np.testing.assert_array_equal(res.jitter_us, [0, 0, 9900, 0, 100, 0])
    np.testing.assert_array_equal(res.compute_us, np.full(6, 175.0))
    assert res.budget_us == 1e4 and res.period == cfg.dt and res.clock == "simulated"


def test_classification_of_capped_and_failed_solves():
    """MAX_ITER under a cap below the configured one is an iteration limit; the same status at
    the configured cap, or any other failing status, is a solver failure; another gate reason is
    unusable. The controller's fallback source is the tick's source."""
    cfg = MPCConfig(**SCEN.config)
    S, R = SolverStatus, FallbackReason
    fb = {"fallback": True, "fallback_source": FallbackSource.SHIFTED}
    script = {
        0: {**fb, "solver_status": S.MAX_ITER, "fallback_reason": R.SOLVER_STATUS},
        1: {**fb, "solver_status": S.FAILED, "fallback_reason": R.SOLVER_ERROR},
        2: {**fb, "solver_status": S.SOLVED, "fallback_reason": R.INPUT_BOX},
        3: {"fallback": True, "fallback_reason": R.NON_FINITE},  # no source given
    }
    capped = TimedController(cfg, SCEN.reference(), [(50.0, 20.0, 5)], script)
    clock = SimulatedClock(overhead_us=100.0, per_iter_us=10.0)
    res = FixedRateLoop(capped, clock=clock, budget=300e-6, margin=1.0).run(SCEN.pose0, steps=4)
    assert res.outcome_names() == ["iteration_limit", "solver_failure", "unusable", "unusable"]
    assert res.source == ["shifted", "shifted", "shifted", "feedforward"]
    assert np.all(res.max_iter == 20) and capped.caps == [20]  # set once, not per tick
    assert res.metrics["solver_failures"] == 4
    full = TimedController(cfg, SCEN.reference(), [(50.0, 20.0, 5)], script)
    big = FixedRateLoop(full, clock=clock, budget=1.0).run(SCEN.pose0, steps=1)
    assert big.outcome_names() == ["solver_failure"]  # MAX_ITER at the configured cap


def test_defaults_and_bad_settings_of_the_loop():
    loop = FixedRateLoop(_mpc())
    assert loop.period == loop.controller.config.dt and loop.budget == 0.5 * loop.period
    assert isinstance(loop.clock, SimulatedClock) and not loop.adapt
    assert loop.iteration_budget.margin == 0.8
    assert FixedRateLoop(_mpc(), clock="wall").adapt
    assert not FixedRateLoop(_mpc(), clock="wall", adapt=False).adapt
    for kw, match in (
        ({"measurement": 3}, r"^measurement must be a callable \(k, t, pose\)"),
        ({"margin": 0.0}, "^margin"),
        ({"budget": -1.0}, "^budget"),
        ({"period": 0.0}, "^period"),
        ({"clock": object()}, "^clock must be"),
        ({"plant": object()}, r"^plant \(object\) is not a qpmpc"),
    ):
        with pytest.raises(ConfigError, match=match):
            FixedRateLoop(_mpc(), **kw)
    with pytest.raises(ConfigError, match=r"^controller \(object\) is not a qpmpc Controller"):
        FixedRateLoop(object())
    # the wall clock's cap before any calibration: half the budget as overhead, 10 us/iteration
    wall = FixedRateLoop(_mpc(), clock="wall", adapt=False, budget=0.01)
    ib = wall.iteration_budget
    assert (ib.budget_us, ib.overhead_us, ib.per_iter_us) == (1e4, 5e3, 10.0)
    assert ib.max_iter() == 300  # floor((0.8 * 10000 - 5000) / 10)
    with pytest.raises(ConfigError, match="duration"):
        FixedRateLoop(_mpc()).run(SCEN.pose0, duration=0.0)
    assert FixedRateLoop(_mpc()).run(SCEN.pose0, duration=0.04).outcome.shape == (1,)


def test_adaptation_follows_the_modelled_timings():
    """With ``adapt`` on a simulated clock the budget folds in each step's measured timings (the
    controller's own), so the cap moves from the clock's figures toward them."""
    cfg = MPCConfig(**SCEN.config)
    ctrl = TimedController(cfg, SCEN.reference(), [(1000.0, 900.0, 30)])
    loop = FixedRateLoop(ctrl, clock=SimulatedClock(100.0, 5.0), budget=0.01, adapt=True)
    before = loop.iteration_budget.per_iter_us
    loop.run(SCEN.pose0, steps=5)
    assert loop.iteration_budget.per_iter_us > before


class StepLog(Recorder):
    """A :class:`Recorder` that also keeps every step's result and the times it was asked."""

    def __init__(self, inner):
        super().__init__(inner)
        self.results, self.times = [], []

    def step(self, pose, t):
        res = self.inner.step(pose, t)
        self.results.append(res)
        self.times.append(t)
        return res


def test_every_record_of_the_loop_result_is_the_run_s(fresh_terminal_sets):
    """The result's arrays against what the controller reported and an independent replay: the
    poses are the unicycle driven by the applied commands, the reference and error are the
    reference at the pose times and ``tracking_error``, the terminal summary counts the steps'
    flags; stage times are non-negative and within the run's wall time (not an absolute bound:
    the run's own elapsed time)."""
    from qpmpc.model.metrics import percentiles_us
    from qpmpc.model.models import tracking_error, unicycle_step

    ctrl = StepLog(TrackingMPC(MPCConfig(**SCEN.config), SCEN.reference()))  # default terminal
    clock = SimulatedClock(150.0, 5.0, extra_us={3: 1e6})
    calls = []
    t_wall = time.perf_counter()
    res = FixedRateLoop(ctrl, clock=clock, budget=0.01).run(
        SCEN.pose0, steps=80, t0=2.0, progress=lambda k, n: calls.append((k, n))
    )
    wall_us = (time.perf_counter() - t_wall) * 1e6
    K, T = 80, ctrl.config.dt  # the set is imposed after ~30 steps (measured: 53 of 80)
    assert calls == [(k + 1, K) for k in range(K)]
    np.testing.assert_allclose(res.t, 2.0 + T * np.arange(K), rtol=0, atol=1e-12)
    assert ctrl.times == list(res.t) and (res.dt, res.period) == (T, T)
    assert (res.v_max, res.w_max) == (ctrl.config.v_max, ctrl.config.w_max)
    # poses: the unicycle driven by the applied commands from pose0
    q = [np.asarray(SCEN.pose0, float)]
    for u in res.command:
        q.append(unicycle_step(q[-1], u, T))
    np.testing.assert_allclose(res.pose, q, rtol=0, atol=1e-12)
    ref = ctrl.reference.at(2.0 + T * np.arange(K + 1))
    np.testing.assert_array_equal(res.reference, ref)
    np.testing.assert_allclose(res.error, tracking_error(res.pose, ref), rtol=0, atol=1e-15)
    # what each step reported
    rs = ctrl.results
    np.testing.assert_array_equal(res.iterations, [r.iterations for r in rs])
    assert res.iterations.dtype.kind == "i" and len(set(res.iterations)) > 1
    np.testing.assert_array_equal(res.slack_active, [r.slack_active for r in rs])
    np.testing.assert_array_equal(res.step_us, [r.timings_us["total"] for r in rs])
    for arr in (res.slack_active, res.fallback, res.solver_failure):
        assert arr.dtype == bool
    assert res.outcome_names()[3] == "late" and res.fallback[3] and not res.solver_failure[3]
    np.testing.assert_array_equal(res.fallback, res.outcome != 0)
    term = res.terminal
    assert term["steps"] == K
    assert term["steps_certified"] == sum(r.terminal_certified for r in rs)
    assert term["steps_imposed"] == sum(r.terminal_imposed for r in rs) > 0
    assert term["steps_slack_active"] == sum(r.slack_active for r in rs)
    assert term["cut_rounds"] == sum(r.terminal_cut_rounds for r in rs)
    assert term["steps_cuts_exhausted"] == sum(r.terminal_cuts_exhausted for r in rs)
    # timings: the stages the controller measured, the safe command and the plant
    assert {"safe", "plant", "solve"} <= set(res.stage_us)
    for name, arr in res.stage_us.items():
        assert np.all(np.isfinite(arr)) and np.all(arr >= 0) and np.all(arr <= wall_us), name
    np.testing.assert_array_equal(res.stage_us["solve"], [r.timings_us["solve"] for r in rs])
    assert res.timing_us["compute"] == percentiles_us(res.compute_us)
    assert res.timing_us["jitter"] == percentiles_us(res.jitter_us)
    np.testing.assert_array_equal(res.compute_us[:3], 150.0 + 5.0 * res.iterations[:3])
    assert res.metrics["overruns"] == 1 == res.events["overruns"]  # the 1 s tick
    ex = res.extras
    assert ex["loop_events"] == res.events and ex["outcome"] == res.outcome_names()
    for key, arr in (
        ("jitter_us", res.jitter_us),
        ("compute_us", res.compute_us),
        ("max_iter", res.max_iter),
    ):
        np.testing.assert_array_equal(ex[key], arr)
    assert ex["fallback_source"] == res.source and res.source[3] == "shifted"


def test_the_measurement_hook_sees_each_tick_and_a_copy_of_the_pose():
    seen = []

    def hook(k, t, pose):
        seen.append((k, t))
        pose[:] = np.nan  # corrupts what the controller sees, not the true pose
        return pose

    res = FixedRateLoop(_mpc(), measurement=hook).run(SCEN.pose0, steps=3, t0=1.0)
    assert seen == [(k, float(t)) for k, t in enumerate(1.0 + 0.1 * np.arange(3))]
    assert np.all(np.isfinite(res.pose)) and res.events["bad_measurement"] == 3


def test_a_bad_measurement_tick_is_charged_its_modelled_time_and_an_exact_period_is_no_overrun():
    bad = FixedRateLoop(
        _mpc(),
        clock=SimulatedClock(150.0, 5.0, extra_us={0: 5e3}),
        measurement=lambda k, t, p: p * np.nan if k == 0 else p,
    )
    res = bad.run(SCEN.pose0, steps=2)
    assert res.outcome_names()[0] == "bad_measurement" and res.compute_us[0] == 5150.0
    edge = SimulatedClock(0.0, 1.0, extra_us={1: 1e5})  # tick 1: no solve, 0.1 s = the period
    loop = FixedRateLoop(
        _mpc(), clock=edge, budget=0.2, measurement=lambda k, t, p: p * np.nan if k == 1 else p
    )
    res = loop.run(SCEN.pose0, steps=3)
    assert res.compute_us[1] == 1e5 == 1e6 * loop.period and res.events["overruns"] == 0


class Calibrated(ScriptedController):
    """Returns the scripted ``(timings_us, iterations)`` in turn (the last one repeated) and
    records the time and pose of every step and safe command."""

    iteration_cap = True

    def __init__(self, cfg, ref, script):
        super().__init__(cfg, ref)
        self.script, self.steps, self.safe = script, [], []

    def fallback_command(self, t, pose=None):
        self.safe.append((t, None if pose is None else tuple(pose)))
        return super().fallback_command(t, pose)

    def step(self, pose, t):
        if not np.all(np.isfinite(pose)):
            raise InputError("pose must be finite")
        tm, it = self.script[min(len(self.steps), len(self.script) - 1)]
        self.steps.append(t)
        return StepResult(u=np.array([0.2, 0.1]), status="solved", iterations=it, timings_us=tm)


def _calibrate(script, **kw):
    ctrl = Calibrated(MPCConfig(**SCEN.config), SCEN.reference(), script)
    loop = FixedRateLoop(ctrl, clock=WallClock(), budget=0.01)
    return ctrl, loop, loop.calibrate(SCEN.pose0, **kw)


def test_calibration_details():
    warm = ({"total": 9e6, "solve": 9e6}, 1)
    # defaults: five measured steps after the warm-up, at t0 = 0, the safe command with the pose
    ctrl, _, _ = _calibrate([warm, ({"total": 10.0, "solve": 5.0}, 5)])
    assert ctrl.steps == [0.0] * 6
    assert ctrl.safe == [(0.0, tuple(float(x) for x in SCEN.pose0))] * 6
    assert len(_calibrate([warm], repeats=1)[0].steps) == 2
    assert len(_calibrate([warm], repeats=0)[0].steps) == 2  # at least one measured step
    # a solve longer than the step leaves no overhead (the estimate starts at 0, not above)
    _, _, (over, per) = _calibrate([warm, ({"total": 0.0, "solve": 1e4}, 4)])
    assert over == 0.0 and per == 2500.0
    # no "solve" timing: the whole step is overhead; no "total": none
    _, _, (over, _) = _calibrate([warm, ({"total": 300.0}, 3)])
    assert 300.0 <= over < 300.0 + 1e3
    _, _, (over, _) = _calibrate([warm, ({"solve": 50.0}, 3)])
    assert over < 1e3
    # one iteration counts; a per-iteration cost below 1 us is kept
    _, _, (_, per) = _calibrate([warm, ({"total": 60.0, "solve": 0.5}, 1)])
    assert per == 0.5


def test_budget_that_fits_one_iteration_sets_the_cap_once():
    cfg = MPCConfig(**SCEN.config)
    ctrl = TimedController(cfg, SCEN.reference(), [(50.0, 20.0, 1)])
    clock = SimulatedClock(overhead_us=100.0, per_iter_us=10.0)
    FixedRateLoop(ctrl, clock=clock, budget=50e-6).run(SCEN.pose0, steps=4)
    assert ctrl.caps == [1]


def test_saturation_and_late_starts_are_counted_one_by_one():
    cfg = MPCConfig(**SCEN.config)
    ctrl = ScriptedController(cfg, SCEN.reference())
    u = {0: (9.0, 0.0), 1: (0.1, 0.0), 2: (0.1, -9.0), 3: (0.1, 0.0)}  # v only, w only

    def step(pose, t):
        k = int(round(t / cfg.dt))
        return StepResult(
            u=np.array(u[k]),
            status="solved",
            iterations=5,
            timings_us={"total": 50.0, "solve": 20.0},
        )

    ctrl.step = step
    clock = LateClock({1: 9950.0, 3: 9950.0})
    res = FixedRateLoop(ctrl, clock=clock, budget=0.01).run(SCEN.pose0, steps=4)
    assert res.events["saturated"] == 2 and res.events["late_start"] == 2
    np.testing.assert_allclose(res.command[[0, 2]], [[cfg.v_max, 0.0], [0.1, -cfg.w_max]])


def test_run_defaults_and_which_runs_calibrate(monkeypatch):
    from qpmpc.model.metrics import percentiles_us

    cfg = MPCConfig(**SCEN.config)
    ctrl = TimedController(cfg, SCEN.reference(), [(50.0, 20.0, 5)])
    res = FixedRateLoop(ctrl).run()
    assert res.outcome.shape == (100,)  # 10 s at dt = 0.1 s from (0, 0, 0)
    assert res.timing_us["step"] == percentiles_us(res.step_us) and res.step_us.dtype == float
    assert res.max_iter.dtype.kind == "i"
    for kw in ({"adapt": True}, {}):  # simulated clock: never calibrated
        ctrl.resets = 0
        FixedRateLoop(ctrl, **kw).run(SCEN.pose0, steps=2)
        assert ctrl.resets == 1, kw
    for bad, match in (({"duration": -1.0}, "^duration"), ({"steps": 0}, "^steps")):
        with pytest.raises(ConfigError, match=match):
            FixedRateLoop(ctrl).run(SCEN.pose0, **bad)


def test_a_wall_clock_run_calibrates_at_its_start_and_measures_its_ticks():
    """Calibrated at the run's own t0 (five cold steps and a warm-up, then the run), the
    plant reset at t0, every compute time measured and within the run's elapsed time (a
    consistency bound, not an absolute one), a bad measurement included."""
    seen = []

    class Plant(type(FixedRateLoop(_mpc()).plant)):
        def reset(self, pose0, t0=0.0):
            seen.append(t0)
            super().reset(pose0, t0)

    ctrl = Calibrated(
        MPCConfig(**SCEN.config), SCEN.reference(), [({"total": 40.0, "solve": 10.0}, 4)]
    )
    loop = FixedRateLoop(
        ctrl,
        plant=Plant(),
        clock=WallClock(spin_us=0.0),
        period=0.01,
        measurement=lambda k, t, p: p * np.nan if k == 1 else p,
    )
    t_wall = time.perf_counter()
    res = loop.run(SCEN.pose0, steps=3, t0=3.0)
    elapsed_us = (time.perf_counter() - t_wall) * 1e6
    assert seen == [3.0] and ctrl.steps[:6] == [3.0] * 6 and len(ctrl.steps) == 6 + 2
    assert np.all(np.isfinite(res.compute_us)) and np.all(res.compute_us > 0)
    assert np.all(res.compute_us <= elapsed_us)
    assert res.events["resyncs"] == loop.clock.resyncs and isinstance(res.events["resyncs"], int)


def test_adaptation_takes_the_overhead_as_the_step_minus_its_solve():
    """A controller that reports a solve longer than the step it took (900 us scripted, the
    step itself ~20 us): the overhead samples are negative and lower the estimate; without a
    "solve" timing the whole step is overhead (and nothing breaks)."""
    cfg = MPCConfig(**SCEN.config)
    ctrl = TimedController(cfg, SCEN.reference(), [(1000.0, 900.0, 30)])
    loop = FixedRateLoop(ctrl, clock=SimulatedClock(100.0, 5.0), budget=0.01, adapt=True)
    loop.run(SCEN.pose0, steps=5)
    assert loop.iteration_budget.overhead_us < 100.0
    nosolve = Calibrated(cfg, SCEN.reference(), [({"total": 50.0}, 5)])
    loop = FixedRateLoop(nosolve, clock=SimulatedClock(100.0, 5.0), budget=0.01, adapt=True)
    assert loop.run(SCEN.pose0, steps=3).events["ok"] == 3


def test_a_step_that_takes_exactly_the_budget_is_on_time_and_one_over_it_is_late():
    # modelled compute = 0 + 1 us * 5 iterations + extra: 10 000 us (the budget) at tick 0,
    # 5 ns over it at tick 1
    ctrl = Calibrated(MPCConfig(**SCEN.config), SCEN.reference(), [({"total": 50.0}, 5)])
    clock = SimulatedClock(0.0, 1.0, extra_us={0: 1e4 - 5.0, 1: 1e4 - 5.0 + 0.005})
    res = FixedRateLoop(ctrl, clock=clock, budget=0.01, adapt=False).run(SCEN.pose0, steps=2)
    assert res.compute_us[0] == 1e4 < res.compute_us[1]
    assert res.outcome_names() == ["ok", "late"]


def test_a_step_s_active_slack_is_recorded_at_its_tick():
    class Slack(ScriptedController):  # solved every tick, the terminal slack active at tick 1
        def step(self, pose, t):
            k, self.k = self.k, self.k + 1
            return StepResult(u=np.array([0.2, 0.1]), status="solved", iterations=3,
                              timings_us={"total": 50.0}, slack_active=k == 1)  # fmt: skip

    ctrl = Slack(MPCConfig(**SCEN.config), SCEN.reference())
    res = FixedRateLoop(ctrl, clock=SimulatedClock()).run(SCEN.pose0, steps=3)
    assert res.slack_active.tolist() == [False, True, False]
    assert res.outcome_names() == ["ok"] * 3


def test_the_metrics_measure_against_the_reference_given_to_the_run():
    from qpmpc.model.models import tracking_error

    other = get_scenario("figure8").reference()  # not the controller's circle
    res = FixedRateLoop(_mpc(), clock=SimulatedClock()).run(
        SCEN.pose0, steps=4, t0=1.0, reference=other
    )
    ref = other.at(1.0 + res.dt * np.arange(5))  # the same grid to rounding (1e-16 m)
    np.testing.assert_allclose(res.reference, ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(res.error, tracking_error(res.pose, ref), rtol=0, atol=1e-15)
    own = FixedRateLoop(_mpc(), clock=SimulatedClock()).run(SCEN.pose0, steps=4, t0=1.0)
    circle = SCEN.reference().at(1.0 + res.dt * np.arange(5))
    np.testing.assert_allclose(own.reference, circle, rtol=0, atol=1e-12)
    assert np.abs(ref - circle).max() > 0.1


def test_late_start_and_overrun_edges_are_the_budget_and_the_period_to_the_nanosecond():
    # every tick a bad measurement: compute = 0 + extra_us(k), no solve. A tick counts as a late
    # start when its compute passes the budget (1e4 us) and as an overrun when it passes the
    # period (1e5 us); exactly at either edge it does not, 5 ns past it it does (the edges
    # are compared as budget * 1e6 and period * 1e6, so 1 ppm = 10 / 100 ns would be missed)
    cfg = MPCConfig(**SCEN.config)
    ctrl = Calibrated(cfg, SCEN.reference(), [({"total": 50.0}, 5)])
    extra = {0: 1e4, 1: 1e4 + 0.005, 2: 1e5, 3: 1e5 + 0.005}
    loop = FixedRateLoop(
        ctrl,
        clock=SimulatedClock(0.0, 1.0, extra_us=extra),
        budget=0.01,
        measurement=lambda k, t, p: p * np.nan,
    )
    res = loop.run(SCEN.pose0, steps=4)
    assert loop.period * 1e6 == 1e5 and res.budget_us == 1e4
    np.testing.assert_array_equal(res.compute_us, [extra[k] for k in range(4)])
    assert res.outcome_names() == ["bad_measurement"] * 4 and ctrl.steps == []
    assert res.events["late_start"] == 3 and res.metrics["deadline_misses"] == 3
    assert res.events["overruns"] == 1 == res.metrics["overruns"]


def test_a_fallback_source_of_the_controller_s_own_is_counted_under_its_name():
    """Sources outside ``FALLBACK_SOURCES`` (a user controller's own safe command) are counted
    one by one too (every tick late: 150 us of modelled compute against a 50 us budget)."""

    class Own(ScriptedController):
        def fallback_command(self, t, pose=None):
            return np.array([0.1, 0.0]), "operator"

    ctrl = Own(MPCConfig(**SCEN.config), SCEN.reference())
    res = FixedRateLoop(ctrl, clock=SimulatedClock(150.0, 5.0), budget=50e-6).run(
        SCEN.pose0, steps=3
    )
    assert res.outcome_names() == ["late"] * 3 and res.source == ["operator"] * 3
    assert res.events["fallback_operator"] == 3
    assert all(res.events[f"fallback_{s}"] == 0 for s in FALLBACK_SOURCES)


def test_a_controller_s_own_build_cap_bounds_the_iteration_cap():
    """A generated controller's build has its own cap (``max_iter_default``, as
    ``qpmpc.codegen.iteration_cap``): with a budget that fits far more iterations, the loop caps
    OSQP there, not at ``config.solver.max_iter``."""
    cfg = MPCConfig(**SCEN.config)
    ctrl = TimedController(cfg, SCEN.reference(), [(50.0, 20.0, 5)])
    ctrl.max_iter_default = 77
    assert cfg.solver.max_iter > 77
    res = FixedRateLoop(ctrl, clock=SimulatedClock(150.0, 5.0), budget=0.05).run(
        SCEN.pose0, steps=3
    )
    assert ctrl.caps == [77] and res.max_iter.tolist() == [77] * 3

"""The iteration budget of a whole step: RTI's cold start (several QP solves) stays within the
fixed-rate loop's per-step cap, in the controller and in the loop."""

from __future__ import annotations

import numpy as np
import pytest

from qpmpc import MPCConfig, TrackingMPC, get_scenario
from qpmpc.core.errors import InputError
from qpmpc.run.loop import FixedRateLoop, SimulatedClock

SCEN = get_scenario("circle")
BAD_TICKS = (10, 25)  # a NaN pose: the tick after each is a cold start (no plan of t - dt)


def _rti(**kw) -> TrackingMPC:
    """The default controller (RTI, certified terminal set), named explicitly."""
    cfg = MPCConfig(**{**SCEN.config, "linearization": "previous", **kw})
    return TrackingMPC(cfg, SCEN.reference())


def _loop_run(ctl, per_step: bool):
    loop = FixedRateLoop(ctl, clock=SimulatedClock(100.0, 10.0), budget=400e-6, margin=1.0)
    assert loop.iteration_budget.max_iter() == 30  # floor((400 - 100) / 10)
    if not per_step:
        loop._step_budget = None  # the loop as it was: the cap per QP solve only
    loop.measurement = lambda k, t, pose: pose * np.nan if k in BAD_TICKS else pose
    return loop.run(SCEN.pose0, 3.0)


def test_a_cold_rti_step_in_the_loop_never_exceeds_the_step_budget():
    res = _loop_run(_rti(), per_step=True)
    cold = [0] + [k + 1 for k in BAD_TICKS]
    assert res.iterations.max() <= 30
    assert res.events["late"] == 0  # the modelled compute of every step fits the budget
    assert np.all(res.compute_us <= 400.0)
    assert all(res.outcome_names()[k] == "ok" for k in cold)
    # The same run capped per solve only: the cold steps take several capped solves each.
    old = _loop_run(_rti(), per_step=False)
    assert all(old.iterations[k] > 30 for k in cold)
    assert old.events["late"] >= len(cold)


def test_the_budget_bounds_every_cold_step_and_none_changes_nothing():
    ref = _rti()
    free = ref.step(SCEN.pose0, 0.0)
    assert free.iterations > 40  # a cold start solves several QPs (measured 156)
    ctl = _rti()
    for budget in (40, 20, 7):
        ctl.reset()
        ctl.set_step_iteration_budget(budget)
        r = ctl.step(SCEN.pose0, 0.0)
        assert r.iterations <= budget
        assert ctl.qp.max_iter == min(budget, ctl.config.solver.max_iter)  # cap restored
    ctl.reset()
    ctl.set_step_iteration_budget(None)
    again = ctl.step(SCEN.pose0, 0.0)
    assert again.iterations == free.iterations
    np.testing.assert_array_equal(again.u, free.u)
    assert ctl.qp.max_iter == ctl.config.solver.max_iter


def test_a_solve_cut_by_the_budget_keeps_the_previous_sqp_iterate():
    """One iteration left after the first solve: the cut second solve fails the gate and the
    step returns the first solve's plan, as a step of one solve does."""
    one = _rti(cold_start_iterations=1).step(SCEN.pose0, 0.0)
    ctl = _rti()
    ctl.set_step_iteration_budget(one.iterations + 1)
    r = ctl.step(SCEN.pose0, 0.0)
    assert not r.fallback
    assert r.iterations == one.iterations + 1
    np.testing.assert_array_equal(r.u, one.u)
    np.testing.assert_array_equal(r.predicted_inputs, one.predicted_inputs)
    assert r.cost == one.cost


@pytest.mark.parametrize("bad", [0, -3, 2.5, "10", True])
def test_a_bad_step_budget_is_refused(bad):
    with pytest.raises(InputError):
        _rti().set_step_iteration_budget(bad)

"""Faults injected while running: the solver raises, returns NaN, returns garbage with a "solved"
status, hits max_iter; poses that are not finite or jump; a reference window with a NaN; a
terminal set the plan cannot reach. Every command stays in U, each case is counted by kind, and
neither the controller nor the fixed-rate loop dies (docs/design.md §7)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from fault_references import NaNWindow

from qpmpc import (
    ConstantTwist,
    FallbackReason,
    FallbackSource,
    FixedRateLoop,
    InputError,
    MPCConfig,
    SolverStatus,
    TrackingMPC,
)
from qpmpc.model.metrics import input_violation

REF = ConstantTwist(0.3, 0.3)
POSE0 = (-0.2, 0.1, 0.2)


def _in_U(u, cfg):
    return 0.0 <= u[0] <= cfg.v_max and abs(u[1]) <= cfg.w_max and np.all(np.isfinite(u))


class FaultySolver:
    """Wraps ``qp.solve``: faults on chosen calls (by index), the real solve otherwise."""

    def __init__(self, qp, faults: dict[int, str]) -> None:
        self.qp, self.solve, self.faults, self.calls = qp, qp.solve, faults, 0

    def __call__(self):
        k, self.calls = self.calls, self.calls + 1
        kind = self.faults.get(k)
        if kind == "raise":
            raise RuntimeError("solver crashed")
        sol = self.solve()
        if kind == "nan":
            return dataclasses.replace(sol, x=np.full_like(sol.x, np.nan))
        if kind == "garbage":  # finite, "solved", but the inputs leave the box by far
            x = sol.x.copy()
            self.qp.inputs(x)[...] = 5.0
            return dataclasses.replace(sol, x=x)
        if kind == "max_iter":
            return dataclasses.replace(
                sol, status="maximum iterations reached", status_val=7, primal_residual=1.0
            )
        return sol


def _mpc(faults, **cfg_kw):
    # Faults are indexed by QP solve: the reference linearization makes one per step (RTI's
    # cold start makes cold_start_iterations on the first).
    cfg = MPCConfig(**{"linearization": "reference", **cfg_kw})
    ctl = TrackingMPC(cfg, REF)
    ctl.qp.solve = FaultySolver(ctl.qp, faults)
    return ctl, cfg


@pytest.mark.parametrize(
    "kind,reason",
    [
        ("raise", FallbackReason.SOLVER_ERROR),
        ("nan", FallbackReason.NON_FINITE),
        ("garbage", FallbackReason.INPUT_BOX),
        ("max_iter", FallbackReason.SOLVER_STATUS),
    ],
)
def test_each_solver_fault_falls_back_with_its_reason(kind, reason):
    ctl, cfg = _mpc({1: kind, 2: kind})
    first = ctl.step(POSE0, 0.0)
    assert not first.fallback
    second = ctl.step(POSE0, 0.1)  # the plan of step 0 covers this one
    assert second.fallback and second.fallback_reason == reason
    assert second.fallback_source == FallbackSource.SHIFTED and _in_U(second.u, cfg)
    np.testing.assert_allclose(second.u, first.predicted_inputs[1])
    third = ctl.step(POSE0, 0.2)
    assert third.fallback and third.fallback_source == FallbackSource.SHIFTED
    np.testing.assert_allclose(third.u, first.predicted_inputs[2])
    if kind == "max_iter":
        assert second.solver_status == SolverStatus.MAX_ITER
    fourth = ctl.step(POSE0, 0.3)  # the solver works again: a fresh optimum, cold started
    assert not fourth.fallback and _in_U(fourth.u, cfg)


def test_a_fault_on_the_first_step_uses_the_lqr_law():
    ctl, cfg = _mpc({0: "raise"})
    r = ctl.step(POSE0, 0.0)
    assert r.fallback and r.fallback_source == FallbackSource.LQR_LAW and _in_U(r.u, cfg)


def test_no_warm_start_from_an_unusable_solution():
    ctl, _ = _mpc({1: "nan"})
    ctl.step(POSE0, 0.0)
    assert ctl.plan.warm is not None
    ctl.step(POSE0, 0.1)
    assert ctl.plan.warm is None  # dropped; the planned inputs are kept for the fallback
    assert np.all(np.isfinite(ctl.plan.inputs))


def test_fixed_rate_loop_counts_every_fault_by_kind_and_never_dies():
    faults = {3: "raise", 7: "nan", 11: "garbage", 15: "max_iter", 16: "max_iter", 17: "raise"}
    ctl, cfg = _mpc(faults)
    # Measurement faults after the solver faults (a bad measurement skips the solver, so solver
    # call k is loop step k up to there).
    bad = {25: [np.nan, 0.0, 0.0], 29: [0.0, np.inf, 0.0]}
    teleport = {32: np.array([2.0, 0.0, 0.0]), 36: np.array([0.0, 0.0, 2 * np.pi])}

    def measurement(k, t, pose):
        if k in bad:
            return np.array(bad[k])
        if k in teleport:
            return pose + teleport[k]  # a 2 m jump; a heading jump of 2 pi
        return pose

    res = FixedRateLoop(ctl, measurement=measurement).run(POSE0, steps=40)
    names = res.outcome_names()
    assert [names[k] for k in (25, 29)] == ["bad_measurement"] * 2
    # Solver faults: two raise as failures; NaN and garbage are unusable; max_iter when the loop
    # has not capped the iterations counts as a solver failure (its status is not accepted).
    assert names[3] == names[17] == "solver_failure"
    assert names[7] == names[11] == "unusable"
    assert names[15] == names[16] == "solver_failure"
    assert res.events["bad_measurement"] == 2
    # (a 2 m teleport may cost a real solver failure of its own: at least the injected four)
    assert res.events["solver_failure"] >= 4 and res.events["unusable"] == 2
    assert input_violation(res.command, cfg.v_max, cfg.w_max) == 0.0
    assert np.all(np.isfinite(res.command))
    # The heading jump of 2 pi is the same pose: solved as usual.
    assert names[36] == "ok"


def test_a_reference_window_with_a_nan_is_bad_input_and_the_loop_goes_on():
    cfg = MPCConfig.from_terminal("none")
    ctl = TrackingMPC(cfg, NaNWindow(REF, 3.0, 3.05))  # one sample inside the horizon of some steps
    with pytest.raises(InputError, match="reference is not finite"):
        ctl.step(REF.at([1.0])[0, :3], 1.0)
    res = FixedRateLoop(ctl).run(POSE0, steps=40)
    assert res.events["bad_measurement"] > 0
    assert input_violation(res.command, cfg.v_max, cfg.w_max) == 0.0
    assert np.all(np.isfinite(res.command))


def test_unreachable_terminal_rows_only_activate_the_slack():
    """Terminal rows no plan can meet (an empty polytope: ``xe <= -1`` and ``xe >= 1``): the soft
    rows keep the QP feasible with the slack active, and the command stays in U; when the solver
    gives up on such a problem, the fallback does."""
    cfg = MPCConfig()
    ctl = TrackingMPC(cfg, REF)
    term = ctl.terminal.ingredients(0.3, 0.3)
    H, h = np.zeros_like(term.H), np.ones_like(term.h)
    H[0, 0], h[0] = 1.0, -1.0
    H[1, 0], h[1] = -1.0, -1.0
    empty = dataclasses.replace(term, H=H, h=h, imposed=True, rows=2)
    ctl.terminal.ingredients = lambda v, w, hint=None: empty
    for k in range(5):
        r = ctl.step(POSE0, 0.1 * k)
        assert _in_U(r.u, cfg)
        assert r.fallback or (r.slack_active and r.slack_max >= 1.0 - 1e-3)


def test_safe_command_chain_uses_the_reference_twist_in_the_right_places():
    """The chain of :class:`~qpmpc.mpc.fallback.SafeCommand` on a reference with ``v_r != w_r``:
    the LQR law is ``lqr_command`` with the gain of *that* twist (the slow reference's speed
    floored at 5 % of ``v_max``), saturated; the feedforward is the reference twist with NaN
    entries as zero, saturated; a stored plan comes first while it lasts."""
    from qpmpc.model.lqr import lqr_command, lqr_for_twist
    from qpmpc.model.models import tracking_error
    from qpmpc.mpc.fallback import SafeCommand
    from qpmpc.mpc.plan import Plan

    cfg = MPCConfig()
    plan = Plan(cfg.horizon)
    safe = SafeCommand(cfg, plan)
    q = np.array([0.05, -0.03, 0.1])
    for v_r, w_r in [(0.4, -0.2), (0.01, 0.3)]:  # the second below the floor 0.05 v_max
        ref0 = np.array([0.1, 0.0, 0.05, v_r, w_r])
        u, src = safe(1.0, q, ref0)
        assert src == FallbackSource.LQR_LAW
        K = lqr_for_twist(v_r, w_r, cfg.dt, cfg.Q, cfg.P, v_floor=0.05 * cfg.v_max).K
        want = lqr_command(tracking_error(q, ref0), K, v_r, w_r)
        want = np.array([np.clip(want[0], 0, cfg.v_max), np.clip(want[1], -cfg.w_max, cfg.w_max)])
        np.testing.assert_allclose(u, want, rtol=0, atol=1e-12)
    u, src = safe(1.0, None, np.array([0.0, 0.0, 0.0, np.nan, 0.3]))
    assert src == FallbackSource.FEEDFORWARD
    np.testing.assert_array_equal(u, [0.0, 0.3])
    u, src = safe(1.0, None, np.array([0.0, 0.0, 0.0, 0.7, np.nan]))
    np.testing.assert_array_equal(u, [cfg.v_max, 0.0])
    u, src = safe(1.0, None, np.array([0.0, 0.0, 0.0, 0.2, -2.0]))
    np.testing.assert_array_equal(u, [0.2, -cfg.w_max])
    inputs = np.column_stack([np.linspace(0.1, 0.9, cfg.horizon), np.full(cfg.horizon, -0.4)])
    plan.store(1.0, inputs, np.zeros((cfg.horizon + 1, 3)), warm=None)
    u, src = safe(1.0 + 2 * cfg.dt, q, np.array([0.1, 0.0, 0.05, 0.4, -0.2]))
    assert src == FallbackSource.SHIFTED
    np.testing.assert_array_equal(u, [min(inputs[2, 0], cfg.v_max), -0.4])


def test_plan_keeps_the_solution_and_follows_only_the_next_sample_with_a_warm_start():
    from qpmpc.mpc.plan import Plan

    N, dt = 4, 0.1
    plan = Plan(N)
    assert plan.terminal_state is None and not plan.follows(0.1, dt)
    assert plan.input_at(0.1, dt) is None
    u = np.arange(2.0 * N).reshape(N, 2)
    x = np.arange(3.0 * (N + 1)).reshape(N + 1, 3)
    plan.store(1.0, u, x, warm=("x", "y"))
    np.testing.assert_array_equal(plan.states, x)
    np.testing.assert_array_equal(plan.terminal_state, x[N])
    assert plan.follows(1.1, dt) and not plan.follows(1.2, dt) and not plan.follows(1.0, dt)
    np.testing.assert_array_equal(plan.input_at(1.2, dt), u[2])
    assert plan.input_at(1.0 + N * dt, dt) is None  # the plan has run out
    plan.drop_warm_start()
    assert not plan.follows(1.1, dt)
    np.testing.assert_array_equal(plan.input_at(1.1, dt), u[1])  # inputs outlive the warm start
    plan.clear()
    assert plan.t is None and np.all(np.isnan(plan.inputs)) and np.all(np.isnan(plan.states))


@pytest.mark.parametrize("when", ["first step", "set imposed"])
@pytest.mark.parametrize("kind", ["raise", "capped"])
def test_a_rejected_step_reports_its_own_solve_error_and_terminal_state(kind, when):
    """The fields of a rejected step: the solve's outcome (none when the solver raised), the
    measured error of this step, the terminal ingredients of this step (as an identical
    controller that solves normally reports them), and the fallback command of this sample."""
    from qpmpc.model.models import tracking_error, unicycle_step
    from qpmpc.mpc.qp import OSQP_MAX_ITER

    ref = ConstantTwist(0.3, 0.1)  # v_r != w_r, and the reference moves between samples
    cfg = MPCConfig(linearization="reference")  # one QP solve per step: faults indexed by step
    # Closed loop from a start off the reference (the exact unicycle, deterministic).
    poses, probe = [np.array([-0.05, 0.03, 0.04])], TrackingMPC(cfg, ref)
    imposed = []
    for k in range(40):
        r = probe.step(poses[-1], 0.1 * k)
        imposed.append(r.terminal_imposed)
        poses.append(unicycle_step(poses[-1], r.u, cfg.dt))
    at = 0 if when == "first step" else imposed.index(True)  # the first step with the rows
    twin, ctl = TrackingMPC(cfg, ref), TrackingMPC(cfg, ref)
    if kind == "raise":
        ctl.qp.solve = FaultySolver(ctl.qp, {at: "raise"})
    for k in range(at + 1):
        t, pose = 0.1 * k, poses[k]
        if kind == "capped" and k == at:
            ctl.set_max_iter(1)
        want, got = twin.step(pose, t), ctl.step(pose, t)
        if k < at:
            assert not got.fallback
            np.testing.assert_array_equal(got.u, want.u)
            prev = got
    assert not want.fallback and got.fallback
    if kind == "raise":
        assert got.fallback_reason == FallbackReason.SOLVER_ERROR
        assert (got.status, got.status_val, got.iterations) == ("solver error", 0, 0)
        assert got.solver_status == SolverStatus.FAILED
    else:
        assert got.fallback_reason == FallbackReason.SOLVER_STATUS
        assert got.status == "maximum iterations reached"
        assert (got.status_val, got.iterations) == (OSQP_MAX_ITER, 1)
        assert got.solver_status == SolverStatus.MAX_ITER
    np.testing.assert_array_equal(got.error, want.error)
    np.testing.assert_allclose(got.error, tracking_error(pose, ref.at([t])[0]), atol=1e-15)
    assert got.terminal_certified is want.terminal_certified is True
    assert got.terminal_imposed is want.terminal_imposed is (at > 0)
    if at == 0:  # no plan: the LQR law on this sample's error (= a fresh controller's fallback)
        u, src = TrackingMPC(cfg, ref).fallback_command(t, pose)
        assert got.fallback_source == src == FallbackSource.LQR_LAW
        np.testing.assert_array_equal(got.u, u)
    else:
        assert got.fallback_source == FallbackSource.SHIFTED
        np.testing.assert_array_equal(got.u, prev.predicted_inputs[1])


def _fake_status(ctl, status_val, primal_residual):
    """``qp.solve`` returning the real solution with a given OSQP status and residual."""
    real = ctl.qp.solve

    def solve():
        sol = real()
        return dataclasses.replace(sol, status_val=status_val, primal_residual=primal_residual)

    ctl.qp.solve = solve


@pytest.mark.parametrize(
    "status_val,residual_in_eps,accept_inaccurate,accept_max_iter,usable",
    [
        (2, 0.0, False, False, False),  # solved inaccurate: refused by default
        (2, 0.0, True, False, True),  # ... accepted when asked
        (2, 0.0, False, True, False),  # ... not by accept_max_iter
        (7, 0.0, False, False, False),  # max_iter: refused by default
        (7, 10.0, False, True, True),  # ... accepted with a residual <= 10 eps_abs (edge)
        (7, 10.5, False, True, False),  # ... not above it
        (7, 0.0, True, False, False),  # ... not by accept_inaccurate
        (3, 0.0, True, True, False),  # any other status: never
    ],
)
def test_the_gate_accepts_inaccurate_and_capped_solves_only_as_configured(
    status_val, residual_in_eps, accept_inaccurate, accept_max_iter, usable
):
    from qpmpc import SolverSettings

    s = SolverSettings(accept_inaccurate=accept_inaccurate, accept_max_iter=accept_max_iter)
    ctl = TrackingMPC(MPCConfig(solver=s), REF)
    _fake_status(ctl, status_val, residual_in_eps * s.eps_abs)
    r = ctl.step(POSE0, 0.0)
    assert r.fallback is (not usable)
    assert r.status_val == status_val
    if not usable:
        assert r.fallback_reason == FallbackReason.SOLVER_STATUS


def _counted(solve, calls):
    sol = solve()
    calls.append(sol.iterations)  # as returned (the step may add to the last one later)
    return sol


def test_sqp_iterations_solve_that_often_and_report_the_iterations_of_all():
    calls = []
    # SQP from the reference linearization (RTI's first step makes cold_start_iterations).
    ctl = TrackingMPC(MPCConfig(sqp_iterations=2, linearization="reference"), REF)
    real = ctl.qp.solve
    ctl.qp.solve = lambda: _counted(real, calls)
    r = ctl.step(POSE0, 0.0)
    assert not r.fallback and len(calls) == 2  # one QP solve per SQP iteration
    assert r.iterations == sum(calls)
    # With more iterations allowed, SQP stops once the iterate no longer moves (from a pose
    # near the reference: well before 12 solves).
    calls.clear()
    ctl = TrackingMPC(MPCConfig(sqp_iterations=12, linearization="reference"), REF)
    real = ctl.qp.solve
    ctl.qp.solve = lambda: _counted(real, calls)
    r = ctl.step(POSE0, 0.0)
    assert not r.fallback and 2 <= len(calls) < 12
    assert r.iterations == sum(calls)


def test_a_fault_inside_the_sqp_iterations_falls_back_with_its_reason():
    ctl = TrackingMPC(MPCConfig(sqp_iterations=3), REF)
    ctl.qp.solve = FaultySolver(ctl.qp, {1: "nan"})  # the second QP of the first step
    r = ctl.step(POSE0, 0.0)
    assert r.fallback and r.fallback_reason == FallbackReason.NON_FINITE
    assert r.fallback_source == FallbackSource.LQR_LAW and _in_U(r.u, MPCConfig())


def test_a_rejected_step_without_terminal_rows_reports_none_imposed():
    cfg = MPCConfig.from_terminal("none")
    ctl = TrackingMPC(cfg, REF)
    ctl.qp.solve = FaultySolver(ctl.qp, {0: "raise"})
    r = ctl.step(POSE0, 0.0)
    assert r.fallback and r.terminal_imposed is False and r.terminal_certified is False


class _ShiftedInputs:
    """``qp.solve`` returning the real solution with every planned input moved so that the
    command becomes ``target``: the inputs are shifted by ``target - plan`` (``plan``: the
    inputs an identical controller applies at the same pose), whatever the QP's variables are
    relative to."""

    def __init__(self, qp, plan, target) -> None:
        self.qp, self.solve = qp, qp.solve
        self.shift = np.asarray(target, float) - plan

    def __call__(self):
        sol = self.solve()
        x = sol.x.copy()
        self.qp.inputs(x)[...] += self.shift
        return dataclasses.replace(sol, x=x)


@pytest.mark.parametrize(
    ("v", "w", "inside"),
    [
        (0.40 - 0.02, 0.9 - 0.02, True),  # near the corner (v_max, w_max)
        (0.02, -0.9 + 0.02, True),  # near (0, -w_max)
        (0.2, 0.88, True),  # w above v_max: inside U all the same
        (0.40 + 0.02, 0.0, False),
        (-0.02, 0.0, False),
        (0.2, 0.9 + 0.02, False),
        (0.2, -0.9 - 0.02, False),
    ],
)
def test_the_gate_box_is_the_configured_input_bounds(v, w, inside):
    """The gate accepts a plan inside ``U = [0, v_max] x [-w_max, w_max]`` of ``MPCConfig`` and
    refuses one outside it by more than the solver's tolerance (here by 0.02, ten times the
    gate's ``100 (eps_abs + eps_rel)``), with bounds ``v_max != w_max`` so that one bound used
    for the other is seen."""
    # One QP solve per step (the solve is replaced by a fixed plan: no SQP to converge).
    cfg = MPCConfig(v_max=0.4, w_max=0.9, linearization="reference")
    plan = TrackingMPC(cfg, REF).step(POSE0, 0.0).predicted_inputs
    ctl = TrackingMPC(cfg, REF)
    ctl.qp.solve = _ShiftedInputs(ctl.qp, plan, (v, w))
    r = ctl.step(POSE0, 0.0)
    if inside:  # (the reference plan is projected onto U: entries move by OSQP's tolerance,
        # measured 3e-6 with the default termination schedule)
        tol = cfg.solver.eps_abs
        assert not r.fallback
        np.testing.assert_allclose(r.u, (v, w), atol=tol)
        np.testing.assert_allclose(r.predicted_inputs, np.tile((v, w), (cfg.horizon, 1)), atol=tol)
    else:
        assert r.fallback and r.fallback_reason == FallbackReason.INPUT_BOX
        assert _in_U(r.u, cfg)

"""TrackingMPC and the law baselines: commands in U, gating and fallback, bad input."""

import math
import re

import numpy as np
import pytest

from qpmpc import (
    ConstantTwist,
    InputError,
    Lemniscate,
    LQRLaw,
    MPCConfig,
    PaperTerminalLaw,
    ReferenceDataError,
    SolverSettings,
    SolverStatus,
    TrackingMPC,
    saturate,
)
from qpmpc.core.errors import ConfigError
from qpmpc.model.discretization import discretize_reference
from qpmpc.model.models import unicycle_step
from qpmpc.model.stage import StageData, stage_residual

rng = np.random.default_rng(11)


def _in_U(u, cfg, tol=0.0):
    return -tol <= u[0] <= cfg.v_max + tol and abs(u[1]) <= cfg.w_max + tol


@pytest.mark.parametrize("controller", [TrackingMPC, PaperTerminalLaw, LQRLaw])
def test_commands_always_in_U_from_wild_poses(controller):
    cfg = MPCConfig()
    ctl = controller(cfg, Lemniscate())
    for k in range(60):
        pose = rng.normal(size=3) * np.array([3.0, 3.0, 4.0])
        res = ctl.step(pose, 0.37 * k)
        assert res.u.shape == (2,)
        assert _in_U(res.u, cfg), res.u  # exactly inside: the command is projected onto U


def test_step_result_contents():
    cfg = MPCConfig(horizon=12)
    ctl = TrackingMPC(cfg, ConstantTwist(0.3, 0.3))
    res = ctl.step((-0.2, 0.1, 0.2), 0.0)
    assert res.status == "solved" and not res.fallback and res.iterations > 0
    assert res.predicted_states.shape == (13, 3) and res.predicted_inputs.shape == (12, 2)
    # Equality rows hold to OSQP's tolerance (eps_abs = 1e-5 by default).
    np.testing.assert_allclose(res.predicted_states[0], res.error, atol=10 * cfg.solver.eps_abs)
    np.testing.assert_allclose(res.u, res.predicted_inputs[0], atol=1e-6)
    assert set(res.timings_us) >= {"reference", "linearize", "qp_update", "solve", "post", "total"}
    assert res.timings_us["total"] >= res.timings_us["solve"] > 0
    assert res["status"] == res.status  # dict-style access like OptimizeResult


def test_prediction_obeys_the_linear_model():
    cfg = MPCConfig(horizon=10, solver=SolverSettings(eps_abs=1e-9, eps_rel=1e-9, max_iter=5000))
    ref = Lemniscate()
    ctl = TrackingMPC(cfg.replace(linearization="reference"), ref)  # its model is checked
    res = ctl.step((0.1, -0.1, 0.5), 3.0)
    r = ref.horizon(3.0, cfg.dt, cfg.horizon)
    st = StageData(cfg.horizon, cfg.dt, cfg.v_max, cfg.w_max).update(r)
    tw = st.held
    A, B = discretize_reference(tw[:, 0], tw[:, 1], cfg.dt)
    c = stage_residual(st.motion, tw, cfg.dt)
    du = res.predicted_inputs - tw
    p = res.predicted_states
    for k in range(cfg.horizon):
        np.testing.assert_allclose(p[k + 1], A[k] @ p[k] + B[k] @ du[k] + c[k], atol=1e-7)


def test_zero_error_gives_the_reference_twist():
    cfg = MPCConfig()
    ref = ConstantTwist(0.3, 0.3, (1.0, 2.0, 0.4))
    ctl = TrackingMPC(cfg, ref)
    res = ctl.step(ref.at([5.0])[0, :3], 5.0)
    np.testing.assert_allclose(res.u, [0.3, 0.3], atol=1e-4)


def test_unusable_solve_falls_back_shifted_then_law():
    cfg = MPCConfig(solver=SolverSettings(max_iter=1000))
    ctl = TrackingMPC(cfg, ConstantTwist(0.3, 0.3))
    first = ctl.step((-0.2, 0.0, 0.0), 0.0)
    assert not first.fallback
    ctl.set_max_iter(1)  # one ADMM iteration cannot converge: status max_iter -> unusable
    second = ctl.step((-0.2, 0.0, 0.0), 0.1)
    assert second.fallback and second.fallback_source == "shifted"
    assert second.fallback_reason == "solver_status" and "maximum iterations" in second.status
    np.testing.assert_allclose(second.u, first.predicted_inputs[1])
    # After the previous plan is used up, the LQR terminal law (saturated) takes over.
    for k in range(2, cfg.horizon + 1):
        res = ctl.step((-0.2, 0.0, 0.0), 0.1 * k)
    assert res.fallback and res.fallback_source == "lqr_law" and _in_U(res.u, cfg)
    ctl.set_max_iter(1000)
    assert not ctl.step((-0.2, 0.0, 0.0), 2.5).fallback


def test_fallback_command_without_a_valid_pose_is_feedforward():
    cfg = MPCConfig()
    ctl = TrackingMPC(cfg, ConstantTwist(0.3, 0.2))
    u, src = ctl.fallback_command(0.0, pose=(np.nan, 0.0, 0.0))
    assert src == "feedforward"
    np.testing.assert_allclose(u, [0.3, 0.2])
    u, src = ctl.fallback_command(0.0, pose=(0.5, 0.5, 0.0))
    assert src == "lqr_law" and _in_U(u, cfg)


@pytest.mark.parametrize(
    "pose,match",
    [((0, 0), "shape"), ((0, np.nan, 0), "finite"), ((0, np.inf, 0), "finite"), ("abc", "numeric")],
)
def test_bad_pose_is_rejected_and_state_kept(pose, match):
    ctl = TrackingMPC(MPCConfig(), ConstantTwist(0.3, 0.3))
    good = ctl.step((0.0, 0.0, 0.0), 0.0)
    with pytest.raises(InputError, match=match):
        ctl.step(pose, 0.1)
    with pytest.raises(InputError, match="t must be"):
        ctl.step((0, 0, 0), float("nan"))
    # The warm start and plan survive a bad sample.
    u, src = ctl.fallback_command(0.1)
    assert src == "shifted"
    np.testing.assert_allclose(u, good.predicted_inputs[1])


def test_reference_outside_U_rejected_at_construction():
    with pytest.raises(ReferenceDataError, match="leaves the input set U"):
        TrackingMPC(MPCConfig(v_max=0.2), ConstantTwist(0.3, 0.3))
    with pytest.raises(TypeError):
        TrackingMPC({"horizon": 3}, ConstantTwist(0.3, 0.3))


def test_reset_forgets_plan():
    ctl = TrackingMPC(MPCConfig(), ConstantTwist(0.3, 0.3))
    ctl.step((0.0, 0.0, 0.0), 0.0)
    ctl.reset()
    assert ctl.fallback_command(0.1, pose=(0, 0, 0))[1] == "lqr_law"


def test_paper_terminal_law_formula():
    cfg = MPCConfig(k1=2.0, k2=1.0, v_max=10, w_max=10)
    ref = ConstantTwist(0.3, 0.2)
    law = PaperTerminalLaw(cfg, ref)
    q = np.array([-0.1, 0.05, -0.2])
    res = law.step(q, 0.0)
    xe, ye, th = res.error
    np.testing.assert_allclose(res.u, [0.3 * math.cos(th) + 2 * xe, 0.2 + th], atol=1e-12)


def test_saturate_handles_nan_and_bounds():
    np.testing.assert_array_equal(saturate(np.array([np.nan, 5.0]), 0.5, 1.0), [0.0, 1.0])
    np.testing.assert_array_equal(saturate(np.array([-1.0, -5.0]), 0.5, 1.0), [0.0, -1.0])


@pytest.mark.parametrize(
    "bad,message",
    [
        (0, "max_iter must be an integer >= 1, got 0"),
        (-3, "max_iter must be an integer >= 1, got -3"),
        (2.0, "max_iter must be an integer, got 2.0"),
        (True, "max_iter must be an integer, got True"),
        ("10", "max_iter must be an integer, got '10'"),
    ],
)
def test_set_max_iter_refuses_what_is_not_a_positive_integer(bad, message):
    ctl = TrackingMPC(MPCConfig(), ConstantTwist(0.3, 0.3))
    with pytest.raises(InputError, match="^" + re.escape(message) + "$"):
        ctl.set_max_iter(bad)
    assert not ctl.step((-0.2, 0.0, 0.0), 0.0).fallback  # the cap was left as it was


def test_set_max_iter_caps_the_iterations_of_the_next_solves():
    ctl = TrackingMPC(MPCConfig(), ConstantTwist(0.3, 0.3))
    ctl.set_max_iter(np.int64(3))  # numpy integers are integers
    res = ctl.step((-0.2, 0.1, 0.0), 0.0)  # a cold start needs ~35 iterations
    assert res.iterations == 3 and res.fallback and res.solver_status == SolverStatus.MAX_ITER
    ctl.set_max_iter(1)
    assert ctl.step((-0.2, 0.1, 0.0), 0.1).iterations == 1


def test_constructor_type_errors_name_the_argument():
    from qpmpc.mpc.linearization import LinearizationSettings

    ref = ConstantTwist(0.3, 0.3)
    with pytest.raises(TypeError, match=r"^config must be an MPCConfig, got dict$"):
        TrackingMPC({"horizon": 3}, ref)
    with pytest.raises(TypeError, match=r"^reference must be a qpmpc Reference, got tuple$"):
        TrackingMPC(MPCConfig(), (0.3, 0.3))
    with pytest.raises(TypeError, match=r"^settings must be a LinearizationSettings, got dict$"):
        TrackingMPC(MPCConfig(), ref, settings={"linearization": "previous"})
    st = LinearizationSettings("previous", 2, "zoh", 3)
    with pytest.warns(DeprecationWarning, match="deprecated"):
        ctl = TrackingMPC(MPCConfig(), ref, settings=st)
    assert ctl.settings == st and ctl.linearization == "previous"
    assert (ctl.sqp_iterations, ctl.cold_start_iterations) == (2, 3)


def test_the_qp_gets_the_configured_terminal_softness_and_penalty():
    for soft, penalty in ((False, 1e3), (True, 250.0)):
        cfg = MPCConfig(terminal_soft=soft, terminal_penalty=penalty)
        qp = TrackingMPC(cfg, ConstantTwist(0.3, 0.3)).qp
        assert qp.soft is soft and qp.ns == (1 if soft else 0)  # one shared slack
        if soft:
            assert qp.penalty == penalty


def test_accepted_step_reports_the_solve_slacks_and_terminal_of_its_qp():
    """The fields of an accepted step against what the QP holds and what the provider gives
    for the horizon-end twist (here ``v_r != w_r``)."""
    from qpmpc.mpc.qp import OSQP_SOLVED

    ref = ConstantTwist(0.3, 0.1)
    cfg = MPCConfig()
    ctl = TrackingMPC(cfg, ref)
    for k in range(3):
        r = ctl.step((-0.05, 0.02, 0.03), 0.1 * k)
    assert not r.fallback
    assert r.status_val == OSQP_SOLVED and r.solver_status == SolverStatus.SOLVED
    x = ctl.plan.warm[0]
    slack = ctl.qp.slacks(x)
    # OSQP meets sigma >= 0 to its primal tolerance only (measured -6e-14 with 4 slot rows).
    assert r.slack_max == float(slack.max()) and r.slack_max >= -cfg.solver.eps_abs
    tol = 10 * (cfg.solver.eps_abs + cfg.solver.eps_rel)
    assert r.slack_active is (r.slack_max > tol) is False
    # The terminal cost in the QP is the provider's for the reference twist (0.3, 0.1).
    term = ctl.terminal.ingredients(0.3, 0.1, ctl.plan.terminal_state)
    other = ctl.terminal.ingredients(0.1, 0.1, ctl.plan.terminal_state)
    lay = ctl.qp.layout
    np.testing.assert_array_equal(ctl.qp.hess_x[lay.idx_Pf], lay.terminal_cost_data(term.P_f))
    assert not np.array_equal(term.P_f, other.P_f)
    assert r.terminal_certified is True and r.terminal_imposed is True
    # No terminal rows: nothing imposed, no slack.
    none = TrackingMPC(MPCConfig.from_terminal("none"), ref)
    r = none.step((-0.05, 0.02, 0.03), 0.0)
    assert (r.terminal_imposed, r.slack_max, r.slack_active) == (False, 0.0, False)


def test_an_active_slack_is_reported():
    import dataclasses

    pytest.importorskip("clarabel")
    # OSQP does not finish slack-active QPs (docs/terminal.md): the rescue solver does.
    cfg = MPCConfig(solver=SolverSettings(rescue="clarabel"))
    ctl = TrackingMPC(cfg, ConstantTwist(0.3, 0.3))
    term = ctl.terminal.ingredients(0.3, 0.3)
    H, h = np.zeros_like(term.H), np.ones_like(term.h)
    H[0, 0], h[0] = 1.0, -1.0  # xe <= -1 m: out of reach within one horizon (2 s)
    row = dataclasses.replace(term, H=H, h=h, imposed=True, rows=1)  # a one-row set
    ctl.terminal.ingredients = lambda v, w, hint=None: row
    r = ctl.step((-0.2, 0.0, 0.0), 0.0)
    x = ctl.plan.warm[0]
    assert not r.fallback and r.slack_max == float(ctl.qp.slacks(x).max()) > 1e-3
    assert r.slack_active is True


def test_the_qp_has_the_most_rows_of_the_prepared_sets_and_grows_for_a_bigger_one():
    """Terminal rows: the most rows among the prepared sets (no padding beyond). A lazily
    built controller starts without rows and sets its QP up again once a set appears; one with
    ``terminal_rows`` reserved from the start solves the same QPs (equal commands and
    iterations). A set with more rows than the QP handed out mid-run grows it once (data and
    warm start carried over into the new solver). Every row in the QP (``terminal_slots=0``);
    with the default 4 slot rows the QP has 4."""
    import dataclasses

    ref, cfg = ConstantTwist(0.3, 0.3), MPCConfig(terminal_slots=0)
    assert TrackingMPC(MPCConfig(), ref).qp.m == 4
    eager = TrackingMPC(cfg, ref)
    rows = len(eager.terminal.cache.lookup(0.3, 0.3).h)
    assert eager.qp.m == eager.terminal.max_set_rows == rows < eager.terminal.n_rows
    lazy = TrackingMPC(cfg, ref, prepare_terminal=False)
    reserved = TrackingMPC(cfg, ref, prepare_terminal=False, terminal_rows=rows)
    assert (lazy.qp.m, reserved.qp.m) == (0, rows)
    q = np.array([-0.05, 0.02, 0.03])
    for k in range(15):
        a, b = lazy.step(q, 0.1 * k), reserved.step(q, 0.1 * k)
        np.testing.assert_array_equal(a.u, b.u)
        assert a.iterations == b.iterations
        q = unicycle_step(q, a.u, 0.1)
    assert a.terminal_imposed and (lazy.qp_rebuilds, reserved.qp_rebuilds) == (1, 0)
    assert lazy.qp.m == rows
    # A set with twice the rows (the same rows again) appears at step 15.
    real = lazy.terminal.ingredients

    def doubled(v, w, hint=None):
        ing = real(v, w, hint)
        if ing.source is None or not ing.imposed:
            return ing
        return dataclasses.replace(
            ing, H=np.vstack([ing.H[:rows]] * 2), h=np.tile(ing.h[:rows], 2), rows=2 * rows
        )

    lazy.terminal.ingredients = doubled
    lazy.terminal._max_set_rows = 2 * rows  # what the provider reports having handed out
    r = lazy.step(q, 1.5)
    assert lazy.qp_rebuilds == 2 and lazy.qp.m == 2 * rows and r.terminal_imposed
    same = reserved.step(q, 1.5)
    # The same constraint (rows repeated): the same command, to OSQP's resolution (measured
    # 6e-9; the new solver took 35 iterations, the old one 20).
    assert not r.fallback
    np.testing.assert_allclose(r.u, same.u, atol=1e-5)


def test_terminal_rows_is_validated():
    ref = ConstantTwist(0.3, 0.3)
    with pytest.raises(ConfigError, match="terminal_rows must be an integer"):
        TrackingMPC(MPCConfig(), ref, terminal_rows=2.5)
    with pytest.raises(ConfigError, match="needs a terminal set"):
        TrackingMPC(MPCConfig.from_terminal("none"), ref, terminal_rows=10)


def test_stage_timings_five_stages_as_the_general_form():
    """The controllers' five-stage dict holds each stage's tick difference in µs, in order,
    and the total; any other number of stages the same way."""
    from qpmpc.core.result import STAGES, stage_timings

    ticks = (1_000, 4_500, 4_501, 90_000, 91_250, 100_003)
    five = stage_timings(STAGES, ticks)
    expected = {s: (ticks[i + 1] - ticks[i]) * 1e-3 for i, s in enumerate(STAGES)}
    assert list(five) == [*STAGES, "total"]
    assert {k: five[k] for k in STAGES} == expected
    assert five["total"] == (ticks[-1] - ticks[0]) * 1e-3
    assert stage_timings(("a", "b"), (0, 2_000, 5_000)) == {"a": 2.0, "b": 3.0, "total": 5.0}

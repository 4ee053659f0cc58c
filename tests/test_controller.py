"""TrackingMPC and the law baselines: commands in U, gating and fallback, bad input."""

import math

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
    TrackingMPC,
    saturate,
)
from qpmpc.model.discretization import discretize_reference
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
    ctl = TrackingMPC(cfg, ref)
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

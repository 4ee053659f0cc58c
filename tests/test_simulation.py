"""Closed-loop runs: tracking, bounds, the reported cost recomputed from the arrays."""

import math

import numpy as np
import pytest

from qpmpc import (
    SCENARIOS,
    ConstantTwist,
    InputError,
    LQRLaw,
    MPCConfig,
    PaperTerminalLaw,
    QpmpcError,
    SampledReference,
    TrackingMPC,
    get_scenario,
    simulate,
)
from qpmpc.model.models import tracking_error


def _run(name, controller=TrackingMPC, **cfg_over):
    sc = get_scenario(name)
    cfg = MPCConfig(**{**sc.config, **cfg_over})
    return simulate(controller(cfg, sc.reference()), pose0=sc.pose0, duration=sc.duration), cfg


def test_circle_ends_within_2cm():
    res, _ = _run("circle")
    assert res.metrics["final_position_error"] < 0.02
    assert res.metrics["fallbacks"] == 0


def test_figure8_tracks_after_the_transient():
    res, _ = _run("figure8")
    pos = np.hypot(res.error[:, 0], res.error[:, 1])
    # From 28 cm off to sub-millimetre: with the twist held over a stage taken as the mean of its
    # end twists the prediction follows the curving reference to ~1e-5 m per step.
    assert pos[0] > 0.25 and pos[-300:].max() < 1e-3


@pytest.mark.parametrize("name", list(SCENARIOS))
@pytest.mark.parametrize("controller", [TrackingMPC, PaperTerminalLaw, LQRLaw])
def test_every_command_in_U_and_cost_matches_arrays(name, controller):
    res, cfg = _run(name, controller)
    c = res.command
    assert (
        np.all(c[:, 0] >= 0)
        and np.all(c[:, 0] <= cfg.v_max)
        and np.all(np.abs(c[:, 1]) <= cfg.w_max)
    )
    assert res.metrics["max_input_violation"] == 0.0
    # Independent recomputation of the closed-loop cost, one step at a time.
    K = res.steps
    assert res.pose.shape == (K + 1, 3) and res.reference.shape == (K + 1, 5) and c.shape == (K, 2)
    total = 0.0
    for k in range(K):
        p = tracking_error(res.pose[k], res.reference[k])
        ue = np.array(
            [res.reference[k, 3] * math.cos(p[2]) - c[k, 0], res.reference[k, 4] - c[k, 1]]
        )
        total += cfg.dt * (p @ cfg.Q @ p + ue @ cfg.P @ ue)
    assert res.metrics["cost"] == pytest.approx(total, rel=1e-12)
    assert res.metrics["final_position_error"] == pytest.approx(np.hypot(*res.error[-1, :2]))


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_scenario_bounds_are_active_in_the_transient(name):
    res, cfg = _run(name)
    first = res.command[: int(5.0 / cfg.dt)]
    hit = (
        (first[:, 0] >= cfg.v_max - 1e-6)
        | (first[:, 0] <= 1e-6)
        | (np.abs(first[:, 1]) >= cfg.w_max - 1e-6)
    )
    assert hit.any()


def test_mpc_against_the_law_baselines_on_circle():
    """The MPC beats the paper's law clearly; with the LQR terminal cost it is within 1 % of the
    saturated LQR law (which is optimal for the linearization while U is inactive: on these
    starts the linearization, not the constraints, limits the MPC; see the NMPC comparison)."""
    mpc = _run("circle", TrackingMPC, terminal_cost="lqr")[0].metrics["cost"]
    lqr = _run("circle", LQRLaw)[0].metrics["cost"]
    paper = _run("circle", PaperTerminalLaw)[0].metrics["cost"]
    assert mpc < 0.5 * paper
    assert mpc == pytest.approx(lqr, rel=0.01)


def test_sampled_reference_run_matches_analytic_one():
    ct = ConstantTwist(0.3, 0.3)
    t = np.linspace(0, 20, 201)
    sref = SampledReference(t, *ct.at(t).T)
    cfg = MPCConfig()
    a = simulate(TrackingMPC(cfg, ct), pose0=(-0.2, 0.1, 0.0), duration=10.0)
    b = simulate(TrackingMPC(cfg, sref), pose0=(-0.2, 0.1, 0.0), duration=10.0)
    # Linear interpolation of a circle with 0.1 s samples: chord error ~ v^2 dt^2 / (8 R) ~ 1e-4 m.
    np.testing.assert_allclose(a.pose, b.pose, atol=2e-3)
    assert b.metrics["cost"] == pytest.approx(a.metrics["cost"], rel=0.02)


def test_bad_simulation_arguments():
    ctl = TrackingMPC(MPCConfig(), ConstantTwist(0.3, 0.3))
    with pytest.raises(InputError):
        simulate(ctl, pose0=(0.0, np.nan, 0.0), duration=1.0)
    with pytest.raises(InputError, match="duration"):
        simulate(ctl, pose0=(0.0, 0.0, 0.0), duration=-1.0)
    with pytest.raises(QpmpcError, match="unknown scenario 'moon'.*figure8"):
        get_scenario("moon")

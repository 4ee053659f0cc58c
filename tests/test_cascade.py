"""MPC + inner loop + robot dynamics (the paper's Figure 1) through ``simulate`` and the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

from qpmpc import MPCConfig, TrackingMPC, get_scenario, simulate
from qpmpc.cli.main import main
from qpmpc.core.errors import ConfigError, InputError
from qpmpc.plants.cascade import DynamicPlant, build_dynamic_plant
from qpmpc.run.factory import build_plant


def _run(name, plant=None, duration=None, terminal="lqr-cost"):
    """Closed loop on scenario ``name``. Plant comparisons use the LQR terminal cost without a
    terminal set (``terminal="lqr-cost"``): it never falls back on these scenarios, so the
    runs differ only by the plant (a fallback is a discontinuity of the control law that
    would amplify tiny plant differences). ``terminal=None``: the project's default."""
    s = get_scenario(name)
    cfg = (
        MPCConfig(**s.config) if terminal is None else MPCConfig.from_terminal(terminal, **s.config)
    )
    ctrl = TrackingMPC(cfg, s.reference())
    return simulate(ctrl, None, s.pose0, duration or s.duration, plant=plant)


@pytest.fixture(scope="module")
def circle_runs():
    """Circle scenario (30 s) with the SMC and the PD inner loops, default disturbance and the
    default -20 % mass / +20 % inertia nominal model."""
    smc = DynamicPlant(inner="smc")
    pd = DynamicPlant(inner="pd")
    return _run("circle", smc), smc, _run("circle", pd), pd


def test_circle_cascade_ends_within_2cm(circle_runs):
    res, _, _, _ = circle_runs
    assert res.metrics["final_position_error"] < 0.02  # measured ~2e-4 m
    assert res.metrics["max_input_violation"] == 0.0
    assert res.metrics["fallbacks"] == 0


def test_circle_cascade_with_default_terminal_ends_within_2cm():
    res = _run("circle", DynamicPlant(), terminal=None)
    assert res.metrics["final_position_error"] < 0.02
    assert res.metrics["max_input_violation"] == 0.0


def test_velocity_error_after_transient_smc_vs_pd(circle_runs):
    res, smc, res_pd, pd = circle_runs
    # Contract metric: after the first 2 s (it includes the end of the start transient).
    m, m_pd = res.metrics, res_pd.metrics
    assert m["max_velocity_tracking_error"] < m_pd["max_velocity_tracking_error"]
    # After the outer transient (t > 10 s) the command is nearly constant: SMC measured
    # ~2.3e-4 (end of each hold against the held command), PD ~1.3e-2.
    t_end = res.t + res.dt
    late = t_end > 10.0
    e_smc = np.hypot(*smc.velocity_errors()[late].T).max()
    e_pd = np.hypot(*pd.velocity_errors()[late].T).max()
    assert e_smc < 1e-3
    assert e_pd > 10 * e_smc


def test_json_extras_shapes(circle_runs):
    res, smc, _, _ = circle_runs
    K = res.steps
    assert res.extras["velocity"].shape == (K + 1, 2)
    assert res.extras["torque"].shape == (K, 2)
    assert np.all(res.extras["torque_peak"] <= smc.inner.tau_max + 1e-12)
    assert res.extras["velocity"][0].tolist() == [0.0, 0.0]  # starts at rest
    # The mean torque is consistent with the wheel speeds the robot reached: over the last
    # holds it balances friction and disturbance, so it is finite and small.
    assert np.all(np.isfinite(res.extras["torque"]))


def test_figure8_stays_close_to_kinematic_run():
    kin = _run("figure8", duration=40.0)
    dyn = _run("figure8", DynamicPlant(), duration=40.0)
    gap = np.hypot(*(dyn.pose[:, :2] - kin.pose[:, :2]).T)
    t = np.append(dyn.t, dyn.t[-1] + dyn.dt)
    # The robot starts at rest (the kinematic one jumps to the command): a few cm during the
    # first seconds, then the paths merge (measured < 1 mm after 15 s).
    assert gap[t > 15.0].max() < 5e-3
    assert gap.max() < 0.15
    assert dyn.metrics["rms_position_error"] < 1.25 * kin.metrics["rms_position_error"]


def test_integration_converged_at_inner_rate():
    """RK4 at the 1 kHz inner rate vs 4 substeps, open loop on the same command sequence: the
    torque is held over each inner period, so both integrate the same ODE and the difference
    bounds the integration error. It is largest at the start from rest, where the
    tanh-smoothed Coulomb term (0.05 rad/s) varies fastest (measured ~2e-8 m)."""
    rng = np.random.default_rng(5)
    cmds = np.column_stack([rng.uniform(0, 0.5, 40), rng.uniform(-1, 1, 40)])
    poses = []
    for m in (1, 4):
        plant = DynamicPlant(substeps=m)
        plant.reset(np.array([0.1, 0.2, 0.3]))
        poses.append(np.array([plant.advance(u, 0.1 * k, 0.1) for k, u in enumerate(cmds)]))
    assert np.abs(poses[0] - poses[1]).max() < 1e-6


def test_inner_rate_must_divide_the_period():
    plant = DynamicPlant(inner_rate=333.0)
    plant.reset(np.zeros(3))
    with pytest.raises(InputError, match="whole number of inner periods"):
        plant.advance(np.array([0.1, 0.0]), 0.0, 0.1)


def test_factory_and_options():
    p = build_plant(
        "dynamic",
        {
            "dynamic": {
                "inner": "pd",
                "disturbance": "constant",
                "amplitude": (1.0, 0.1),
                "inner_rate": 500.0,
            }
        },
    )
    assert isinstance(p, DynamicPlant)
    assert p.inner.name == "pd" and p.inner_rate == 500.0
    assert p.dynamics.disturbance.pair(3.0) == (1.0, 0.1)
    with pytest.raises(ConfigError, match="unknown dynamic-plant options"):
        build_dynamic_plant({"gain": 3})
    with pytest.raises(ConfigError, match="inner_rate"):
        DynamicPlant(inner_rate=0.0)


def test_cli_simulate_dynamic_json(tmp_path, capsys):
    out = tmp_path / "run.json"
    rc = main(
        [
            "simulate",
            "--scenario",
            "circle",
            "--plant",
            "dynamic",
            "--duration",
            "3",
            "--inner",
            "smc",
            "--disturbance",
            "random",
            "--disturbance-seed",
            "3",
            "--json",
            str(out),
            "--no-progress",
        ]
    )
    assert rc == 0
    doc = json.loads(out.read_text())
    assert len(doc["velocity"]) == doc["steps"] + 1
    assert len(doc["torque"]) == doc["steps"]
    assert "max_velocity_tracking_error" in doc["metrics"]
    assert doc["dynamic_plant"]["disturbance"] == {
        "kind": "random",
        "bound": [2.0, 0.5],
        "interval": 0.5,
        "seed": 3,
    }
    assert "max velocity tracking error" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv, msg",
    [
        (["--inner", "pd"], "only valid with --plant dynamic"),
        (["--plant", "dynamic", "--inner-rate", "333"], "whole number of inner periods"),
        (["--plant", "dynamic", "--disturbance-amplitude", "1,x"], "two finite numbers"),
        (["--plant", "dynamic", "--model-error", "0,1"], "> 0"),
        (["--plant", "dynamic", "--disturbance", "gust"], "invalid choice"),
        (
            ["--plant", "dynamic", "--disturbance", "random", "--disturbance-amplitude=-1,0"],
            "bound must be >= 0",
        ),
    ],
)
def test_cli_bad_dynamic_flags_exit_2(argv, msg, capsys):
    rc = main(["simulate", "--scenario", "circle", "--duration", "0.2", "--no-progress", *argv])
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert msg in err and len(err.splitlines()) == 1


@pytest.mark.parametrize("scenario", ["circle", "figure8"])
def test_actual_velocity_stays_within_5_percent_of_U(scenario):
    """From rest, exact nominal model, no disturbance: the inner loop keeps the actual (v, w) at
    every inner step within 5 % of U (measured <= 1.6 %; before the integral worked on the
    deviation from the nominal response the body reached 0.57-0.60 m/s for 0.5 m/s commands)."""
    s = get_scenario(scenario)
    cfg = MPCConfig.from_terminal("lqr-cost", **s.config)
    plant = build_plant("dynamic", {"dynamic": {"disturbance": "none", "model_error": (1, 1)}})
    seen = []
    step = plant.dynamics.rk4_step

    def probe(z, tR, tL, t, h):  # the real integrator, with the state recorded after each step
        step(z, tR, tL, t, h)
        seen.append((z[3], z[4]))

    plant.dynamics.rk4_step = probe
    simulate(TrackingMPC(cfg, s.reference()), None, s.pose0, 8.0, plant=plant)
    vw = np.array(seen)
    assert vw.shape[0] == 8000
    assert vw[:, 0].max() <= 1.05 * cfg.v_max and vw[:, 0].min() >= -0.05 * cfg.v_max
    assert np.abs(vw[:, 1]).max() <= 1.05 * cfg.w_max

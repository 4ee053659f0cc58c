"""MPC + inner loop + robot dynamics (the paper's Figure 1) through ``simulate`` and the CLI."""

from __future__ import annotations

import json
import math
import re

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


class _ScheduledInner:
    """An inner law of the test's own: the torques of a fixed schedule, one pair per call, and
    a record of every call's arguments (the plant accepts any object with ``torque``/``reset``)."""

    name = "scheduled"

    def __init__(self) -> None:
        from qpmpc.plants.inner import make_inner

        self.nominal = make_inner("pd").nominal  # only describe() reads it
        self.reset()

    def reset(self) -> None:
        self.calls: list[tuple] = []

    def torque(self, v, w, vc, wc, dvc, dwc, h):
        i = len(self.calls)
        self.calls.append((v, w, vc, wc, dvc, dwc, h))
        return 0.4 * math.sin(1.3 * i + 0.2), -0.3 * math.cos(0.7 * i)

    def describe(self) -> dict:
        return {"name": self.name}


def _ode_hold(dyn, z0, torques, t0, h):
    """The state ``(5,)`` and the state before each inner step, integrated by scipy with each
    torque pair held for ``h`` s from ``t0`` (rtol 1e-11)."""
    from scipy.integrate import solve_ivp

    z, before = np.asarray(z0, float), []
    for i, tau in enumerate(torques):
        before.append(z.copy())
        a = t0 + i * h
        held = np.asarray(tau, float)
        sol = solve_ivp(
            lambda t, s, held=held: dyn.rhs(s, held, t),
            (a, a + h),
            z,
            method="DOP853",
            rtol=1e-11,
            atol=1e-13,
        )
        z = sol.y[:, -1]
    return z, np.array(before)


def test_one_hold_is_the_ode_with_each_inner_torque_held_and_is_logged():
    """A hold of 0.5 s at an inner rate of 20 Hz (10 inner steps, 3 RK4 substeps each), from
    ``t0 = 3 s`` under a fast disturbance (5 rad/s, so the time each substep is evaluated at
    matters), against scipy's solution of the dynamics with the same torques held. RK4 at
    1/60 s on this smooth ODE is within ~1e-9 of it; 1e-7 is the bound."""
    from qpmpc.plants.dynamics import SinusoidalDisturbance

    inner = _ScheduledInner()
    plant = DynamicPlant(
        disturbance=SinusoidalDisturbance((2.0, 0.5), omega=5.0),
        inner=inner,
        inner_rate=20.0,
        substeps=3,
        sigma0=(0.1, -0.2),
        settle_time=0.0,
    )
    pose0, u = np.array([0.5, -0.4, 0.3]), np.array([0.4, 0.1])
    plant.reset(pose0, t0=3.0)
    assert inner.calls == []  # reset resets the inner law
    pose = plant.advance(u, 3.0, 0.5)
    torques = [(0.4 * math.sin(1.3 * i + 0.2), -0.3 * math.cos(0.7 * i)) for i in range(10)]
    z, before = _ode_hold(plant.dynamics, [*pose0, 0.1, -0.2], torques, 3.0, 0.05)
    np.testing.assert_allclose(pose, z[:3], rtol=0, atol=1e-7)
    np.testing.assert_allclose(plant.velocity, z[3:], rtol=0, atol=1e-7)
    # the inner law saw the velocity before each step, the held command, no derivative, h
    calls = np.array(inner.calls)
    assert calls.shape == (10, 7)
    np.testing.assert_allclose(calls[:, :2], before[:, 3:], rtol=0, atol=1e-7)
    np.testing.assert_array_equal(calls[:, 2:], np.tile([0.4, 0.1, 0.0, 0.0, 0.05], (10, 1)))
    log = plant.log()
    tau = np.array(torques)
    np.testing.assert_array_equal(log["velocity"][0], [0.1, -0.2])
    np.testing.assert_allclose(log["velocity"][1], z[3:], rtol=0, atol=1e-7)
    np.testing.assert_allclose(log["torque"], [tau.mean(axis=0)], rtol=1e-14)
    np.testing.assert_allclose(log["torque_peak"], [np.abs(tau).max(axis=0)], rtol=1e-14)
    assert log["dynamic_plant"]["inner_rate"] == 20.0 and log["dynamic_plant"]["substeps"] == 3
    assert log["dynamic_plant"]["sigma0"] == [0.1, -0.2]
    # metrics (settle_time 0): the end-of-hold error, and the largest one before an inner step
    m = plant.metrics(np.array([3.0, 3.5]), 0.5)
    end = z[3:] - u
    assert m["max_velocity_tracking_error"] == pytest.approx(math.hypot(*end), abs=1e-7)
    assert m["max_v_tracking_error"] == pytest.approx(abs(end[0]), abs=1e-7)
    assert m["max_w_tracking_error"] == pytest.approx(abs(end[1]), abs=1e-7)
    inner_err = np.hypot(before[:, 3] - u[0], before[:, 4] - u[1]).max()
    assert m["max_velocity_tracking_error_inner"] == pytest.approx(inner_err, abs=1e-7)
    assert m["max_torque"] == pytest.approx(np.abs(tau).max(), rel=1e-14)
    # a second reset starts the logs again from sigma0
    plant.reset(pose0, t0=0.0)
    assert plant.log()["velocity"].shape == (1, 2) and plant.log()["torque"].shape == (0, 2)


def test_metrics_leave_out_the_holds_that_end_within_the_settle_time():
    """Holds of 0.1 s from ``t0 = 3``: with ``settle_time = 0.2`` the holds ending at 3.1 and
    3.2 s (exactly at the bound) are left out; with a settle time past the run, NaN."""
    plant = DynamicPlant(inner="pd", inner_rate=100.0, settle_time=0.2)
    plant.reset(np.zeros(3), t0=3.0)
    cmds = [(0.3, 0.0), (0.3, 0.5), (0.1, -0.5), (0.2, 0.2), (0.25, 0.1)]
    for k, u in enumerate(cmds):
        plant.advance(np.array(u), 3.0 + 0.1 * k, 0.1)
    err = plant.velocity_errors()
    vel = plant.log()["velocity"]
    np.testing.assert_array_equal(err, vel[1:] - np.array(cmds))
    m = plant.metrics(np.arange(6) * 0.1 + 3.0, 0.1)
    kept = err[2:]
    assert m["max_velocity_tracking_error"] == np.hypot(kept[:, 0], kept[:, 1]).max()
    assert m["max_v_tracking_error"] == np.abs(kept[:, 0]).max()
    assert m["max_w_tracking_error"] == np.abs(kept[:, 1]).max()
    assert m["max_velocity_tracking_error_inner"] >= m["max_velocity_tracking_error"] - 1e-12
    assert m["max_torque"] == plant.log()["torque_peak"].max()  # over every hold
    plant.settle_time = 0.5
    late = plant.metrics(np.arange(6) * 0.1 + 3.0, 0.1)
    assert all(math.isnan(late[k]) for k in late if k != "max_torque")


def test_logs_grow_past_their_first_capacity():
    """1100 holds (the buffers start at 1024 rows): every row kept, in order."""
    plant = DynamicPlant(inner="pd", inner_rate=10.0, disturbance=None)
    plant.reset(np.zeros(3))
    vel = [plant.velocity]
    for k in range(1100):
        plant.advance(np.array([0.2, 0.3 * math.sin(0.01 * k)]), 0.1 * k, 0.1)
        vel.append(plant.velocity)
    log = plant.log()
    assert log["velocity"].shape == (1101, 2) and log["torque"].shape == (1100, 2)
    assert log["torque_peak"].shape == (1100, 2) and plant.velocity_errors().shape == (1100, 2)
    np.testing.assert_array_equal(log["velocity"], np.array(vel))


@pytest.mark.parametrize(
    ("dt", "rate", "n"),
    [
        (0.1, 1000.0, 100),
        (0.1, 10.0, 1),
        (0.3, 10.0, 3),
        (1.0, 1.0000005, 1),
        (1.0, 1000.0005, 1000),
    ],
)
def test_whole_steps_accepts_whole_ratios_within_a_millionth(dt, rate, n):
    from qpmpc.plants.cascade import whole_steps

    assert whole_steps(dt, rate, "inner") == n


@pytest.mark.parametrize(
    ("dt", "rate"), [(0.1, 4.0), (1.0, 1.0000015), (0.1, 1005.0), (1.0, 0.6), (1.0, 1000.0015)]
)
def test_whole_steps_refuses_other_ratios(dt, rate):
    from qpmpc.plants.cascade import whole_steps

    msg = f"the outer period dt={dt:g} s must be a whole number of inner periods (inner rate"
    with pytest.raises(InputError, match=re.escape(msg)):
        whole_steps(dt, rate, "inner")


class _OneBadTorque(_ScheduledInner):
    """Zero torques but on call ``at`` (1-based), which returns ``tau`` for one wheel."""

    def __init__(self, tau, at, wheel):
        super().__init__()
        self.tau, self.at, self.wheel = tau, at, wheel

    def torque(self, *args):
        self.calls.append(args)
        if len(self.calls) != self.at:
            return 0.0, 0.0
        return (self.tau, 0.0) if self.wheel == 0 else (0.0, self.tau)


@pytest.mark.parametrize("wheel", [0, 1])
@pytest.mark.parametrize("tau", [math.inf, -math.inf, math.nan])
def test_a_non_finite_torque_of_the_inner_law_is_refused_with_its_time(tau, wheel):
    """A user's inner law returning inf / NaN on its third call (inner period 0.01 s from
    t0 = 1 s): an ``InputError`` naming the torque pair and t = 1.02 s, before the state is
    integrated with it (an infinite torque used to surface as a bare ``ValueError`` of
    ``math.cos`` deep in the RK4 step)."""
    from qpmpc.plants.dynamics import NoDisturbance

    bad = _OneBadTorque(tau, 3, wheel)
    plant = DynamicPlant(inner=bad, inner_rate=100.0, disturbance=NoDisturbance())
    plant.reset(np.zeros(3), t0=1.0)
    pair = (tau, 0.0) if wheel == 0 else (0.0, tau)
    msg = f"the inner law gave a non-finite torque ({pair[0]!r}, {pair[1]!r}) N m at t=1.02 s"
    before = list(plant.state)
    with pytest.raises(InputError, match=re.escape(msg)):
        plant.advance(np.array([0.2, 0.0]), 1.0, 0.1)
    assert plant.state == before and len(bad.calls) == 3  # at rest, stopped at the third call


def test_a_finite_torque_that_overflows_the_state_is_refused_with_its_time():
    """1e300 N m on the third inner step is finite, but the speed it gives overflows within
    that step's RK4 substeps (the heading's ``cos`` then fails): the plant's ``InputError``
    with that inner step's start time, not a bare ``ValueError``."""
    from qpmpc.plants.dynamics import NoDisturbance

    bad = _OneBadTorque(1e300, 3, 0)
    plant = DynamicPlant(inner=bad, inner_rate=100.0, disturbance=NoDisturbance())
    plant.reset(np.zeros(3), t0=1.0)
    with pytest.raises(InputError, match=r"^the robot state became non-finite at t=1\.02 s$"):
        with np.errstate(all="ignore"):
            plant.advance(np.array([0.2, 0.0]), 1.0, 0.1)


def test_a_non_finite_state_is_refused_with_its_time():
    """A NaN disturbance force makes the state NaN without any exception (``cos(nan)`` is
    NaN): refused at the end of the hold, t = 1.1 s."""
    from qpmpc.plants.dynamics import ConstantDisturbance

    dist = ConstantDisturbance()
    dist.constant = (math.nan, 0.0)  # past the constructor's own check
    plant = DynamicPlant(inner=_ScheduledInner(), inner_rate=10.0, disturbance=dist)
    plant.reset(np.zeros(3), t0=1.0)
    with pytest.raises(InputError, match=r"^the robot state became non-finite at t=1\.1 s$"):
        with np.errstate(invalid="ignore"):
            plant.advance(np.array([0.2, 0.0]), 1.0, 0.1)


def _nominal(plant):
    nm = plant.inner.nominal
    return (nm.m_v, nm.m_w, nm.c, nm.b, nm.r)


def test_the_registered_plant_builds_its_documented_defaults_and_each_option():
    """``build_dynamic_plant`` against the parts built directly: defaults (the true robot
    ``RobotParameters()``, ``(2, 0.5) sin``, SMC on a 0.8 m / 1.2 I nominal model, 1.5 N m,
    1 kHz) and every option changed at once."""
    from qpmpc.plants.dynamics import RobotParameters, make_disturbance
    from qpmpc.plants.inner import make_inner

    plant = build_dynamic_plant()
    assert plant.params == RobotParameters() and plant.inner_rate == 1000.0
    assert plant.dynamics.params == plant.params
    ref = make_inner("smc", RobotParameters(), mass_scale=0.8, inertia_scale=1.2, tau_max=1.5)
    assert plant.inner.describe() == ref.describe()
    assert _nominal(plant) == _nominal(DynamicPlant(inner=ref))
    want = make_disturbance("sin", (2.0, 0.5), 0).describe()
    assert plant.dynamics.disturbance.describe() == want
    # every option at once
    true = RobotParameters().with_changes(m_r=14.0, b=0.25)
    opts = {
        "params": true,
        "disturbance": "random",
        "amplitude": (1.0, 0.2),
        "seed": 7,
        "inner": "pd",
        "inner_rate": 500.0,
        "model_error": (0.9, 1.1),
        "tau_max": 0.7,
    }
    plant = build_dynamic_plant(opts)
    assert plant.params == true and plant.dynamics.params == true and plant.inner_rate == 500.0
    ref = make_inner("pd", true, mass_scale=0.9, inertia_scale=1.1, tau_max=0.7)
    assert plant.inner.describe() == ref.describe() and plant.inner.tau_max == 0.7
    assert _nominal(plant) == _nominal(DynamicPlant(true, inner=ref))
    dist = make_disturbance("random", (1.0, 0.2), 7)
    t = np.linspace(0.0, 20.0, 41)
    np.testing.assert_array_equal(plant.dynamics.disturbance.value(t), dist.value(t))
    other = make_disturbance("random", (1.0, 0.2), 0)  # the seed matters
    assert not np.array_equal(other.value(t), dist.value(t))
    seed0 = build_dynamic_plant({"disturbance": "random"}).dynamics.disturbance
    np.testing.assert_array_equal(
        seed0.value(t), make_disturbance("random", (2.0, 0.5), 0).value(t)
    )
    with pytest.raises(ConfigError, match=r"^unknown dynamic-plant options: gain, zeta$"):
        build_dynamic_plant({"zeta": 1, "gain": 3, "tau_max": 1.0})


def test_the_plant_description_keeps_its_json_keys_and_metrics_before_any_hold_are_nan():
    from dataclasses import asdict

    from qpmpc.plants.dynamics import RobotParameters, SinusoidalDisturbance

    plant = DynamicPlant(inner="pd", substeps=2, sigma0=(0.1, 0.0), settle_time=1.5)
    nm = plant.inner.nominal
    assert plant.describe() == {
        "params": asdict(RobotParameters()),
        "disturbance": SinusoidalDisturbance().describe(),
        "inner": plant.inner.describe(),
        "nominal": {"m_v": nm.m_v, "m_w": nm.m_w, "c": nm.c, "b": nm.b, "r": nm.r},
        "inner_rate": 1000.0,
        "substeps": 2,
        "sigma0": [0.1, 0.0],
        "settle_time": 1.5,
    }
    assert json.loads(json.dumps(plant.describe())) == plant.describe()  # plain JSON
    empty = plant.metrics(np.zeros(1), 0.1)
    assert set(empty) == {
        "max_velocity_tracking_error",
        "max_v_tracking_error",
        "max_w_tracking_error",
        "max_velocity_tracking_error_inner",
        "max_torque",
    }
    assert all(math.isnan(v) for v in empty.values())


@pytest.mark.parametrize(
    ("kw", "msg"),
    [
        ({"inner_rate": 0.0}, "inner_rate [Hz] must be"),
        ({"substeps": 0}, "substeps must be an integer >= 1, got 0"),
        ({"substeps": 1.5}, "substeps must be an integer, got 1.5"),
        ({"sigma0": (1.0, 2.0, 3.0)}, "sigma0 (v, w) must have shape (2), got (3,)"),
        ({"settle_time": -1.0}, "settle_time must be a finite number >= 0, got -1.0"),
    ],
)
def test_the_plant_s_settings_are_refused_with_their_name(kw, msg):
    with pytest.raises(ConfigError, match=f"^{re.escape(msg)}"):
        DynamicPlant(**kw)


def test_an_inner_law_needs_torque_and_reset_and_a_named_one_is_built_on_the_true_robot():
    """An object with ``torque`` but no ``reset`` is refused with the rule; ``"smc"`` is built
    on the given robot (its nominal mass is 0.8 of that robot's, design.md §6); the default
    settle time is 2 s (the docstring)."""
    from qpmpc.plants.dynamics import RobotParameters
    from qpmpc.plants.inner import make_inner

    class TorqueOnly:
        def torque(self, *args):
            return 0.0, 0.0

    law = TorqueOnly()
    msg = f"inner must be 'smc', 'pd' or an inner controller, got {law!r}"
    with pytest.raises(ConfigError, match=f"^{re.escape(msg)}$"):
        DynamicPlant(inner=law)
    heavy = RobotParameters(m_r=2.0 * RobotParameters().m_r)
    plant = DynamicPlant(params=heavy)
    want = make_inner("smc", heavy).nominal
    assert plant.inner.nominal.m_v == want.m_v != DynamicPlant().inner.nominal.m_v
    assert plant.settle_time == 2.0 and plant.substeps == 1 and plant.inner_rate == 1000.0


def test_the_plant_s_log_buffer_keeps_every_row_past_its_doubling_capacity():
    """The per-hold logs (``_Growable``, 1024 rows at first) grow by doubling: 5000 rows (three
    doublings) are all kept, in order; ``clear`` empties it."""
    from qpmpc.plants.cascade import _Growable

    buf = _Growable(2)
    rows = np.arange(10_000, dtype=float).reshape(5000, 2)
    for r in rows:
        buf.append(*r)
    np.testing.assert_array_equal(buf.view(), rows)
    buf.clear()
    assert buf.view().shape == (0, 2)

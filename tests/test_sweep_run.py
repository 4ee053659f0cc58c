"""One campaign run's parts (:mod:`qpmpc.run.sweep_run`): the disturbed kinematic plant and the
noisy wrapper against the plain plant, the reference and start a spec names, the plants the
axes build, and :func:`execute_run`'s success rule and error row. Short runs only (2 s on the
kinematic plant); the rows against an independent recomputation are in ``test_sweep.py``."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from qpmpc.core.errors import QpmpcError
from qpmpc.plants.dynamics import NoDisturbance, RobotParameters, SinusoidalDisturbance
from qpmpc.plants.kinematic import KinematicPlant
from qpmpc.run.scenarios import get_scenario
from qpmpc.run.sweep_config import expand_runs, parse_config
from qpmpc.run.sweep_run import (
    METRIC_KEYS,
    DisturbedKinematicPlant,
    NoisyPlant,
    _controller,
    _plant,
    _reference,
    _scaled_robot,
    _start,
    execute_run,
)


def _spec(**axes) -> dict:
    """The run spec of a one-run campaign with ``axes`` set."""
    return expand_runs(parse_config({"axes": {k: [v] for k, v in axes.items()}}))[0]


def test_the_kinematic_plant_feels_the_documented_twist_disturbance():
    """``u + a (0.02, 0.05) sin(0.1 t)`` on the exact unicycle, ``a`` the disturbance scale."""
    plant, exact = DisturbedKinematicPlant(2.5), KinematicPlant()
    pose0 = np.array([0.3, -0.2, 0.4])
    plant.reset(pose0, 1.0)
    exact.reset(pose0, 1.0)
    for t in (1.0, 1.1, 7.3):
        u = np.array([0.3, -0.4])
        d = 2.5 * np.array([0.02, 0.05]) * math.sin(0.1 * t)
        np.testing.assert_array_equal(plant.advance(u, t, 0.1), exact.advance(u + d, t, 0.1))
    assert plant.log() == {}


def test_the_noisy_plant_adds_seeded_gaussian_noise_and_keeps_the_true_poses():
    std, seed = 0.05, 123
    noisy, plain = NoisyPlant(KinematicPlant(), std, seed), KinematicPlant()
    assert noisy.name == "kinematic"
    draws = np.random.default_rng(seed).standard_normal((3, 3))
    for _ in range(2):  # a reset restarts the same noise
        pose0 = np.array([1.0, 2.0, 0.5])
        noisy.reset(pose0)
        plain.reset(pose0)
        true = [pose0]
        for k in range(3):
            u = np.array([0.2 + 0.1 * k, 0.3])
            q = plain.advance(u, 0.1 * k, 0.1).copy()
            np.testing.assert_allclose(
                noisy.advance(u, 0.1 * k, 0.1), q + std * draws[k], rtol=0, atol=1e-15
            )
            true.append(q)
        np.testing.assert_array_equal(noisy.log()["true_pose"], np.array(true))
    quiet = NoisyPlant(KinematicPlant(), 0.0, seed)
    quiet.reset(np.zeros(3))
    plain.reset(np.zeros(3))
    u = np.array([0.3, 0.1])
    np.testing.assert_array_equal(quiet.advance(u, 0.0, 0.1), plain.advance(u, 0.0, 0.1))


def test_the_noisy_plant_passes_the_two_point_protocol_and_nothing_else():
    class Inner:
        start_pose = "sp"
        metrics_point = "mp"
        controller_reference = "cr"
        tracked_point_offset_m = 0.3
        other = "hidden"

        def reset(self, pose0, t0=0.0):
            pass

        def log(self):
            return {"slip": [1.0]}

        def metrics(self, t, dt):
            return {"max_slip": float(len(t)) * dt}

    n = NoisyPlant(Inner(), 0.0, 0)
    assert n.name == "plant"  # the wrapped plant has no name
    assert (n.start_pose, n.metrics_point, n.controller_reference) == ("sp", "mp", "cr")
    assert n.tracked_point_offset_m == 0.3
    with pytest.raises(AttributeError, match="other"):
        n.other  # noqa: B018
    assert n.metrics(np.zeros(4), 0.5) == {"max_slip": 2.0}
    assert NoisyPlant(KinematicPlant(), 0.0, 0).metrics(np.zeros(4), 0.5) == {}
    n.reset(np.zeros(3))
    log = n.log()
    assert log["slip"] == [1.0] and log["true_pose"].shape == (1, 3)


def test_the_reference_of_a_scenario_and_of_a_csv_file(tmp_path):
    s = get_scenario("figure8")
    ref, cfg_kw, pose0, dur, t0 = _reference({"reference": "figure8"})
    assert (cfg_kw, pose0, dur, t0) == (dict(s.config), tuple(s.pose0), s.duration, 0.0)
    np.testing.assert_array_equal(ref.at([0.0, 3.0]), s.reference().at([0.0, 3.0]))
    # a CSV starting at t = 2 s: its first pose, its own start time, at least 1 s long
    t = np.arange(5) * 0.1 + 2.0  # a straight line at 0.4 m/s, heading 0.3 rad
    x, y = 5.0 + 0.4 * math.cos(0.3) * (t - 2.0), -1.0 + 0.4 * math.sin(0.3) * (t - 2.0)
    path = tmp_path / "r.csv"
    np.savetxt(
        path,
        np.c_[t, x, y, np.full(5, 0.3), np.full(5, 0.4), np.zeros(5)],
        delimiter=",",
        header="t,x,y,theta,v,omega",
        comments="",
    )
    ref, cfg_kw, pose0, dur, t0 = _reference({"reference": str(path)})
    first = ref.at([2.0])[0]
    assert cfg_kw == {} and t0 == 2.0 and dur == 1.0  # the 0.4 s span is floored at 1 s
    assert pose0 == (first[0], first[1], first[2]) and pose0 == pytest.approx((5.0, -1.0, 0.3))
    with pytest.raises(QpmpcError, match=r"^unknown reference 'moon': a scenario name or a \.csv"):
        _reference({"reference": "moon"})


def test_the_start_is_offset_to_the_left_of_the_reference_and_turned():
    ref = get_scenario("circle").reference()
    t0 = 1.5
    xr, yr, thr = ref.at([t0])[0][:3]
    for d in (0.0, 0.3, -0.2):
        x, y, th = _start({"start_distance": d, "start_heading": 0.25}, ref, (9.0, 9.0, 9.0), t0)
        assert math.hypot(x - xr, y - yr) == pytest.approx(abs(d), abs=1e-15)
        # signed lateral offset: the cross product of the reference heading and the offset
        assert math.cos(thr) * (y - yr) - math.sin(thr) * (x - xr) == pytest.approx(d, abs=1e-15)
        assert th == pytest.approx(thr + 0.25, abs=1e-15)
    got = _start({"start_distance": None, "start_heading": -0.5}, ref, (1, 2, 3), t0)
    assert got == (1.0, 2.0, 2.5) and all(type(v) is float for v in got)


def test_mass_scale_scales_every_mass_and_inertia_and_nothing_else():
    p, q = RobotParameters(), _scaled_robot(1.7)
    for name in ("m_r", "m_w", "I_rz", "I_wz", "I_wy"):
        assert getattr(q, name) == pytest.approx(1.7 * getattr(p, name), rel=1e-15)
    for name in ("b", "r", "d"):
        assert getattr(q, name) == getattr(p, name)


def test_the_plants_the_axes_build():
    kin = _plant(_spec(plant="kinematic", disturbance=1.5))
    assert isinstance(kin, DisturbedKinematicPlant)
    np.testing.assert_allclose(kin.amp, [0.03, 0.075], rtol=1e-15)
    dyn = _plant(_spec(plant="dynamic", disturbance=1.5, model_error=0.7))
    dist = dyn.dynamics.disturbance
    assert isinstance(dist, SinusoidalDisturbance) and dist.amplitude == pytest.approx((3.0, 0.75))
    M = RobotParameters().mass_matrix()
    assert dyn.inner.nominal.m_v == pytest.approx(0.7 * M[0, 0])
    assert dyn.inner.nominal.m_w == pytest.approx(0.7 * M[1, 1])
    calm = _plant(_spec(plant="dynamic", disturbance=0.0))
    assert isinstance(calm.dynamics.disturbance, NoDisturbance)
    light = _plant(_spec(plant="dynamic", disturbance=0.5))
    assert light.dynamics.disturbance.amplitude == pytest.approx((1.0, 0.25))
    heavy = _plant(_spec(plant="dynamic", disturbance=2.0, model_error=0.7, mass_scale=1.5))
    assert heavy.params.m_r == pytest.approx(1.5 * RobotParameters().m_r)
    assert heavy.dynamics.disturbance.amplitude == pytest.approx((4.0, 1.0))
    assert heavy.inner.nominal.m_v == pytest.approx(0.7 * M[0, 0])  # the default robot's model
    assert heavy.inner.nominal.m_w == pytest.approx(0.7 * M[1, 1])
    with pytest.raises(QpmpcError, match=r"^unknown plant 'tank'$"):
        _plant(dict(_spec(), plant="tank"))


def test_mpc_previous_is_the_rti_controller():
    from qpmpc import MPCConfig

    s = get_scenario("circle")
    cfg = MPCConfig.from_terminal("none", **s.config)
    ref = s.reference()
    for lin in ("reference", "previous"):  # whatever the config's linearization
        c = cfg.replace(linearization=lin)
        assert _controller({"controller": "mpc-previous"}, c, ref).linearization == "previous"
        assert _controller({"controller": "mpc-reference"}, c, ref).linearization == "reference"
        assert _controller({"controller": "mpc"}, c, ref).linearization == lin  # the config's


def test_success_needs_the_final_error_below_the_bound_and_few_fallbacks():
    spec = _spec(reference="circle", terminal="none", disturbance=0.0)
    row = execute_run(spec, 2.0, 1.0, 5)["row"]
    assert row["error"] == "" and row["fallbacks"] == 0
    fe = row["final_position_error"]
    assert fe > 0 and set(METRIC_KEYS) <= set(row)
    assert {k: row[k] for k in spec} == spec  # the spec's axes, id and seed
    assert execute_run(spec, 2.0, fe, 0)["row"]["success"] is False  # not below the bound
    assert execute_run(spec, 2.0, math.nextafter(fe, 1.0), 0)["row"]["success"] is True
    assert execute_run(spec, 2.0, 1.0, -1)["row"]["success"] is False  # fallbacks 0 > -1


def test_a_run_that_cannot_start_is_a_row_with_its_error():
    spec = dict(_spec(), reference="moon")
    t = time.perf_counter()
    out = execute_run(spec, 1.0, 0.05, 5)
    elapsed = time.perf_counter() - t
    row = out["row"]
    assert row["success"] is False and out["terminal_builds"] == 0
    assert row["error"] == "unknown reference 'moon': a scenario name or a .csv file"
    assert all(math.isnan(row[k]) for k in METRIC_KEYS)
    assert 0.0 <= out["wall_s"] <= elapsed


def test_the_base_metrics_reference_takes_the_tracked_heading_and_twist():
    """A Husky result carries the reference of its tracked point: the base error is against the
    given positions with that reference's heading and twist; without one, the reference as is
    (and the result's own array is never written)."""
    from types import SimpleNamespace

    from qpmpc.run.sweep_run import _metrics_reference

    given = np.arange(15.0).reshape(3, 5)
    tracked = -np.arange(15.0).reshape(3, 5)
    res = SimpleNamespace(reference=given.copy(), extras={"tracked_reference": tracked})
    got = _metrics_reference(res)
    np.testing.assert_array_equal(got[:, :2], given[:, :2])
    np.testing.assert_array_equal(got[:, 2:], tracked[:, 2:])
    np.testing.assert_array_equal(res.reference, given)
    plain = _metrics_reference(SimpleNamespace(reference=given.copy(), extras={}))
    np.testing.assert_array_equal(plain, given)


def test_the_noisy_plant_passes_the_start_time_to_the_plant():
    from qpmpc.plants.cascade import DynamicPlant

    noisy = NoisyPlant(DynamicPlant(), 0.0, 0)
    noisy.reset(np.zeros(3), 2.5)
    assert noisy.plant.t0 == 2.5
    noisy.reset(np.zeros(3))
    assert noisy.plant.t0 == 0.0

"""The Husky plant's own mechanics, fast: what it measures, where it places the robot, which
motor settings and external forces it hands PyBullet each physics step, its noise, its
refusals, the tracked-point identification and the open-loop calibration, each against values
computed here from PyBullet's own state or by hand. Small worlds (60 Hz physics, a 0.2 s
calibration hold): about 4 s in all; the closed-loop behaviour is in test_bullet_plant.py."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

pb = pytest.importorskip("pybullet")
pytest.importorskip("pybullet_data")

import qpmpc.plants.bullet as bullet  # noqa: E402
from qpmpc import ConstantTwist  # noqa: E402
from qpmpc.core.errors import ConfigError, InputError  # noqa: E402
from qpmpc.model.reference_point import tracked_point_reference  # noqa: E402
from qpmpc.plants.bullet import BulletPlant, build_bullet_plant  # noqa: E402
from qpmpc.plants.bullet_calibration import (  # noqa: E402
    CAL_SPEEDS,
    CAL_YAW,
    BulletCalibration,
    _rise_time,
    calibrate,
)
from qpmpc.plants.bullet_drive import DriveLimits  # noqa: E402
from qpmpc.plants.bullet_world import BulletWorld, yaw_of  # noqa: E402

RATE = 60.0  # physics steps per second: dt = 0.1 s is 6 steps
D = -0.15  # the tracked point's body x [m], given (no identification)


@pytest.fixture(scope="module")
def cal():
    return calibrate(physics_rate=RATE, hold=0.2)


@pytest.fixture(scope="module", autouse=True)
def _not_the_default_client():
    """A world opened first holds PyBullet's client 0, so a call that loses its
    ``physicsClientId`` would act on this world instead of the plant's."""
    first = BulletWorld("husky/husky.urdf", RATE)
    yield first
    first.close()


def _plant(cal, **kw):
    kw.setdefault("ref_offset", D)
    return BulletPlant(physics_rate=RATE, calibration=cal, **kw)


class _Spy:
    """PyBullet with a record of the calls named in ``names`` (and their results)."""

    def __init__(self, p, names):
        self._p, self._names, self.calls = p, set(names), []

    def __getattr__(self, name):
        f = getattr(self._p, name)
        if name not in self._names:
            return f

        def call(*a, **k):
            out = f(*a, **k)
            self.calls.append((name, a, k, out))
            return out

        return call


def _spy(plant, *names):
    spy = _Spy(plant.world.p, names)
    plant.world.p = spy
    return spy


# ------------------------------------------------------------------------- measurement
def test_the_measurement_is_the_tracked_point_and_the_body_twist(cal):
    """With the base set by hand at (1, 2), yaw 0.7, world velocity (0.3, -0.1), yaw rate 0.4:
    the tracked point is the base plus ``d (cos, sin)``, ``v`` and the lateral velocity are
    the world velocity in the body frame, the tracked point's lateral one gains ``d w``."""
    plant = _plant(cal)
    p, cid, body = plant.world.p, plant.world.cid, plant.world.body
    th, d = 0.7, D
    p.resetBasePositionAndOrientation(
        body, [1.0, 2.0, 0.2], p.getQuaternionFromEuler([0, 0, th]), physicsClientId=cid
    )
    p.resetBaseVelocity(body, [0.3, -0.1, 0.0], [0.0, 0.0, 0.4], physicsClientId=cid)
    c, s = math.cos(th), math.sin(th)
    want = (
        1.0 + d * c,
        2.0 + d * s,
        th,
        0.3 * c - 0.1 * s,
        0.4,
        -0.3 * s - 0.1 * c + d * 0.4,
        1.0,
        2.0,
    )
    np.testing.assert_allclose(plant._state(), want, rtol=0, atol=1e-12)
    assert plant.world.cid != 0
    for k, j in enumerate(plant.world.wheels):  # four different wheel speeds
        p.resetJointState(body, j, 0.0, targetVelocity=1.0 + k, physicsClientId=cid)
    plant._record(plant._state())
    np.testing.assert_allclose(plant.log_data.vel.view()[-1], want[3:5], atol=1e-12)
    np.testing.assert_allclose(plant.log_data.slip.view()[-1], [want[5]], atol=1e-12)
    np.testing.assert_allclose(plant.log_data.true.view()[-1], want[:3], atol=1e-12)
    js = p.getJointStates(body, plant.world.wheels, physicsClientId=cid)
    left = [j[1] for j, w in zip(js, plant.world.wheels, strict=True) if w in plant.geometry.left]
    right = [j[1] for j, w in zip(js, plant.world.wheels, strict=True) if w in plant.geometry.right]
    assert len(left) == len(right) == 2
    np.testing.assert_allclose(
        plant.log_data.wheel.view()[-1], [np.mean(right), np.mean(left)], rtol=0, atol=1e-15
    )
    np.testing.assert_allclose(plant.log_data.base.view()[-1], [1.0, 2.0, th], atol=1e-12)
    plant.close()


@pytest.mark.parametrize("point", ["base", "tracked"])
def test_reset_places_the_named_point_at_the_pose_at_rest(cal, point):
    plant = _plant(cal, reference_point=point)
    pose0 = np.array([0.4, -0.3, 2.5])
    plant.reset(pose0, t0=7.0)
    p, cid = plant.world.p, plant.world.cid
    pos, q = p.getBasePositionAndOrientation(plant.world.body, physicsClientId=cid)
    c, s = math.cos(pose0[2]), math.sin(pose0[2])
    base = pose0[:2] - (D * np.array([c, s]) if point == "tracked" else 0.0)
    np.testing.assert_allclose(pos[:2], base, rtol=0, atol=1e-12)
    assert yaw_of(q) == pytest.approx(pose0[2], abs=1e-12)
    tracked = base + D * np.array([c, s])
    np.testing.assert_allclose(plant.start_pose(), [*tracked, pose0[2]], atol=1e-12)
    assert plant.t0 == 7.0 and plant.log_data.true.n == 1 and plant.log_data.cmd.n == 0
    plant.reset(pose0)
    assert plant.t0 == 0.0
    lin, ang = p.getBaseVelocity(plant.world.body, physicsClientId=cid)
    assert lin == (0.0, 0.0, 0.0) and ang == (0.0, 0.0, 0.0)
    plant.close()


def test_the_noise_is_seeded_added_to_the_true_pose_and_restarted_by_reset(cal):
    nz = np.array([0.01, 0.02, 0.003])
    plant = _plant(cal, noise=nz, seed=11)
    rng = np.random.default_rng(11)
    for k in range(3):
        meas = plant.advance(np.array([0.3, 0.2]), 0.1 * k, 0.1)
        np.testing.assert_allclose(
            meas, plant.log_data.true.view()[-1] + nz * rng.standard_normal(3), atol=1e-15
        )
    first = plant.log_data.true.view()[-1]
    plant.reset(np.zeros(3))
    again = plant.advance(np.array([0.3, 0.2]), 0.0, 0.1)
    rng = np.random.default_rng(11)
    np.testing.assert_allclose(
        again, plant.log_data.true.view()[-1] + nz * rng.standard_normal(3), atol=1e-15
    )
    assert not np.array_equal(first, plant.log_data.true.view()[-1])  # a later pose before
    quiet = _plant(cal)
    out = quiet.advance(np.array([0.3, 0.2]), 0.0, 0.1)
    np.testing.assert_array_equal(out, quiet.log_data.true.view()[-1])
    for pl in (plant, quiet):
        pl.close()


def test_a_bad_command_or_period_is_refused_before_any_physics_step(cal):
    plant = _plant(cal)
    spy = _spy(plant, "stepSimulation")
    for u in ([math.nan, 0.0], [0.2, math.inf]):
        with pytest.raises(
            InputError, match=re.escape(f"the command must be finite, got {np.array(u)!r}")
        ):
            plant.advance(np.array(u), 0.0, 0.1)
    with pytest.raises(InputError, match=r"dt=0\.105 s must be a whole number of physics periods"):
        plant.advance(np.array([0.2, 0.0]), 0.0, 0.105)
    assert spy.calls == [] and plant.log_data.cmd.n == 0
    plant.close()


# ------------------------------------------------------------------------- each physics step
@pytest.mark.parametrize("actuation", ["velocity", "torque"])
def test_every_physics_step_sets_both_sides_motors_from_the_drive(cal, actuation):
    """One 0.1 s hold at 60 Hz: six steps, each preceded by one motor setting of all four
    wheels from that step's drive output: velocity mode the side's wheel speed at the torque
    limit, torque mode the side's speed cap with its torque shared by its two wheels."""
    plant = _plant(cal, actuation=actuation)
    spy = _spy(plant, "stepSimulation", "setJointMotorControlArray")
    outs = []
    step = plant.drive.step

    def record(*a):
        ins.append(a)
        outs.append(step(*a))
        return outs[-1]

    states, ins, sides = [], [], []
    measure = plant._state

    def state():
        states.append(measure())
        return states[-1]

    real_sides = bullet.side_ground_speeds

    def side_speeds(*a):
        sides.append(a)
        return real_sides(*a)

    plant._state = state
    bullet.side_ground_speeds = side_speeds
    plant.drive.step = record
    try:
        plant.advance(np.array([0.3, 0.4]), 0.0, 0.1)
    finally:
        bullet.side_ground_speeds = real_sides
    # each step's drive and ground speeds are of the twist measured before that step
    h = () if actuation == "velocity" else (1.0 / RATE,)
    assert ins == [(st[3], st[4], *h) for st in states[:6]]
    assert sides == [(st[3], st[4], plant.geometry.half_track) for st in states[:6]]
    assert tuple(plant.log_data.cmd.view()[-1]) == (0.3, 0.4)
    names = [c[0] for c in spy.calls]
    assert names == ["setJointMotorControlArray", "stepSimulation"] * 6 and len(outs) == 6
    g, wheels = plant.geometry, plant.world.wheels
    for (_, a, k, _), out in zip(spy.calls[::2], outs, strict=True):
        assert a[1] == wheels and a[2] == pb.VELOCITY_CONTROL
        if actuation == "velocity":
            wr, wl = out
            want = [(wl if w in g.left else wr, plant.tau_max) for w in wheels]
        else:
            tR, tL, cR, cL = out
            want = [(cL, abs(tL) / 2) if w in g.left else (cR, abs(tR) / 2) for w in wheels]
        assert list(zip(k["targetVelocities"], k["forces"], strict=True)) == want
    assert outs[-1][0] != outs[-1][1]  # a turn: the two sides differ
    plant.close()


def _forces(spy, plant):
    """Per external call: (kind, vector, heading of the base read just before), after checking
    that it acts on the base link of this plant's world, in the world frame, at the base."""
    out, th, at = [], None, None
    for name, a, k, res in spy.calls:
        if name == "getBasePositionAndOrientation":
            th, at = yaw_of(res[1]), res[0]
        elif name in ("applyExternalForce", "applyExternalTorque"):
            assert (
                a[0] == plant.world.body and a[1] == -1 and k["physicsClientId"] == plant.world.cid
            )
            assert a[-1] == pb.WORLD_FRAME
            if name == "applyExternalForce":
                assert a[3] == at
            out.append((name, np.array(a[2]), th))
    return out


def test_the_push_acts_sideways_within_its_window_and_the_disturbance_as_sin_of_time(cal):
    """A 40 N push from t = 0.25 s for 0.1 s and a (3 N, 2 N m) sin(0.1 t) disturbance over
    the hold [0.2, 0.4) (12 steps of 1/60 s): the push on the steps whose time is in
    [0.25, 0.35), along the body's y axis; the disturbance at every step, along the body's x
    axis and about z, with ``sin(0.1 t_i)`` at that step's time."""
    first = BulletWorld("husky/husky.urdf", RATE)  # so that the plant's client is not the default
    plant = _plant(cal, push=(0.25, 0.1, 40.0), disturbance=(3.0, 2.0))
    assert plant.world.cid != 0
    spy = _spy(plant, "getBasePositionAndOrientation", "applyExternalForce", "applyExternalTorque")
    plant.advance(np.array([0.3, 0.5]), 0.2, 0.2)
    first.close()
    calls = _forces(spy, plant)
    times = 0.2 + np.arange(12) / RATE
    pushed = [t for t in times if 0.25 <= t < 0.35]
    assert len(pushed) == 6
    it = iter(calls)
    for t in times:
        sn = math.sin(0.1 * t)
        if 0.25 <= t < 0.35:
            kind, f, th = next(it)
            assert kind == "applyExternalForce"
            np.testing.assert_allclose(f, [-math.sin(th) * 40, math.cos(th) * 40, 0], atol=1e-12)
        kind, f, th = next(it)
        assert kind == "applyExternalForce"
        np.testing.assert_allclose(f, [math.cos(th) * 3 * sn, math.sin(th) * 3 * sn, 0], atol=1e-14)
        kind, f, _ = next(it)
        assert kind == "applyExternalTorque"
        np.testing.assert_allclose(f, [0, 0, 2 * sn], rtol=1e-14, atol=0)
    assert next(it, None) is None
    plant.close()


@pytest.mark.parametrize(
    ("push", "dist", "n"),
    [
        (None, (0.0, 0.0), 0),
        ((0.5, 0.0, 9.0), (0.0, 0.0), 0),
        ((0.0, 1.0, 5.0), (0.0, 0.0), 6),
        (None, (0.0, 1.0), 12),
    ],
)
def test_no_external_force_without_a_push_or_disturbance(cal, push, dist, n):
    """No push nor disturbance: no external call at all; a zero-length push never acts; a
    push alone one force per step; a torque-only disturbance still applies both (F = 0)."""
    plant = _plant(cal, push=push, disturbance=dist)
    spy = _spy(plant, "applyExternalForce", "applyExternalTorque")
    plant.advance(np.array([0.3, 0.0]), 0.0, 0.1)
    assert len(spy.calls) == n
    plant.close()


# ------------------------------------------------------------------------- settings
def test_the_description_holds_the_settings(cal):
    lim = DriveLimits(wheel_speed_max=0.9)
    plant = _plant(
        cal,
        actuation="torque",
        inner="pd",
        tau_max=30.0,
        noise=(0.01, 0.0, 0.0),
        seed=4,
        push=(1.0, 0.5, 20.0),
        disturbance=(1.0, 0.5),
        model_error=(0.9, 1.1),
        bandwidth=20.0,
        feedforward=False,
        settle_time=2.0,
        friction=0.7,
        mass_scale=1.2,
        limits=lim,
    )
    d = plant.describe()
    want = {
        "actuation": "torque",
        "physics_rate": RATE,
        "tau_max": 30.0,
        "noise": [0.01, 0.0, 0.0],
        "seed": 4,
        "push": [1.0, 0.5, 20.0],
        "disturbance": [1.0, 0.5],
        "model_error": [0.9, 1.1],
        "bandwidth": 20.0,
        "feedforward": False,
        "settle_time": 2.0,
        "urdf": "husky/husky.urdf",
        "friction": 0.7,
        "mass_scale": 1.2,
        "recalibrate": False,
        "reference_point": "base",
        "limits": lim.describe(),
        "geometry": plant.geometry.describe(),
        "calibration": cal.describe(),
        "ref_offset": D,
        "tracked_point_offset_m": D,
    }
    assert {k: d[k] for k in want} == want
    assert d["inner"] == plant.inner.describe() and d["inner"] is not None
    assert set(d) == set(want) | {"inner"}
    assert _plant(cal).describe()["inner"] is None and _plant(cal).describe()["push"] is None
    assert plant.log()["bullet_plant"] == d
    assert plant.tracked_point_offset_m == D and plant.metrics_point == "base"
    plant.advance(np.array([0.3, 0.0]), 0.0, 0.1)
    np.testing.assert_equal(
        plant.metrics(np.array([0.0, 0.1]), 0.1), plant.log_data.metrics(0.0, 0.1, 2.0)
    )
    plant.close()


def test_the_defaults_are_the_documented_ones_and_build_the_drive_and_world(cal):
    """The class docstring's defaults (velocity drive, 240 Hz, 50 N m, seed 0, 40 rad/s PI,
    feed-forward, 5 s settle, the URDF's world), the world stepping at the plant's rate in
    the friction and mass it was given, the drives built on the URDF's geometry."""
    plant = BulletPlant(calibration=cal, ref_offset=D)
    d = plant.describe()
    want = {
        "actuation": "velocity",
        "physics_rate": 240.0,
        "tau_max": 50.0,
        "seed": 0,
        "bandwidth": 40.0,
        "feedforward": True,
        "settle_time": 5.0,
        "mass_scale": 1.0,
        "friction": None,
        "recalibrate": False,
        "reference_point": "base",
        "noise": [0.0, 0.0, 0.0],
        "disturbance": [0.0, 0.0],
        "model_error": [1.0, 1.0],
        "limits": DriveLimits().describe(),
    }
    assert {k: d[k] for k in want} == want and d["inner"] is None
    p, cid = plant.world.p, plant.world.cid
    step = p.getPhysicsEngineParameters(physicsClientId=cid)["fixedTimeStep"]
    assert step == pytest.approx(1 / 240.0, rel=1e-12)
    g, drv = plant.geometry, plant.drive
    assert (drv.b, drv.r, drv.h) == (g.half_track, g.wheel_radius, 1 / 240.0)
    assert (drv.bandwidth, drv.feedforward, drv.cal) == (40.0, True, cal)
    plant.close()
    plant = _plant(cal, actuation="torque", inner="pd", friction=0.7, mass_scale=1.2)
    p, cid, w = plant.world.p, plant.world.cid, plant.world
    assert p.getPhysicsEngineParameters(physicsClientId=cid)["fixedTimeStep"] == pytest.approx(
        1 / RATE, rel=1e-12
    )
    assert p.getDynamicsInfo(w.plane, -1, physicsClientId=cid)[1] == pytest.approx(0.7)
    base_mass = p.getDynamicsInfo(w.body, -1, physicsClientId=cid)[0]
    assert base_mass == pytest.approx(1.2 * w._nominal[-1][0], rel=1e-12)
    assert (plant.drive.b, plant.drive.r) == (g.half_track, g.wheel_radius)
    assert plant.drive.inner is plant.inner and plant.inner.describe()["kind"] == "pd"
    plant.close()
    smc = _plant(cal, actuation="torque")  # the default inner law
    assert smc.inner.describe()["kind"] == "smc" and smc.drive.inner is smc.inner
    smc.close()


def test_without_a_calibration_the_plant_calibrates_in_the_world_it_is_told(cal):
    """No ``calibration=``: :func:`calibrate` of the URDF at the plant's rate and torque limit,
    in the nominal world, or in the perturbed one with ``recalibrate`` (cached per process:
    the same object)."""
    nominal = BulletPlant(physics_rate=RATE, tau_max=45.0, friction=0.6, ref_offset=D)
    assert nominal.calibration is calibrate("husky/husky.urdf", RATE, 45.0, None, mass_scale=1.0)
    changed = BulletPlant(
        physics_rate=RATE,
        tau_max=45.0,
        friction=0.6,
        mass_scale=1.2,
        recalibrate=True,
        ref_offset=D,
    )
    assert changed.calibration is calibrate("husky/husky.urdf", RATE, 45.0, 0.6, mass_scale=1.2)
    assert changed.calibration is not nominal.calibration
    for pl in (nominal, changed):
        pl.close()


def test_the_registered_factory_passes_its_options_and_refuses_others(cal):
    plant = build_bullet_plant(
        {"physics_rate": RATE, "calibration": cal, "ref_offset": D, "seed": 3}
    )
    assert (plant.physics_rate, plant.seed, plant.ref_offset) == (RATE, 3, D)
    plant.close()
    with pytest.raises(ConfigError, match=r"^unknown bullet-plant options: colour, size$"):
        build_bullet_plant({"size": 1, "colour": 2, "seed": 0})


@pytest.mark.parametrize(
    ("kw", "msg"),
    [
        ({"actuation": "pwm"}, "actuation must be one of velocity, torque, got 'pwm'"),
        ({"inner": "pid"}, "inner must be one of smc, pd, got 'pid'"),
        ({"reference_point": "nose"}, "reference_point must be one of base, tracked, got 'nose'"),
        ({"model_error": (1.0,)}, "model_error must be two numbers > 0, got (1.0,)"),
        (
            {"model_error": (1.0, 0.0), "actuation": "torque"},
            "model_error must be two numbers > 0, got (1.0, 0.0)",
        ),
        (
            {"model_error": "ab", "actuation": "torque"},
            "model_error must be two numbers > 0, got 'ab'",
        ),
        (
            {"model_error": (0.9, 1.0)},
            "model_error applies to the torque inner law's nominal model; the velocity drive "
            "has no model (it is calibrated on the robot): use mass_scale to change the robot",
        ),
        ({"noise": (0.1, 0.1)}, "noise must be three finite numbers >= 0, got (0.1, 0.1)"),
        (
            {"noise": (0.1, -1e-9, 0.0)},
            "noise must be three finite numbers >= 0, got (0.1, -1e-09, 0.0)",
        ),
        (
            {"noise": (0.1, math.nan, 0.0)},
            "noise must be three finite numbers >= 0, got (0.1, nan, 0.0)",
        ),
        (
            {"push": (1.0, -0.1, 5.0)},
            "push must be (t0, duration >= 0, force), got (1.0, -0.1, 5.0)",
        ),
        ({"push": (1.0, 0.1)}, "push must be (t0, duration >= 0, force), got (1.0, 0.1)"),
        (
            {"push": (1.0, 0.1, math.inf)},
            "push must be (t0, duration >= 0, force), got (1.0, 0.1, inf)",
        ),
        ({"disturbance": (1.0,)}, "disturbance must be two finite numbers (F, T), got (1.0,)"),
        (
            {"disturbance": (1.0, math.nan)},
            "disturbance must be two finite numbers (F, T), got (1.0, nan)",
        ),
        ({"limits": {"wheel_speed_max": 1}}, "limits must be a DriveLimits, got dict"),
    ],
)
def test_bad_settings_are_refused_with_their_message(cal, kw, msg):
    with pytest.raises(ConfigError, match=f"^{re.escape(msg)}$"):
        _plant(cal, **kw)


@pytest.mark.parametrize("name", ["physics_rate", "tau_max", "friction", "mass_scale"])
def test_positive_settings_refuse_zero(cal, name):
    kw = {"calibration": cal, "ref_offset": D, "physics_rate": RATE, name: 0.0}
    with pytest.raises(ConfigError, match=f"^{name}"):
        BulletPlant(**kw)


@pytest.mark.parametrize("name", ["bandwidth", "settle_time"])
def test_non_negative_settings_accept_zero_and_refuse_less(cal, name):
    plant = _plant(cal, **{name: 0.0})
    assert getattr(plant, name) == 0.0
    plant.close()
    with pytest.raises(ConfigError, match=f"^{name}"):
        _plant(cal, **{name: -1e-9})


def test_a_zero_length_push_and_a_torque_only_disturbance_are_kept(cal):
    plant = _plant(cal, push=(1, 0, 3), disturbance=(0, 1))
    assert plant.push == (1.0, 0.0, 3.0) and plant.disturbance == (0.0, 1.0)
    assert all(isinstance(x, float) for x in (*plant.push, *plant.disturbance))
    plant.close()


def test_the_controller_reference_is_the_tracked_point_s_for_the_base(cal):
    ref = ConstantTwist(0.3, 0.3)
    tracked = _plant(cal, reference_point="tracked")
    assert tracked.controller_reference(ref, 0.0, 5.0, 0.5, 1.0) is ref
    base = _plant(cal)
    got = base.controller_reference(ref, 1.0, 5.0, 0.5, 1.0)
    want = tracked_point_reference(ref, D, 1.0, 5.0, 0.5, 1.0)
    t = np.linspace(1.0, 5.0, 17)
    np.testing.assert_array_equal(got.at(t), want.at(t))
    assert not np.allclose(got.at(t)[:, :2], ref.at(t)[:, :2], atol=0.05)
    for p in (tracked, base):
        p.close()


# ------------------------------------------------------------------------- tracked point
def _turns(plant, commands, hold):
    """``(sum v_y w, sum w^2)`` over the second half of each command held ``hold`` s from
    rest (0.1 s samples), from the plant's own log."""
    num = den = 0.0
    for u in commands:
        plant.reset(np.zeros(3))
        n = round(hold / 0.1)
        for k in range(n):
            plant.advance(np.asarray(u), 0.1 * k, 0.1)
        w = plant.log_data.vel.view()[n // 2 + 1 :, 1]
        vy = plant.log_data.slip.view()[n // 2 + 1 :, 0]
        assert len(w) == n - n // 2
        num, den = num + vy @ w, den + w @ w
    return num, den


def test_the_tracked_point_is_identified_once_per_settings(cal, monkeypatch):
    """Two steady turns of 0.5 s (shortened here): the offset is ``-sum(v_y w) / sum(w^2)``
    over the second half of each turn of a twin with every drive setting of the plant, in the
    calibration's world (the perturbed one with ``recalibrate``), measuring at the base
    (``ref_offset = 0``); redone here on the same drive in the same world. The same settings
    reuse the offset, another world identifies again."""
    turns = ((0.3, 0.2), (0.2, -0.3))
    monkeypatch.setattr(bullet, "OFFSET_COMMANDS", turns)
    monkeypatch.setattr(bullet, "OFFSET_HOLD", 0.5)
    monkeypatch.setattr(bullet, "_OFFSETS", {})
    twins = []
    real = BulletPlant._identify_offset

    def spy(self):
        out = real(self)
        twins.append((self, out))
        return out

    monkeypatch.setattr(BulletPlant, "_identify_offset", spy)
    lim = DriveLimits(wheel_speed_max=0.9)
    kw = dict(
        physics_rate=RATE,
        calibration=cal,
        actuation="torque",
        inner="pd",
        tau_max=40.0,
        model_error=(0.9, 1.1),
        bandwidth=20.0,
        feedforward=False,
        limits=lim,
        recalibrate=True,
        friction=0.6,
        mass_scale=1.3,
    )
    plant = BulletPlant(**kw)
    assert len(twins) == 1
    twin, got = twins[0]
    assert twin.reference_point == "tracked" and twin.ref_offset == 0.0 and twin.recalibrate
    assert (twin.physics_rate, twin.calibration, twin.actuation, twin.inner_kind) == (
        RATE,
        cal,
        "torque",
        "pd",
    )
    assert (twin.tau_max, twin.model_error, twin.bandwidth, twin.feedforward) == (
        40.0,
        (0.9, 1.1),
        20.0,
        False,
    )
    assert (twin.friction, twin.mass_scale, twin.limits, twin._urdf) == (
        0.6,
        1.3,
        lim,
        "husky/husky.urdf",
    )
    # the twin is closed once it has identified: the same drive in the same world, built here
    mine = BulletPlant(**{**kw, "ref_offset": 0.0, "reference_point": "tracked"})
    num, den = _turns(mine, turns, 0.5)
    mine.close()
    assert 0.0 < den < 1.0  # (a threshold at 1 instead of 0 would show)
    assert got == pytest.approx(-num / den, rel=1e-12) and -0.3 < got < 0.0
    assert plant.ref_offset == got
    again = BulletPlant(**kw)
    assert len(twins) == 1 and again.ref_offset == got
    other = BulletPlant(**{**kw, "friction": 0.8, "feedforward": True})
    assert len(twins) == 2 and twins[1][0].friction == 0.8 and other.ref_offset != got
    assert twins[1][0].feedforward is True
    nominal = BulletPlant(**{**kw, "recalibrate": False})  # identified in the nominal world
    assert len(twins) == 3 and (twins[2][0].friction, twins[2][0].mass_scale) == (None, 1.0)
    for p in (plant, again, other, nominal):
        p.close()


def test_the_identification_needs_whole_physics_steps_per_sample(cal):
    with pytest.raises(InputError, match=r"dt=0\.1 s must be a whole number of physics periods"):
        BulletPlant(physics_rate=65.0, calibration=cal)


# ------------------------------------------------------------------------- calibration
def _table_cal(speeds, cmd, table):
    return BulletCalibration(
        speeds=speeds,
        yaw_cmd=cmd,
        yaw_table=table,
        speed_gain=1.0,
        ref_offset=0.0,
        lag_v=0.1,
        lag_w=0.1,
        physics_rate=RATE,
        tau_max=50.0,
    )


def test_the_yaw_feedforward_inverts_the_interpolated_table():
    """Hand values: at v = 0.25 the row is the mean of the two rows, (0.375, 0.75, 1.5);
    below its first entry and above its last the inverse is linear through the origin."""
    c = _table_cal((0.0, 0.5), (1.0, 2.0, 3.0), ((0.5, 1.0, 2.0), (0.25, 0.5, 1.0)))
    assert c.yaw_feedforward(0.25, 0.1) == pytest.approx(0.1 / 0.375, rel=1e-14)
    assert c.yaw_feedforward(0.25, 1.0) == pytest.approx(2.0 + 0.25 / 0.75, rel=1e-14)
    assert c.yaw_feedforward(0.25, -1.0) == pytest.approx(-(2.0 + 0.25 / 0.75), rel=1e-14)
    assert c.yaw_feedforward(-0.25, 3.0) == pytest.approx(3.0 * 3.0 / 1.5, rel=1e-14)
    assert c.yaw_feedforward(0.25, 0.375) == pytest.approx(1.0, rel=1e-14)
    assert c.yaw_feedforward(0.25, 1.5) == pytest.approx(3.0, rel=1e-14)
    assert c.yaw_feedforward(2.0, 0.75) == pytest.approx(2.0 + 0.25 / 0.5, rel=1e-14)  # row 1
    assert c.yaw_feedforward(0.0, 0.75) == pytest.approx(1.5, rel=1e-14)  # row 0
    assert c.yaw_feedforward(0.1, 0.0) == 0.0
    three = _table_cal((0.0, 0.2, 0.6), (1.0, 2.0), ((1.0, 2.0), (0.5, 1.0), (0.1, 0.2)))
    # v = 0.4 lies between the 2nd and 3rd speeds: row (0.3, 0.6)
    assert three.yaw_feedforward(0.4, 0.45) == pytest.approx(1.5, rel=1e-14)
    # v = 0.1 lies between the 1st and 2nd speeds: row (0.75, 1.5), 1.125 is halfway
    assert three.yaw_feedforward(0.1, 1.125) == pytest.approx(1.5, rel=1e-14)
    bent = _table_cal((0.0, 0.5), (1.0, 2.0, 4.0), ((0.5, 0.6, 2.0), (0.5, 0.6, 2.0)))
    # between the first two entries of a table that is not proportional: interpolated
    assert bent.yaw_feedforward(0.2, 0.55) == pytest.approx(1.5, rel=1e-14)
    flat = _table_cal((0.0, 0.5), (1.0, 2.0, 3.0), ((1.0, 0.5, 2.0), (1.0, 0.5, 2.0)))
    # made monotone: (1, 1, 2); 1.5 is halfway between the 2nd and 3rd commands
    assert flat.yaw_feedforward(0.3, 1.5) == pytest.approx(2.5, rel=1e-14)
    zero = _table_cal((0.0, 0.5), (1.0, 2.0), ((0.0, 0.0), (0.0, 0.0)))
    assert zero.yaw_feedforward(0.3, 1e-6) == pytest.approx(1.0 * 1e-6 / 1e-6 * 2.0 / 2.0)


def test_the_effective_track_scale_is_the_middle_point_s():
    c = _table_cal(
        (0.0, 0.25, 0.5), (1.0, 2.0, 4.0, 8.0), ((1, 1, 1, 1), (0.5, 0.5, 0.8, 5.0), (1, 1, 1, 1))
    )
    assert c.effective_track_scale == pytest.approx(4.0 / 0.8, rel=1e-15)
    z = _table_cal((0.0, 0.5), (1.0, 2.0), ((0.0, 0.0), (0.0, 0.0)))
    assert z.effective_track_scale == pytest.approx(2.0 / 1e-9)
    d = c.describe()
    assert d["effective_track_scale"] == c.effective_track_scale and d["speeds"] == (0.0, 0.25, 0.5)


def test_the_rise_time_is_the_63_percent_crossing():
    h = 0.01
    t = np.arange(400) * h
    for tau, x0, gain in ((0.2, 0.0, 1.0), (0.05, 1.0, -2.0)):
        x = x0 + gain * (1.0 - np.exp(-t / tau))
        # the crossing of x0 + (1 - 1/e) (final - x0) lies within one sample of tau
        assert abs(_rise_time(x, h) - tau) <= h + 1e-12
    x = np.r_[np.zeros(10), np.ones(90)]
    assert _rise_time(x, 0.1) == pytest.approx(1.1)  # the first sample at the final value
    assert math.isnan(_rise_time(np.full(50, 3.0), h))
    # a ramp that never settles: the final value is the mean of the last fifth (i = 80..99 of
    # x_i = i / 99, mean 89.5 / 99), crossed at the first i >= (1 - 1/e) 89.5
    ramp = np.arange(100) / 99.0
    k = math.ceil((1.0 - math.exp(-1.0)) * 89.5)
    assert _rise_time(ramp, 0.1) == pytest.approx((k + 1) * 0.1, rel=1e-12)
    # a ramp to a plateau: the last fifth is the plateau alone
    x = np.minimum(np.arange(100) / 50.0, 1.0)
    k = math.ceil((1.0 - math.exp(-1.0)) * 50)
    assert _rise_time(x, 0.1) == pytest.approx((k + 1) * 0.1, rel=1e-12)


def _body_twist(p, cid, body):
    lin, ang = p.getBaseVelocity(body, physicsClientId=cid)
    th = yaw_of(p.getBasePositionAndOrientation(body, physicsClientId=cid)[1])
    c, s = math.cos(th), math.sin(th)
    return c * lin[0] + s * lin[1], -s * lin[0] + c * lin[1], ang[2]


def _hold(world, wl, wr, T, tau_max):
    p, cid, g = world.p, world.cid, world.geometry
    p.setJointMotorControlArray(
        world.body,
        world.wheels,
        p.VELOCITY_CONTROL,
        targetVelocities=[wl if j in g.left else wr for j in world.wheels],
        forces=[tau_max] * len(world.wheels),
        physicsClientId=cid,
    )
    out = []
    for _ in range(int(round(T * RATE))):
        p.stepSimulation(physicsClientId=cid)
        out.append(_body_twist(p, cid, world.body))
    return np.array(out)


def test_the_calibration_is_the_open_loop_experiment_its_docstring_describes(cal):
    """The experiment redone here in a fresh world: a 0.3 m/s straight hold (speed gain over
    its second half, rise time), then every (speed, yaw command) of the grid after a 0.5 s
    run-up at that speed: the mean yaw rate over the second half, and the offset
    ``-sum(v_y w) / sum(w^2)`` over those means. PyBullet in DIRECT mode is deterministic,
    so the numbers agree to rounding."""
    world = BulletWorld("husky/husky.urdf", RATE)
    r, b, tau = world.geometry.wheel_radius, world.geometry.half_track, 50.0
    tail = int(0.5 * 0.2 * RATE)
    world.place(0.0, 0.0, 0.0)
    straight = _hold(world, 0.3 / r, 0.3 / r, 0.2, tau)
    table = np.zeros((len(CAL_SPEEDS), len(CAL_YAW)))
    num = den = 0.0
    for i, v in enumerate(CAL_SPEEDS):
        for j, wc in enumerate(CAL_YAW):
            world.place(0.0, 0.0, 0.0)
            if v > 0:
                _hold(world, v / r, v / r, 0.5, tau)
            x = _hold(world, (v - wc * b) / r, (v + wc * b) / r, 0.2, tau)
            ss = x[-tail:].mean(axis=0)
            table[i, j] = max(ss[2], 0.0)
            num += ss[1] * ss[2]
            den += ss[2] ** 2
            if (i, j) == (1, 4):
                mid = x[:, 2]
    world.close()
    assert calibrate(physics_rate=RATE, hold=0.2) is cal  # cached per process
    cal = calibrate.__wrapped__(physics_rate=RATE, hold=0.2)  # computed again, in this test
    np.testing.assert_allclose(cal.yaw_table, table, rtol=1e-12, atol=1e-15)
    assert cal.speed_gain == pytest.approx(straight[-tail:, 0].mean() / 0.3, rel=1e-12)
    assert cal.ref_offset == pytest.approx(-num / den, rel=1e-9)
    assert cal.lag_v == _rise_time(straight[:, 0], 1 / RATE)
    assert cal.lag_w == _rise_time(mid, 1 / RATE)
    assert (cal.speeds, cal.yaw_cmd) == (CAL_SPEEDS, CAL_YAW)
    assert (cal.physics_rate, cal.tau_max, cal.friction, cal.mass_scale) == (RATE, 50.0, None, 1.0)
    assert all(type(x) is float for x in (cal.speed_gain, cal.ref_offset, cal.lag_v, cal.lag_w))


def test_the_calibration_is_measured_in_the_world_it_names(cal):
    other = calibrate(physics_rate=RATE, hold=0.2, friction=0.3, mass_scale=2.0, tau_max=40.0)
    assert (other.friction, other.mass_scale, other.tau_max) == (0.3, 2.0, 40.0)
    assert other.yaw_table != cal.yaw_table
    world = BulletWorld("husky/husky.urdf", RATE, friction=0.3, mass_scale=2.0)
    world.place(0.0, 0.0, 0.0)
    r = world.geometry.wheel_radius
    straight = _hold(world, 0.3 / r, 0.3 / r, 0.2, 40.0)
    world.close()
    assert other.speed_gain == pytest.approx(straight[-6:, 0].mean() / 0.3, rel=1e-12)

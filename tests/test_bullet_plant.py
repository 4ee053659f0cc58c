"""The PyBullet Husky plant: URDF geometry, calibration, closed-loop tracking in both actuation
modes, a lateral push, noise, bad input and the CLI. Skipped without pybullet."""

from __future__ import annotations

import json
import math
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from qpmpc import MPCConfig
from qpmpc.core.errors import ConfigError, InputError, QpmpcError
from qpmpc.run.factory import build_controller
from qpmpc.run.scenarios import get_scenario
from qpmpc.run.simulation import simulate

pb = pytest.importorskip("pybullet")
pybullet_data = pytest.importorskip("pybullet_data")

from qpmpc.plants.bullet import BulletPlant, build_bullet_plant  # noqa: E402
from qpmpc.plants.bullet_calibration import calibrate  # noqa: E402
from qpmpc.plants.bullet_world import BulletWorld, import_pybullet, yaw_of  # noqa: E402

SETTLE = 5.0  # s: the start transient excluded from the tracking bound


def _run(scenario: str, duration: float, **plant_kw):
    s = get_scenario(scenario)
    ref = s.reference()
    cfg = MPCConfig(**s.config)
    plant = BulletPlant(**plant_kw)
    try:
        res = simulate(build_controller("mpc", cfg, ref, {}), ref, s.pose0, duration, plant=plant)
    finally:
        plant.close()
    return res, cfg


def _rms_after(res, t: float = SETTLE) -> float:
    k = int(round(t / res.dt))
    pos = np.hypot(res.error[k:, 0], res.error[k:, 1])
    return float(np.sqrt(np.mean(pos**2)))


def test_geometry_matches_the_urdf_text():
    urdf = Path(pybullet_data.getDataPath()) / "husky" / "husky.urdf"
    root = ET.parse(urdf).getroot()
    joints = {j.get("name"): j for j in root.findall("joint")}
    ys = [
        abs(float(joints[n].find("origin").get("xyz").split()[1])) for n in joints if "wheel" in n
    ]
    radius = [
        float(link.find("collision/geometry/cylinder").get("radius"))
        for link in root.findall("link")
        if "wheel" in link.get("name")
    ]
    # Bullet gives every link without <inertial> a mass of 1 kg
    mass = sum(
        float(link.find("inertial/mass").get("value")) if link.find("inertial") is not None else 1.0
        for link in root.findall("link")
    )
    world = BulletWorld()
    try:
        g = world.geometry
    finally:
        world.close()
    assert len(ys) == 4 and len(g.left) == len(g.right) == 2
    assert g.half_track == pytest.approx(np.mean(ys), abs=1e-6)
    assert g.wheel_radius == pytest.approx(radius[0], abs=1e-9)
    assert g.mass == pytest.approx(mass, rel=1e-9)
    assert 0.5 * g.mass * g.half_track**2 < g.yaw_inertia < g.mass * 0.6**2


def test_yaw_of_matches_bullet_euler():
    rng = np.random.default_rng(1)
    for _ in range(20):
        e = rng.uniform(-0.3, 0.3, 3)
        e[2] = rng.uniform(-math.pi, math.pi)
        q = pb.getQuaternionFromEuler(e)
        assert yaw_of(q) == pytest.approx(pb.getEulerFromQuaternion(q)[2], abs=1e-9)


def test_feedforward_inverts_the_yaw_table():
    cal = calibrate()
    table = np.asarray(cal.yaw_table)
    for i, v in enumerate(cal.speeds):
        for j in range(4):  # the monotone part of the grid
            assert cal.yaw_feedforward(v, table[i, j]) == pytest.approx(cal.yaw_cmd[j], rel=1e-9)
            assert cal.yaw_feedforward(v, -table[i, j]) == pytest.approx(-cal.yaw_cmd[j], rel=1e-9)
    assert cal.yaw_feedforward(0.2, 0.0) == 0.0


def test_effective_track_is_wider_than_the_geometric_one():
    """In a closed-loop steady turn the measured wheel-speed difference needs a track far wider
    than the wheels' spacing to explain the measured yaw rate (skid-steer scrubbing)."""
    plant = BulletPlant()
    try:
        plant.reset(np.zeros(3))
        for k in range(60):
            plant.advance(np.array([0.3, 0.4]), 0.1 * k, 0.1)
        lg = plant.log()
        wr, wl = lg["wheel_speed"][30:].T
        w = lg["velocity"][30:, 1]
        g = plant.geometry
    finally:
        plant.close()
    assert np.mean(w) == pytest.approx(0.4, rel=0.05)
    track = g.wheel_radius * np.mean(wr - wl) / np.mean(w)
    assert track > 1.5 * 2 * g.half_track
    cal = plant.calibration
    assert cal.effective_track_scale > 1.5


# measured rms slip ratio tracked point / base origin in this turn: 0.27 and 0.04
@pytest.mark.parametrize(("actuation", "ratio"), [("velocity", 0.6), ("torque", 0.15)])
def test_reference_point_slips_less_than_the_base(actuation, ratio):
    plant = BulletPlant(actuation=actuation)
    try:
        plant.reset(np.zeros(3))
        for k in range(40):
            plant.advance(np.array([0.3, 0.4]), 0.1 * k, 0.1)
        w = plant.log()["velocity"][20:, 1]
        slip = plant.log()["slip"][20:]
        base = slip - plant.ref_offset * w  # lateral velocity of the base origin
    finally:
        plant.close()
    assert plant.ref_offset < 0  # the least-slipping point is behind the base origin
    assert np.sqrt(np.mean(slip**2)) < ratio * np.sqrt(np.mean(base**2))


# measured rms after 5 s: 1.4 / 1.0 cm (velocity), 1.0 / 0.6 cm (torque); bound ~3x the worst
@pytest.mark.parametrize("actuation", ["velocity", "torque"])
@pytest.mark.parametrize(("scenario", "duration"), [("circle", 15.0), ("figure8", 30.0)])
def test_tracks_scenarios(actuation, scenario, duration):
    res, cfg = _run(scenario, duration, actuation=actuation)
    m = res.metrics
    assert _rms_after(res) < 0.04
    assert m["final_position_error"] < 0.03
    assert m["max_input_violation"] == 0.0
    assert np.all(res.command[:, 0] >= -1e-9) and np.all(res.command[:, 0] <= cfg.v_max + 1e-9)
    assert np.all(np.abs(res.command[:, 1]) <= cfg.w_max + 1e-9)
    assert m["fallbacks"] == 0
    # per wheel torque within the motor limit (the peaks of a side are two wheels)
    assert m["max_wheel_torque"] <= 50.0 + 1e-6
    assert res.extras["torque_peak"].max() <= 2 * 50.0 + 1e-6
    assert res.extras["slip"].shape == (res.steps + 1,)
    assert res.extras["wheel_speed"].shape == (res.steps + 1, 2)


def test_survives_a_lateral_push():
    # measured: the 400 N push for 0.5 s displaces the robot by ~11 cm, back to ~1 cm in 7 s
    res, _ = _run("circle", 16.0, push=(8.0, 0.5, 400.0))
    pos = np.hypot(res.error[:, 0], res.error[:, 1])
    k = int(8.0 / res.dt)
    assert pos[k - 10 : k].max() < 0.03
    assert pos[k:].max() > 0.05  # the push really moved it
    assert pos[-1] < 0.03
    assert res.metrics["max_slip"] > 0.1


def test_noise_is_seeded_and_pose_true_is_logged():
    a, _ = _run("circle", 3.0, noise=(0.01, 0.01, 0.01), seed=3)
    b, _ = _run("circle", 3.0, noise=(0.01, 0.01, 0.01), seed=3)
    np.testing.assert_array_equal(a.pose, b.pose)
    d = a.pose[1:] - a.extras["true_pose"][1:]
    assert 0.004 < np.std(d[:, 0]) < 0.02


def test_bad_settings_raise():
    with pytest.raises(ConfigError):
        build_bullet_plant({"actuation": "magic"})
    with pytest.raises(ConfigError):
        build_bullet_plant({"bogus": 1})
    with pytest.raises(ConfigError):
        BulletPlant(noise=(0.1, -1.0, 0.0))
    plant = BulletPlant()
    try:
        with pytest.raises(InputError):
            plant.advance(np.array([0.1, 0.0]), 0.0, 0.1003)
        with pytest.raises(InputError):
            plant.advance(np.array([np.nan, 0.0]), 0.0, 0.1)
    finally:
        plant.close()


def test_missing_pybullet_says_how_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "pybullet", None)
    with pytest.raises(QpmpcError, match=r"pip install 'qpmpc\[bullet\]'"):
        import_pybullet()


def test_cli_simulate_bullet_json(tmp_path, capsys):
    from qpmpc.cli.main import main

    out = tmp_path / "run.json"
    rc = main(["simulate", "--scenario", "circle", "--plant", "bullet", "--duration", "2",
               "--bullet-actuation", "torque", "--json", str(out), "--no-progress",
               "--plot", str(tmp_path / "run.png")])  # fmt: skip
    assert rc == 0
    assert (tmp_path / "run_wheels.png").stat().st_size > 0
    doc = json.loads(out.read_text())
    for key in ("velocity", "torque", "slip", "wheel_speed", "bullet_plant"):
        assert key in doc
    assert "max_slip" in doc["metrics"]
    assert doc["bullet_plant"]["actuation"] == "torque"
    assert main(["simulate", "--scenario", "circle", "--bullet-actuation", "torque"]) == 2
    assert "only valid with --plant bullet" in capsys.readouterr().err


def test_disturbance_moves_the_robot_off_its_course():
    """The generalized disturbance ``(F, T) sin(0.1 t)`` acts on the base: with the controller
    fighting it the path differs from the undisturbed one, and the run still tracks."""
    calm, _ = _run("circle", 12.0)
    windy, _ = _run("circle", 12.0, disturbance=(150.0, 40.0))
    gap = np.hypot(*(windy.extras["true_pose"][:, :2] - calm.extras["true_pose"][:, :2]).T)
    # measured: 3.4 cm apart at most, final error 1.7 cm
    assert gap.max() > 0.01
    assert windy.metrics["final_position_error"] < 0.05


@pytest.mark.parametrize("actuation", ["velocity", "torque"])
def test_reset_forgets_the_inner_loop_integral(actuation):
    """After ``reset`` the plant is the fresh one: a run that wound up the velocity-mode PI
    integral (or the torque law's sliding-surface integral) and is then reset drives exactly as
    a new plant does (measured: identical poses; a carried-over integral moves it ~3 cm in 1 s)."""

    def drive(plant, u, steps):
        plant.reset(np.zeros(3))
        return np.array([plant.advance(np.array(u), 0.1 * k, 0.1) for k in range(steps)])

    used = BulletPlant(actuation=actuation)
    fresh = BulletPlant(actuation=actuation, calibration=used.calibration,
                        ref_offset=used.ref_offset)  # fmt: skip
    try:
        drive(used, (0.4, -0.8), 20)  # winds the integral up
        again, new = drive(used, (0.2, 0.3), 10), drive(fresh, (0.2, 0.3), 10)
    finally:
        used.close()
        fresh.close()
    np.testing.assert_allclose(again, new, rtol=0, atol=1e-6)

"""The PyBullet Husky plant: URDF geometry, calibration, the two body points, closed-loop
tracking of the base in both actuation modes, the drives' limits, the robustness knobs, a
lateral push, noise, bad input and the CLI. Skipped without pybullet."""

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
from qpmpc.plants.bullet_tuning import husky_config
from qpmpc.run.factory import build_controller
from qpmpc.run.scenarios import get_scenario
from qpmpc.run.simulation import controller_reference, simulate

pb = pytest.importorskip("pybullet")
pybullet_data = pytest.importorskip("pybullet_data")

from qpmpc.plants.bullet import BulletPlant, build_bullet_plant  # noqa: E402
from qpmpc.plants.bullet_calibration import calibrate  # noqa: E402
from qpmpc.plants.bullet_world import BulletWorld, import_pybullet, yaw_of  # noqa: E402

SETTLE = 5.0  # s: the start transient excluded from the tracking bound


def _run(scenario: str, duration: float, **plant_kw):
    """``scenario`` for ``duration`` s on the Husky; the controller tracks the reference the plant
    needs (:func:`controller_reference`), the metrics are of the point the reference describes."""
    s = get_scenario(scenario)
    ref = s.reference()
    cfg = MPCConfig(**husky_config(s.config))
    plant = BulletPlant(**plant_kw)
    try:
        tracked = controller_reference(ref, plant, cfg, 0.0, duration)
        ctrl = build_controller("mpc", cfg, tracked, {})
        res = simulate(ctrl, ref, s.pose0, duration, plant=plant)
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
        for k in range(40):
            plant.advance(np.array([0.3, 0.4]), 0.1 * k, 0.1)
        lg = plant.log()
        wr, wl = lg["wheel_speed"][20:].T
        w = lg["velocity"][20:, 1]
        slip = lg["slip"][20:]
        g = plant.geometry
    finally:
        plant.close()
    # the yaw rate stick-slips (0.33-0.43 rad/s over ~2.5 s); this window's mean: 0.377
    assert np.mean(w) == pytest.approx(0.4, rel=0.1)
    track = g.wheel_radius * np.mean(wr - wl) / np.mean(w)
    assert track > 1.5 * 2 * g.half_track  # measured 3.3x
    assert plant.calibration.effective_track_scale > 1.5
    # the tracked point slips less than the base origin (measured rms ratio 0.32)
    base = slip - plant.ref_offset * w  # lateral velocity of the base origin
    assert plant.ref_offset < 0  # the least-slipping point is behind the base origin
    assert np.sqrt(np.mean(slip**2)) < 0.6 * np.sqrt(np.mean(base**2))


@pytest.fixture(scope="module", params=["velocity", "torque"])
def figure8(request):
    """figure8 for 30 s on the Husky, the reference describing the base (the default)."""
    res, cfg = _run("figure8", 30.0, actuation=request.param)
    return request.param, res, cfg


# measured on the base (Husky weights, RTI), rms after 5 s: 1.8 cm (velocity), 1.4 cm (torque);
# cross-track max 3.6 / 1.7 cm; holds at the torque limit 0.8 % / 0 %. The bounds: issue 19's
# torque-mode target (2.5 cm) for both, its 4 cm cross-track target plus 0.5 cm (the terminal
# sets, and with them the run, vary a little with the order in which the suite built them)
def test_the_base_tracks_figure8(figure8):
    actuation, res, cfg = figure8
    m = res.metrics
    assert res.extras["metrics_point"] == "base"
    assert m["settle_s"] == 5.0
    assert m["settled_rms_position_error"] < 0.025
    assert m["base_cross_track_max"] < 0.045
    assert m["final_position_error"] < 0.05
    assert m["max_input_violation"] == 0.0 and m["fallbacks"] == 0
    assert np.all(res.command[:, 0] >= -1e-9) and np.all(res.command[:, 0] <= cfg.v_max + 1e-9)
    assert np.all(np.abs(res.command[:, 1]) <= cfg.w_max + 1e-9)
    # the drives' limits: motor torque, top speed (the motors hold it: 2 % for rounding)
    assert m["max_wheel_torque"] <= 50.0 + 1e-6
    assert m["max_rim_speed"] <= 1.02
    assert m["torque_limit_fraction"] <= 0.10
    assert res.extras["slip"].shape == (res.steps + 1,)
    assert res.extras["wheel_speed"].shape == (res.steps + 1, 2)


def test_pose_is_the_tracked_point_and_the_metrics_are_the_base(figure8):
    """``pose`` is the point at ``tracked_point_offset_m`` on the body x axis of ``base_pose``,
    and the metrics are the base's against the given reference (recomputed here)."""
    _, res, _ = figure8
    ex = res.extras
    d = ex["bullet_plant"]["tracked_point_offset_m"]
    base = ex["base_pose"]
    assert base.shape == res.pose.shape == (res.steps + 1, 3)
    shifted = base[:, :2] + d * np.stack([np.cos(base[:, 2]), np.sin(base[:, 2])], axis=-1)
    np.testing.assert_allclose(res.pose[:, :2], shifted, atol=1e-9)
    np.testing.assert_allclose(res.pose[:, 2], base[:, 2], atol=1e-12)
    ref = get_scenario("figure8").reference().at(np.append(res.t, res.t[-1] + res.dt))
    np.testing.assert_allclose(res.reference[:, :2], ref[:, :2], atol=1e-12)
    err = np.hypot(base[:, 0] - ref[:, 0], base[:, 1] - ref[:, 1])
    assert res.metrics["base_position_error_rms"] == pytest.approx(np.sqrt(np.mean(err**2)))
    k = int(round(5.0 / res.dt))
    assert res.metrics["settled_rms_position_error"] == pytest.approx(
        np.sqrt(np.mean(err[k:] ** 2)), rel=1e-9
    )
    # the controller's own error is against the tracked point's reference
    te = ex["tracked_error"]
    assert te.shape == (res.steps + 1, 3) and ex["tracked_reference"].shape == (res.steps + 1, 5)


def test_the_start_pose_is_the_base_or_the_tracked_point():
    s = get_scenario("circle")
    for point in ("base", "tracked"):
        res, _ = _run("circle", 0.5, reference_point=point)
        ex = res.extras
        d = ex["bullet_plant"]["tracked_point_offset_m"]
        at = ex["base_pose"][0] if point == "base" else res.pose[0]
        np.testing.assert_allclose(at, s.pose0, atol=2e-3)  # the body settles ~1 mm on its wheels
        other = res.pose[0] if point == "base" else ex["base_pose"][0]
        assert np.hypot(*(other[:2] - at[:2])) == pytest.approx(abs(d), abs=2e-3)
        assert ex["metrics_point"] == point
        assert ("tracked_reference" in ex) == (point == "base")


def test_a_controller_on_the_base_reference_is_refused():
    s = get_scenario("circle")
    ref = s.reference()
    plant = BulletPlant()
    try:
        with pytest.raises(InputError, match="controller_reference"):
            simulate(
                build_controller("mpc", MPCConfig(**husky_config(s.config)), ref, {}),
                ref,
                s.pose0,
                1.0,
                plant=plant,
            )
    finally:
        plant.close()


def test_friction_and_mass_change_the_world_not_the_calibration():
    nominal = BulletPlant()
    slippery = BulletPlant(friction=0.5, mass_scale=1.5)
    try:
        assert slippery.calibration is nominal.calibration  # the drive keeps its calibration
        assert slippery.ref_offset == nominal.ref_offset
        w = slippery.world
        assert w.p.getDynamicsInfo(w.plane, -1, physicsClientId=w.cid)[1] == pytest.approx(0.5)
        assert w.total_mass() == pytest.approx(1.5 * nominal.world.total_mass())
        assert slippery.geometry == nominal.geometry  # what the nominal models know
        doc = slippery.describe()
        assert (doc["friction"], doc["mass_scale"], doc["recalibrate"]) == (0.5, 1.5, False)
    finally:
        nominal.close()
        slippery.close()
    recal = BulletPlant(friction=0.5, recalibrate=True)
    try:
        assert recal.calibration.friction == 0.5 and recal.calibration != nominal.calibration
    finally:
        recal.close()
    with pytest.raises(ConfigError, match="velocity drive has no model"):
        BulletPlant(model_error=(0.8, 1.2))
    with pytest.raises(ConfigError):
        BulletPlant(friction=0.0)
    with pytest.raises(ConfigError):
        BulletPlant(mass_scale=-1.0)


def test_survives_a_lateral_push():
    # measured: the 400 N push for 0.5 s moves the base 4.8 cm off, 0.9 cm 5 s after its end,
    # 1.0 cm over the last 2 s (the calm run: 2.3 cm)
    res, _ = _run("circle", 15.0, push=(8.0, 0.5, 400.0))
    pos = np.hypot(res.error[:, 0], res.error[:, 1])
    k = int(8.0 / res.dt)
    assert pos[k - 10 : k].max() < 0.03
    assert pos[k:].max() > 0.025  # the push really moved it
    assert pos[k + 55 :].max() < 0.03  # recovering 5 s after the push's end ...
    # ... and recovered: over the last 2 s within the band the same run without the push
    # keeps over the same part of the run (from the push's start on). Its steady error itself
    # oscillates on the Husky, and solver-tolerance differences (e.g. the QP's terminal slot
    # rows instead of every row: the same decisions, no cut round) move the phase: measured,
    # the pushed run's last 2 s 0.97-1.38 cm, the calm run's last 2 s 0.73-1.01 cm and its
    # band from 8 s on 2.0-2.4 cm, so the last 2 s alone are a sample of the phase.
    calm, _ = _run("circle", 15.0)
    tail = int(2.0 / res.dt)
    calm_pos = np.hypot(calm.error[k:, 0], calm.error[k:, 1])
    assert pos[-tail:].max() < calm_pos.max()
    assert pos[-tail:].max() < 0.02  # issue 19's bound 5 s after a push (measured 0.97-1.38 cm)
    assert res.metrics["max_slip"] > 0.05  # measured 0.096-0.11 (sets vary with build order)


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
        build_bullet_plant({"reference_point": "middle"})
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


class _BrokenPybullet:
    """A finder for ``pybullet`` whose loading fails as a build without its library would."""

    def find_spec(self, name, path=None, target=None):
        if name != "pybullet":
            return None
        import importlib.machinery

        return importlib.machinery.ModuleSpec(name, self)

    def create_module(self, spec):
        raise ImportError("libpybullet.so: cannot open shared object file", name="pybullet")

    def exec_module(self, module):  # pragma: no cover - create_module raises first
        pass


def test_a_broken_pybullet_reports_its_own_error_not_the_install_hint(monkeypatch):
    monkeypatch.delitem(sys.modules, "pybullet", raising=False)
    monkeypatch.setattr(sys, "meta_path", [_BrokenPybullet(), *sys.meta_path])
    with pytest.raises(QpmpcError, match="installed but cannot be imported: libpybullet") as ei:
        import_pybullet()
    assert "pip install" not in str(ei.value)
    assert isinstance(ei.value.__cause__, ImportError)


def test_cli_simulate_bullet_json(tmp_path, capsys):
    from qpmpc.cli.main import main

    out = tmp_path / "run.json"
    rc = main(
        [
            "simulate",
            "--scenario",
            "circle",
            "--plant",
            "bullet",
            "--duration",
            "2",
            "--bullet-actuation",
            "torque",
            "--json",
            str(out),
            "--no-progress",
            "--bullet-friction",
            "0.8",
            "--bullet-mass-scale",
            "1.2",
            "--model-error",
            "0.9",
            "--plot",
            str(tmp_path / "run.png"),
        ]
    )
    assert rc == 0
    assert (tmp_path / "run_wheels.png").stat().st_size > 0
    printed = capsys.readouterr().out
    assert "errors are of" in printed and "the base origin" in printed
    assert "tracked point" in printed
    doc = json.loads(out.read_text())
    for key in (
        "velocity",
        "torque",
        "slip",
        "wheel_speed",
        "bullet_plant",
        "base_pose",
        "true_pose",
        "tracked_reference",
        "wheel_torque_peak",
        "torque_at_limit",
    ):
        assert key in doc, key
    assert doc["metrics_point"] == "base"
    # the MPC on the Husky runs the Husky's weights (P stays the paper's)
    np.testing.assert_array_equal(np.diag(doc["config"]["Q"]), [2.0, 2.0, 0.5])
    np.testing.assert_array_equal(np.diag(doc["config"]["P"]), [0.2, 0.2])
    assert len(doc["base_pose"]) == len(doc["pose"]) == doc["steps"] + 1
    bp = doc["bullet_plant"]
    assert (bp["actuation"], bp["friction"], bp["mass_scale"]) == ("torque", 0.8, 1.2)
    assert bp["model_error"] == [0.9, 0.9] and bp["tracked_point_offset_m"] < 0
    for key in (
        "max_slip",
        "base_position_error_rms",
        "base_cross_track_rms",
        "base_cross_track_max",
        "settled_rms_position_error",
        "settle_s",
        "torque_limit_fraction",
        "max_rim_speed",
        "wheel_spin_fraction",
    ):
        assert key in doc["metrics"], key


@pytest.mark.parametrize(
    ("argv", "msg"),
    [
        (["--bullet-actuation", "torque"], "only valid with --plant bullet"),
        (["--reference-point", "tracked"], "only valid with --plant bullet"),
        (["--bullet-recalibrate"], "only valid with --plant bullet"),
        (["--plant", "bullet", "--bullet-friction", "0"], "--bullet-friction must be"),
        (["--plant", "bullet", "--bullet-mass-scale", "nan"], "--bullet-mass-scale must be"),
        (["--plant", "bullet", "--reference-point", "middle"], "invalid choice"),
        (["--plant", "bullet", "--model-error", "0.9,1.1"], "needs --bullet-actuation torque"),
    ],
)
def test_cli_bad_bullet_flags_exit_2_before_any_work(argv, msg, capsys):
    from qpmpc.cli.main import main

    assert main(["simulate", "--scenario", "circle", "--no-progress", *argv]) == 2
    err = capsys.readouterr().err
    assert msg in err and err.count("\n") == 1


def test_disturbance_moves_the_robot_off_its_course():
    """The generalized disturbance ``(F, T) sin(0.1 t)`` acts on the base: with the controller
    fighting it the path differs from the undisturbed one, and the run still tracks."""
    calm, _ = _run("circle", 10.0)
    windy, _ = _run("circle", 10.0, disturbance=(150.0, 40.0))
    gap = np.hypot(*(windy.extras["base_pose"][:, :2] - calm.extras["base_pose"][:, :2]).T)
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
    fresh = BulletPlant(
        actuation=actuation, calibration=used.calibration, ref_offset=used.ref_offset
    )
    try:
        drive(used, (0.4, -0.8), 20)  # winds the integral up
        again, new = drive(used, (0.2, 0.3), 10), drive(fresh, (0.2, 0.3), 10)
    finally:
        used.close()
        fresh.close()
    np.testing.assert_allclose(again, new, rtol=0, atol=1e-6)

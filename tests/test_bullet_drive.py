"""The Husky's drive gains: the torque law's twist-loop gain (capped by the physics rate) and the
velocity drive's PI (IMC on the measured lags and the yaw channel's gain). Skipped without
pybullet."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pybullet")

from qpmpc.plants.bullet import BulletPlant  # noqa: E402
from qpmpc.plants.bullet_drive import KD_STEP_GAIN, torque_gain, torque_law  # noqa: E402
from qpmpc.plants.bullet_world import BulletWorld  # noqa: E402


@pytest.mark.parametrize(("rate", "expect"), [(240.0, 120.0), (480.0, 120.0), (100.0, 50.0)])
@pytest.mark.parametrize("kind", ["smc", "pd"])
def test_the_torque_law_gain_is_capped_by_the_physics_rate(rate, expect, kind):
    """``K_D / Mhat`` = 120 /s, at most half the physics rate, in both laws (the PD's
    derivative gain is ``(Lambda + K_D) Mhat`` with ``Lambda`` = 10 /s, its proportional one
    ``K_D Lambda Mhat``), on the URDF's nominal model."""
    assert torque_gain(rate) == pytest.approx(expect)
    assert torque_gain(rate) / rate <= KD_STEP_GAIN + 1e-12
    world = BulletWorld("husky/husky.urdf", rate)
    try:
        law = torque_law(world.geometry, len(world.wheels), (1.0, 1.0), kind, 50.0, rate)
    finally:
        world.close()
    m = np.array([law.nominal.m_v, law.nominal.m_w])
    if kind == "smc":
        np.testing.assert_allclose(np.asarray(law.kd) / m, expect, rtol=1e-12)
    else:
        np.testing.assert_allclose(np.asarray(law.kd) / m, 10.0 + expect, rtol=1e-12)
        np.testing.assert_allclose(np.asarray(law.kp) / m, 10.0 * expect, rtol=1e-12)


def test_the_plant_runs_the_capped_gain():
    plant = BulletPlant(actuation="torque")
    try:
        nominal = plant.inner.nominal
        kd = np.asarray(plant.inner.kd) / np.array([nominal.m_v, nominal.m_w])
        np.testing.assert_allclose(kd, torque_gain(plant.physics_rate), rtol=1e-12)
    finally:
        plant.close()


def test_the_velocity_pi_is_imc_on_the_lags_and_the_yaw_gain():
    """``kp = T bw / K``, ``ki = bw``: ``T`` the measured 63 % rise times, ``K`` the channel's
    static gain: 1 for the speed, and for the yaw the measured yaw rate over the differential
    -drive command at the table's middle point (read here from the table itself); the naive
    mapping (no feed-forward) knows no table and keeps ``K = 1``."""
    plant = BulletPlant()
    try:
        cal, drive = plant.calibration, plant.drive
        i, j = len(cal.speeds) // 2, len(cal.yaw_cmd) // 2
        gain_w = cal.yaw_table[i][j] / cal.yaw_cmd[j]
        assert 0.2 < gain_w < 0.6  # the wheels scrub: far below a differential drive's 1
        h = 1.0 / plant.physics_rate
        assert drive.kp_w == pytest.approx(max(cal.lag_w, h) * 40.0 / gain_w, rel=1e-12)
        assert drive.kp_v == pytest.approx(max(cal.lag_v, h) * 40.0, rel=1e-12)
        assert drive.ki == 40.0
    finally:
        plant.close()
    naive = BulletPlant(feedforward=False, calibration=cal, ref_offset=-0.15)
    try:
        assert naive.drive.kp_w == pytest.approx(max(cal.lag_w, h) * 40.0, rel=1e-12)
    finally:
        naive.close()

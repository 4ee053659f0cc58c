"""The fixed-rate loop on the PyBullet Husky: the same start, metrics point and base metrics as
:func:`qpmpc.simulate` (the loop shares its run set-up and summary). Skipped without pybullet."""

from __future__ import annotations

import numpy as np
import pytest

from qpmpc import FixedRateLoop, MPCConfig
from qpmpc.core.errors import InputError
from qpmpc.model.metrics import distance_to_path
from qpmpc.plants.bullet_tuning import husky_config
from qpmpc.run.factory import build_controller
from qpmpc.run.scenarios import get_scenario
from qpmpc.run.simulation import controller_reference

pytest.importorskip("pybullet")

from qpmpc.plants.bullet import BulletPlant  # noqa: E402

DURATION = 10.0  # s: twice the 5 s settle time, so the settled metrics cover 5 s


@pytest.fixture(scope="module")
def loop_run():
    """circle for 10 s on the Husky in the fixed-rate loop (simulated clock), reference of the
    base (the default). No terminal set: the loop's bookkeeping does not depend on it, and the
    process-wide set cache then stays as the later tests expect it (which cells exist decides
    when a set is imposed, e.g. in tests/test_loop.py)."""
    s = get_scenario("circle")
    ref, cfg = s.reference(), MPCConfig(**husky_config({**s.config, "terminal_set": "none"}))
    plant = BulletPlant()
    try:
        tracked = controller_reference(ref, plant, cfg, 0.0, DURATION)
        ctrl = build_controller("mpc", cfg, tracked, {})
        res = FixedRateLoop(ctrl, plant).run(s.pose0, DURATION)
        offset = plant.tracked_point_offset_m
    finally:
        plant.close()
    return s, ref, res, offset


def test_the_loop_starts_the_base_at_pose0_and_measures_the_tracked_point(loop_run):
    s, _, res, offset = loop_run
    base = res.extras["base_pose"]
    np.testing.assert_allclose(base[0], s.pose0, atol=2e-3)  # the body settles ~1 mm
    # the first measured pose is the tracked point of the placed base, not pose0
    th = base[0, 2]
    expect = base[0, :2] + offset * np.array([np.cos(th), np.sin(th)])
    np.testing.assert_allclose(res.pose[0, :2], expect, atol=1e-9)
    assert abs(offset) > 0.1  # so the check above could fail with pose[0] = pose0


def test_the_loop_metrics_are_the_base_against_the_given_reference(loop_run):
    """Recomputed here from ``base_pose`` and the given reference: the settled rms, the base
    rms and the cross-track distance (brute force over a 1 mm path grid)."""
    _, ref, res, _ = loop_run
    ex, m = res.extras, res.metrics
    assert ex["metrics_point"] == "base" and ex["linearization"] == "previous"
    assert "tracked_reference" in ex and ex["tracked_error"].shape == res.pose.shape
    tp = np.append(res.t, res.t[-1] + res.dt)
    r = ref.at(tp)
    base = ex["base_pose"]
    np.testing.assert_allclose(res.reference[:, :2], r[:, :2], atol=1e-12)
    err = np.hypot(base[:, 0] - r[:, 0], base[:, 1] - r[:, 1])
    k = int(round(m["settle_s"] / res.dt))
    assert m["settle_s"] == 5.0
    assert m["settled_rms_position_error"] == pytest.approx(np.sqrt(np.mean(err[k:] ** 2)))
    assert m["base_position_error_rms"] == pytest.approx(np.sqrt(np.mean(err**2)))
    fine = ref.at(np.arange(0.0, tp[-1] + 1e-9, 0.0025))[:, :2]
    ct = np.min(np.hypot(*(base[k:, None, :2] - fine[None]).transpose(2, 0, 1)), axis=1)
    assert m["base_cross_track_max"] == pytest.approx(ct.max(), abs=2e-4)
    assert m["base_cross_track_max"] == pytest.approx(
        distance_to_path(base[k:, :2], fine).max(), abs=2e-4
    )
    assert m["settled_rms_position_error"] < 0.05  # it tracks (measured 1.1 cm)
    assert res.events["ok"] == res.steps  # every tick in budget


def test_the_loop_refuses_a_controller_on_the_base_reference():
    s = get_scenario("circle")
    plant = BulletPlant()
    try:
        ctrl = build_controller("mpc", MPCConfig(**husky_config(s.config)), s.reference(), {})
        with pytest.raises(InputError, match="controller_reference"):
            FixedRateLoop(ctrl, plant).run(s.pose0, 1.0)
    finally:
        plant.close()

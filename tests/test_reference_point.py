"""The tracked point's reference from the reference of the robot's centre
(:mod:`qpmpc.model.reference_point`), and the distance to a path, against independent
computations: scipy's adaptive integrator for the heading, finite differences for the twist,
dense sampling and circles for the distance."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from qpmpc.core.errors import ConfigError
from qpmpc.model.metrics import distance_to_path
from qpmpc.model.reference_point import STEP, tracked_point_reference
from qpmpc.model.references import Lemniscate, PiecewiseTwist

OFFSET = -0.15  # m: the tracked point behind the centre (the Husky's is -0.13 ... -0.16)
V_MAX, W_MAX = 0.5, 1.0


def _stop_turn_go(turn_deg: float):
    """Drive 1.5 m at 0.3 m/s, stop and turn in place by ``turn_deg`` at 0.5 rad/s, drive on."""
    turn = math.radians(turn_deg) / 0.5
    return PiecewiseTwist([5.0, turn, 6.0], [0.3, 0.0, 0.3], [0.0, 0.5, 0.0]), 11.0 + turn


def test_the_centre_of_the_tracked_reference_is_the_given_one_on_a_figure8():
    base = Lemniscate(period=30.0, peak_speed=0.4)
    T = 20.0
    ref = tracked_point_reference(base, OFFSET, 0.0, T, V_MAX, W_MAX)
    t = np.linspace(0.0, T, 801)
    # the centre implied by the tracked point is the given centre: construction error only
    gap = np.hypot(*(ref.base_at(t) - base.at(t)[:, :2]).T)
    assert gap.max() < 1e-9  # measured 4e-12
    assert ref.lateness() < 1e-9  # never slowed (the clock is t up to rounding: 1.6e-13 s)
    # the heading solves theta' = v_r sin(theta_r - theta) / L (scipy, independent of the RK4)
    L = -OFFSET

    def rhs(tt, th):
        r = base.at([tt])[0]
        return [r[3] * math.sin(r[2] - th[0]) / L]

    sol = solve_ivp(
        rhs, (0.0, T), [base.at([0.0])[0][2]], rtol=1e-11, atol=1e-12, dense_output=True
    )
    s = ref.at(t)
    assert np.abs(s[:, 2] - sol.sol(t)[0]).max() < 1e-8  # measured 9e-11


def test_the_tracked_reference_is_a_unicycle_trajectory_inside_U():
    """Its poses and its twist agree (central differences of the samples) and the twist stays
    in ``U`` shrunk by the margin 0.9."""
    base = Lemniscate(period=30.0, peak_speed=0.4)
    ref = tracked_point_reference(base, OFFSET, 0.0, 15.0, V_MAX, W_MAX)
    t = np.arange(1.0, 14.0, 0.05)
    h = 1e-3  # well above the 5 ms sample spacing's interpolation error ~1e-7 m
    a, b, s = ref.at(t - h), ref.at(t + h), ref.at(t)
    vel = (b[:, :2] - a[:, :2]) / (2 * h)
    heading = np.stack([np.cos(s[:, 2]), np.sin(s[:, 2])], axis=-1)
    np.testing.assert_allclose(vel, s[:, 3:4] * heading, atol=2e-4)
    np.testing.assert_allclose((b[:, 2] - a[:, 2]) / (2 * h), s[:, 4], atol=2e-4)
    tw = ref.at(np.arange(0.0, 15.0, STEP))
    assert tw[:, 3].min() >= 0.0 and tw[:, 3].max() <= 0.9 * V_MAX + 1e-12
    assert np.abs(tw[:, 4]).max() <= 0.9 * W_MAX + 1e-12


def test_a_stop_turn_go_corner_keeps_the_centre_on_its_path():
    """At the corner the path leaves at 90 degrees to the heading: following it at 0.3 m/s
    would need w = 0.3 / 0.15 = 2 rad/s; the clock slows instead, the centre stays on the path
    (never past the corner) and the clock catches up."""
    base, T = _stop_turn_go(90.0)
    ref = tracked_point_reference(base, OFFSET, 0.0, T + 4.0, V_MAX, W_MAX)
    t = np.arange(0.0, T + 4.0, 0.02)
    centre = ref.base_at(t)
    path = base.at(np.arange(0.0, T + 4.5, 0.1))[:, :2]  # straight lines: exact polyline
    assert distance_to_path(centre, path).max() < 1e-4  # measured 4e-8
    corner = base.at([5.0])[0][:2]
    assert centre[:, 0].max() <= corner[0] + 1e-6
    assert 0.1 < ref.lateness() < 2.0  # it was late (measured 0.5 s) ...
    assert ref._t[-1] - ref.tau[-1] < 1e-3  # ... and caught up (exponentially, rate 1/s)
    tw = ref.at(t)
    assert np.abs(tw[:, 4]).max() <= 0.9 * W_MAX + 1e-12 and tw[:, 3].min() >= 0.0


def test_a_path_that_turns_back_is_turned_towards_without_deadlock():
    """A 180-degree turn in place: only a reversing robot could keep its centre on the path;
    the tracked point turns in place towards it (the centre swings by ~2 L), then follows."""
    base, T = _stop_turn_go(180.0)
    ref = tracked_point_reference(base, OFFSET, 0.0, T + 8.0, V_MAX, W_MAX)
    t = np.arange(0.0, T + 8.0, 0.02)
    centre = ref.base_at(t)
    path = base.at(np.arange(0.0, T + 8.5, 0.1))[:, :2]
    ct = distance_to_path(centre, path)
    assert ct.max() <= 2 * (-OFFSET) + 1e-3
    assert ct[-100:].max() < 0.01  # back on the path, and on time again
    assert np.hypot(*(centre[-1] - base.at([T + 8.0])[0][:2])) < 0.02


def test_no_offset_is_no_transformation_and_a_point_ahead_is_refused():
    base = Lemniscate(period=30.0, peak_speed=0.4)
    assert tracked_point_reference(base, 0.0, 0.0, 10.0, V_MAX, W_MAX) is base
    with pytest.raises(ConfigError, match="ahead of the centre"):
        tracked_point_reference(base, 0.05, 0.0, 10.0, V_MAX, W_MAX)
    with pytest.raises(ConfigError, match="t1 > t0"):
        tracked_point_reference(base, OFFSET, 5.0, 5.0, V_MAX, W_MAX)


def test_distance_to_path_against_dense_sampling_and_a_circle():
    rng = np.random.default_rng(4)
    path = np.cumsum(rng.normal(size=(30, 2)), axis=0)
    pts = rng.uniform(path.min(0) - 1, path.max(0) + 1, size=(100, 2))
    f = np.linspace(0.0, 1.0, 1001)[:, None]
    dense = np.concatenate([a + f * (b - a) for a, b in zip(path[:-1], path[1:], strict=True)])
    brute = np.sqrt(((pts[:, None, :] - dense[None]) ** 2).sum(-1)).min(1)
    seg = np.hypot(*np.diff(path, axis=0).T).max()
    d = distance_to_path(pts, path)
    assert np.all(d <= brute + 1e-12) and np.all(brute - d <= seg / 1000)
    a = np.linspace(0, 2 * np.pi, 4001)
    circle = np.stack([np.cos(a), np.sin(a)], axis=-1)  # chords sag by (2 pi / 4000)^2 / 8
    r = rng.uniform(0.2, 2.0, 50)
    a = rng.uniform(0, 2 * np.pi, 50)
    np.testing.assert_allclose(
        distance_to_path(np.stack([r * np.cos(a), r * np.sin(a)], -1), circle),
        np.abs(r - 1),
        atol=4e-7,
    )
    assert distance_to_path(np.array([[3.0, 4.0]]), np.array([[0.0, 0.0]]))[0] == 5.0

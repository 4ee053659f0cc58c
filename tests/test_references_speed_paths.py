"""The fast sampling paths of the references equal the straightforward formulas.

Each reference's ``at``/``horizon`` is compared with a plain transcription of its definition
(written here, one formula per quantity, no buffers) on random times, including times before the
start and past the end of a sampled reference. Measured differences are a few ulps (below 2e-15
on these ranges); the bound is 1e-12 as the speed work promised.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from qpmpc import ConstantTwist, Lemniscate, SampledReference

TOL = 1e-12


def lemniscate_plain(ref: Lemniscate, t: np.ndarray) -> np.ndarray:
    """Gerono lemniscate by its definition: position, tangent angle, speed, turn rate."""
    a = ref.peak_speed / (math.sqrt(2.0) * 2.0 * math.pi / ref.period)
    om = 2.0 * math.pi / ref.period
    phi = om * t
    x, y = a * np.sin(phi), 0.5 * a * np.sin(2 * phi)
    dx, dy = a * om * np.cos(phi), a * om * np.cos(2 * phi)
    ddx, ddy = -a * om**2 * np.sin(phi), -2 * a * om**2 * np.sin(2 * phi)
    theta = np.arctan2(dy, dx)
    theta = np.where(theta > 0.5 * np.pi, theta - 2.0 * np.pi, theta)
    c, s = math.cos(ref.heading), math.sin(ref.heading)
    return np.column_stack(
        [
            ref.center[0] + c * x - s * y,
            ref.center[1] + s * x + c * y,
            theta + ref.heading,
            np.hypot(dx, dy),
            (dx * ddy - dy * ddx) / (dx**2 + dy**2),
        ]
    )


def constant_twist_plain(ref: ConstantTwist, t: np.ndarray) -> np.ndarray:
    """Line or circle driven with constant (v, w) from the start pose."""
    x0, y0, th0 = ref.start
    th = th0 + ref.w * t
    if ref.w == 0.0:
        x = x0 + ref.v * t * math.cos(th0)
        y = y0 + ref.v * t * math.sin(th0)
    else:
        r = ref.v / ref.w
        x = x0 + r * (np.sin(th) - math.sin(th0))
        y = y0 - r * (np.cos(th) - math.cos(th0))
    return np.column_stack([x, y, th, np.full_like(t, ref.v), np.full_like(t, ref.w)])


def sampled_plain(t_s, data, t: np.ndarray) -> np.ndarray:
    """Linear interpolation (theta unwrapped), first sample held before the start, and past the
    end the exact arc of the last twist (closed form, written out per point)."""
    data = data.copy()
    data[:, 2] = np.unwrap(data[:, 2])
    out = np.column_stack([np.interp(t, t_s, data[:, j]) for j in range(5)])
    x, y, th, v, w = data[-1]
    for i in np.flatnonzero(t > t_s[-1]):
        tau = t[i] - t_s[-1]
        if abs(w * tau) < 1e-9:
            dx, dy = v * tau, 0.5 * v * w * tau * tau
        else:
            dx, dy = v / w * math.sin(w * tau), v / w * (1.0 - math.cos(w * tau))
        out[i, :3] = (
            x + math.cos(th) * dx - math.sin(th) * dy,
            y + math.sin(th) * dx + math.cos(th) * dy,
            th + w * tau,
        )
        out[i, 3:] = (v, w)
    return out


def _profile(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return 0.25 + 0.1 * np.sin(0.4 * t), 0.5 * np.sin(0.3 * t)


@pytest.fixture(scope="module")
def rng() -> np.random.Generator:
    return np.random.default_rng(20261215)


def _times(rng, lo: float, hi: float, n: int = 4000) -> np.ndarray:
    return np.concatenate([rng.uniform(lo, hi, n), np.linspace(lo, hi, 501)])


@pytest.mark.parametrize(
    "ref",
    [
        Lemniscate(30.0, 0.4),
        Lemniscate(17.0, 0.25, center=(1.5, -2.0), heading=0.7),
        Lemniscate(40.0, 0.3, heading=-2.5),
    ],
)
def test_lemniscate_matches_definition(ref, rng):
    t = _times(rng, -200.0, 500.0)
    assert np.max(np.abs(ref.at(t) - lemniscate_plain(ref, t))) <= TOL


@pytest.mark.parametrize(
    "ref",
    [
        ConstantTwist(0.3, 0.3),
        ConstantTwist(0.015, 0.04, (0.0, 0.0, math.pi / 3)),
        ConstantTwist(0.4, 0.0, (1.0, 2.0, -0.4)),
        ConstantTwist(0.2, -0.7, (-1.0, 0.5, 2.0)),
    ],
)
def test_constant_twist_matches_definition(ref, rng):
    t = _times(rng, -50.0, 300.0)
    assert np.max(np.abs(ref.at(t) - constant_twist_plain(ref, t))) <= TOL


def _uniform_csv_reference(tmp_path) -> SampledReference:
    t = np.arange(0.0, 40.0 + 0.025, 0.05)
    ref = SampledReference.from_twists(t, *_profile(t), (0.5, -0.2, 0.3))
    return SampledReference.from_csv(ref.to_csv(tmp_path / "uniform.csv"))


def _irregular_reference(rng) -> SampledReference:
    t = np.unique(np.concatenate([[0.0], rng.uniform(0.0, 25.0, 400)]))
    return SampledReference.from_twists(t, *_profile(t), (-1.0, 0.4, -2.9))


@pytest.mark.parametrize("kind", ["uniform-csv", "irregular", "heading-wraps"])
def test_sampled_matches_interpolation_before_inside_and_past_the_end(kind, rng, tmp_path):
    if kind == "uniform-csv":
        ref = _uniform_csv_reference(tmp_path)
    elif kind == "irregular":
        ref = _irregular_reference(rng)
    else:  # theta given wrapped, crossing +-pi: the reference unwraps it
        t = np.linspace(2.0, 12.0, 201)
        th = (3.0 + 0.4 * (t - 2.0) + np.pi) % (2 * np.pi) - np.pi
        ref = SampledReference(t, np.cos(t), np.sin(t), th, 0.3 + 0 * t, 0.4 + 0 * t)
    t_s = ref._t
    raw = ref._data
    span = t_s[-1] - t_s[0]
    t = np.concatenate([_times(rng, t_s[0] - 5.0, t_s[-1] + span), t_s, [t_s[-1]]])
    got = ref.at(t)
    assert np.max(np.abs(got - sampled_plain(t_s, raw, t))) <= TOL
    # The three regions are all exercised.
    assert np.any(t < t_s[0]) and np.any(t > t_s[-1])


def test_horizon_equals_at_on_the_grid_for_alternating_grids(rng, tmp_path):
    refs = [
        Lemniscate(30.0, 0.4),
        ConstantTwist(0.3, 0.3),
        _uniform_csv_reference(tmp_path),
        _irregular_reference(rng),
    ]
    for ref in refs:
        for dt, N in [(0.1, 20), (0.02, 160), (0.1, 20), (0.05, 7)]:  # grid cache switches
            for t_k in rng.uniform(-3.0, 45.0, 5):
                want = ref.at(t_k + dt * np.arange(N + 1))
                out = np.full((N + 1, 5), np.nan)
                got = ref.horizon(t_k, dt, N, out=out)
                assert got is out
                np.testing.assert_array_equal(out, want)
                fresh = ref.horizon(t_k, dt, N)
                np.testing.assert_array_equal(fresh, want)
                assert fresh is not ref.horizon(t_k, dt, N)  # never a shared buffer


def test_scalar_and_nan_times_behave_as_before(tmp_path):
    lem = Lemniscate()
    assert lem.at(1.5).shape == (1, 5)
    np.testing.assert_allclose(lem.at(1.5)[0], lemniscate_plain(lem, np.array([1.5]))[0])
    ref = _uniform_csv_reference(tmp_path)
    got = ref.at(np.array([np.nan, 1.0, 60.0]))
    assert np.all(np.isnan(got[0]))
    assert np.all(np.isfinite(got[1:]))
    want = sampled_plain(ref._t, ref._data, np.array([1.0, 60.0]))
    assert np.max(np.abs(got[1:] - want)) <= TOL

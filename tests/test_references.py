"""References: kinematic consistency, sampling, CSV parsing and rejection of bad data."""

import math

import numpy as np
import pytest

from qpmpc import ConstantTwist, Lemniscate, ReferenceDataError, SampledReference
from qpmpc.model.models import unicycle_step


def _check_kinematic_consistency(ref, t):
    """Pose derivatives (central differences) must equal the unicycle driven by the twist."""
    h = 1e-5
    r = ref.at(t)
    d = (ref.at(t + h) - ref.at(t - h)) / (2 * h)
    np.testing.assert_allclose(d[:, 0], r[:, 3] * np.cos(r[:, 2]), atol=1e-7)
    np.testing.assert_allclose(d[:, 1], r[:, 3] * np.sin(r[:, 2]), atol=1e-7)
    np.testing.assert_allclose(d[:, 2], r[:, 4], atol=1e-6)


@pytest.mark.parametrize("v,w", [(0.3, 0.3), (0.015, 0.0), (0.2, -0.7), (0.4, 1e-12)])
def test_constant_twist_is_a_unicycle_path(v, w):
    ref = ConstantTwist(v, w, (0.5, -1.0, math.pi / 3))
    _check_kinematic_consistency(ref, np.linspace(0.1, 40, 50))
    # Stepping the exact unicycle reproduces the samples.
    q = np.array([0.5, -1.0, math.pi / 3])
    for _ in range(30):
        q = unicycle_step(q, [v, w], 0.1)
    np.testing.assert_allclose(ref.at([3.0])[0, :3], q, atol=1e-12)


def test_horizon_samples_at_offsets():
    ref = Lemniscate()
    h = ref.horizon(2.0, 0.1, 20)
    assert h.shape == (21, 5)
    np.testing.assert_allclose(h, ref.at(2.0 + 0.1 * np.arange(21)))
    out = np.empty((21, 5))
    assert ref.horizon(2.0, 0.1, 20, out=out) is out


def test_lemniscate_speed_heading_and_curvature():
    ref = Lemniscate(period=30.0, peak_speed=0.4)
    t = np.linspace(0, 60, 60001)
    r = ref.at(t)
    assert r[:, 3].max() == pytest.approx(0.4, rel=1e-9)
    assert r[:, 3].min() > 0.15  # never stops, so v_r stays inside U's v >= 0 with margin
    assert np.abs(np.diff(r[:, 2])).max() < 1e-2  # heading continuous (unwrapped)
    np.testing.assert_allclose(r[0, :3], [0, 0, math.pi / 4], atol=1e-12)
    np.testing.assert_allclose(r[-1, :2], r[0, :2], atol=1e-9)  # periodic
    _check_kinematic_consistency(ref, np.linspace(0.05, 29.9, 97))


def test_sampled_reference_interpolates_and_unwraps():
    t = np.array([0.0, 1.0, 2.0])
    theta = np.array([3.0, -3.0, -2.9])  # crosses +-pi: unwrapped, the midpoint is near pi
    ref = SampledReference(t, [0, 1, 2], [0, 0, 1], theta, [0.1, 0.2, 0.3], [0, 0.5, 0.1])
    r = ref.at([0.5, 1.5])
    np.testing.assert_allclose(r[:, 0], [0.5, 1.5])
    np.testing.assert_allclose(r[:, 3], [0.15, 0.25])
    assert r[0, 2] == pytest.approx(0.5 * (3.0 + (2 * math.pi - 3.0)))


def test_sampled_reference_holds_last_twist_past_the_end():
    t = np.linspace(0, 2, 21)
    ct = ConstantTwist(0.3, 0.4, (0, 0, 0.2))
    s = ct.at(t)
    ref = SampledReference(t, *s[:, :5].T)
    future = np.array([2.5, 4.0])
    np.testing.assert_allclose(ref.at(future), ct.at(future), atol=1e-12)
    # Before the start the first sample is held.
    np.testing.assert_allclose(ref.at([-1.0])[0], s[0])


def _write(tmp_path, text, name="ref.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.filterwarnings("ignore:.*does not follow the v, omega columns")  # hand-made poses
def test_csv_roundtrip(tmp_path):
    p = _write(tmp_path, "t,x,y,theta,v,omega\n0,0,0,0,0.1,0\n1,0.1,0,0,0.1,0.2\n")
    ref = SampledReference.from_csv(p)
    assert ref.at([0.5])[0, 4] == pytest.approx(0.1)
    # Columns may come in any order and extra columns are ignored.
    p2 = _write(
        tmp_path, "omega,v,theta,y,x,t,note\n0,0.1,0,0,0,0,a\n0.2,0.1,0,0,0.1,1,b\n", "b.csv"
    )
    np.testing.assert_allclose(SampledReference.from_csv(p2).at([0.5]), ref.at([0.5]))


@pytest.mark.parametrize(
    "text,match",
    [
        ("t,x,y,theta,v\n0,0,0,0,0\n", "missing column.*omega"),
        ("t,x,y,theta,v,omega\n0,0,0,0,0.1,0\n1,0,abc,0,0.1,0\n", "row 3: y='abc' is not a number"),
        (
            "t,x,y,theta,v,omega\n0,0,0,0,0.1,0\n1,0,0,inf,0.1,0\n",
            "row 3: theta='inf' is not finite",
        ),
        (
            "t,x,y,theta,v,omega\n0,0,0,0,0.1,0\n1,0,0,nan,0.1,0\n",
            "row 3: theta='nan' is not finite",
        ),
        (
            "t,x,y,theta,v,omega\n0,0,0,0,0.1,0\n2,0,0,0,0.1,0\n1,0,0,0,0.1,0\n",
            "row 4: t decreases",
        ),
        ("t,x,y,theta,v,omega\n", "no data rows"),
        ("", "empty file"),
        ("t,x,y,theta,v,omega\n0,0,0\n", "row 2: 3 fields"),
    ],
)
def test_csv_rejects_malformed_files(tmp_path, text, match):
    with pytest.raises(ReferenceDataError, match=match):
        SampledReference.from_csv(_write(tmp_path, text))


def test_csv_missing_file(tmp_path):
    with pytest.raises(ReferenceDataError, match="cannot read"):
        SampledReference.from_csv(tmp_path / "nope.csv")


def test_reference_leaving_U_is_rejected_with_row(tmp_path):
    p = _write(tmp_path, "t,x,y,theta,v,omega\n0,0,0,0,0.1,0\n1,0.5,0,0,0.9,0\n")
    with pytest.raises(ReferenceDataError, match="row 3"):
        SampledReference.from_csv(p).check_input_bounds(0.5, 1.0)
    with pytest.raises(ReferenceDataError, match="leaves the input set U"):
        ConstantTwist(0.3, 1.5).check_input_bounds(0.5, 1.0)
    with pytest.raises(ReferenceDataError, match="leaves the input set U"):
        ConstantTwist(-0.1, 0.0).check_input_bounds(0.5, 1.0)
    with pytest.raises(ReferenceDataError, match="leaves the input set U"):
        Lemniscate(period=10.0, peak_speed=0.4).check_input_bounds(0.5, 1.0)  # |w_r| ~ 2 rad/s
    Lemniscate().check_input_bounds(0.5, 1.0)


def test_bad_constructor_values():
    with pytest.raises(ReferenceDataError):
        ConstantTwist(float("nan"), 0.0)
    with pytest.raises(ReferenceDataError):
        Lemniscate(period=-1.0)
    with pytest.raises(ReferenceDataError, match="column 'x' has 2 samples"):
        SampledReference([0, 1, 2], [0, 1], [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0])


def test_from_twists_matches_stepping_the_unicycle_and_csv_roundtrip(tmp_path):
    t = np.arange(0.0, 5.0 + 1e-9, 0.05)
    v, w = 0.25 + 0.1 * np.sin(0.4 * t), 0.5 * np.sin(0.3 * t)
    ref = SampledReference.from_twists(t, v, w, (0.5, -0.2, 0.3))
    q = np.array([0.5, -0.2, 0.3])
    for i in range(t.size - 1):  # independent: sequential exact arcs of each interval's mean twist
        q = unicycle_step(q, [(v[i] + v[i + 1]) / 2, (w[i] + w[i + 1]) / 2], 0.05)
    np.testing.assert_allclose(ref.at([t[-1]])[0, :3], q, atol=1e-12)
    back = SampledReference.from_csv(ref.to_csv(tmp_path / "r.csv"))
    tt = np.linspace(0, 6, 301)
    np.testing.assert_allclose(back.at(tt), ref.at(tt), atol=1e-10)
    with pytest.raises(ReferenceDataError, match="1-D of one length"):
        SampledReference.from_twists(t, v[:-1], w)
    with pytest.raises(ReferenceDataError, match="non-decreasing"):
        SampledReference.from_twists(t[::-1], v, w)


def test_horizon_follows_a_change_of_dt_alone_and_of_N_alone():
    """The cached sample grid is keyed on both ``dt`` and ``N``: changing only one of them
    gives the samples of the new grid (``at`` at ``t + i dt``)."""
    ref = ConstantTwist(0.3, 0.4, (0.1, -0.2, 0.3))
    for dt, N in [(0.1, 5), (0.2, 5), (0.2, 7), (0.1, 7), (0.1, 5)]:
        got = ref.horizon(2.0, dt, N)
        assert got.shape == (N + 1, 5)
        np.testing.assert_array_equal(got, ref.at(2.0 + dt * np.arange(N + 1)))


@pytest.mark.parametrize("v,w", [(0.3, 1.0), (0.2, -1.0), (0.25, 2.0)])
def test_constant_twist_with_a_unit_turn_rate_is_an_arc(v, w):
    """Turn rates of exactly +-1 rad/s (and 2) are arcs, not the straight-line branch: the
    exact unicycle stepped from the start reproduces the samples."""
    q = np.array([0.5, -1.0, 0.7])
    ref = ConstantTwist(v, w, tuple(q))
    for _ in range(30):
        q = unicycle_step(q, [v, w], 0.1)
    got = ref.at([3.0])[0]
    np.testing.assert_allclose(got[:2], q[:2], atol=1e-12)
    assert abs(math.remainder(got[2] - q[2], 2 * math.pi)) < 1e-12


@pytest.mark.parametrize("center", [(1.5, 0.0), (0.0, -2.0), (1.0, 3.0)])
@pytest.mark.parametrize("heading", [0.0, 1.0])
def test_lemniscate_with_a_center_and_heading_is_the_moved_curve(center, heading):
    """Any centre (one coordinate or both non-zero) and heading: the curve is the one about the
    origin rotated by ``heading`` about its start and moved by ``center``; twists unchanged."""
    base = Lemniscate(period=30.0, peak_speed=0.4)
    moved = Lemniscate(period=30.0, peak_speed=0.4, center=center, heading=heading)
    t = np.linspace(0.0, 30.0, 61)
    a, b = base.at(t), moved.at(t)
    c, s = math.cos(heading), math.sin(heading)
    x0, y0 = a[0, 0], a[0, 1]
    dx, dy = a[:, 0] - x0, a[:, 1] - y0
    np.testing.assert_allclose(b[:, 0] - b[0, 0], c * dx - s * dy, atol=1e-12)
    np.testing.assert_allclose(b[:, 1] - b[0, 1], s * dx + c * dy, atol=1e-12)
    np.testing.assert_allclose(b[0, :2], np.add(a[0, :2], center), atol=1e-12)
    np.testing.assert_allclose(
        np.remainder(b[:, 2] - a[:, 2] - heading + 1, 2 * np.pi), 1, atol=1e-12
    )
    np.testing.assert_allclose(b[:, 3:], a[:, 3:], atol=1e-12)


def test_piecewise_twist_and_from_twists_start_at_start_and_drive_the_exact_unicycle():
    """``PiecewiseTwist`` (first twist extended before 0, last past the end) and
    ``SampledReference.from_twists`` against the exact unicycle stepped from ``start``."""
    from qpmpc import PiecewiseTwist

    start = (0.5, -1.0, 0.3)
    ref = PiecewiseTwist((1.0, 2.0), (0.2, 0.4), (0.1, -0.3), start=start)
    got = ref.at([-0.5, 0.0, 0.5, 1.5, 3.0, 5.0])
    want_twist = [(0.2, 0.1), (0.2, 0.1), (0.2, 0.1), (0.4, -0.3), (0.4, -0.3), (0.4, -0.3)]
    np.testing.assert_array_equal(got[:, 3:5], want_twist)
    np.testing.assert_allclose(got[1, :3], start, atol=1e-15)
    q = unicycle_step(np.array(start), [0.2, 0.1], 1.0)
    q = unicycle_step(q, [0.4, -0.3], 4.0)
    np.testing.assert_allclose(got[5, :3], q, atol=1e-12)
    q = unicycle_step(np.array(start), [0.2, 0.1], -0.5)
    np.testing.assert_allclose(got[0, :3], q, atol=1e-12)
    t = np.arange(0.0, 3.0 + 1e-9, 0.5)
    v, w = np.where(t < 1.0, 0.2, 0.4), np.where(t < 1.0, 0.1, -0.3)
    sref = SampledReference.from_twists(t, v, w, start=start)
    np.testing.assert_allclose(sref.at([0.0])[0, :3], start, atol=1e-15)
    # The profile from ``start`` is the one from the origin moved rigidly onto ``start``.
    base = SampledReference.from_twists(t, v, w).at(t)
    got = sref.at(t)
    c, s = math.cos(start[2]), math.sin(start[2])
    np.testing.assert_allclose(got[:, 0], start[0] + c * base[:, 0] - s * base[:, 1], atol=1e-14)
    np.testing.assert_allclose(got[:, 1], start[1] + s * base[:, 0] + c * base[:, 1], atol=1e-14)
    np.testing.assert_allclose(got[:, 2], start[2] + base[:, 2], atol=1e-14)
    np.testing.assert_array_equal(got[:, 3:5], base[:, 3:5])

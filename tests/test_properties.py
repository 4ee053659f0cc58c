"""Property-based tests (hypothesis, bounded example counts): the controller's command is finite
and in U for arbitrary finite inputs; the CSV parser parses or raises ReferenceDataError; the
exact error map agrees with an independent pose computation and its Jacobians with central
finite differences; configurations round-trip through dict and JSON."""

from __future__ import annotations

import math
import os
from fractions import Fraction
from math import factorial

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from qpmpc import ConstantTwist, MPCConfig, SampledReference, TrackingMPC
from qpmpc.core.config import TERMINAL_PRESETS, SolverSettings
from qpmpc.core.errors import ReferenceDataError
from qpmpc.model.models import (
    SERIES_BELOW,
    _scalar_trig,
    arc_displacement,
    error_jacobians,
    error_map,
    error_map_jacobians,
    error_rhs,
    error_step,
    rollout,
    tracking_error,
    tracking_error_single,
    trig_factors,
    unicycle_rhs,
    unicycle_step,
    wrap_angle,
)

# Fixed examples by default (CI stays deterministic); QPMPC_PROPERTY_SCALE=20 explores 20x more,
# random examples.
SCALE = int(os.environ.get("QPMPC_PROPERTY_SCALE", "1"))
FAST = settings(
    deadline=None,
    max_examples=60,
    derandomize=SCALE == 1,
    database=None,
    suppress_health_check=[HealthCheck.too_slow],
)


def _n(k: int) -> int:
    return k * SCALE


def _f(lo: float, hi: float):
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


# ------------------------------------------------------------------------------ controller in U
@st.composite
def _controller_case(draw):
    v_max, w_max = draw(_f(0.1, 1.5)), draw(_f(0.2, 3.0))
    cfg = MPCConfig.from_terminal(
        draw(st.sampled_from(["none", "lqr-cost", "paper", "lqr"])),
        horizon=draw(st.integers(2, 12)),
        dt=draw(_f(0.02, 0.4)),
        v_max=v_max,
        w_max=w_max,
    )
    ref = ConstantTwist(
        draw(_f(0.05, 0.9)) * v_max,
        draw(_f(-0.9, 0.9)) * w_max,
        (draw(_f(-10, 10)), draw(_f(-10, 10)), draw(_f(-10, 10))),
    )
    poses = draw(
        st.lists(st.tuples(_f(-1e3, 1e3), _f(-1e3, 1e3), _f(-1e3, 1e3)), min_size=1, max_size=4)
    )
    times = draw(st.lists(_f(0.0, 1e4), min_size=len(poses), max_size=len(poses)))
    return cfg, ref, poses, times


@settings(FAST, max_examples=_n(25))
@given(_controller_case())
def test_step_returns_a_finite_command_in_U(case):
    cfg, ref, poses, times = case
    mpc = TrackingMPC(cfg, ref)
    for pose, t in zip(poses, times, strict=True):
        u = mpc.step(np.array(pose), t).u
        assert u.shape == (2,) and np.all(np.isfinite(u))
        assert 0.0 <= u[0] <= cfg.v_max and abs(u[1]) <= cfg.w_max


# ------------------------------------------------------------------------------ CSV parser
_CELLS = st.sampled_from(
    ["0", "1", "-1", "0.5", "1e3", "", " ", "inf", "-INF", "NaN", "nan", "x", '"', "1,2", "\t"]
)
_ROW = st.lists(st.one_of(_CELLS, st.floats(-10, 10).map(repr)), min_size=0, max_size=8)


@st.composite
def _csv_like(draw):
    header = draw(st.permutations(["t", "x", "y", "theta", "v", "omega", "extra"]))
    header = header[: draw(st.integers(4, 7))]
    lines = [",".join(header)] + [",".join(r) for r in draw(st.lists(_ROW, max_size=6))]
    text = draw(st.sampled_from(["\n", "\r\n"])).join(lines)
    data = text.encode()
    if draw(st.booleans()):
        data = b"\xef\xbb\xbf" + data
    return data


def _check_parse(tmp_path, data: bytes) -> None:
    p = tmp_path / "ref.csv"
    p.write_bytes(data)
    try:
        ref = SampledReference.from_csv(p)
    except ReferenceDataError:
        return
    t = np.asarray(ref._t)
    assert t.size >= 1 and np.all(np.diff(t) > 0) and np.all(np.isfinite(ref.at(t)))


@settings(FAST, max_examples=_n(150), suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.one_of(st.binary(max_size=300), st.text(max_size=300).map(str.encode), _csv_like()))
def test_csv_parser_parses_or_raises_reference_data_error(tmp_path, data):
    _check_parse(tmp_path, data)


# ------------------------------------------------------------------------------ error map
_P = st.tuples(_f(-2, 2), _f(-2, 2), _f(-math.pi, math.pi))
_U = st.tuples(_f(-1, 1), st.one_of(_f(-2, 2), _f(-1e-3, 1e-3)))
_TWIST = st.tuples(_f(0, 1), st.one_of(_f(-2, 2), _f(-1e-3, 1e-3)))
_DT = _f(0.01, 0.5)
# Central differences with step H on values of magnitude <= ~4: rounding ~ 4 eps / H ~ 1e-9;
# truncation ~ H^2 is negligible. Measured figures behind every tolerance of this file:
# docs/reliability.md.
H, FD_TOL = 1e-6, 5e-9


@settings(FAST, max_examples=_n(200))
@given(_P, _U, _TWIST, _DT)
def test_error_map_jacobians_match_central_differences(p, u, twist, dt):
    p, u = np.array(p), np.array(u)
    motion = arc_displacement(twist[0], twist[1], dt)
    F, A, B = error_map_jacobians(p, u, motion, dt)
    np.testing.assert_allclose(F, error_map(p, u, motion, dt), rtol=0, atol=1e-15)
    An = np.column_stack(
        [
            (error_map(p + e, u, motion, dt) - error_map(p - e, u, motion, dt)) / (2 * H)
            for e in np.eye(3) * H
        ]
    )
    Bn = np.column_stack(
        [
            (error_map(p, u + e, motion, dt) - error_map(p, u - e, motion, dt)) / (2 * H)
            for e in np.eye(2) * H
        ]
    )
    np.testing.assert_allclose(A, An, rtol=0, atol=FD_TOL)
    np.testing.assert_allclose(B, Bn, rtol=0, atol=FD_TOL)


@settings(FAST, max_examples=_n(200))
@given(_P, _U, _TWIST, _DT, st.tuples(_f(-5, 5), _f(-5, 5), _f(-5, 5)))
def test_error_step_matches_moving_both_poses(p, u, twist, dt, q):
    """Independent computation: place the reference at error ``p`` from robot pose ``q``, move
    both unicycles exactly, and take the error again."""
    p, u, q = np.array(p), np.array(u), np.array(q)
    c, s = math.cos(q[2]), math.sin(q[2])
    qr = np.array([q[0] + c * p[0] - s * p[1], q[1] + s * p[0] + c * p[1], q[2] + p[2]])
    expect = tracking_error(unicycle_step(q, u, dt), unicycle_step(qr, np.array(twist), dt))
    got = error_step(p, u, twist[0], twist[1], dt)
    np.testing.assert_allclose(got[:2], expect[:2], rtol=0, atol=2e-14)
    assert abs(wrap_angle(got[2] - expect[2])) <= 2e-14


def _exact_series(phi: float) -> np.ndarray:
    """``trig_factors(phi)`` from the Taylor series in exact rational arithmetic (|phi| <= 1e-2:
    12 terms are exact far below double precision)."""
    x = Fraction(phi)
    x2 = x * x
    terms = range(12)
    s1 = sum(Fraction((-1) ** k) * x2**k / factorial(2 * k + 1) for k in terms)
    c2 = sum(Fraction((-1) ** k) * x2**k / factorial(2 * k + 2) for k in terms)
    s2 = sum(Fraction((-1) ** k) * x2**k * x / factorial(2 * k + 3) for k in terms)
    return np.array([float(s1), float(x * c2), float(c2), float(s2)])


# The series branch is within about 1 ulp of the exact values.
SERIES_RTOL = 1e-15


@settings(FAST, max_examples=_n(200))
@given(st.one_of(_f(-SERIES_BELOW, SERIES_BELOW), _f(-1e-5, 1e-5)))
def test_trig_factor_series_match_the_exact_series(phi):
    assume(abs(phi) < SERIES_BELOW)
    exact = _exact_series(phi)
    got = np.array([a[0] for a in trig_factors(np.array([phi]))])
    np.testing.assert_allclose(got, exact, rtol=SERIES_RTOL, atol=1e-300)
    np.testing.assert_allclose(_scalar_trig(phi), exact[:2], rtol=SERIES_RTOL, atol=1e-300)


@settings(FAST, max_examples=_n(40))
@given(
    st.lists(_P, min_size=2, max_size=4),
    _U,
    _TWIST,
    _DT,
    st.sampled_from(["p", "u", "motion"]),
)
def test_error_map_broadcasts_each_argument_and_fills_out(ps, u, twist, dt, batched):
    """A batch in any one argument gives the per-sample results; ``out=`` fills in place."""
    k = len(ps)
    p1, u1, m1 = np.array(ps[0]), np.array(u), arc_displacement(twist[0], twist[1], dt)
    args = {"p": p1, "u": u1, "motion": m1}
    if batched == "p":
        args["p"] = np.array(ps)
    elif batched == "u":
        args["u"] = np.array([u] * k) * np.linspace(0.5, 1.0, k)[:, None]
    else:
        args["motion"] = arc_displacement(twist[0] * np.linspace(0.5, 1.0, k), twist[1], dt)
    F, A, B = error_map_jacobians(args["p"], args["u"], args["motion"], dt)
    assert F.shape == (k, 3) and A.shape == (k, 3, 3) and B.shape == (k, 3, 2)
    for i in range(k):
        one = {n: (a[i] if n == batched else a) for n, a in args.items()}
        Fi, Ai, Bi = error_map_jacobians(one["p"], one["u"], one["motion"], dt)
        np.testing.assert_allclose(F[i], Fi, rtol=0, atol=1e-15)
        np.testing.assert_allclose(A[i], Ai, rtol=0, atol=1e-15)
        np.testing.assert_allclose(B[i], Bi, rtol=0, atol=1e-15)
    out = (np.full((k, 3), np.nan), np.full((k, 3, 3), np.nan), np.full((k, 3, 2), np.nan))
    got = error_map_jacobians(args["p"], args["u"], args["motion"], dt, out=out)
    assert all(g is o for g, o in zip(got, out, strict=True))
    np.testing.assert_array_equal(out[0], F)
    np.testing.assert_array_equal(out[1][..., :2, :], A[..., :2, :])
    np.testing.assert_array_equal(out[2][..., :2, :], B[..., :2, :])


@settings(FAST, max_examples=_n(40))
@given(
    st.lists(
        st.tuples(_P, _U, _TWIST, st.tuples(_f(-5, 5), _f(-5, 5), _f(-5, 5))),
        min_size=2,
        max_size=4,
    )
)
def test_batched_model_functions_equal_per_sample(rows):
    p = np.array([r[0] for r in rows])
    u = np.array([r[1] for r in rows])
    tw = np.array([r[2] for r in rows])
    q = np.array([r[3] for r in rows])
    qr = q + p
    batched = {
        "rhs": unicycle_rhs(q, u),
        "err": tracking_error(q, qr),
        "erhs": error_rhs(p, u, tw[:, 0], tw[:, 1]),
        "step": error_step(p, u, tw[:, 0], tw[:, 1], 0.1),
    }
    assert all(v.shape == (len(rows), 3) for v in batched.values())
    for i in range(len(rows)):
        single = {
            "rhs": unicycle_rhs(q[i], u[i]),
            "err": tracking_error(q[i], qr[i]),
            "erhs": error_rhs(p[i], u[i], tw[i, 0], tw[i, 1]),
            "step": error_step(p[i], u[i], tw[i, 0], tw[i, 1], 0.1),
        }
        for key, val in single.items():
            np.testing.assert_allclose(batched[key][i], val, rtol=0, atol=1e-15)
        np.testing.assert_allclose(
            tracking_error_single(q[i], qr[i], np.empty(3)), single["err"], rtol=0, atol=1e-15
        )


@settings(FAST, max_examples=_n(40))
@given(
    st.lists(_P, min_size=2, max_size=4),
    st.tuples(_f(-1, 1), _f(-2, 2)),
    st.tuples(_f(0, 1), _f(-2, 2)),
    st.sampled_from(["p", "u", "v_r"]),
)
def test_continuous_jacobians_broadcast_a_batch_in_any_argument(ps, u, twist, batched):
    k = len(ps)
    scale = np.linspace(0.5, 1.0, k)
    args = {"p": np.array(ps[0]), "u": np.array(u), "v_r": twist[0]}
    if batched == "p":
        args["p"] = np.array(ps)
    elif batched == "u":
        args["u"] = np.array(u) * scale[:, None]
    else:
        args["v_r"] = twist[0] * scale
    A, B = error_jacobians(args["p"], args["u"], args["v_r"], twist[1])
    assert A.shape == (k, 3, 3) and B.shape == (k, 3, 2)
    for i in range(k):
        one = {n: (a[i] if n == batched else a) for n, a in args.items()}
        Ai, Bi = error_jacobians(one["p"], one["u"], one["v_r"], twist[1])
        np.testing.assert_array_equal(A[i], Ai)
        np.testing.assert_array_equal(B[i], Bi)


@settings(FAST, max_examples=_n(40))
@given(_TWIST)
def test_the_reference_is_an_equilibrium_of_the_error_dynamics(twist):
    """Zero error with the reference's own twist stays zero (continuous and sampled)."""
    p0, u = np.zeros(3), np.array(twist)
    np.testing.assert_array_equal(error_rhs(p0, u, twist[0], twist[1]), np.zeros(3))
    np.testing.assert_allclose(error_step(p0, u, twist[0], twist[1], 0.1), 0.0, atol=1e-16)


@settings(FAST, max_examples=_n(40))
@given(_P, st.lists(st.tuples(_U, _TWIST), min_size=1, max_size=6), _DT)
def test_rollout_is_the_iterated_error_map(p0, stages, dt):
    p0 = np.array(p0)
    inputs = np.array([s[0] for s in stages])
    motion = arc_displacement(
        np.array([s[1][0] for s in stages]), np.array([s[1][1] for s in stages]), dt
    )
    X = rollout(p0, inputs, motion, dt)
    assert X.shape == (len(stages) + 1, 3)
    np.testing.assert_array_equal(X[0], p0)
    p = p0
    for k in range(len(stages)):
        p = error_map(p, inputs[k], motion[k], dt)
        # scalar against vectorized arithmetic: a few ulp
        np.testing.assert_allclose(X[k + 1], p, rtol=0, atol=4e-15)


@pytest.mark.parametrize("dth", [math.pi, -math.pi, 3 * math.pi, -3 * math.pi])
def test_opposite_headings_give_plus_pi_in_both_error_forms(dth):
    q, qr = np.array([0.0, 0.0, 0.0]), np.array([1.0, 2.0, dth])
    for a, b in ((q, qr), (qr, q)):
        assert tracking_error(a, b)[2] == math.pi
        assert tracking_error_single(a, b, np.empty(3))[2] == math.pi


# ------------------------------------------------------------------------------ config round trip
_WEIGHT3 = st.lists(_f(0.0, 10.0), min_size=3, max_size=3)
_WEIGHT2 = st.lists(_f(1e-3, 10.0), min_size=2, max_size=2)


@st.composite
def _config(draw):
    solver = SolverSettings(
        eps_abs=draw(_f(1e-8, 1e-2)),
        eps_rel=draw(_f(1e-8, 1e-2)),
        max_iter=draw(st.integers(1, 10_000)),
        polish=draw(st.booleans()),
        rho=draw(_f(1e-4, 10.0)),
    )
    return MPCConfig.from_terminal(
        draw(st.sampled_from(list(TERMINAL_PRESETS))),
        horizon=draw(st.integers(1, 200)),
        dt=draw(_f(1e-3, 2.0)),
        Q=draw(_WEIGHT3),
        P=draw(_WEIGHT2),
        v_max=draw(_f(1e-3, 5.0)),
        w_max=draw(_f(1e-3, 10.0)),
        terminal_soft=draw(st.booleans()),
        terminal_penalty=draw(_f(1e-3, 1e6)),
        k1=draw(_f(1e-3, 10.0)),
        k2=draw(_f(1e-3, 10.0)),
        solver=solver,
    )


@settings(FAST, max_examples=_n(100))
@given(_config())
def test_config_round_trips_through_dict_and_json(cfg):
    d = cfg.to_dict()
    for back in (MPCConfig.from_dict(d), MPCConfig.from_json(cfg.to_json())):
        assert back.to_dict() == d
        assert back.solver == cfg.solver
        np.testing.assert_array_equal(back.Q, cfg.Q)
        np.testing.assert_array_equal(back.P, cfg.P)


if __name__ == "__main__":  # pragma: no cover
    pytest.main([__file__, "-q"])

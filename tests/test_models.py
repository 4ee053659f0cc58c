"""Models against independent computations: ODE integration and finite differences."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from qpmpc.model.models import (
    error_jacobians,
    error_rhs,
    error_step,
    tracking_error,
    tracking_error_single,
    trig_factors,
    unicycle_rhs,
    unicycle_step,
    wrap_angle,
)

rng = np.random.default_rng(0)


def _ode_pose(q0, u, dt):
    sol = solve_ivp(lambda t, q: unicycle_rhs(q, u), (0, dt), q0, rtol=1e-12, atol=1e-13)
    return sol.y[:, -1]


@pytest.mark.parametrize("u", [(0.3, 0.3), (0.5, 0.0), (0.2, -1.0), (0.4, 1e-7), (0.0, 0.8)])
def test_unicycle_step_matches_ode(u):
    q0 = np.array([0.3, -0.2, 2.5])
    for dt in (0.01, 0.1, 1.3):
        np.testing.assert_allclose(
            unicycle_step(q0, u, dt), _ode_pose(q0, np.array(u), dt), atol=1e-10
        )


def test_unicycle_step_batched_equals_single():
    q = rng.normal(size=(7, 3))
    u = rng.uniform(-1, 1, size=(7, 2))
    batch = unicycle_step(q, u, 0.1)
    for i in range(7):
        np.testing.assert_allclose(batch[i], unicycle_step(q[i], u[i], 0.1), atol=1e-15)


def test_wrap_angle_range_and_equivalence():
    a = np.linspace(-20, 20, 2001)
    w = wrap_angle(a)
    assert np.all(w > -np.pi) and np.all(w <= np.pi)
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)
    np.testing.assert_allclose(np.sin(w), np.sin(a), atol=1e-12)
    assert wrap_angle(-np.pi) == np.pi


def test_tracking_error_is_reference_in_robot_frame():
    q = np.array([1.0, 2.0, np.pi / 2])
    qr = np.array([1.0, 3.0, np.pi / 2 + 0.1])
    # The reference is 1 m straight ahead of a robot facing +y.
    np.testing.assert_allclose(tracking_error(q, qr), [1.0, 0.0, 0.1], atol=1e-12)
    # Distance is frame-invariant and the single-pose fast path agrees with the batch one.
    for _ in range(50):
        q, qr = rng.normal(size=3) * 3, rng.normal(size=3) * 3
        p = tracking_error(q, qr)
        assert np.hypot(p[0], p[1]) == pytest.approx(np.hypot(*(qr[:2] - q[:2])))
        np.testing.assert_allclose(tracking_error_single(q, qr, np.empty(3)), p, atol=1e-12)


def test_error_rhs_is_time_derivative_of_tracking_error():
    """d/dt of p_e(t) = R(theta)(q_r - q) along true trajectories equals error_rhs (eq. 7)."""
    for _ in range(20):
        q0, qr0 = rng.normal(size=3), rng.normal(size=3)
        u = np.array([rng.uniform(0, 0.5), rng.uniform(-1, 1)])
        vr, wr = rng.uniform(0, 0.5), rng.uniform(-1, 1)
        h = 1e-6
        p_plus = tracking_error(unicycle_step(q0, u, h), unicycle_step(qr0, [vr, wr], h))
        p_minus = tracking_error(unicycle_step(q0, u, -h), unicycle_step(qr0, [vr, wr], -h))
        d = (p_plus - p_minus) / (2 * h)
        np.testing.assert_allclose(d, error_rhs(tracking_error(q0, qr0), u, vr, wr), atol=1e-7)


def test_error_jacobians_match_finite_differences():
    for _ in range(20):
        p = rng.normal(size=3) * 0.5
        u = rng.uniform(-1, 1, size=2)
        vr, wr = rng.uniform(0, 0.5), rng.uniform(-1, 1)
        A, B = error_jacobians(p, u, vr, wr)
        h = 1e-6
        A_fd = np.column_stack(
            [
                (error_rhs(p + h * e, u, vr, wr) - error_rhs(p - h * e, u, vr, wr)) / (2 * h)
                for e in np.eye(3)
            ]
        )
        B_fd = np.column_stack(
            [
                (error_rhs(p, u + h * e, vr, wr) - error_rhs(p, u - h * e, vr, wr)) / (2 * h)
                for e in np.eye(2)
            ]
        )
        np.testing.assert_allclose(A, A_fd, atol=1e-8)
        np.testing.assert_allclose(B, B_fd, atol=1e-8)


def test_error_jacobians_at_reference_are_design_Ac_Bc():
    A, B = error_jacobians(np.zeros(3), np.array([0.3, 0.2]), 0.3, 0.2)
    np.testing.assert_allclose(A, [[0, 0.2, 0], [-0.2, 0, 0.3], [0, 0, 0]])
    np.testing.assert_allclose(B, [[-1, 0], [0, 0], [0, -1]])


def error_rhs_t(t, p, u, vr, wr):
    return error_rhs(p, u, vr, wr)


def test_error_step_matches_integrated_error_dynamics():
    for _ in range(20):
        p0 = rng.normal(size=3) * 0.4
        u = np.array([rng.uniform(0, 0.5), rng.uniform(-1, 1)])
        vr, wr = rng.uniform(0, 0.5), rng.choice([0.0, 1e-8, rng.uniform(-1, 1)])
        dt = rng.choice([0.05, 0.1, 0.5])
        sol = solve_ivp(error_rhs_t, (0, dt), p0, args=(u, vr, wr), rtol=1e-12, atol=1e-13)
        ref = sol.y[:, -1]
        ref[2] = wrap_angle(ref[2])
        np.testing.assert_allclose(error_step(p0, u, vr, wr, dt), ref, atol=1e-9)


def test_trig_factors_continuous_across_series_threshold():
    phi = np.array([1e-2 * (1 - 1e-9), 1e-2 * (1 + 1e-9), -1e-2 * (1 - 1e-9), 0.0, 1e-12])
    s1, c1, c2, s2 = trig_factors(phi)
    # Reference values from the closed forms in extended precision via their series.
    with np.errstate(all="ignore"):
        mp = np.longdouble(phi)
        ref_s1 = np.where(mp != 0, np.sin(mp) / mp, 1.0)
    np.testing.assert_allclose(s1, ref_s1.astype(float), rtol=1e-15, atol=1e-16)
    np.testing.assert_allclose(c2[:3], 0.5 - phi[:3] ** 2 / 24, rtol=1e-9)
    np.testing.assert_allclose(s2[:3], phi[:3] / 6, rtol=1e-5)
    np.testing.assert_allclose(c1, phi * c2)

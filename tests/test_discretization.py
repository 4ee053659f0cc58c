"""Closed-form ZOH against scipy.linalg.expm and against ODE integration."""

import numpy as np
import pytest
import scipy.linalg
from scipy.integrate import solve_ivp

from qpmpc.model.discretization import continuous_linearization, discretize_reference, zoh_expm

TWISTS = [
    (0.3, 0.3),
    (0.015, 0.0),
    (0.015, 0.04),
    (0.5, -1.0),
    (0.0, 0.0),
    (0.2, 1e-12),
    (0.2, -1e-7),
    (0.4, 0.0999),
    (0.4, 0.1001),  # |w dt| either side of the series threshold
    (0.1, 5.0),
]


def _expm_zoh(vr, wr, dt):
    A, B = continuous_linearization(vr, wr)
    M = np.zeros((5, 5))
    M[:3, :3], M[:3, 3:] = A * dt, B * dt
    E = scipy.linalg.expm(M)
    return E[:3, :3], E[:3, 3:]


@pytest.mark.parametrize("dt", [0.1, 0.02, 0.7])
def test_closed_form_matches_expm(dt):
    vr = np.array([t[0] for t in TWISTS])
    wr = np.array([t[1] for t in TWISTS])
    A, B = discretize_reference(vr, wr, dt)
    for i, (v, w) in enumerate(TWISTS):
        Ae, Be = _expm_zoh(v, w, dt)
        np.testing.assert_allclose(A[i], Ae, atol=1e-14, rtol=1e-12)
        np.testing.assert_allclose(B[i], Be, atol=1e-14, rtol=1e-12)


def test_out_buffers_filled_in_place():
    vr, wr = np.array([0.3, 0.1]), np.array([0.2, 0.0])
    A0, B0 = discretize_reference(vr, wr, 0.1)
    A, B = np.full((2, 3, 3), 7.0), np.full((2, 3, 2), 7.0)
    A[:, 2, :2] = 0.0
    A[:, 1, 0] = 0
    B[:, 2, 0] = 0.0
    ra, rb = discretize_reference(vr, wr, 0.1, out=(A, B))
    assert ra is A and rb is B
    np.testing.assert_array_equal(A, A0)
    np.testing.assert_array_equal(B, B0)


def test_zoh_expm_with_affine_term_matches_ode():
    rng = np.random.default_rng(1)
    Ac, Bc = rng.normal(size=(3, 3)), rng.normal(size=(3, 2))
    cc, u, x0, dt = rng.normal(size=3), rng.normal(size=2), rng.normal(size=3), 0.3
    Ad, Bd, cd = zoh_expm(Ac, Bc, dt, cc)
    sol = solve_ivp(lambda t, x: Ac @ x + Bc @ u + cc, (0, dt), x0, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(Ad @ x0 + Bd @ u + cd, sol.y[:, -1], atol=1e-10)


def test_zoh_expm_batched():
    A, B = continuous_linearization(np.array([0.3, 0.1]), np.array([0.2, -0.5]))
    Ad, Bd, cd = zoh_expm(A, B, 0.1)
    A1, B1 = discretize_reference(np.array([0.3, 0.1]), np.array([0.2, -0.5]), 0.1)
    np.testing.assert_allclose(Ad, A1, atol=1e-14)
    np.testing.assert_allclose(Bd, B1, atol=1e-14)
    np.testing.assert_array_equal(cd, 0.0)


def test_controllability_of_reference_linearization():
    """rank [B, AB, A^2B] = 3 for every (v_r, w_r) != (0, 0) and 2 at rest (docs/design.md §5)."""
    for vr, wr, rank in [
        (0.015, 0.0, 3),
        (0.015, 0.04, 3),
        (0.3, 0.3, 3),
        (0.0, 0.3, 3),
        (0, 0, 2),
    ]:
        A, B = discretize_reference(np.array([vr]), np.array([wr]), 0.1)
        A, B = A[0], B[0]
        C = np.hstack([B, A @ B, A @ A @ B])
        assert np.linalg.matrix_rank(C, tol=1e-12) == rank

"""The construction's certification checks (qpmpc.terminal.certify) against computations written
out here: the terminal law by hand, the nonlinear successor by moving the robot and the reference
poses exactly (``unicycle_step``) and taking the error again, the linear checks with plain loops.
Each check is exercised with both outcomes and at its tolerance edges."""

from __future__ import annotations

import math

import numpy as np
import pytest

from qpmpc.model.discretization import discretize_reference
from qpmpc.model.models import tracking_error, unicycle_step
from qpmpc.terminal import MEMBERSHIP_RTOL, law_checks, linear_checks, lqr_law

DT, VMAX, WMAX = 0.1, 0.5, 1.0
Q = np.diag([0.5, 0.6, 0.4])
P = np.array([[0.2, 0.03], [0.03, 0.3]])
TWISTS = np.array([[0.3, 0.3], [0.1, -0.5], [0.45, 0.9]])


def _spd(rng, scale=1.0):
    M = rng.normal(size=(3, 3))
    return scale * (M @ M.T + 0.5 * np.eye(3))


def _successor(p, u, v_r, w_r):
    """Error after one sample: the reference from the origin, the robot from the pose whose
    error is ``p``, both moved exactly, and the error taken again."""
    th = -p[2]  # p = R(theta)(q_r - q) with q_r = 0: theta = -p_theta, q_xy = -R(theta)' p_xy
    c, s = math.cos(th), math.sin(th)
    q = np.array([-(c * p[0] - s * p[1]), -(s * p[0] + c * p[1]), th])
    q_next = unicycle_step(q, np.asarray(u, float), DT)
    r_next = unicycle_step(np.zeros(3), np.array([v_r, w_r]), DT)
    return tracking_error(q_next, r_next)


def test_lqr_law_is_the_terminal_law_and_broadcasts_the_twists():
    rng = np.random.default_rng(1)
    K = rng.normal(size=(2, 3))
    p = rng.uniform(-0.4, 0.4, (50, 3))
    v_r = rng.uniform(0, 0.5, 50)
    u, ue = lqr_law(p, K, v_r, 0.3)  # one w_r for every point: broadcast against v_r
    assert u.shape == ue.shape == (50, 2)
    for i in range(50):
        e = K @ p[i]
        np.testing.assert_allclose(ue[i], e, rtol=1e-14, atol=1e-15)
        want = (v_r[i] * math.cos(p[i, 2]) - e[0], 0.3 - e[1])
        np.testing.assert_allclose(u[i], want, rtol=1e-14, atol=1e-15)
    u1, _ = lqr_law(p[:1], K, 0.2, -0.1)
    assert u1.shape == (1, 2)


def test_law_checks_match_the_hand_written_checks_point_by_point():
    rng = np.random.default_rng(2)
    K = rng.normal(size=(2, 3)) * np.array([[1.0], [2.0]])
    P_f = _spd(rng, 2.0)
    H = rng.normal(size=(6, 3))
    h = rng.uniform(0.05, 0.3, 6)
    X = rng.uniform(-0.35, 0.35, (300, 3))
    chk = law_checks(X, TWISTS, K, P_f, H, h, Q, P, VMAX, WMAX, DT)
    assert chk.inputs.shape == chk.invariance.shape == chk.decrease.shape == (3, 300)
    assert chk.p_next.shape == (3, 300, 3)
    tol = 1e-9 * np.abs(h).max()
    for k, (v_r, w_r) in enumerate(TWISTS):
        for i, p in enumerate(X):
            e = K @ p
            u = (v_r * math.cos(p[2]) - e[0], w_r - e[1])
            assert chk.inputs[k, i] == (u[0] < 0 or u[0] > VMAX or abs(u[1]) > WMAX)
            pn = _successor(p, u, v_r, w_r)
            # The exact map two ways (error ODE in closed form vs two poses): rounding only.
            np.testing.assert_allclose(chk.p_next[k, i], pn, atol=1e-14)
            g = H @ pn - h - tol
            if np.min(np.abs(g)) > 1e-12:  # not on the edge to rounding
                assert chk.invariance[k, i] == bool(np.any(g > 0))
            dec = pn @ P_f @ pn - p @ P_f @ p + DT * (p @ Q @ p + e @ P @ e)
            if abs(dec) > 1e-12:
                assert chk.decrease[k, i] == (dec > 0)
    # The data exercise both outcomes of each check.
    for arr in (chk.inputs, chk.invariance, chk.decrease):
        assert 0.05 < arr.mean() < 0.95
    assert chk.any_violation


def test_law_checks_at_the_origin_and_on_the_edges_of_u():
    """At ``p = 0`` the law gives the reference twist and the error stays 0: no violation, also
    for twists on the edges of ``U`` (``v = 0``, ``v = v_max``, ``|w| = w_max``) and with the
    decrease exactly 0."""
    K = np.array([[1.0, 0.2, 0.0], [0.1, 1.5, 0.8]])
    edges = np.array([[0.0, 0.0], [VMAX, 0.0], [0.2, WMAX], [0.2, -WMAX], [0.0, -WMAX]])
    H = np.vstack([np.eye(3), -np.eye(3)])
    chk = law_checks(
        np.zeros((1, 3)), edges, K, np.eye(3), H, np.full(6, 0.1), Q, P, VMAX, WMAX, DT
    )
    np.testing.assert_array_equal(chk.p_next, 0.0)
    assert not chk.any_violation
    # Just outside U: each edge crossed by one unit of rounding is a violation.
    out = np.array([[-1e-12, 0.0], [VMAX + 1e-12, 0.0], [0.2, WMAX + 1e-12], [0.2, -WMAX - 1e-12]])
    chk = law_checks(np.zeros((1, 3)), out, K, np.eye(3), H, np.full(6, 0.1), Q, P, VMAX, WMAX, DT)
    assert chk.inputs.all() and chk.any_violation


@pytest.mark.parametrize("scale", [1.0, 10.0])
def test_law_checks_membership_tolerance_is_relative_to_the_largest_h(scale):
    K, P_f = _lqr_ingredients(*TWISTS[0], alpha=2.0)  # decrease holds near the origin
    x = np.array([[0.03, -0.02, 0.05]])
    first = law_checks(x, TWISTS[:1], K, P_f, np.eye(3), np.ones(3), Q, P, VMAX, WMAX, DT)
    pn = first.p_next[0, 0]
    H = np.vstack([np.eye(3), -np.eye(3)])
    for frac, bad in ((0.5, False), (2.0, True)):
        h = np.full(6, scale)
        h[0] = pn[0] - frac * MEMBERSHIP_RTOL * scale  # row 0 crossed by frac tolerances
        chk = law_checks(x, TWISTS[:1], K, P_f, H, h, Q, P, VMAX, WMAX, DT)
        assert bool(chk.invariance[0, 0]) is bad
        assert not chk.inputs.any() and not chk.decrease.any()
        assert chk.any_violation is bad
    assert MEMBERSHIP_RTOL == 1e-9


def _lqr_ingredients(v_r, w_r, alpha):
    """LQR gain at the twist and ``P_f`` solving ``Acl' P_f Acl - P_f = -alpha dt (Q + K'PK)``."""
    import scipy.linalg

    from qpmpc.model.lqr import lqr_for_twist

    sol = lqr_for_twist(v_r, w_r, DT, Q, P)
    Acl = sol.A - sol.B @ sol.K
    rhs = alpha * DT * (Q + sol.K.T @ P @ sol.K)
    return sol.K, scipy.linalg.solve_discrete_lyapunov(Acl.T, rhs)


def _linear_by_hand(V, twists, K, P_f, H, h, tol=1e-9):
    inv = adm = dec = True
    for v_r, w_r in twists:
        A, B = discretize_reference(np.array([v_r]), np.array([w_r]), DT)
        Acl = A[0] - B[0] @ K
        for x in V:
            y = Acl @ x
            inv &= bool(np.all(H @ y <= h * (1 + tol) + tol * np.abs(h).max()))
            du = -K @ x
            adm &= bool(-v_r - tol <= du[0] <= VMAX - v_r + tol)
            adm &= bool(-WMAX - w_r - tol <= du[1] <= WMAX - w_r + tol)
        M = Acl.T @ P_f @ Acl - P_f + DT * (Q + K.T @ P @ K)
        dec &= bool(np.linalg.eigvalsh(0.5 * (M + M.T)).max() <= tol)
    return {"invariance": inv, "inputs": adm, "decrease": dec}


def test_linear_checks_match_the_hand_written_checks():
    rng = np.random.default_rng(4)
    seen = {key: set() for key in ("invariance", "inputs", "decrease")}
    for case in range(40):
        K0, S = _lqr_ingredients(*TWISTS[case % 3], alpha=rng.uniform(0.5, 3.0))
        K = K0 * (1.0 + 0.05 * rng.normal(size=(2, 3)))
        V = rng.uniform(-1, 1, (8, 3)) * rng.uniform(0.01, 0.6)
        H = rng.normal(size=(5, 3))
        h = np.abs(V @ H.T).max(axis=0) * rng.uniform(0.98, 1.3)
        P_f = S if case % 2 else _spd(rng, rng.uniform(0.01, 20.0))
        tw = TWISTS[case % 3 :][:2] if case % 4 else TWISTS[case % 3 :][:1]
        got = linear_checks(V, tw, K, P_f, H, h, Q, P, VMAX, WMAX, DT)
        assert got == _linear_by_hand(V, tw, K, P_f, H, h), case
        for key, val in got.items():
            seen[key].add(val)
    assert all(s == {True, False} for s in seen.values()), seen


def test_linear_checks_tolerance_edges():
    """Invariance, inputs and decrease each flip just beyond their tolerance ``tol``."""
    K = np.array([[0.9, 0.0, 0.0], [0.0, 1.1, 0.7]])
    tw = np.array([[0.3, 0.2]])
    A, B = discretize_reference(tw[:, 0], tw[:, 1], DT)
    Acl = A[0] - B[0] @ K
    x = np.array([[0.01, -0.02, 0.015]])
    y = Acl @ x[0]
    H = np.vstack([np.eye(3), -np.eye(3)])
    for frac, ok in ((0.5, True), (3.0, False)):
        h = np.full(6, 1.0)
        h[1] = y[1] - frac * 1e-9  # tol * max|h| = 1e-9, the relative part only adds
        got = linear_checks(x, tw, K, 1e3 * np.eye(3), H, h, Q, P, VMAX, WMAX, DT)
        assert got["invariance"] is ok and got["inputs"]
    # du_v = -K x must stay <= v_max - v_r: put the vertex on that edge, then 3 tol past it.
    for extra, ok in ((0.0, True), (3e-9, False)):
        xv = np.array([[-(VMAX - 0.3 + extra) / 0.9, 0.0, 0.0]])
        got = linear_checks(xv, tw, K, np.eye(3), np.eye(3)[:1], np.ones(1), Q, P, VMAX, WMAX, DT)
        assert got["inputs"] is ok
    # Decrease: P_f = 0 gives M = dt (Q + K'PK) > 0; a large P_f solving the Lyapunov
    # inequality gives a negative definite M.
    zero = linear_checks(x, tw, K, np.zeros((3, 3)), H, np.ones(6), Q, P, VMAX, WMAX, DT)
    assert not zero["decrease"]
    import scipy.linalg

    S = scipy.linalg.solve_discrete_lyapunov(Acl.T, 2.0 * DT * (Q + K.T @ P @ K))
    good = linear_checks(x, tw, K, S, H, np.ones(6), Q, P, VMAX, WMAX, DT)
    assert good["decrease"]


def test_lqr_law_on_a_batch_of_batches_and_at_zero_speed():
    K = np.array([[0.9, 0.1, 0.0], [0.0, 1.1, 0.7]])
    p = np.random.default_rng(6).uniform(-0.2, 0.2, (4, 5, 3))  # shape (..., 3)
    u, ue = lqr_law(p, K, 0.3, -0.2)
    assert u.shape == ue.shape == (4, 5, 2)
    np.testing.assert_allclose(u[..., 0], 0.3 * np.cos(p[..., 2]) - p @ K[0], atol=1e-15)
    np.testing.assert_allclose(u[..., 1], -0.2 - p @ K[1], atol=1e-15)
    # v = 0 exactly (stopped reference, zero error): w is the reference's, not NaN.
    u0, _ = lqr_law(np.zeros((2, 3)), K, 0.0, 0.3)
    np.testing.assert_array_equal(u0, [[0.0, 0.3], [0.0, 0.3]])


def _acl(K, v_r, w_r):
    A, B = discretize_reference(np.array([v_r]), np.array([w_r]), DT)
    return A[0] - B[0] @ K


def test_linear_checks_invariance_tolerance_has_a_relative_and_an_absolute_part():
    """Allowed: ``H y <= h (1 + tol) + tol max|h|``; with ``h_0 = 1``, ``max|h| = 2`` that is
    ``1 + 3 tol`` on row 0: ``1 + 2.5 tol`` is in, ``1 + 3.5 tol`` is out."""
    K = np.array([[0.9, 0.0, 0.0], [0.0, 1.1, 0.7]])
    tw = np.array([[0.3, 0.2]])
    Acl = _acl(K, *tw[0])
    H = np.vstack([np.eye(3), -np.eye(3)])
    h = np.array([1.0, 2.0, 2.0, 2.0, 2.0, 2.0])
    for frac, ok in ((2.5, True), (3.5, False)):
        x = np.linalg.solve(Acl, np.array([1.0 + frac * 1e-9, 0.0, 0.0]))
        got = linear_checks(x[None], tw, K, np.eye(3), H, h, Q, P, VMAX, WMAX, DT)
        assert got["invariance"] is ok, frac


@pytest.mark.parametrize("side", ["v low", "v high", "w low", "w high"])
def test_linear_checks_input_box_edges_with_a_turning_reference(side):
    """``-v_r <= dv <= v_max - v_r``, ``-w_max - w_r <= dw <= w_max - w_r`` (``w_r != 0``): a
    vertex whose ``du = -K x`` is on a side is admissible, ``3 tol`` beyond it is not."""
    K = np.array([[0.9, 0.2, 0.0], [0.1, 1.1, 0.7]])
    v_r, w_r = 0.3, 0.4
    edge = {
        "v low": (np.array([-v_r, 0.0]), np.array([-1.0, 0.0])),
        "v high": (np.array([VMAX - v_r, 0.0]), np.array([1.0, 0.0])),
        "w low": (np.array([0.0, -WMAX - w_r]), np.array([0.0, -1.0])),
        "w high": (np.array([0.0, WMAX - w_r]), np.array([0.0, 1.0])),
    }[side]
    for extra, ok in ((0.0, True), (3e-9, False)):
        du = edge[0] + extra * edge[1]
        x = -np.linalg.pinv(K) @ du  # -K x = du (to rounding)
        got = linear_checks(
            x[None], [[v_r, w_r]], K, np.eye(3), np.eye(3)[:1], np.ones(1), Q, P, VMAX, WMAX, DT
        )
        assert got["inputs"] is ok, (side, extra)


def test_linear_checks_decrease_counts_the_input_cost_and_its_tolerance():
    """``M = Acl' P_f Acl - P_f + dt (Q + K'PK)``: with ``P_f`` from the Lyapunov equation of
    ``dt Q`` alone, ``M = dt K'PK`` (not negative: decrease fails, the input cost matters); with
    ``M = 0.5 tol I`` it passes, with ``2 tol I`` it fails."""
    import scipy.linalg

    K = np.array([[0.9, 0.2, 0.0], [0.1, 1.1, 0.7]])
    tw = np.array([[0.3, 0.2]])
    Acl = _acl(K, *tw[0])
    x, H = np.zeros((1, 3)), np.eye(3)
    S_q = scipy.linalg.solve_discrete_lyapunov(Acl.T, DT * Q)
    got = linear_checks(x, tw, K, S_q, H, np.ones(3), Q, P, VMAX, WMAX, DT)
    assert not got["decrease"]
    for lam, ok in ((0.5e-9, True), (2e-9, False)):
        rhs = DT * (Q + K.T @ P @ K) - lam * np.eye(3)  # Acl'SAcl - S = -rhs: M = lam I
        S = scipy.linalg.solve_discrete_lyapunov(Acl.T, rhs)
        got = linear_checks(x, tw, K, S, H, np.ones(3), Q, P, VMAX, WMAX, DT)
        assert got["decrease"] is ok, lam

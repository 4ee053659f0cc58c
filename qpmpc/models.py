"""Unicycle kinematics, the robot-frame tracking error and its exact dynamics (design.md §2).

Conventions: pose ``q = (x, y, theta)`` [m, m, rad]; input ``u = (v, w)`` [m/s, rad/s];
error ``p = (xe, ye, the) = R(theta) (q_r - q)`` with ``the`` wrapped to ``(-pi, pi]``.
Every function accepts a single sample (shape ``(3,)``) or a batch (shape ``(..., 3)``).
"""

from __future__ import annotations

import math

import numpy as np

# |w dt| below this uses series expansions instead of the closed forms (which cancel badly).
_SERIES_BELOW = 1e-2


def trig_factors(phi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(sin(phi)/phi, (1-cos phi)/phi, (1-cos phi)/phi^2, (phi-sin phi)/phi^2)``, elementwise.

    Series forms for ``|phi| < 1e-2`` (truncation error below 1e-17), closed forms elsewhere.
    """
    phi = np.asarray(phi, dtype=float)
    small = np.abs(phi) < _SERIES_BELOW
    n_small = int(np.count_nonzero(small))
    if n_small == 0:  # common case: closed forms only, no masking
        sn, cs = np.sin(phi), np.cos(phi)
        inv = 1.0 / phi
        s1 = sn * inv
        c1 = (1.0 - cs) * inv
        return s1, c1, c1 * inv, (1.0 - s1) * inv
    p2 = phi * phi
    s1 = 1.0 - p2 / 6.0 * (1.0 - p2 / 20.0 * (1.0 - p2 / 42.0))
    c2 = 0.5 - p2 / 24.0 * (1.0 - p2 / 30.0 * (1.0 - p2 / 56.0))
    s2 = phi / 6.0 * (1.0 - p2 / 20.0 * (1.0 - p2 / 42.0))
    if n_small < small.size:
        big = ~small
        pb = phi[big]
        sn, cs = np.sin(pb), np.cos(pb)
        s1[big] = sn / pb
        c2[big] = (1.0 - cs) / (pb * pb)
        s2[big] = (pb - sn) / (pb * pb)
    return s1, phi * c2, c2, s2


def wrap_angle(a: np.ndarray | float) -> np.ndarray:
    """Wrap angles [rad] to ``(-pi, pi]``."""
    a = np.asarray(a, dtype=float)
    w = np.mod(a + np.pi, 2.0 * np.pi) - np.pi
    return np.where(w == -np.pi, np.pi, w)


def unicycle_rhs(q: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Unicycle kinematics ``q' = (v cos theta, v sin theta, w)``; shapes ``(..., 3)``."""
    q = np.asarray(q, dtype=float)
    u = np.asarray(u, dtype=float)
    return np.stack(
        [u[..., 0] * np.cos(q[..., 2]), u[..., 0] * np.sin(q[..., 2]), u[..., 1]], axis=-1
    )


def arc_displacement(v: np.ndarray, w: np.ndarray, dt: float) -> np.ndarray:
    """Body-frame displacement ``(dx, dy, dtheta)`` of a unicycle holding ``(v, w)`` for ``dt`` s.

    Exact (constant twist moves on a circular arc); series form for ``|w dt|`` tiny.
    """
    v = np.asarray(v, dtype=float)
    phi = np.asarray(w, dtype=float) * dt
    s1, c1, _, _ = trig_factors(phi)
    return np.stack(np.broadcast_arrays(v * dt * s1, v * dt * c1, phi), axis=-1)


def unicycle_step(q: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """Exact pose after holding ``u = (v, w)`` for ``dt`` s from pose ``q``; shapes ``(..., 3)``.

    The heading is not wrapped, so it stays continuous along a run.
    """
    q = np.asarray(q, dtype=float)
    u = np.asarray(u, dtype=float)
    d = arc_displacement(u[..., 0], u[..., 1], dt)
    c, s = np.cos(q[..., 2]), np.sin(q[..., 2])
    return np.stack(
        [
            q[..., 0] + c * d[..., 0] - s * d[..., 1],
            q[..., 1] + s * d[..., 0] + c * d[..., 1],
            q[..., 2] + d[..., 2],
        ],
        axis=-1,
    )


def tracking_error(q: np.ndarray, q_r: np.ndarray) -> np.ndarray:
    """Robot-frame tracking error ``p = R(theta)(q_r - q)`` (paper eq. 6), heading wrapped.

    ``q``, ``q_r``: poses ``(..., 3)`` (only the first three entries of ``q_r`` are used, so a
    reference sample ``(x_r, y_r, theta_r, v_r, w_r)`` can be passed directly).
    """
    q = np.asarray(q, dtype=float)
    q_r = np.asarray(q_r, dtype=float)
    dx = q_r[..., 0] - q[..., 0]
    dy = q_r[..., 1] - q[..., 1]
    c, s = np.cos(q[..., 2]), np.sin(q[..., 2])
    return np.stack(
        [c * dx + s * dy, -s * dx + c * dy, wrap_angle(q_r[..., 2] - q[..., 2])], axis=-1
    )


def tracking_error_single(q: np.ndarray, q_r: np.ndarray, out: np.ndarray) -> np.ndarray:
    """:func:`tracking_error` for one pose ``(3,)``, written into ``out (3,)`` (no temporaries)."""
    c, s = math.cos(q[2]), math.sin(q[2])
    dx, dy = q_r[0] - q[0], q_r[1] - q[1]
    out[0] = c * dx + s * dy
    out[1] = -s * dx + c * dy
    d = math.remainder(q_r[2] - q[2], 2.0 * math.pi)  # in [-pi, pi]
    out[2] = math.pi if d == -math.pi else d
    return out


def error_rhs(p: np.ndarray, u: np.ndarray, v_r: np.ndarray, w_r: np.ndarray) -> np.ndarray:
    """Exact error dynamics (paper eq. 7).

    ``p' = (w ye - v + v_r cos the, -w xe + v_r sin the, w_r - w)``; shapes ``(..., 3)``.
    """
    p = np.asarray(p, dtype=float)
    u = np.asarray(u, dtype=float)
    v, w = u[..., 0], u[..., 1]
    xe, ye, th = p[..., 0], p[..., 1], p[..., 2]
    return np.stack(
        [w * ye - v + v_r * np.cos(th), -w * xe + v_r * np.sin(th), w_r - w + 0.0 * xe], axis=-1
    )


def error_jacobians(
    p: np.ndarray, u: np.ndarray, v_r: np.ndarray, w_r: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Jacobians of :func:`error_rhs` w.r.t. ``p`` and ``u``: ``(..., 3, 3)``, ``(..., 3, 2)``.

    At the reference (``p = 0``, ``u = (v_r, w_r)``) they reduce to design.md §3's ``A_c``, ``B_c``.
    """
    p = np.asarray(p, dtype=float)
    u = np.asarray(u, dtype=float)
    v_r = np.asarray(v_r, dtype=float)
    batch = np.broadcast_shapes(p.shape[:-1], u.shape[:-1], v_r.shape)
    w = np.broadcast_to(u[..., 1], batch)
    xe = np.broadcast_to(p[..., 0], batch)
    ye = np.broadcast_to(p[..., 1], batch)
    th = np.broadcast_to(p[..., 2], batch)
    vr = np.broadcast_to(v_r, batch)
    A = np.zeros(batch + (3, 3))
    A[..., 0, 1] = w
    A[..., 0, 2] = -vr * np.sin(th)
    A[..., 1, 0] = -w
    A[..., 1, 2] = vr * np.cos(th)
    B = np.zeros(batch + (3, 2))
    B[..., 0, 0] = -1.0
    B[..., 0, 1] = ye
    B[..., 1, 1] = -xe
    B[..., 2, 1] = -1.0
    return A, B


def _se2_compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pose composition ``a ∘ b`` in SE(2); shapes ``(..., 3)``."""
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    return np.stack(
        [
            a[..., 0] + c * b[..., 0] - s * b[..., 1],
            a[..., 1] + s * b[..., 0] + c * b[..., 1],
            a[..., 2] + b[..., 2],
        ],
        axis=-1,
    )


def _se2_inverse(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    return np.stack(
        [-c * a[..., 0] - s * a[..., 1], s * a[..., 0] - c * a[..., 1], -a[..., 2]], axis=-1
    )


def error_step(
    p: np.ndarray, u: np.ndarray, v_r: np.ndarray, w_r: np.ndarray, dt: float
) -> np.ndarray:
    """Exact sampled-data error map: the error after ``dt`` s with ``u`` and ``(v_r, w_r)`` held.

    The error is the reference pose seen from the robot, so the new error is
    ``(robot arc)^-1 ∘ p ∘ (reference arc)`` in SE(2). Shapes broadcast over ``(...,)``;
    the heading error is wrapped.
    """
    p = np.asarray(p, dtype=float)
    u = np.asarray(u, dtype=float)
    robot = arc_displacement(u[..., 0], u[..., 1], dt)
    ref = arc_displacement(np.asarray(v_r, dtype=float), np.asarray(w_r, dtype=float), dt)
    out = _se2_compose(_se2_compose(_se2_inverse(robot), p), ref)
    out[..., 2] = wrap_angle(out[..., 2])
    return out

"""Unicycle kinematics, the robot-frame tracking error and its exact dynamics (docs/design.md §2).

Conventions: pose ``q = (x, y, theta)`` [m, m, rad]; input ``u = (v, w)`` [m/s, rad/s];
error ``p = (xe, ye, the) = R(theta) (q_r - q)`` with ``the`` wrapped to ``(-pi, pi]``.
Every function accepts a single sample (shape ``(3,)``) or a batch (shape ``(..., 3)``).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

# |w dt| below this uses series expansions instead of the closed forms (which cancel badly).
SERIES_BELOW = 1e-2


def _series_s1(p2):
    """``sin(phi)/phi`` from ``p2 = phi^2`` (series; floats or arrays)."""
    return 1.0 - p2 / 6.0 * (1.0 - p2 / 20.0 * (1.0 - p2 / 42.0))


def _series_c2(p2):
    """``(1 - cos phi)/phi^2`` from ``p2 = phi^2`` (series; floats or arrays)."""
    return 0.5 - p2 / 24.0 * (1.0 - p2 / 30.0 * (1.0 - p2 / 56.0))


def _series_s2(phi, p2):
    """``(phi - sin phi)/phi^2`` (series; floats or arrays)."""
    return phi / 6.0 * (1.0 - p2 / 20.0 * (1.0 - p2 / 42.0))


def _series_arrays(phi: np.ndarray, p2: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(_series_s1(p2), _series_c2(p2), _series_s2(phi, p2))`` of arrays, the same numbers
    with one ufunc per operation in new buffers (the factor that ``s1`` and ``s2`` share is
    formed once)."""
    inner = np.divide(p2, 42.0)
    np.subtract(1.0, inner, out=inner)
    tmp = np.divide(p2, 20.0)
    inner *= tmp
    np.subtract(1.0, inner, out=inner)  # 1 - p2/20 (1 - p2/42)
    s1 = np.divide(p2, 6.0)
    s1 *= inner
    np.subtract(1.0, s1, out=s1)
    s2 = np.divide(phi, 6.0)
    s2 *= inner
    c2 = np.divide(p2, 56.0, out=inner)
    np.subtract(1.0, c2, out=c2)
    np.divide(p2, 30.0, out=tmp)
    c2 *= tmp
    np.subtract(1.0, c2, out=c2)
    np.divide(p2, 24.0, out=tmp)
    c2 *= tmp
    np.subtract(0.5, c2, out=c2)
    return s1, c2, s2


def trig_factors(
    phi: np.ndarray, sin_cos: tuple[np.ndarray, np.ndarray] | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(sin(phi)/phi, (1-cos phi)/phi, (1-cos phi)/phi^2, (phi-sin phi)/phi^2)``, elementwise.

    Series forms for ``|phi| < 1e-2`` (truncation error below 1e-17), closed forms elsewhere.
    ``sin_cos``: ``(sin(phi), cos(phi))`` if the caller has them.
    """
    phi = np.asarray(phi, dtype=float)
    small = np.abs(phi) < SERIES_BELOW
    n_small = int(np.count_nonzero(small))
    if n_small == 0:  # common case: closed forms only, no masking
        sn, cs = (np.sin(phi), np.cos(phi)) if sin_cos is None else sin_cos
        inv = 1.0 / phi
        s1 = sn * inv
        c1 = (1.0 - cs) * inv
        return s1, c1, c1 * inv, (1.0 - s1) * inv
    p2 = phi * phi
    if phi.ndim == 0:  # a single angle: floats
        return _series_s1(p2), phi * _series_c2(p2), _series_c2(p2), _series_s2(phi, p2)
    s1, c2, s2 = _series_arrays(phi, p2)
    if n_small < small.size:
        # The closed forms where phi is not small, written in place (no fancy indexing: a
        # masked ufunc per factor).
        big = np.logical_not(small, out=small)
        sn, cs = (np.sin(phi), np.cos(phi)) if sin_cos is None else sin_cos
        np.divide(sn, phi, out=s1, where=big)
        np.divide(np.subtract(1.0, cs), p2, out=c2, where=big)
        np.divide(np.subtract(phi, sn), p2, out=s2, where=big)
    return s1, phi * c2, c2, s2


def _into_frame(c, s, x, y):
    """``R(a)^T (x, y)``: the vector seen in a frame turned by ``a`` (``c, s = cos a, sin a``;
    floats or arrays)."""
    return c * x + s * y, -s * x + c * y


def wrap_angle(a: np.ndarray | float) -> np.ndarray:
    """Wrap angles ``a`` [rad] to ``(-pi, pi]``."""
    a = np.asarray(a, dtype=float)
    w = np.mod(a + np.pi, 2.0 * np.pi) - np.pi
    return np.where(w == -np.pi, np.pi, w)


def unicycle_rhs(q: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Unicycle kinematics ``q' = (v cos theta, v sin theta, w)`` for poses ``q (..., 3)`` and
    inputs ``u = (v, w) (..., 2)``."""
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
    ex, ey = _into_frame(np.cos(q[..., 2]), np.sin(q[..., 2]), dx, dy)
    return np.stack([ex, ey, wrap_angle(q_r[..., 2] - q[..., 2])], axis=-1)


def tracking_error_single(q: np.ndarray, q_r: np.ndarray, out: np.ndarray) -> np.ndarray:
    """:func:`tracking_error` for one pose ``(3,)``, written into ``out (3,)`` (no temporaries)."""
    out[0], out[1] = _into_frame(math.cos(q[2]), math.sin(q[2]), q_r[0] - q[0], q_r[1] - q[1])
    d = math.remainder(q_r[2] - q[2], 2.0 * math.pi)  # in [-pi, pi]
    out[2] = math.pi if d == -math.pi else d
    return out


def error_rhs(p: np.ndarray, u: np.ndarray, v_r: np.ndarray, w_r: np.ndarray) -> np.ndarray:
    """Exact error dynamics (paper eq. 7).

    ``p' = (w ye - v + v_r cos the, -w xe + v_r sin the, w_r - w)`` for errors ``p (..., 3)``,
    inputs ``u = (v, w) (..., 2)`` and the reference twist ``v_r``, ``w_r``.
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

    At the reference (``p = 0``, ``u = (v_r, w_r)``) they reduce to docs/design.md §3's ``A_c``,
    ``B_c``.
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


def error_map_jacobians(
    p: np.ndarray,
    u: np.ndarray,
    motion: np.ndarray,
    dt: float,
    out: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    jacobians: bool = True,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """The exact sampled-data error map and its Jacobians, in closed form.

    The error is the reference pose seen from the robot, so after one sample it is
    ``(robot arc)^-1 ∘ p ∘ D`` in SE(2), where the robot holds ``u = (v, w)`` for ``dt`` s and the
    reference moves by its relative pose ``D = (dx, dy, dtheta)`` over the sample
    (:func:`qpmpc.model.stage.reference_motion`; for a reference holding ``(v_r, w_r)`` it is
    :func:`arc_displacement`). With ``phi = w dt`` and ``d(v, w)`` the robot's body-frame arc::

        r      = p_xy - d(v, w) + R(the) D_xy
        p+_xy  = R(-phi) r,        the+ = the + D_theta - phi          (heading *not* wrapped)

    Shapes: ``p (..., 3)``, ``u (..., 2)``, ``motion (..., 3)`` (broadcast). Returns
    ``F (..., 3)``, ``A = dF/dp (..., 3, 3)``, ``B = dF/du (..., 3, 2)``; ``A[..., 2] = (0, 0, 1)``
    and ``B[..., 2] = (0, -dt)``. ``out = (F, A, B)`` fills preallocated arrays;
    ``jacobians=False`` computes ``F`` only (``A``, ``B`` are then ``None``).
    """
    p = np.asarray(p, dtype=float)
    u = np.asarray(u, dtype=float)
    motion = np.asarray(motion, dtype=float)
    xe, ye, th = p[..., 0], p[..., 1], p[..., 2]
    v, w = u[..., 0], u[..., 1]
    batch = np.broadcast_shapes(p.shape[:-1], u.shape[:-1], motion.shape[:-1])
    F: np.ndarray
    A: np.ndarray | None
    B: np.ndarray | None
    if out is None:
        F = np.empty(batch + (3,))
        A = np.zeros(batch + (3, 3)) if jacobians else None
        B = np.zeros(batch + (3, 2)) if jacobians else None
    else:
        F, A, B = out
    phi = w * dt
    if A is None or B is None:  # the map only (error_map)
        s1, c1 = trig_factors(phi)[:2]
        F[..., 0], F[..., 1], F[..., 2] = _map_core(
            xe, ye, th, v, phi, motion[..., 0], motion[..., 1], motion[..., 2], dt, s1, c1,
            np.cos, np.sin,
        )[:3]  # fmt: skip
        return F, None, None
    A[..., 2, 2] = 1.0
    B[..., 2, 1] = -dt
    work = MapWork(batch)
    map_angles(work, w, th, dt)
    map_jacobians_into(
        np.stack([np.broadcast_to(xe, batch), np.broadcast_to(ye, batch)]),
        th,
        v * dt,
        (motion[..., 0], motion[..., 1], motion[..., 2]),
        dt,
        trig_factors(work.phi, (work.sp, work.cp)),
        map_views(F, A, B),
        work,
    )
    return F, A, B


def map_views(F: np.ndarray, A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, ...]:
    """The views of ``F (..., 3)``, ``A (..., 3, 3)``, ``B (..., 3, 2)`` that
    :func:`map_jacobians_into` writes, blocks with a leading axis of 2 (rows x, y): ``F_xy``,
    ``F_the``, ``A00``, ``A11``, ``A01``, ``A10``, ``A_xy,the``, ``B_xy,v``, ``B_xy,w``, and
    the columns ``(A00, A10)``, ``(A01, A11)`` that products with ``A`` read (the constant
    ``A22 = 1``, ``B21 = -dt`` and the zeros are the caller's)."""
    t = np.moveaxis
    return (
        t(F[..., :2], -1, 0),
        F[..., 2],
        A[..., 0, 0],
        A[..., 1, 1],
        A[..., 0, 1],
        A[..., 1, 0],
        t(A[..., :2, 2], -1, 0),
        t(B[..., :2, 0], -1, 0),
        t(B[..., :2, 1], -1, 0),
        t(A[..., :2, 0], -1, 0),
        t(A[..., :2, 1], -1, 0),
    )


class MapWork:
    """Scratch blocks of :func:`map_jacobians_into` for a batch shape, with their views, made
    once (a caller that linearizes every sample keeps one; a view costs as much as a small
    ufunc). ``ang (2, ...)``: ``(phi, the)``; ``rot (2, 2, ...)``: their ``(cos, sin)``, filled
    by :func:`map_angles`."""

    def __init__(self, batch: tuple[int, ...]) -> None:
        self.ang = np.empty((2,) + batch)
        self.rot = np.empty((2, 2) + batch)
        self.phi, self.th = self.ang[0, ...], self.ang[1, ...]
        self.cp, self.sp = self.rot[0, 0, ...], self.rot[0, 1, ...]
        self.cs_th = self.rot[1, ...]  # (cos the, sin the)
        self.ct, self.st = self.rot[1, 0, ...], self.rot[1, 1, ...]
        self.sc_th = self.cs_th[::-1]  # (sin the, cos the)
        V = np.empty((2, 3) + batch)  # rows x, y of r, dr/dthe, (s1, c1)
        T = np.empty((2, 3) + batch)  # the same turned by -phi; scratch before
        tmp = np.empty((3,) + batch)
        self.E = np.empty((2,) + batch)  # dr/dphi / (-v dt)
        self.V, self.T, self.tmp = V, T, tmp
        self.X, self.Y = V[0, ...], V[1, ...]
        self.r, self.r0, self.r1 = V[:, 0, ...], V[0, 0, ...], V[1, 0, ...]
        self.g0, self.g1 = V[0, 1, ...], V[1, 1, ...]
        self.sc, self.s1, self.c1 = V[:, 2, ...], V[0, 2, ...], V[1, 2, ...]
        self.T0, self.T1 = T[0, ...], T[1, ...]
        self.cm1, self.cm1_0, self.cm1_1 = T[0, 0:2, ...], T[0, 0, ...], T[0, 1, ...]
        self.tF, self.tA, self.tb = (T[:, i, ...] for i in range(3))
        self.f0, self.f1 = T[0, 0, ...], T[1, 0, ...]
        self.pair, self.pair0, self.pair1 = tmp[0:2, ...], tmp[0, ...], tmp[1, ...]
        self.E0, self.E1 = self.E[0, ...], self.E[1, ...]


def map_angles(work: MapWork, w: np.ndarray, th: np.ndarray, dt: float) -> None:
    """``work.ang = (w dt, the)`` and ``work.rot`` their ``(cos, sin)``: one call per function
    for both angles."""
    np.multiply(w, dt, out=work.phi)
    work.th[...] = th
    np.cos(work.ang, out=work.rot[:, 0])
    np.sin(work.ang, out=work.rot[:, 1])


def map_jacobians_into(
    pxy: np.ndarray,
    th: np.ndarray,
    vdt: np.ndarray,
    m_cols: tuple[np.ndarray, np.ndarray, np.ndarray],
    dt: float,
    trig: tuple[np.ndarray, ...],
    views: tuple[np.ndarray, ...],
    work: MapWork,
) -> None:
    """The map and Jacobians of :func:`error_map_jacobians`, written into the
    :func:`map_views` of ``F``, ``A``, ``B``.

    ``pxy (2, ...)``: the errors ``(xe, ye)``; ``th``, ``vdt = v dt`` ``(...)``; ``m_cols``:
    the motion's columns; ``trig``: :func:`trig_factors` of ``phi = w dt``; ``work``: its
    angles and their cosines and sines set (:func:`map_angles`). Quantities that take the
    same operation go through one ufunc call as a block (x and y rows, three vectors turned
    at once): the RTI step calls this every sample, where the calls, not the arithmetic, are
    the cost. Every element gets the operations, in the order, of the formulas in
    :func:`error_map_jacobians`'s docstring.
    """
    m0, m1, m2 = m_cols
    s1, c1, c2, s2 = trig
    k = work
    cp, sp = k.cp, k.sp
    Fxy, F2, a00, a11, a01, a10, Ath, Bv, Bw = views[:9]
    # r = p_xy - d(v, w) + R(the) D_xy and dr/dthe = R'(the) D_xy = (g0, g1).
    k.s1[...] = s1
    k.c1[...] = c1
    r = np.multiply(k.sc, vdt, out=k.r)
    np.subtract(pxy, r, out=r)
    cm0 = np.multiply(k.cs_th, m0, out=k.pair)  # (cos the m0, sin the m0)
    np.multiply(k.sc_th, m1, out=k.cm1)  # (sin the m1, cos the m1)
    r += cm0
    k.r0 -= k.cm1_0
    k.r1 += k.cm1_1
    np.subtract(k.pair0, k.cm1_0, out=k.g1)
    np.add(k.pair1, k.cm1_1, out=k.g0)
    np.negative(k.g0, out=k.g0)
    # Turned by -phi: (F_x, F_y), (A02, A12) and (b0, b1) = R(-phi) (s1, c1).
    np.multiply(k.X, cp, out=k.T0)
    k.T0 += np.multiply(k.Y, sp, out=k.tmp)
    np.multiply(k.Y, cp, out=k.T1)
    k.T1 -= np.multiply(k.X, sp, out=k.tmp)
    Fxy[...] = k.tF
    Ath[...] = k.tA
    np.multiply(k.tb, -dt, out=Bv)  # dr/dv = -dt (s1, c1)
    np.add(th, m2, out=F2)
    F2 -= k.phi
    a00[...] = cp
    a11[...] = cp
    a01[...] = sp
    np.negative(sp, out=a10)
    # dr/dphi = -v dt (s1', c1') with s1' = s2 - c1, c1' = s1 - c2.
    E = k.E
    np.subtract(s2, c1, out=k.E0)
    np.subtract(s1, c2, out=k.E1)
    E *= np.negative(vdt, out=k.pair0)
    ce = np.multiply(E, cp, out=k.pair)
    np.multiply(E, sp, out=k.r)  # (sp e0, sp e1): r is no longer needed
    ce0, ce1, se0, se1 = k.pair0, k.pair1, k.r0, k.r1
    ce0 += k.f1
    ce0 += se1
    ce1 -= se0
    ce1 -= k.f0
    np.multiply(ce, dt, out=Bw)


def _map_core(xe, ye, th, v, phi, m0, m1, m2, dt, s1, c1, cos, sin):
    """The exact error map of :func:`error_map_jacobians` on floats or arrays (``cos``, ``sin``:
    :mod:`math`'s or NumPy's; ``phi = w dt``, ``s1, c1`` its trig factors): ``F`` and the
    cosines and sines of ``phi`` and ``the`` (the Jacobians reuse them)."""
    ct, st = cos(th), sin(th)
    # r = p_xy - d(v, w) + R(the) D_xy
    r0 = xe - v * dt * s1 + ct * m0 - st * m1
    r1 = ye - v * dt * c1 + st * m0 + ct * m1
    cp, sp = cos(phi), sin(phi)
    f0, f1 = _into_frame(cp, sp, r0, r1)
    return f0, f1, th + m2 - phi, cp, sp, ct, st


def error_map(p: np.ndarray, u: np.ndarray, motion: np.ndarray, dt: float) -> np.ndarray:
    """The exact sampled-data error map of :func:`error_map_jacobians` (heading unwrapped)."""
    return error_map_jacobians(p, u, motion, dt, jacobians=False)[0]


def error_step(
    p: np.ndarray, u: np.ndarray, v_r: ArrayLike, w_r: ArrayLike, dt: float
) -> np.ndarray:
    """The exact error after ``dt`` s from ``p (..., 3)`` with ``u`` and the reference twist
    ``(v_r, w_r)`` held.

    :func:`error_map` with the reference moving on its arc; shapes broadcast over ``(...,)``;
    the heading error is wrapped.
    """
    motion = arc_displacement(np.asarray(v_r, dtype=float), np.asarray(w_r, dtype=float), dt)
    out = error_map(p, u, motion, dt)
    out[..., 2] = wrap_angle(out[..., 2])
    return out


def _scalar_trig(phi: float) -> tuple[float, float]:
    """Scalar ``(sin(phi)/phi, (1 - cos phi)/phi)``: :func:`trig_factors` without arrays."""
    if abs(phi) < SERIES_BELOW:
        p2 = phi * phi
        return _series_s1(p2), phi * _series_c2(p2)
    return math.sin(phi) / phi, (1.0 - math.cos(phi)) / phi


def rollout(p0: np.ndarray, inputs: np.ndarray, motion: np.ndarray, dt: float) -> np.ndarray:
    """Errors ``(N+1, 3)`` of :func:`error_map` iterated from ``p0 (3,)`` under ``inputs (N, 2)``
    with the reference motions ``motion (N, 3)`` (heading unwrapped).

    Sequential by nature, so written in scalar arithmetic (about ten times faster than ``N``
    calls of the vectorized map); tested equal to :func:`error_map`.
    """
    N = inputs.shape[0]
    X = np.empty((N + 1, 3))
    xe, ye, th = float(p0[0]), float(p0[1]), float(p0[2])
    X[0] = xe, ye, th
    for k in range(N):
        v, w = float(inputs[k, 0]), float(inputs[k, 1])
        m0, m1, m2 = float(motion[k, 0]), float(motion[k, 1]), float(motion[k, 2])
        phi = w * dt
        s1, c1 = _scalar_trig(phi)
        xe, ye, th = _map_core(xe, ye, th, v, phi, m0, m1, m2, dt, s1, c1, math.cos, math.sin)[:3]
        X[k + 1] = xe, ye, th
    return X

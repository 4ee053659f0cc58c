"""Linearization of the error dynamics around the reference and its exact ZOH (docs/design.md §3).

Decision variable ``du = (v - v_r, w - w_r)``; at ``p = 0`` the error dynamics linearize to
``A_c = [[0, w_r, 0], [-w_r, 0, v_r], [0, 0, 0]]``, ``B_c = [[-1, 0], [0, 0], [0, -1]]``.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from .models import trig_factors


def continuous_linearization(v_r: np.ndarray, w_r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(A_c, B_c)`` around the reference twist ``v_r`` [m/s], ``w_r`` [rad/s] (broadcast);
    shapes ``(..., 3, 3)`` and ``(..., 3, 2)``."""
    v_r, w_r = np.broadcast_arrays(np.asarray(v_r, float), np.asarray(w_r, float))
    A = np.zeros(v_r.shape + (3, 3))
    A[..., 0, 1] = w_r
    A[..., 1, 0] = -w_r
    A[..., 1, 2] = v_r
    B = np.zeros(v_r.shape + (3, 2))
    B[..., 0, 0] = -1.0
    B[..., 2, 1] = -1.0
    return A, B


def entry_views(A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, ...]:
    """Views of the entries of ``A_d (..., 3, 3)`` and ``B_d (..., 3, 2)`` that
    :func:`discretize_into` writes: ``A00 A01 A02 A10 A11 A12 B00 B01 B10 B11``."""
    return (
        A[..., 0, 0],
        A[..., 0, 1],
        A[..., 0, 2],
        A[..., 1, 0],
        A[..., 1, 1],
        A[..., 1, 2],
        B[..., 0, 0],
        B[..., 0, 1],
        B[..., 1, 0],
        B[..., 1, 1],
    )


def discretize_into(
    vdt: np.ndarray,
    phi: np.ndarray,
    dt: float,
    trig: tuple[np.ndarray, ...],
    views: tuple[np.ndarray, ...],
) -> None:
    """:func:`discretize_reference` into the :func:`entry_views` of preallocated ``A_d``,
    ``B_d`` (the constant entries ``A22 = 1``, ``B21 = -dt`` are the caller's), from
    ``vdt = v_r dt``, ``phi = w_r dt`` and the trig factors of ``phi``."""
    a00, a01, a02, a10, a11, a12, b00, b01, b10, b11 = views
    s1, c1, c2, s2 = trig
    np.multiply(phi, c1, out=a00)
    np.subtract(1.0, a00, out=a00)  # cos(phi) = 1 - phi c1
    np.multiply(phi, s1, out=a01)  # sin(phi) = phi s1
    np.multiply(vdt, c1, out=a02)
    np.negative(a01, out=a10)
    a11[...] = a00
    np.multiply(vdt, s1, out=a12)
    np.multiply(-dt, s1, out=b00)
    nvdt2 = vdt * -dt  # (v dt)(-dt), exactly -(v dt dt)
    np.multiply(nvdt2, s2, out=b01)
    np.multiply(dt, c1, out=b10)
    np.multiply(nvdt2, c2, out=b11)


def discretize_reference(
    v_r: np.ndarray,
    w_r: np.ndarray,
    dt: float,
    out: tuple[np.ndarray, np.ndarray] | None = None,
    trig: tuple[np.ndarray, ...] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretization of ``(A_c, B_c)`` in closed form, vectorized.

    ``v_r`` [m/s], ``w_r`` [rad/s]: arrays of shape ``(N,)`` (twist held over each sample);
    ``dt`` [s]. Returns ``A_d (N, 3, 3)`` and ``B_d (N, 3, 2)``; pass ``out`` to fill
    preallocated arrays in place (entries that are structurally zero are left untouched).
    ``trig``: :func:`~qpmpc.model.models.trig_factors` of ``w_r dt`` if the caller has them.
    """
    v_r = np.asarray(v_r, dtype=float)
    phi = np.asarray(w_r, dtype=float) * dt
    if out is None:
        A = np.zeros(phi.shape + (3, 3))
        B = np.zeros(phi.shape + (3, 2))
    else:
        A, B = out
    discretize_into(
        v_r * dt, phi, dt, trig_factors(phi) if trig is None else trig, entry_views(A, B)
    )
    A[..., 2, 2] = 1.0
    B[..., 2, 1] = -dt
    return A, B


def zoh_expm(
    A_c: np.ndarray, B_c: np.ndarray, dt: float, c_c: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Numerically exact ZOH over ``dt`` [s] of ``p' = A_c p + B_c u + c_c`` via the augmented
    matrix exponential.

    Shapes ``(..., n, n)``, ``(..., n, m)``, ``(..., n)``; returns ``(A_d, B_d, c_d)``. Used by the
    re-linearizing controller (where the Jacobians depend on the state) and as the independent
    check of :func:`discretize_reference`.
    """
    A_c = np.asarray(A_c, dtype=float)
    B_c = np.asarray(B_c, dtype=float)
    n, m = B_c.shape[-2], B_c.shape[-1]
    batch = A_c.shape[:-2]
    if c_c is None:
        c_c = np.zeros(batch + (n,))
    M = np.zeros(batch + (n + m + 1, n + m + 1))
    M[..., :n, :n] = A_c * dt
    M[..., :n, n : n + m] = B_c * dt
    M[..., :n, n + m] = np.asarray(c_c, dtype=float) * dt
    E = scipy.linalg.expm(M)  # batched over leading axes
    return E[..., :n, :n], E[..., :n, n : n + m], E[..., :n, n + m]

"""The verifier's own primitives, written independently of the set construction.

Owns what :mod:`qpmpc.terminal.verify` needs and deliberately does not import from the construction
(:mod:`qpmpc.terminal.geometry`, :mod:`qpmpc.terminal.certify`) or from :mod:`qpmpc.model.models`:
the
terminal law of docs/design.md §5, the sampled-data error map obtained by integrating the §2 error
ODE with RK4 on fine substeps, the vertices of ``{H p <= h}`` by enumerating triples of rows,
membership with its own tolerance, and uniform sampling by rejection from the bounding box (the
boundary by radial projection). A bug in the construction's shared helpers therefore cannot hide
itself from the verifier.
"""

from __future__ import annotations

import math
from itertools import combinations

import numpy as np

__all__ = [
    "MEMBER_RTOL",
    "RK4_MAX_STEP",
    "contains",
    "error_flow",
    "polytope_vertices",
    "sample_boundary_radial",
    "sample_interior_rejection",
    "terminal_law",
]

#: Relative tolerance of the verifier's membership test ``H p <= h (1 + tol)``.
MEMBER_RTOL = 1e-9

#: Largest RK4 substep [s] of :func:`error_flow`.
RK4_MAX_STEP = 0.01


def terminal_law(p: np.ndarray, K: np.ndarray, v_r, w_r) -> tuple[np.ndarray, np.ndarray]:
    """docs/design.md §5: ``u_e = K p``, ``v = v_r cos(the) - (Kp)_1``, ``w = w_r - (Kp)_2``.

    ``p (n, 3)``; returns commands ``u (n, 2)`` [m/s, rad/s] and ``u_e (n, 2)``.
    """
    ue = np.einsum("ij,nj->ni", np.asarray(K, float), p)
    u = np.empty_like(ue)
    u[:, 0] = v_r * np.cos(p[:, 2]) - ue[:, 0]
    u[:, 1] = w_r - ue[:, 1]
    return u, ue


def error_flow(
    p: np.ndarray,
    u: np.ndarray,
    v_r: float,
    w_r: float,
    dt: float,
    max_step: float = RK4_MAX_STEP,
) -> np.ndarray:
    """Error after holding ``u (n, 2)`` and the twist ``(v_r, w_r)`` for ``dt`` s from
    ``p (n, 3)``: RK4 of docs/design.md §2, ``xe' = w ye - v + v_r cos(the)``,
    ``ye' = -w xe + v_r sin(the)``, ``the' = w_r - w``, with ``ceil(dt / max_step)`` substeps.
    ``the`` is linear in time (exact); the result's heading is wrapped to ``(-pi, pi]``."""
    n = max(1, math.ceil(dt / max_step - 1e-9))
    hs = dt / n
    v, w = u[:, 0], u[:, 1]
    rate = w_r - w
    x, y, th0 = p[:, 0].copy(), p[:, 1].copy(), p[:, 2]

    def f(x, y, c, s):
        return w * y - v + v_r * c, -w * x + v_r * s

    c0, s0 = np.cos(th0), np.sin(th0)
    for k in range(n):
        tm, t1 = th0 + rate * ((k + 0.5) * hs), th0 + rate * ((k + 1) * hs)
        cm, sm, c1, s1 = np.cos(tm), np.sin(tm), np.cos(t1), np.sin(t1)
        a1, b1 = f(x, y, c0, s0)
        a2, b2 = f(x + 0.5 * hs * a1, y + 0.5 * hs * b1, cm, sm)
        a3, b3 = f(x + 0.5 * hs * a2, y + 0.5 * hs * b2, cm, sm)
        a4, b4 = f(x + hs * a3, y + hs * b3, c1, s1)
        x = x + hs / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        y = y + hs / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
        c0, s0 = c1, s1
    th = np.mod(th0 + rate * dt + math.pi, 2.0 * math.pi) - math.pi
    th = np.where(th == -math.pi, math.pi, th)
    return np.stack([x, y, th], axis=-1)


def contains(p: np.ndarray, H: np.ndarray, h: np.ndarray, rtol: float = MEMBER_RTOL) -> np.ndarray:
    """``H p <= h + rtol max|h|`` for ``p (..., 3)``: boolean ``(...)``."""
    return np.all(p @ H.T <= h + rtol * float(np.abs(h).max()), axis=-1)


def polytope_vertices(H: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Vertices ``(nv, 3)`` of a bounded ``{H p <= h}``: every triple of rows solved, kept if
    feasible, near-duplicates merged. Batched; ``C(m, 3)`` 3x3 solves."""
    H, h = np.asarray(H, float), np.asarray(h, float)
    idx = np.array(list(combinations(range(len(h)), 3)), dtype=int)
    A, b = H[idx], h[idx]
    ok = np.abs(np.linalg.det(A)) > 1e-12
    A, b = A[ok], b[ok]
    x = np.linalg.solve(A, b[..., None])[..., 0]
    x = x[np.all(x @ H.T <= h + 1e-9 * (1.0 + np.abs(h).max()), axis=1)]
    if len(x) < 4:
        raise ValueError("the polytope has fewer than four vertices (degenerate or unbounded)")
    key = np.round(x / max(float(np.abs(x).max()), 1e-300), 9)
    _, first = np.unique(key, axis=0, return_index=True)
    return x[np.sort(first)]


def sample_interior_rejection(
    H: np.ndarray, h: np.ndarray, V: np.ndarray, n: int, rng: np.random.Generator
) -> np.ndarray:
    """``n`` points uniform in ``{H p <= h}`` (vertices ``V``): rejection from the bounding
    box of ``V``."""
    lo, hi = V.min(axis=0), V.max(axis=0)
    out, have = [], 0
    for _ in range(10_000):
        batch = rng.uniform(lo, hi, size=(max(2 * n, 1000), 3))
        keep = batch[np.all(batch @ H.T <= h, axis=1)]
        out.append(keep)
        have += len(keep)
        if have >= n:
            return np.vstack(out)[:n]
    raise ValueError("rejection sampling found too few points in the polytope")


def sample_boundary_radial(
    H: np.ndarray, h: np.ndarray, V: np.ndarray, n: int, rng: np.random.Generator
) -> np.ndarray:
    """``n`` points on the boundary of ``{H p <= h}`` (origin inside): uniform points of the
    bounding box of ``V`` projected radially, ``p / max_i(H_i p / h_i)`` (every facet is hit,
    weighted by the solid angle it subtends; not uniform by area)."""
    lo, hi = V.min(axis=0), V.max(axis=0)
    p = rng.uniform(lo, hi, size=(n, 3))
    g = (p @ H.T / h).max(axis=1)
    return p[g > 0] / g[g > 0][:, None]

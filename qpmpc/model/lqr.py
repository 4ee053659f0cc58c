"""Discrete LQR on the reference linearization: gain ``K`` and cost matrix ``P_f``
(docs/design.md §5).

Convention: the LQR law is ``du = -K p``, i.e. ``u_e = K p`` (``v = v_r cos(the) - (Kp)_1``,
``w = w_r - (Kp)_2``); ``P_f`` solves the DARE with ``Qd = Q dt``, ``Rd = P dt`` so that
``p' P_f p`` is the infinite-horizon cost of the linear closed loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from ..core.errors import ConfigError
from .discretization import discretize_reference


@dataclass(frozen=True)
class LQRSolution:
    """LQR gain ``K (2, 3)``, DARE solution ``P_f (3, 3)``, and the linear model it was built on:
    ``A (3, 3)``, ``B (3, 2)`` at the twist ``v_r`` [m/s], ``w_r`` [rad/s]."""

    K: np.ndarray
    P_f: np.ndarray
    A: np.ndarray
    B: np.ndarray
    v_r: float
    w_r: float


def lqr_for_twist(
    v_r: float, w_r: float, dt: float, Q: np.ndarray, P: np.ndarray, v_floor: float = 0.0
) -> LQRSolution:
    """LQR for the reference twist ``(v_r, w_r)`` [m/s, rad/s] held with sample time ``dt`` [s]
    and the stage weights ``Q (3, 3)``, ``P (2, 2)`` (``Qd = Q dt``, ``Rd = P dt``).

    ``(A, B)`` is controllable only when ``(v_r, w_r) != (0, 0)``. ``v_floor`` > 0 replaces a
    slower ``v_r`` (used by fallbacks, which must produce *some* stabilizing law when the
    reference stops); with ``v_floor = 0`` a stopped reference raises :class:`ConfigError`.
    """
    v_eff = max(float(v_r), v_floor) if v_floor > 0 else float(v_r)
    A, B = discretize_reference(np.array([v_eff]), np.array([float(w_r)]), dt)
    A, B = A[0], B[0]
    Qd, Rd = np.asarray(Q, float) * dt, np.asarray(P, float) * dt
    try:
        S = scipy.linalg.solve_discrete_are(A, B, Qd, Rd)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ConfigError(
            f"LQR terminal ingredients do not exist for (v_r, w_r) = ({v_r:g}, {w_r:g}): the "
            f"linearization is not stabilizable ({exc})"
        ) from None
    S = 0.5 * (S + S.T)
    K = np.linalg.solve(Rd + B.T @ S @ B, B.T @ S @ A)
    if not np.all(np.isfinite(K)) or np.max(np.abs(np.linalg.eigvals(A - B @ K))) >= 1.0:
        raise ConfigError(
            f"LQR for (v_r, w_r) = ({v_r:g}, {w_r:g}) is not stabilizing; the reference is too "
            f"slow for a terminal law"
        )
    return LQRSolution(K=K, P_f=S, A=A, B=B, v_r=float(v_r), w_r=float(w_r))


def lqr_command(p: np.ndarray, K: np.ndarray, v_r: float, w_r: float) -> np.ndarray:
    """The command ``(v, w)`` (2,) of the LQR law ``u_e = K p`` for the error ``p (3,)``:
    ``v = v_r cos(the) - (Kp)_1``, ``w = w_r - (Kp)_2`` (not saturated)."""
    ue = K @ p
    return np.array([v_r * math.cos(p[2]) - ue[0], w_r - ue[1]])


class LQRCache:
    """Memoizes :func:`lqr_for_twist` on the twist rounded to ``resolution``.

    Time-varying references change the horizon-end twist every step; rounding to a grid bounds
    the number of DARE solves (a change of ``1e-4`` m/s alters ``P_f`` by far less than the QP
    tolerance).
    """

    def __init__(
        self,
        dt: float,
        Q: np.ndarray,
        P: np.ndarray,
        resolution: float = 1e-4,
        v_floor: float = 0.0,
        max_size: int = 4096,
    ) -> None:
        self.dt, self.Q, self.P = dt, np.asarray(Q), np.asarray(P)
        self.resolution = resolution
        self.v_floor = v_floor
        self.max_size = max_size
        self._cache: dict[tuple[int, int], LQRSolution] = {}
        self.misses = 0

    def get(self, v_r: float, w_r: float) -> LQRSolution:
        key = (round(v_r / self.resolution), round(w_r / self.resolution))
        sol = self._cache.get(key)
        if sol is None:
            self.misses += 1
            if len(self._cache) >= self.max_size:
                self._cache.clear()
            sol = lqr_for_twist(
                key[0] * self.resolution,
                key[1] * self.resolution,
                self.dt,
                self.Q,
                self.P,
                v_floor=self.v_floor,
            )
            self._cache[key] = sol
        return sol


@dataclass(frozen=True)
class GridLQR:
    """Interpolated LQR ingredients at one twist: gain ``K (2, 3)``, DARE cost ``P_f (3, 3)``
    (the fields :class:`LQRSolution` users read)."""

    K: np.ndarray
    P_f: np.ndarray
    v_r: float
    w_r: float


class LQRGrid:
    """:func:`lqr_for_twist` tabulated on a node grid and interpolated bilinearly.

    Nodes: ``n_v`` speeds geometric from ``v_floor`` to ``v_max`` (a slower ``v_r`` uses
    ``v_floor``, as :class:`LQRCache` does) times ``n_w`` turn rates ``w_j = v_floor sinh(y_j)``
    with ``y`` uniform on ``[0, asinh(w_max / v_floor)]`` (dense near ``w = 0``, where slow
    references need it); turn rates beyond ``w_max`` are clamped. The table covers ``w >= 0``:
    with ``mirror`` the values at ``-w`` are ``S_u K S`` and ``S P_f S`` (``S = diag(1, -1,
    -1)``, ``S_u = diag(1, -1)``; exact when ``S Q S = Q`` and ``S_u P S_u = P``); without, the
    ``w`` nodes are mirrored into ``[-w_max, w_max]`` (``2 n_w - 1`` of them) and no symmetry is
    used. Interpolation is in ``(ln v, asinh(w / v_floor))``; a convex combination of positive
    definite ``P_f`` stays positive definite. ``K_nodes (n_v, n_w', 2, 3)``, ``P_nodes (n_v,
    n_w', 3, 3)``; ``v_nodes``, ``w_nodes`` [m/s, rad/s].
    """

    def __init__(
        self,
        dt: float,
        Q: np.ndarray,
        P: np.ndarray,
        v_max: float,
        w_max: float,
        n_v: int = 12,
        n_w: int = 12,
        v_floor: float | None = None,
        mirror: bool = True,
    ) -> None:
        self.dt, self.Q, self.P = float(dt), np.asarray(Q, float), np.asarray(P, float)
        self.v_max, self.w_max = float(v_max), float(w_max)
        self.v_floor = 0.05 * self.v_max if v_floor is None else float(v_floor)
        if not (0 < self.v_floor < self.v_max) or n_v < 2 or n_w < 2:
            raise ConfigError("LQRGrid needs 0 < v_floor < v_max and at least 2 nodes per axis")
        self.mirror = bool(mirror)
        self.x_nodes = np.linspace(math.log(self.v_floor), math.log(self.v_max), n_v)
        y_max = math.asinh(self.w_max / self.v_floor)
        y = np.linspace(0.0, y_max, n_w)
        self.y_nodes = y if self.mirror else np.concatenate([-y[:0:-1], y])
        self.v_nodes = np.exp(self.x_nodes)
        self.w_nodes = self.v_floor * np.sinh(self.y_nodes)
        self.K_nodes = np.empty((n_v, len(self.y_nodes), 2, 3))
        self.P_nodes = np.empty((n_v, len(self.y_nodes), 3, 3))
        for a, v in enumerate(self.v_nodes):
            for b, w in enumerate(self.w_nodes):
                sol = lqr_for_twist(v, w, self.dt, self.Q, self.P)
                self.K_nodes[a, b], self.P_nodes[a, b] = sol.K, sol.P_f

    def _locate(self, x: float, nodes: np.ndarray) -> tuple[int, float]:
        """Interval index and weight of ``x`` on uniform ``nodes`` (clamped to the ends)."""
        step = nodes[1] - nodes[0]
        t = (x - nodes[0]) / step
        k = min(max(int(math.floor(t)), 0), len(nodes) - 2)
        return k, min(max(t - k, 0.0), 1.0)

    def get(self, v_r: float, w_r: float) -> GridLQR:
        """``K``, ``P_f`` at the twist ``(v_r, w_r)`` [m/s, rad/s], bilinear in the nodes."""
        v, w = float(v_r), float(w_r)
        flip = self.mirror and w < 0.0
        a, s = self._locate(math.log(min(max(v, self.v_floor), self.v_max)), self.x_nodes)
        wc = min(max(abs(w) if self.mirror else w, -self.w_max), self.w_max)
        b, t = self._locate(math.asinh(wc / self.v_floor), self.y_nodes)
        wts = ((1 - s) * (1 - t), (1 - s) * t, s * (1 - t), s * t)
        idx = ((a, b), (a, b + 1), (a + 1, b), (a + 1, b + 1))
        K = np.zeros_like(self.K_nodes[0, 0])
        Pf = np.zeros_like(self.P_nodes[0, 0])
        for c, i in zip(wts, idx, strict=True):
            K += c * self.K_nodes[i]
            Pf += c * self.P_nodes[i]
        if flip:
            S, Su = np.diag([1.0, -1.0, -1.0]), np.diag([1.0, -1.0])
            K, Pf = Su @ K @ S, S @ Pf @ S
        return GridLQR(K=K, P_f=0.5 * (Pf + Pf.T), v_r=v, w_r=w)

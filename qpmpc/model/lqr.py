"""Discrete LQR on the reference linearization: gain ``K`` and cost matrix ``P_f`` (design.md §5).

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

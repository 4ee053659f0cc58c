"""Reduced Euler–Lagrange model of a differential-drive robot (paper eq. 1-4, docs/design.md §6).

State ``(x, y, theta, v, w)`` [m, m, rad, m/s, rad/s]; velocities ``sigma = (v, w)``; wheel
torques ``tau = (tau_R, tau_L)`` [N m] (right wheel first, as in docs/design.md §6; the paper writes
``(tau_l, tau_r)``). The velocity dynamics are

``Mbar sigma' + Cbar(sigma) sigma + F(sigma) + tau_d(t) = Bbar tau``,

``Mbar = diag(m + 2 I_wy/r^2, I + 2 I_wy b^2/r^2)``, ``m = m_r + 2 m_w``,
``I = I_rz + m_r d^2 + 2 m_w b^2 + 2 I_wz``, ``Cbar = [[0, -m_r d w], [m_r d w, 0]]``,
``Bbar = (1/r) [[1, 1], [b, -b]]``, and the pose follows the kinematic sub-system (paper eq. 5).
Friction acts at the wheels (viscous + ``tanh``-smoothed Coulomb) and enters as
``F(sigma) = Bbar tau_f(phi')`` with wheel speeds ``phi'_R,L = (v +- b w)/r``. The disturbance
``tau_d`` is a generalized force on ``sigma`` [N, N m].

Two code paths: vectorized numpy functions (``(..., 2)`` / ``(..., 5)`` arrays; for analysis and
tests) and a scalar RK4 step (:meth:`DiffDriveDynamics.rk4_step`) for the 1 kHz inner loop, where
numpy's per-call overhead on 2-vectors would dominate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np

from ..core.errors import ConfigError
from ..core.validation import finite_number, integer, non_negative, positive


def _positive(name: str, value, allow_zero: bool = False) -> float:
    """``value`` as a finite float ``> 0`` (``>= 0`` with ``allow_zero``)."""
    return non_negative(name, value) if allow_zero else positive(name, value)


@dataclass(frozen=True)
class RobotParameters:
    """Physical parameters, named after the paper's Table 1 (plus ``m_w``, ``d`` and friction).

    Parameters
    ----------
    b : float
        Half the distance between the wheels [m].
    r : float
        Wheel radius [m].
    m_r : float
        Platform (chassis) mass [kg].
    I_rz : float
        Platform inertia about the vertical axis through its centre of mass [kg m^2].
    I_wz : float
        Inertia of each wheel about the vertical axis (through the wheel centre) [kg m^2].
    I_wy : float
        Inertia of each wheel about its axle (the paper's ``I_wv``) [kg m^2].
    m_w : float
        Mass of each wheel (with its motor) [kg].
    d : float
        Distance of the platform's centre of mass ahead of the wheel axle [m] (>= 0).
    viscous : float
        Viscous friction at each wheel [N m s/rad].
    coulomb : float
        Coulomb friction torque at each wheel [N m].
    coulomb_speed : float
        Wheel speed [rad/s] over which the Coulomb term is smoothed by ``tanh(phi'/coulomb_speed)``.

    Defaults are docs/design.md §6's plausible values (a ~11 kg indoor robot) with light friction.
    """

    b: float = 0.2
    r: float = 0.05
    m_r: float = 10.0
    I_rz: float = 0.5
    I_wz: float = 0.00125
    I_wy: float = 0.0025
    m_w: float = 0.5
    d: float = 0.05
    viscous: float = 0.002
    coulomb: float = 0.02
    coulomb_speed: float = 0.05

    def __post_init__(self) -> None:
        for f in fields(self):
            zero_ok = f.name in ("I_wz", "I_wy", "m_w", "d", "viscous", "coulomb")
            object.__setattr__(self, f.name, _positive(f.name, getattr(self, f.name), zero_ok))

    @property
    def mass(self) -> float:
        """Total mass ``m = m_r + 2 m_w`` [kg]."""
        return self.m_r + 2.0 * self.m_w

    @property
    def inertia(self) -> float:
        """Yaw inertia about the axle ``I = I_rz + m_r d^2 + 2 m_w b^2 + 2 I_wz`` [kg m^2]."""
        return self.I_rz + self.m_r * self.d**2 + 2.0 * self.m_w * self.b**2 + 2.0 * self.I_wz

    def mass_matrix(self) -> np.ndarray:
        """``Mbar (2, 2)`` = diag(m + 2 I_wy/r^2, I + 2 I_wy b^2/r^2) [kg, kg m^2]."""
        r2 = self.r**2
        return np.diag(
            [self.mass + 2.0 * self.I_wy / r2, self.inertia + 2.0 * self.I_wy * self.b**2 / r2]
        )

    def input_matrix(self) -> np.ndarray:
        """``Bbar (2, 2)``: generalized forces ``(F_v [N], F_w [N m]) = Bbar (tau_R, tau_L)``."""
        return np.array([[1.0, 1.0], [self.b, -self.b]]) / self.r

    def with_changes(self, **changes) -> RobotParameters:
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)


# ---------------------------------------------------------------------------------- disturbances
class Disturbance:
    """A generalized disturbance force ``tau_d(t) = (F_v [N], F_w [N m])`` on the velocity dynamics.

    :meth:`value` is vectorized over ``t (...)`` -> ``(..., 2)``; :meth:`pair` returns two floats
    for one time (the inner loop's fast path).
    """

    name = "disturbance"

    def value(self, t) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        out = np.empty(t.shape + (2,))
        for idx in np.ndindex(t.shape):
            out[idx] = self.pair(float(t[idx]))
        return out

    def pair(self, t: float) -> tuple[float, float]:
        raise NotImplementedError

    def describe(self) -> dict:
        """Plain-JSON description."""
        return {"kind": self.name}


def _pair(name: str, value) -> tuple[float, float]:
    try:
        arr = np.array(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ConfigError(
            f"{name} must be two numbers (F_v [N], F_w [N m]), got {value!r}"
        ) from None
    if arr.size == 1:
        arr = np.repeat(arr, 2)
    if arr.size != 2 or not np.all(np.isfinite(arr)):
        raise ConfigError(f"{name} must be two finite numbers (F_v [N], F_w [N m]), got {value!r}")
    return float(arr[0]), float(arr[1])


class NoDisturbance(Disturbance):
    """``tau_d = 0``."""

    name = "none"

    def value(self, t) -> np.ndarray:
        return np.zeros(np.shape(t) + (2,))

    def pair(self, t: float) -> tuple[float, float]:
        return 0.0, 0.0


class SinusoidalDisturbance(Disturbance):
    """The paper's disturbance ``tau_d = a sin(omega t + phase)`` (section 4: ``sin(0.1 t)``).

    ``amplitude = a = (a_v [N], a_w [N m])`` (default ``(2, 0.5)`` as in docs/design.md §6),
    ``omega`` [rad/s], ``phase`` [rad].
    """

    name = "sin"

    def __init__(self, amplitude=(2.0, 0.5), omega: float = 0.1, phase: float = 0.0) -> None:
        self.amplitude = _pair("amplitude", amplitude)
        self.omega = _positive("omega", omega)
        self.phase = finite_number("phase", phase)

    def value(self, t) -> np.ndarray:
        s = np.sin(self.omega * np.asarray(t, dtype=float) + self.phase)
        return s[..., None] * np.asarray(self.amplitude)

    def pair(self, t: float) -> tuple[float, float]:
        s = math.sin(self.omega * t + self.phase)
        return self.amplitude[0] * s, self.amplitude[1] * s

    def describe(self) -> dict:
        return {
            "kind": self.name,
            "amplitude": list(self.amplitude),
            "omega": self.omega,
            "phase": self.phase,
        }


class ConstantDisturbance(Disturbance):
    """A constant generalized force ``tau_d = (F_v [N], F_w [N m])``."""

    name = "constant"

    def __init__(self, value=(1.0, 0.25)) -> None:
        self.constant = _pair("value", value)

    def value(self, t) -> np.ndarray:
        return np.broadcast_to(np.asarray(self.constant), np.shape(t) + (2,)).copy()

    def pair(self, t: float) -> tuple[float, float]:
        return self.constant

    def describe(self) -> dict:
        return {"kind": self.name, "value": list(self.constant)}


class RandomBoundedDisturbance(Disturbance):
    """Seeded random disturbance bounded by ``|tau_d,i| <= bound_i``.

    Knot values are drawn uniformly in ``[-bound, bound]`` every ``interval`` s (from ``t = 0``)
    and linearly interpolated, so the signal is continuous (friendly to RK4) and bounded by
    construction. Knots are drawn in order from ``numpy.random.default_rng(seed)`` and extended on
    demand, so the signal depends only on ``(bound, interval, seed)``. Times before 0 use knot 0.
    """

    name = "random"

    def __init__(self, bound=(2.0, 0.5), interval: float = 0.5, seed: int = 0) -> None:
        self.bound = _pair("bound", bound)
        if min(self.bound) < 0:
            raise ConfigError(f"bound must be >= 0, got {bound!r}")
        self.interval = _positive("interval", interval)
        self.seed = integer("seed", seed)
        self._rng = np.random.default_rng(self.seed)
        self._knots = np.empty((0, 2))
        self._extend(64)

    def _extend(self, n: int) -> None:
        new = self._rng.uniform(-1.0, 1.0, size=(n, 2)) * np.asarray(self.bound)
        self._knots = np.concatenate([self._knots, new])

    def _ensure(self, t_max: float) -> None:
        need = int(math.floor(max(t_max, 0.0) / self.interval)) + 2
        while self._knots.shape[0] < need:
            self._extend(max(need - self._knots.shape[0], self._knots.shape[0]))

    def value(self, t) -> np.ndarray:
        t = np.maximum(np.asarray(t, dtype=float), 0.0)
        self._ensure(float(np.max(t)) if t.size else 0.0)
        s = t / self.interval
        i = np.floor(s).astype(np.int64)
        f = (s - i)[..., None]
        return (1.0 - f) * self._knots[i] + f * self._knots[i + 1]

    def pair(self, t: float) -> tuple[float, float]:
        s = max(t, 0.0) / self.interval
        i = int(s)
        if i + 1 >= self._knots.shape[0]:
            self._ensure(max(t, 0.0))
        f = s - i
        a, b = self._knots[i], self._knots[i + 1]
        return (1.0 - f) * a[0] + f * b[0], (1.0 - f) * a[1] + f * b[1]

    def describe(self) -> dict:
        return {
            "kind": self.name,
            "bound": list(self.bound),
            "interval": self.interval,
            "seed": self.seed,
        }


DISTURBANCES = ("sin", "constant", "random", "none")


def make_disturbance(kind: str = "sin", amplitude=(2.0, 0.5), seed: int = 0) -> Disturbance:
    """Disturbance by name: ``"sin"`` (``amplitude sin(0.1 t)``), ``"constant"`` (``amplitude``),
    ``"random"`` (bounded by ``amplitude``, seeded) or ``"none"``."""
    if kind == "sin":
        return SinusoidalDisturbance(amplitude)
    if kind == "constant":
        return ConstantDisturbance(amplitude)
    if kind == "random":
        return RandomBoundedDisturbance(amplitude, seed=seed)
    if kind == "none":
        return NoDisturbance()
    raise ConfigError(f"unknown disturbance {kind!r}; choose from {', '.join(DISTURBANCES)}")


# ---------------------------------------------------------------------------------- the model
class DiffDriveDynamics:
    """The robot: parameters, friction, disturbance; vectorized model and a scalar RK4 step.

    Parameters
    ----------
    params : RobotParameters
        Physical parameters (default: :class:`RobotParameters()`).
    disturbance : Disturbance
        Generalized disturbance ``tau_d(t)`` (default: none).
    """

    def __init__(
        self, params: RobotParameters | None = None, disturbance: Disturbance | None = None
    ) -> None:
        self.params = params if params is not None else RobotParameters()
        if not isinstance(self.params, RobotParameters):
            raise ConfigError(f"params must be RobotParameters, got {type(params).__name__}")
        self.disturbance = disturbance if disturbance is not None else NoDisturbance()
        if not isinstance(self.disturbance, Disturbance):
            raise ConfigError(
                f"disturbance must be a Disturbance, got {type(disturbance).__name__}"
            )
        p = self.params
        M = p.mass_matrix()
        self.M = M
        self.B = p.input_matrix()
        # Scalars for the fast path.
        self._inv_m, self._inv_j = 1.0 / M[0, 0], 1.0 / M[1, 1]
        self._mcd = p.m_r * p.d
        self._b, self._r = p.b, p.r
        self._fv, self._fc, self._fs = p.viscous, p.coulomb, p.coulomb_speed

    # ----------------------------------------------------------------- vectorized (numpy)
    def coriolis(self, sigma) -> np.ndarray:
        """``Cbar(sigma) (..., 2, 2) = [[0, -m_r d w], [m_r d w, 0]]``."""
        w = np.asarray(sigma, dtype=float)[..., 1]
        C = np.zeros(w.shape + (2, 2))
        C[..., 0, 1] = -self._mcd * w
        C[..., 1, 0] = self._mcd * w
        return C

    def wheel_speeds(self, sigma) -> np.ndarray:
        """Wheel angular speeds ``(phi'_R, phi'_L) = ((v + b w)/r, (v - b w)/r)``, ``(..., 2)``."""
        s = np.asarray(sigma, dtype=float)
        v, w = s[..., 0], s[..., 1]
        return np.stack([(v + self._b * w) / self._r, (v - self._b * w) / self._r], axis=-1)

    def wheel_friction(self, sigma) -> np.ndarray:
        """Friction torque at each wheel [N m], ``(..., 2)``: viscous + smoothed Coulomb."""
        ph = self.wheel_speeds(sigma)
        return self._fv * ph + self._fc * np.tanh(ph / self._fs)

    def friction(self, sigma) -> np.ndarray:
        """Generalized friction ``F(sigma) = Bbar tau_f`` [N, N m], ``(..., 2)``."""
        return self.wheel_friction(sigma) @ self.B.T

    def sigma_dot(self, sigma, tau, t) -> np.ndarray:
        """``sigma' = Mbar^-1 (Bbar tau - Cbar sigma - F - tau_d(t))``; shapes ``(..., 2)``."""
        s = np.asarray(sigma, dtype=float)
        tau = np.asarray(tau, dtype=float)
        cs = np.einsum("...ij,...j->...i", self.coriolis(s), s)
        rhs = tau @ self.B.T - cs - self.friction(s) - self.disturbance.value(t)
        return rhs / np.diag(self.M)

    def rhs(self, state, tau, t) -> np.ndarray:
        """State derivative ``(x', y', theta', v', w')``; ``state (..., 5)``, ``tau (..., 2)``."""
        z = np.asarray(state, dtype=float)
        th, v, w = z[..., 2], z[..., 3], z[..., 4]
        sd = self.sigma_dot(z[..., 3:5], tau, t)
        return np.concatenate([np.stack([v * np.cos(th), v * np.sin(th), w], axis=-1), sd], axis=-1)

    def kinetic_energy(self, sigma) -> np.ndarray:
        """``0.5 sigma' Mbar sigma`` [J], ``(...)``."""
        s = np.asarray(sigma, dtype=float)
        return 0.5 * (self.M[0, 0] * s[..., 0] ** 2 + self.M[1, 1] * s[..., 1] ** 2)

    # ----------------------------------------------------------------- scalar fast path
    def _accel(self, v: float, w: float, tR: float, tL: float, t: float) -> tuple[float, float]:
        b, r, fv, fc, fs = self._b, self._r, self._fv, self._fc, self._fs
        pR = (v + b * w) / r
        pL = (v - b * w) / r
        fR = fv * pR + fc * math.tanh(pR / fs)
        fL = fv * pL + fc * math.tanh(pL / fs)
        dv_, dw_ = self.disturbance.pair(t)
        cw = self._mcd * w
        av = ((tR + tL - fR - fL) / r + cw * w - dv_) * self._inv_m
        aw = (b * (tR - tL - fR + fL) / r - cw * v - dw_) * self._inv_j
        return av, aw

    def rk4_step(self, z: list, tR: float, tL: float, t: float, h: float) -> None:
        """Advance ``z = [x, y, theta, v, w]`` (a list, updated in place) by ``h`` s with the
        torques ``(tR, tL)`` [N m] held (classical RK4)."""
        x, y, th, v, w = z
        acc = self._accel
        h2 = 0.5 * h
        a1v, a1w = acc(v, w, tR, tL, t)
        k1x, k1y, k1t = v * math.cos(th), v * math.sin(th), w
        v2, w2, th2 = v + h2 * a1v, w + h2 * a1w, th + h2 * k1t
        a2v, a2w = acc(v2, w2, tR, tL, t + h2)
        k2x, k2y = v2 * math.cos(th2), v2 * math.sin(th2)
        v3, w3, th3 = v + h2 * a2v, w + h2 * a2w, th + h2 * w2
        a3v, a3w = acc(v3, w3, tR, tL, t + h2)
        k3x, k3y = v3 * math.cos(th3), v3 * math.sin(th3)
        v4, w4, th4 = v + h * a3v, w + h * a3w, th + h * w3
        a4v, a4w = acc(v4, w4, tR, tL, t + h)
        k4x, k4y = v4 * math.cos(th4), v4 * math.sin(th4)
        h6 = h / 6.0
        z[0] = x + h6 * (k1x + 2.0 * (k2x + k3x) + k4x)
        z[1] = y + h6 * (k1y + 2.0 * (k2y + k3y) + k4y)
        z[2] = th + h6 * (k1t + 2.0 * (w2 + w3) + w4)
        z[3] = v + h6 * (a1v + 2.0 * (a2v + a3v) + a4v)
        z[4] = w + h6 * (a1w + 2.0 * (a2w + a3w) + a4w)


__all__ = [
    "DISTURBANCES",
    "ConstantDisturbance",
    "DiffDriveDynamics",
    "Disturbance",
    "NoDisturbance",
    "RandomBoundedDisturbance",
    "RobotParameters",
    "SinusoidalDisturbance",
    "make_disturbance",
]

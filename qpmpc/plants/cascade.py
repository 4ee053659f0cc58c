"""The paper's cascade (its Figure 1) as a plant: outer ``(v, w)`` command -> inner torque loop ->
robot dynamics with the disturbance.

:class:`DynamicPlant` implements the plant interface of :func:`qpmpc.simulate`. Each outer sample
holds the command ``sigma_c = u`` for ``dt``; the inner law runs ``n = dt * inner_rate`` times
(the ratio must be an integer), each time measuring the exact ``sigma``, computing wheel torques
and holding them while the full state ``(x, y, theta, v, w)`` is integrated by classical RK4 with
``substeps`` steps per inner period. The command is a zero-order hold, so its derivative seen by
the inner law is 0 (the MPC supplies no command derivative).

Logged at the outer rate (JSON extras): ``velocity (K+1, 2)`` = actual ``(v, w)`` at the pose
times, ``torque (K, 2)`` = mean ``(tau_R, tau_L)`` over each hold [N m], ``torque_peak (K, 2)`` =
the largest ``|tau|`` per wheel in each hold. Metrics (after ``settle_time`` s from the start):
``max_velocity_tracking_error`` = max over holds of ``|sigma(t_{k+1}) - u_k|_2`` (the velocity
reached at the end of each hold against the command held during it, mixed units m/s and rad/s as
in docs/design.md §6), its components ``max_v_tracking_error``, ``max_w_tracking_error``, and
``max_velocity_tracking_error_inner`` (the same norm at every inner step, which includes the jump
right after each new command).
"""

from __future__ import annotations

import math
from dataclasses import asdict

import numpy as np

from ..core.errors import ConfigError, InputError
from ..core.validation import finite_array, integer, non_negative, positive
from .dynamics import (
    DiffDriveDynamics,
    Disturbance,
    RobotParameters,
    SinusoidalDisturbance,
    make_disturbance,
)
from .inner import make_inner


def whole_steps(dt: float, rate: float, what: str) -> int:
    """How many steps of a ``rate`` [Hz] loop make the outer period ``dt`` [s]; an
    :class:`~qpmpc.core.errors.InputError` unless that is a whole number >= 1."""
    n_f = dt * rate
    n = int(round(n_f))
    if n < 1 or abs(n_f - n) > 1e-6 * max(1.0, n_f):
        raise InputError(
            f"the outer period dt={dt:g} s must be a whole number of {what} periods "
            f"({what} rate {rate:g} Hz)"
        )
    return n


class _Growable:
    """A ``(n, width)`` float buffer with amortized appends (capacity doubles)."""

    def __init__(self, width: int, capacity: int = 1024) -> None:
        self.data = np.empty((capacity, width))
        self.n = 0

    def clear(self) -> None:
        self.n = 0

    def append(self, *vals: float) -> None:
        if self.n == self.data.shape[0]:
            self.data = np.concatenate([self.data, np.empty_like(self.data)])
        self.data[self.n] = vals
        self.n += 1

    def view(self) -> np.ndarray:
        return self.data[: self.n]


class DynamicPlant:
    """Robot dynamics under an inner torque loop, driven by the outer ``(v, w)`` command.

    Parameters
    ----------
    params : RobotParameters
        True robot (default :class:`~qpmpc.plants.dynamics.RobotParameters()`).
    disturbance : Disturbance
        Generalized disturbance; default the paper's ``(2, 0.5) sin(0.1 t)`` [N, N m].
    inner : {"smc", "pd"} or an inner controller
        Inner law; a name builds it on the default imperfect nominal model (0.8 m, 1.2 I).
    inner_rate : float
        Inner-loop rate [Hz] (default 1 kHz).
    substeps : int
        RK4 steps per inner period.
    sigma0 : (2,)
        Velocity ``(v, w)`` at reset (default: at rest).
    settle_time : float
        Transient excluded from the velocity-error metrics [s].
    """

    name = "dynamic"

    def __init__(
        self,
        params: RobotParameters | None = None,
        disturbance: Disturbance | None = None,
        inner="smc",
        inner_rate: float = 1000.0,
        substeps: int = 1,
        sigma0=(0.0, 0.0),
        settle_time: float = 2.0,
    ) -> None:
        self.params = params if params is not None else RobotParameters()
        disturbance = disturbance if disturbance is not None else SinusoidalDisturbance()
        self.dynamics = DiffDriveDynamics(self.params, disturbance)
        if isinstance(inner, str):
            inner = make_inner(inner, self.params)
        if not (hasattr(inner, "torque") and hasattr(inner, "reset")):
            raise ConfigError(f"inner must be 'smc', 'pd' or an inner controller, got {inner!r}")
        self.inner = inner
        self.inner_rate = positive("inner_rate [Hz]", inner_rate)
        self.substeps = integer("substeps", substeps, 1)
        s0 = finite_array("sigma0 (v, w)", sigma0, (2,))
        self.sigma0 = (float(s0[0]), float(s0[1]))
        self.settle_time = non_negative("settle_time", settle_time)
        self._vel = _Growable(2)
        self._tau = _Growable(2)
        self._peak = _Growable(2)
        self._cmd = _Growable(2)
        self._err_inner = _Growable(2)  # (t_end of hold, max inner error norm in the hold)
        self.reset(np.zeros(3))

    # ------------------------------------------------------------------ interface
    def reset(self, pose0: np.ndarray, t0: float = 0.0) -> None:
        """Start at ``pose0 (3,)`` with velocity ``sigma0`` at time ``t0`` [s]."""
        q = np.asarray(pose0, dtype=float)
        self.state = [float(q[0]), float(q[1]), float(q[2]), *self.sigma0]
        self.t0 = float(t0)
        self.inner.reset()
        for buf in (self._vel, self._tau, self._peak, self._cmd, self._err_inner):
            buf.clear()
        self._vel.append(*self.sigma0)
        self._pose = np.array(self.state[:3])

    def advance(self, u: np.ndarray, t: float, dt: float) -> np.ndarray:
        """Hold ``u = (v, w)`` over ``[t, t + dt)`` under the inner loop; return the pose (3,)."""
        n = whole_steps(dt, self.inner_rate, "inner")
        vc, wc = float(u[0]), float(u[1])
        h = dt / n
        m = self.substeps
        hs = h / m
        z = self.state
        torque = self.inner.torque
        step = self.dynamics.rk4_step
        sum_r = sum_l = peak_r = peak_l = 0.0
        err_max = 0.0
        isfinite = math.isfinite
        ti = t
        for i in range(n):
            v, w = z[3], z[4]
            ev, ew = v - vc, w - wc
            e2 = ev * ev + ew * ew
            if e2 > err_max:
                err_max = e2
            tR, tL = torque(v, w, vc, wc, 0.0, 0.0, h)
            ti = t + i * h
            if not (isfinite(tR) and isfinite(tL)):
                raise InputError(
                    f"the inner law gave a non-finite torque ({tR!r}, {tL!r}) N m at t={ti:g} s"
                )
            sum_r += tR
            sum_l += tL
            if abs(tR) > peak_r:
                peak_r = abs(tR)
            if abs(tL) > peak_l:
                peak_l = abs(tL)
            try:
                for j in range(m):
                    step(z, tR, tL, ti + j * hs, hs)
            except (ValueError, OverflowError):  # math.cos of an overflowed heading
                raise InputError(f"the robot state became non-finite at t={ti:g} s") from None
        if not all(isfinite(c) for c in z):
            raise InputError(f"the robot state became non-finite at t={t + dt:g} s")
        self._vel.append(z[3], z[4])
        self._tau.append(sum_r / n, sum_l / n)
        self._peak.append(peak_r, peak_l)
        self._cmd.append(vc, wc)
        self._err_inner.append(t + dt, math.sqrt(err_max))
        p = self._pose
        p[0], p[1], p[2] = z[0], z[1], z[2]
        return p.copy()

    @property
    def velocity(self) -> np.ndarray:
        """Current ``(v, w)`` [m/s, rad/s]."""
        return np.array(self.state[3:5])

    def log(self) -> dict:
        """Per-step arrays for the JSON: ``velocity (K+1, 2)``, ``torque (K, 2)``,
        ``torque_peak (K, 2)``; and ``dynamic_plant``: the settings (:meth:`describe`)."""
        return {
            "velocity": self._vel.view().copy(),
            "torque": self._tau.view().copy(),
            "torque_peak": self._peak.view().copy(),
            "dynamic_plant": self.describe(),
        }

    def velocity_errors(self) -> np.ndarray:
        """``sigma(t_{k+1}) - u_k`` for every hold ``k``, shape ``(K, 2)``."""
        return self._vel.view()[1:] - self._cmd.view()

    def metrics(self, t: np.ndarray, dt: float) -> dict:
        """Velocity-tracking metrics after ``settle_time`` (see the module docstring)."""
        K = self._cmd.n
        t_end = self.t0 + dt * np.arange(1, K + 1)
        keep = t_end > self.t0 + self.settle_time + 1e-12
        err = self.velocity_errors()[keep]
        inner = self._err_inner.view()[keep, 1]
        nan = float("nan")
        peak = self._peak.view()
        return {
            "max_velocity_tracking_error": float(np.hypot(err[:, 0], err[:, 1]).max())
            if err.size
            else nan,
            "max_v_tracking_error": float(np.abs(err[:, 0]).max()) if err.size else nan,
            "max_w_tracking_error": float(np.abs(err[:, 1]).max()) if err.size else nan,
            "max_velocity_tracking_error_inner": float(inner.max()) if inner.size else nan,
            "max_torque": float(peak.max()) if peak.size else nan,
        }

    def describe(self) -> dict:
        """Plain-JSON description of the plant's settings."""
        nm = self.inner.nominal
        return {
            "params": asdict(self.params),
            "disturbance": self.dynamics.disturbance.describe(),
            "inner": self.inner.describe(),
            "nominal": {"m_v": nm.m_v, "m_w": nm.m_w, "c": nm.c, "b": nm.b, "r": nm.r},
            "inner_rate": self.inner_rate,
            "substeps": self.substeps,
            "sigma0": list(self.sigma0),
            "settle_time": self.settle_time,
        }


def build_dynamic_plant(options: dict | None = None) -> DynamicPlant:
    """The plant registered as ``PLANTS["dynamic"]``; ``options`` keys (all optional):
    ``disturbance`` (``"sin"``, ``"constant"``, ``"random"``, ``"none"``), ``amplitude``
    ``(2,)`` [N, N m], ``seed``, ``inner`` (``"smc"``, ``"pd"``), ``inner_rate`` [Hz],
    ``model_error`` ``(mass_scale, inertia_scale)`` of the nominal model, ``tau_max`` [N m]."""
    o = dict(options or {})
    unknown = set(o) - {
        "disturbance",
        "amplitude",
        "seed",
        "inner",
        "inner_rate",
        "model_error",
        "tau_max",
        "params",
    }
    if unknown:
        raise ConfigError(f"unknown dynamic-plant options: {', '.join(sorted(unknown))}")
    params = o.get("params") or RobotParameters()
    dist = make_disturbance(
        o.get("disturbance", "sin"), o.get("amplitude", (2.0, 0.5)), o.get("seed", 0)
    )
    ms, js = o.get("model_error", (0.8, 1.2))
    inner = make_inner(
        o.get("inner", "smc"),
        params,
        mass_scale=ms,
        inertia_scale=js,
        tau_max=o.get("tau_max", 1.5),
    )
    return DynamicPlant(params, dist, inner, inner_rate=o.get("inner_rate", 1000.0))


__all__ = ["DynamicPlant", "build_dynamic_plant"]

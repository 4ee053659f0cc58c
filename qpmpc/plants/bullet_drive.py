"""The Husky's motor drives: what turns the outer ``(v, w)`` command into wheel-motor settings at
every physics step, within what a real Husky's drives can do.

Both drives end in Bullet's ``VELOCITY_CONTROL`` motors, which apply *at most* a force limit to
reach a target wheel speed (a motor driver with a current limit and a speed loop):

* :class:`VelocityDrive` (``actuation="velocity"``): the calibrated feed-forward (the inverse of
  the measured yaw-rate map, i.e. the effective track) plus a PI loop on the measured body
  twist gives per-side wheel-speed targets; the targets are slew-limited to
  ``DriveLimits.wheel_accel_max`` (the drives' acceleration limit) and clipped to
  ``DriveLimits.wheel_speed_max`` (the Husky's top speed); the motors get ``tau_max``.
* :class:`TorqueDrive` (``actuation="torque"``): the paper's inner torque law
  (:mod:`qpmpc.plants.inner`) gives the side torques; each wheel's motor applies half of its
  side's torque (force limit ``|tau| / 2``) towards a *speed cap* in the torque's direction:
  the top speed, or (``DriveLimits.slip_max`` set: traction control) the ground speed under
  the side plus ``slip_max + slip_gain |u|``. Below the cap the motor applies exactly the law's
  torque; at the cap it applies what holds the wheel there, so a wheel cannot run away.

Units: wheel speeds [rad/s], rim and ground speeds [m/s], torques [N m].
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from ..core.validation import non_negative, positive
from .inner import ComputedTorquePD, NominalModel, SlidingModeInner


@dataclass(frozen=True)
class DriveLimits:
    """What the Husky's drives allow.

    ``wheel_speed_max`` [m/s]: largest rim speed (the Husky's top speed, ~1 m/s);
    ``wheel_accel_max`` [m/s^2]: largest rim acceleration of the velocity-mode targets (a
    drive ramp: without it the PI loop's targets jump at every physics step and the motors ride
    their torque limit); ``slip_max`` [m/s] (None: off, the default) and ``slip_gain`` [-]:
    torque mode's traction control lets a rim run at most ``slip_max + slip_gain |u|`` faster
    than the ground under it moves (``u`` [m/s]).
    """

    wheel_speed_max: float = 1.0
    wheel_accel_max: float = 25.0
    slip_max: float | None = None
    slip_gain: float = 0.5

    def __post_init__(self) -> None:
        positive("wheel_speed_max", self.wheel_speed_max)
        positive("wheel_accel_max", self.wheel_accel_max)
        if self.slip_max is not None:
            non_negative("slip_max", self.slip_max)
        non_negative("slip_gain", self.slip_gain)

    def describe(self) -> dict:
        return asdict(self)


def side_ground_speeds(v: float, w: float, b: float) -> tuple[float, float]:
    """Longitudinal ground speeds ``(u_R, u_L)`` [m/s] of the body over the right and left
    wheels for body twist ``(v, w)`` and half track ``b`` [m]."""
    return v + b * w, v - b * w


class VelocityDrive:
    """Wheel-speed targets from the command ``(vc, wc)`` and the measured twist ``(v, w)``.

    ``calibration`` (:class:`~qpmpc.plants.bullet_calibration.BulletCalibration`), half track
    ``b`` and wheel radius ``r`` [m], physics step ``h`` [s], PI ``bandwidth`` [rad/s] (0: no
    PI), ``feedforward`` (False: the differential-drive formula with the URDF track),
    ``limits`` (:class:`DriveLimits`).
    """

    def __init__(
        self,
        calibration,
        b: float,
        r: float,
        h: float,
        bandwidth: float,
        feedforward: bool,
        limits: DriveLimits,
    ) -> None:
        self.cal, self.b, self.r, self.h = calibration, b, r, h
        self.bandwidth, self.feedforward, self.limits = bandwidth, feedforward, limits
        # PI tuned on first-order lags (IMC: kp = T * bw / K, ki = bw); the yaw channel's static
        # gain K from the PI's output (a differential-drive yaw command) to the yaw rate is
        # 1 / effective_track_scale (0.4: the wheels scrub), the speed channel's ~1
        self.kp_v = max(calibration.lag_v, h) * bandwidth
        scale = calibration.effective_track_scale if feedforward else 1.0
        self.kp_w = max(calibration.lag_w, h) * bandwidth * scale
        self.ki = bandwidth
        self.w_top = limits.wheel_speed_max / r
        self.dw_max = limits.wheel_accel_max / r * h
        self.reset()

    def reset(self) -> None:
        """Zero the PI integrals and the previous targets (the robot at rest)."""
        self.iv = self.iw = 0.0
        self.target = [0.0, 0.0]  # (right, left) [rad/s]

    def hold(self, vc: float, wc: float) -> None:
        """Start a hold of the command ``(vc, wc)``: its feed-forward."""
        self.vc, self.wc = vc, wc
        if self.feedforward:
            self.ff_v, self.ff_w = vc / self.cal.speed_gain, self.cal.yaw_feedforward(vc, wc)
        else:
            self.ff_v, self.ff_w = vc, wc

    def step(self, v: float, w: float) -> tuple[float, float]:
        """Targets ``(w_R, w_L)`` [rad/s] for the measured twist ``(v, w)`` of this step."""
        ev, ew = self.vc - v, self.wc - w
        vt = self.ff_v + self.kp_v * ev + self.ki * self.iv
        wt = self.ff_w + self.kp_w * ew + self.ki * self.iw
        raw = ((vt + self.b * wt) / self.r, (vt - self.b * wt) / self.r)
        top, dmax = self.w_top, self.dw_max
        saturated = False
        for i in (0, 1):
            x = raw[i]
            if x > top or x < -top:
                x = math.copysign(top, x)
                saturated = True
            prev = self.target[i]  # the ramp: a rate limit, short-lived (no windup guard)
            self.target[i] = min(max(x, prev - dmax), prev + dmax)
        if not saturated:  # anti-windup: no integration while a target is at the top speed
            self.iv += self.h * ev
            self.iw += self.h * ew
        return self.target[0], self.target[1]


class TorqueDrive:
    """Side torques of the inner law, applied under a speed cap (traction control).

    ``inner``: an inner law of :mod:`qpmpc.plants.inner` (side torques ``(tau_R, tau_L)``);
    ``b``, ``r`` [m]; ``limits``: :class:`DriveLimits`.
    """

    def __init__(self, inner, b: float, r: float, limits: DriveLimits) -> None:
        self.inner, self.b, self.r, self.limits = inner, b, r, limits
        self.w_top = limits.wheel_speed_max / r

    def reset(self) -> None:
        self.inner.reset()

    def hold(self, vc: float, wc: float) -> None:
        self.vc, self.wc = vc, wc

    def step(self, v: float, w: float, h: float) -> tuple[float, float, float, float]:
        """``(tau_R, tau_L, cap_R, cap_L)``: the law's side torques [N m] and the wheel-speed
        caps [rad/s] the motors drive towards with them."""
        tR, tL = self.inner.torque(v, w, self.vc, self.wc, 0.0, 0.0, h)
        lim, top = self.limits, self.w_top
        if lim.slip_max is None:
            return tR, tL, math.copysign(top, tR), math.copysign(top, tL)
        caps = []
        for tau, u in zip((tR, tL), side_ground_speeds(v, w, self.b), strict=True):
            allowed = lim.slip_max + lim.slip_gain * abs(u)
            cap = (u + math.copysign(allowed, tau)) / self.r
            caps.append(min(max(cap, -top), top))
        return tR, tL, caps[0], caps[1]


__all__ = [
    "KD_STEP_GAIN",
    "DriveLimits",
    "TorqueDrive",
    "VelocityDrive",
    "side_ground_speeds",
    "torque_gain",
    "torque_law",
]


#: Torque-mode inner gains, scaled by the nominal inertia: ``Lambda`` [1/s] and ``K_D / Mhat``
#: [1/s] (the twist loop's bandwidth), the latter at most ``KD_STEP_GAIN`` times the physics rate
#: (the discrete loop's gain per physics step ``h K_D / Mhat``; it diverges at 2).
_LAM, _KD = 10.0, 120.0
KD_STEP_GAIN = 0.5


def torque_gain(physics_rate: float) -> float:
    """The torque law's ``K_D / Mhat`` [1/s] at ``physics_rate`` [Hz]: 120 /s, at most
    ``KD_STEP_GAIN * physics_rate`` (measured on figure8, circle, a CSV, an S-curve: 30 /s left
    the twist loop too slow to hold the commanded twist through the lobes' stick-slip)."""
    return min(_KD, KD_STEP_GAIN * physics_rate)


def torque_law(
    geometry,
    n_wheels: int,
    model_error: tuple[float, float],
    kind: str,
    tau_max: float,
    physics_rate: float = 240.0,
) -> SlidingModeInner | ComputedTorquePD:
    """The torque mode's inner law on the URDF's nominal model (``geometry``: the world's,
    ``n_wheels`` wheels) with ``model_error = (mass, inertia)`` scales: ``"smc"`` (switching gain
    5 % of m g) or the computed-torque PD with the same linear part; ``tau_max`` [N m] per wheel;
    ``physics_rate`` [Hz] the rate the law runs at (:func:`torque_gain`)."""
    g, (ms, js) = geometry, model_error
    nominal = NominalModel(
        m_v=ms * (g.mass + n_wheels * g.wheel_inertia / g.wheel_radius**2),
        m_w=js * (g.yaw_inertia + n_wheels * g.wheel_inertia * g.half_track**2 / g.wheel_radius**2),
        c=0.0,
        b=g.half_track,
        r=g.wheel_radius,
    )
    side_max, m_v, m_w = tau_max * len(g.left), nominal.m_v, nominal.m_w
    kd = torque_gain(physics_rate)
    if kind == "smc":
        ks = 0.05 * g.mass * 9.81
        return SlidingModeInner(
            nominal,
            Lambda=(_LAM, _LAM),
            K_D=(kd * m_v, kd * m_w),
            K_S=(ks, ks * g.half_track),
            phi=0.02,
            tau_max=side_max,
        )
    return ComputedTorquePD(
        nominal,
        K_d=(m_v * (_LAM + kd), m_w * (_LAM + kd)),
        K_p=(kd * _LAM * m_v, kd * _LAM * m_w),
        tau_max=side_max,
    )

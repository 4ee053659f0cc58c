"""What a Husky run records: per-sample and per-hold arrays, and the plant's metrics.

Arrays (JSON extras of :class:`~qpmpc.plants.bullet.BulletPlant`, outer rate):

* ``velocity (K+1, 2)`` measured ``(v, w)``; ``wheel_speed (K+1, 2)`` mean (right, left) wheel
  speeds [rad/s]; ``slip (K+1,)`` lateral velocity of the tracked point [m/s];
  ``true_pose (K+1, 3)`` the tracked point's pose without measurement noise; ``base_pose
  (K+1, 3)`` the base origin's pose (the robot's centre);
* per hold: ``torque (K, 2)`` mean side torques ``(tau_R, tau_L)`` [N m] and ``torque_peak
  (K, 2)`` their largest magnitude; ``wheel_torque_peak (K, 2)`` the largest single-wheel
  ``|tau|`` per side; ``torque_at_limit (K,)`` some wheel reached ``LIMIT_FRACTION tau_max``;
  ``rim_speed_peak (K,)`` the largest ``|r omega|`` of any wheel [m/s]; ``wheel_slip_peak (K,)``
  the largest ``|r omega_i - u_i|`` (rim against the ground speed of the body over the wheel);
  ``wheel_spin (K,)`` the wheels spun: the hold's mean of the largest excess of that slip over
  ``SPIN_SLACK + SPIN_GAIN |u_i|`` is > 0.

Metrics after the settle time: ``max_slip``, ``rms_slip``, ``max_velocity_tracking_error``,
``max_torque`` (per side) and ``max_wheel_torque`` (one wheel; both over the whole run),
``torque_limit_fraction`` (holds at the limit),
``max_rim_speed``, ``max_wheel_slip``, ``wheel_spin_fraction``.
"""

from __future__ import annotations

import numpy as np

from .cascade import _Growable

#: The points a reference can describe on the Husky.
REFERENCE_POINTS = ("base", "tracked")
#: A wheel torque at or above this fraction of ``tau_max`` counts as at the limit.
LIMIT_FRACTION = 0.99
#: Wheel spin: a rim running more than ``SPIN_SLACK + SPIN_GAIN |u|`` [m/s] away from the ground
#: speed ``u`` of the body over it (the bound of issue 19, fixed: not the drive's own cap).
SPIN_SLACK, SPIN_GAIN = 0.2, 0.5


class HoldAccumulator:
    """Sums and peaks over the physics steps of one hold."""

    def __init__(self, tau_max: float) -> None:
        self.tau_lim = LIMIT_FRACTION * tau_max
        self.n = 0
        self.sum_r = self.sum_l = self.peak_r = self.peak_l = 0.0
        self.wpeak_r = self.wpeak_l = self.rim = self.slip = self.excess = 0.0
        self.at_limit = False

    def step(self, states, sign, geometry, u_r: float, u_l: float) -> None:
        """Add one physics step: the wheels' joint ``states`` (speed ``[1]``, applied torque
        ``[3]``), their side ``sign`` (+1 left), the ground speeds ``u_r``, ``u_l`` [m/s]."""
        r = geometry.wheel_radius
        tr = tl = 0.0
        worst = -np.inf
        for s, sg in zip(states, sign, strict=True):
            tau, rim = s[3], r * s[1]
            u = u_l if sg > 0 else u_r
            if sg > 0:
                tl += tau
                self.wpeak_l = max(self.wpeak_l, abs(tau))
            else:
                tr += tau
                self.wpeak_r = max(self.wpeak_r, abs(tau))
            slip = abs(rim - u)
            self.rim = max(self.rim, abs(rim))
            self.slip = max(self.slip, slip)
            worst = max(worst, slip - (SPIN_SLACK + SPIN_GAIN * abs(u)))
            if abs(tau) >= self.tau_lim:
                self.at_limit = True
        self.sum_r += tr
        self.sum_l += tl
        self.peak_r, self.peak_l = max(self.peak_r, abs(tr)), max(self.peak_l, abs(tl))
        self.excess += worst
        self.n += 1


class PlantLog:
    """The growable buffers of a run and the metrics computed from them."""

    def __init__(self) -> None:
        self.vel, self.wheel, self.slip = _Growable(2), _Growable(2), _Growable(1)
        self.true, self.base = _Growable(3), _Growable(3)
        self.tau, self.peak, self.wpeak, self.cmd = (_Growable(2) for _ in range(4))
        self.hold = _Growable(4)  # at_limit, rim peak, slip peak, spin

    def clear(self) -> None:
        for buf in vars(self).values():
            buf.clear()

    def pose_row(self, x, y, th, v, w, vl, xb, yb, wr, wl) -> None:
        """One sample: tracked point ``(x, y, th)``, twist ``(v, w)``, its lateral slip ``vl``,
        base ``(xb, yb)``, mean wheel speeds ``(wr, wl)``."""
        self.vel.append(v, w)
        self.wheel.append(wr, wl)
        self.slip.append(vl)
        self.true.append(x, y, th)
        self.base.append(xb, yb, th)

    def start_hold(self, tau_max: float) -> HoldAccumulator:
        return HoldAccumulator(tau_max)

    def end_hold(self, acc: HoldAccumulator, vc: float, wc: float) -> None:
        n = max(acc.n, 1)
        self.tau.append(acc.sum_r / n, acc.sum_l / n)
        self.peak.append(acc.peak_r, acc.peak_l)
        self.wpeak.append(acc.wpeak_r, acc.wpeak_l)
        self.cmd.append(vc, wc)
        self.hold.append(float(acc.at_limit), acc.rim, acc.slip, float(acc.excess / n > 0.0))

    def arrays(self) -> dict:
        """The JSON arrays (see the module docstring)."""
        hold = self.hold.view()
        return {
            "velocity": self.vel.view().copy(),
            "wheel_speed": self.wheel.view().copy(),
            "torque": self.tau.view().copy(),
            "torque_peak": self.peak.view().copy(),
            "wheel_torque_peak": self.wpeak.view().copy(),
            "torque_at_limit": hold[:, 0] > 0.5,
            "rim_speed_peak": hold[:, 1].copy(),
            "wheel_slip_peak": hold[:, 2].copy(),
            "wheel_spin": hold[:, 3] > 0.5,
            "slip": self.slip.view()[:, 0].copy(),
            "true_pose": self.true.view().copy(),
            "base_pose": self.base.view().copy(),
        }

    def metrics(self, t0: float, dt: float, settle: float) -> dict:
        """The plant's metrics over the holds that end after ``t0 + settle`` [s]."""
        K = self.cmd.n
        keep = t0 + dt * np.arange(1, K + 1) > t0 + settle + 1e-12
        err = (self.vel.view()[1:] - self.cmd.view())[keep]
        slip = np.abs(self.slip.view()[1:, 0][keep])
        peak, hold = self.peak.view(), self.hold.view()[keep]
        nan = float("nan")

        def stat(a, f):
            return float(f(a)) if a.size else nan

        return {
            "max_slip": stat(slip, np.max),
            "rms_slip": stat(slip, lambda a: np.sqrt(np.mean(a**2))),
            "max_velocity_tracking_error": stat(np.hypot(err[:, 0], err[:, 1]), np.max),
            "max_torque": stat(peak, np.max),
            "max_wheel_torque": stat(self.wpeak.view(), np.max),
            "torque_limit_fraction": stat(hold[:, 0], np.mean),
            "max_rim_speed": stat(hold[:, 1], np.max),
            "max_wheel_slip": stat(hold[:, 2], np.max),
            "wheel_spin_fraction": stat(hold[:, 3], np.mean),
        }


__all__ = [
    "LIMIT_FRACTION",
    "REFERENCE_POINTS",
    "SPIN_GAIN",
    "SPIN_SLACK",
    "HoldAccumulator",
    "PlantLog",
]

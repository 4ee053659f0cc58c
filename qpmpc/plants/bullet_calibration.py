"""Identify what the tracking controller needs from a skid-steer robot in PyBullet.

A skid-steer robot does not turn like a differential drive: its wheels scrub sideways, so a
given left/right speed difference yields much less yaw rate than ``r (w_R - w_L) / (2 b)``
(less and less for small differences: the lateral friction acts like a dead zone), and the body
slides sideways while turning, so no body point moves like the unicycle unless it is chosen at
the instantaneous centre of rotation's longitudinal position. :func:`calibrate` runs a short
open-loop experiment on the robot itself and returns a :class:`BulletCalibration`:

* ``yaw_table``: the mean yaw rate reached for a grid of wheel-speed differences at a few
  forward speeds (mean over the second half of each hold: under constant wheel targets the yaw
  rate of a skid-steer robot does not settle, it stick-slips). Its inverse is the inner loop's
  feed-forward, i.e. the *effective track* as a function of the operating point
  (``effective_track_scale``: its value at the grid's middle point);
* ``ref_offset``: the body x [m] whose lateral velocity is smallest in the least-squares sense
  over the open-loop turns (``-sum(v_y w) / sum(w^2)``); the plant identifies it again under
  its own closed inner loop (:class:`~qpmpc.plants.bullet.BulletPlant`), which is what it uses;
* ``lag_v``, ``lag_w``: 63 % rise times [s] of the forward speed and yaw rate after a step of the
  wheel-speed targets (they set the proportional gains of the inner PI loop).
"""

from __future__ import annotations

import functools
import math
from dataclasses import asdict, dataclass

import numpy as np

from .bullet_world import BulletWorld, yaw_of

#: Forward speeds [m/s] and yaw-rate commands of the differential-drive map [rad/s] of the grid.
CAL_SPEEDS = (0.0, 0.25, 0.5)
CAL_YAW = (0.1, 0.25, 0.5, 0.8, 1.2, 1.8, 2.6, 3.6)


@dataclass(frozen=True)
class BulletCalibration:
    """Result of :func:`calibrate` (plain data; stored in the plant's JSON description).

    ``speeds (S,)`` [m/s], ``yaw_cmd (Y,)`` [rad/s] (the differential-drive yaw rate of the
    wheel targets, geometric track), ``yaw_table (S, Y)`` [rad/s] measured steady yaw rate,
    ``speed_gain``: measured / commanded forward speed at ``w = 0``, ``ref_offset`` [m],
    ``lag_v``, ``lag_w`` [s], ``physics_rate`` [Hz], ``tau_max`` [N m], and the world it was
    measured in: ``friction`` (None: the plane's own) and ``mass_scale``.
    """

    speeds: tuple[float, ...]
    yaw_cmd: tuple[float, ...]
    yaw_table: tuple[tuple[float, ...], ...]
    speed_gain: float
    ref_offset: float
    lag_v: float
    lag_w: float
    physics_rate: float
    tau_max: float
    friction: float | None = None
    mass_scale: float = 1.0

    @property
    def effective_track_scale(self) -> float:
        """Effective / geometric track at the grid's middle point (a summary figure)."""
        i, j = len(self.speeds) // 2, len(self.yaw_cmd) // 2
        return float(self.yaw_cmd[j] / max(self.yaw_table[i][j], 1e-9))

    def yaw_feedforward(self, v: float, w: float) -> float:
        """Differential-drive yaw command [rad/s] that makes the robot turn at ``w`` [rad/s] at
        forward speed ``v`` [m/s] (inverse of the table, interpolated; linear beyond it)."""
        s = np.asarray(self.speeds)
        av = min(max(abs(v), s[0]), s[-1])
        k = int(np.clip(np.searchsorted(s, av) - 1, 0, len(s) - 2))
        f = (av - s[k]) / (s[k + 1] - s[k])
        row = (1 - f) * np.asarray(self.yaw_table[k]) + f * np.asarray(self.yaw_table[k + 1])
        row = np.maximum.accumulate(np.maximum(row, 1e-6))  # monotone for the inverse
        cmd = np.asarray(self.yaw_cmd)
        aw = abs(w)
        if aw <= row[0]:
            out = cmd[0] * aw / row[0]
        elif aw >= row[-1]:
            out = cmd[-1] * aw / row[-1]
        else:
            out = float(np.interp(aw, row, cmd))
        return math.copysign(out, w)

    def describe(self) -> dict:
        d = asdict(self)
        d["effective_track_scale"] = self.effective_track_scale
        return d


def _measure(world: BulletWorld, wl: float, wr: float, T: float, tau_max: float) -> np.ndarray:
    """Hold wheel targets ``(wl, wr)`` [rad/s] for ``T`` s; body twist ``(v, v_y, w)`` per step."""
    p, cid, body = world.p, world.cid, world.body
    g = world.geometry
    targets = [wl if j in g.left else wr for j in world.wheels]
    p.setJointMotorControlArray(
        body,
        world.wheels,
        p.VELOCITY_CONTROL,
        targetVelocities=targets,
        forces=[tau_max] * len(targets),
        physicsClientId=cid,
    )
    rate = 1.0 / p.getPhysicsEngineParameters(physicsClientId=cid)["fixedTimeStep"]
    n = int(round(T * rate))
    out = np.empty((n, 3))
    for i in range(n):
        p.stepSimulation(physicsClientId=cid)
        lin, ang = p.getBaseVelocity(body, physicsClientId=cid)
        th = yaw_of(p.getBasePositionAndOrientation(body, physicsClientId=cid)[1])
        c, s = math.cos(th), math.sin(th)
        out[i] = (c * lin[0] + s * lin[1], -s * lin[0] + c * lin[1], ang[2])
    return out


def _rise_time(x: np.ndarray, h: float) -> float:
    """Time [s] for ``x`` to cover 63 % of its change from ``x[0]`` to its final value."""
    x0, x1 = x[0], x[-len(x) // 5 :].mean()
    if abs(x1 - x0) < 1e-9:
        return float("nan")
    k = int(np.argmax((x - x0) / (x1 - x0) >= 1.0 - math.exp(-1.0)))
    return (k + 1) * h


@functools.lru_cache(maxsize=8)
def calibrate(
    urdf: str = "husky/husky.urdf",
    physics_rate: float = 240.0,
    tau_max: float = 50.0,
    friction: float | None = None,
    hold: float = 2.0,
    mass_scale: float = 1.0,
) -> BulletCalibration:
    """Run the open-loop identification (about ``len(CAL_SPEEDS) * len(CAL_YAW) * hold`` s of
    simulated time) in a world with ground ``friction`` (None: the plane's own) and every mass
    scaled by ``mass_scale``, and return the :class:`BulletCalibration`; cached per process."""
    world = BulletWorld(urdf, physics_rate, friction, mass_scale)
    try:
        g = world.geometry
        r, b = g.wheel_radius, g.half_track
        h = 1.0 / physics_rate
        tail = max(1, int(0.5 * hold * physics_rate))  # mean over the second half
        table = np.zeros((len(CAL_SPEEDS), len(CAL_YAW)))
        vy_w, w2 = 0.0, 0.0
        world.place(0.0, 0.0, 0.0)
        step_v = _measure(world, 0.3 / r, 0.3 / r, hold, tau_max)
        speed_gain = float(step_v[-tail:, 0].mean() / 0.3)
        lag_v = _rise_time(step_v[:, 0], h)
        lag_w = float("nan")
        for i, v in enumerate(CAL_SPEEDS):
            for j, wc in enumerate(CAL_YAW):
                world.place(0.0, 0.0, 0.0)
                if v > 0:
                    _measure(world, v / r, v / r, 0.5, tau_max)
                x = _measure(world, (v - wc * b) / r, (v + wc * b) / r, hold, tau_max)
                ss = x[-tail:].mean(axis=0)
                table[i, j] = max(ss[2], 0.0)
                vy_w += float(ss[1] * ss[2])
                w2 += float(ss[2] ** 2)
                if i == len(CAL_SPEEDS) // 2 and j == len(CAL_YAW) // 2:
                    lag_w = _rise_time(x[:, 2], h)
        ref_offset = -vy_w / w2 if w2 > 0 else 0.0
    finally:
        world.close()
    return BulletCalibration(
        speeds=tuple(float(s) for s in CAL_SPEEDS),
        yaw_cmd=tuple(float(c) for c in CAL_YAW),
        yaw_table=tuple(tuple(float(x) for x in row) for row in table),
        speed_gain=speed_gain,
        ref_offset=float(ref_offset),
        lag_v=float(lag_v),
        lag_w=float(lag_w),
        physics_rate=float(physics_rate),
        tau_max=float(tau_max),
        friction=None if friction is None else float(friction),
        mass_scale=float(mass_scale),
    )


__all__ = ["BulletCalibration", "CAL_SPEEDS", "CAL_YAW", "calibrate"]

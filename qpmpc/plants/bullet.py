"""A Clearpath Husky (skid-steer, four wheels) in PyBullet as a closed-loop plant.

:class:`BulletPlant` implements the plant interface of :func:`qpmpc.simulate`: each outer sample
holds the MPC's command ``u = (v, w)`` for ``dt``, while the physics runs at ``physics_rate`` and
an inner loop runs at every physics step, closed on the *measured body twist*:

* ``actuation="velocity"``: a PI loop on ``(v, w)`` whose output, plus the calibrated
  feed-forward (the inverse of the measured yaw-rate map, i.e. the effective track), becomes
  left/right wheel-speed targets for all four wheels (``VELOCITY_CONTROL`` at ``tau_max``);
* ``actuation="torque"``: the paper's inner law (:mod:`qpmpc.plants.inner`, SMC by default, PD
  baseline) on a nominal model built from the URDF (mass, yaw inertia, wheel radius and
  inertia, half track), its wheel torques applied with ``TORQUE_CONTROL`` (velocity motors off)
  and split evenly between the two wheels of a side.

The pose handed to the controller is that of the calibrated reference point
(:attr:`BulletCalibration.ref_offset` along the body x axis), the body point that slips least
sideways, with yaw from the base quaternion and optional Gaussian measurement noise.

JSON extras (outer rate): ``velocity (K+1, 2)`` measured ``(v, w)``; ``wheel_speed (K+1, 2)``
mean (right, left) wheel speeds [rad/s]; ``torque (K, 2)`` mean side torques ``(tau_R, tau_L)``
[N m] over each hold and ``torque_peak (K, 2)`` the largest ``|tau|`` per side (both modes:
in velocity mode the motors' applied torques); ``slip (K+1,)`` lateral velocity of the
reference point [m/s]; ``true_pose (K+1, 3)``; ``bullet_plant``: the settings and calibration.
Metrics after ``settle_time``: ``max_slip``, ``rms_slip``, ``max_velocity_tracking_error`` (as
in :class:`~qpmpc.plants.cascade.DynamicPlant`), ``max_torque`` and ``max_wheel_torque`` [N m].
"""

from __future__ import annotations

import math

import numpy as np

from ..core.errors import ConfigError, InputError
from ..core.validation import non_negative, positive
from .bullet_calibration import BulletCalibration, calibrate
from .bullet_world import BulletWorld, yaw_of
from .cascade import _Growable, whole_steps
from .inner import INNER_CONTROLLERS, ComputedTorquePD, NominalModel, SlidingModeInner

ACTUATIONS = ("velocity", "torque")
#: Steady commands ``(v, w)`` [m/s, rad/s] held ``OFFSET_HOLD`` s to identify the tracked point.
OFFSET_COMMANDS = ((0.3, 0.3), (0.3, -0.3), (0.2, 0.7), (0.45, 0.15))
OFFSET_HOLD = 4.0
_OFFSETS: dict = {}
#: Torque-mode inner gains, scaled by the nominal inertia: ``Lambda`` [1/s] and ``K_D / Mhat``.
_LAM, _KD = 10.0, 30.0


class BulletPlant:
    """The Husky in a DIRECT-mode PyBullet world, driven by the outer ``(v, w)`` command.

    Parameters
    ----------
    actuation : {"velocity", "torque"}
        Wheel-speed targets under a PI loop on the body twist, or the paper's torque inner law.
    physics_rate : float
        Physics (and inner-loop) rate [Hz]; ``dt * physics_rate`` must be an integer.
    inner : {"smc", "pd"}
        Torque-mode inner law.
    tau_max : float
        Torque limit of each wheel motor [N m] (the URDF gives none).
    noise : (3,) float
        Standard deviations of the pose measurement noise ``(x, y, theta)`` [m, m, rad].
    seed : int
        Seed of the measurement noise.
    push : (t0, duration, force) or None
        A lateral force [N] along the body's y axis on the base from ``t0`` for ``duration`` s.
    disturbance : (F [N], T [N m])
        Amplitudes of a generalized disturbance ``(F, T) sin(0.1 t)`` on the base: a force
        along the body's x axis and a yaw torque (the shape of the dynamic plant's default).
    model_error : (mass_scale, inertia_scale)
        Scales of the torque-mode nominal model against the URDF values.
    calibration : BulletCalibration or None
        Precomputed :func:`~qpmpc.plants.bullet_calibration.calibrate` result (default: computed
        once
        per process for these settings).
    ref_offset : float or None
        Body x [m] of the tracked point; None: identified once per process and settings by
        steady turns under this plant's inner loop (the point that slips least sideways).
    bandwidth : float
        Closed-loop bandwidth [rad/s] of the velocity-mode PI loop (0: no PI loop, the
        wheel targets are the feed-forward alone).
    feedforward : bool
        Velocity mode: map ``(v, w)`` to wheel speeds through the calibrated yaw table and
        speed gain (True) or through the differential-drive formula with the URDF's track
        (False, the naive mapping).
    settle_time : float
        Start transient excluded from the metrics [s].
    urdf, friction
        Robot URDF and ground friction (see :class:`~qpmpc.plants.bullet_world.BulletWorld`).
    """

    name = "bullet"

    def __init__(
        self,
        actuation: str = "velocity",
        physics_rate: float = 240.0,
        inner: str = "smc",
        tau_max: float = 50.0,
        noise=(0.0, 0.0, 0.0),
        seed: int = 0,
        push=None,
        disturbance=(0.0, 0.0),
        model_error=(1.0, 1.0),
        calibration: BulletCalibration | None = None,
        ref_offset: float | None = None,
        bandwidth: float = 40.0,
        feedforward: bool = True,
        settle_time: float = 5.0,
        urdf: str = "husky/husky.urdf",
        friction: float | None = None,
    ) -> None:
        if actuation not in ACTUATIONS:
            raise ConfigError(
                f"actuation must be one of {', '.join(ACTUATIONS)}, got {actuation!r}"
            )
        if inner not in INNER_CONTROLLERS:
            raise ConfigError(f"inner must be one of {', '.join(INNER_CONTROLLERS)}, got {inner!r}")
        self.actuation = actuation
        self.physics_rate = positive("physics_rate", physics_rate)
        self.tau_max = positive("tau_max", tau_max)
        self.bandwidth = non_negative("bandwidth", bandwidth)
        self.feedforward = bool(feedforward)
        self.settle_time = non_negative("settle_time", settle_time)
        self._set_perturbations(noise, seed, push, disturbance)
        ms, js = (positive("model_error", x) for x in model_error)
        self.model_error = (ms, js)
        self.calibration = calibration or calibrate(urdf, self.physics_rate, self.tau_max, friction)
        self.world = BulletWorld(urdf, self.physics_rate, friction)
        g = self.world.geometry
        self.geometry = g
        self.inner_kind = inner
        self.inner = self._inner_law(inner, ms, js)
        self._vel = _Growable(2)
        self._wheel = _Growable(2)
        self._tau = _Growable(2)
        self._peak = _Growable(2)
        self._cmd = _Growable(2)
        self._slip = _Growable(1)
        self._true = _Growable(3)
        self.ref_offset = 0.0
        self._urdf, self._friction = urdf, friction
        if ref_offset is None:
            ref_offset = self._cached_offset()
        self.ref_offset = float(ref_offset)
        self.reset(np.zeros(3))

    def _set_perturbations(self, noise, seed, push, disturbance) -> None:
        """Validate and keep the measurement noise, the lateral push and the disturbance."""
        nz = np.asarray(noise, dtype=float)
        if nz.shape != (3,) or not np.all(np.isfinite(nz)) or np.any(nz < 0):
            raise ConfigError(f"noise must be three finite numbers >= 0, got {noise!r}")
        self.noise = nz
        self.seed = int(seed)
        if push is not None:
            pv = np.asarray(push, dtype=float)
            if pv.shape != (3,) or not np.all(np.isfinite(pv)) or pv[1] < 0:
                raise ConfigError(f"push must be (t0, duration >= 0, force), got {push!r}")
            push = (float(pv[0]), float(pv[1]), float(pv[2]))
        self.push = push
        dist = np.asarray(disturbance, dtype=float)
        if dist.shape != (2,) or not np.all(np.isfinite(dist)):
            raise ConfigError(f"disturbance must be two finite numbers (F, T), got {disturbance!r}")
        self.disturbance = (float(dist[0]), float(dist[1]))

    def _inner_law(self, inner: str, ms: float, js: float):
        """The torque-mode inner law on the URDF's nominal model scaled by ``(ms, js)``."""
        g = self.geometry
        nominal = NominalModel(
            m_v=ms * (g.mass + len(self.world.wheels) * g.wheel_inertia / g.wheel_radius**2),
            m_w=js
            * (
                g.yaw_inertia
                + len(self.world.wheels) * g.wheel_inertia * g.half_track**2 / g.wheel_radius**2
            ),
            c=0.0,
            b=g.half_track,
            r=g.wheel_radius,
        )
        side_max = self.tau_max * len(g.left)
        if inner == "smc":
            # gains scaled to the robot's inertia; switching at 5 % of the weight
            m_v, m_w = nominal.m_v, nominal.m_w
            return SlidingModeInner(
                nominal,
                Lambda=(_LAM, _LAM),
                K_D=(_KD * m_v, _KD * m_w),
                K_S=(0.05 * g.mass * 9.81, 0.05 * g.mass * 9.81 * g.half_track),
                phi=0.02,
                tau_max=side_max,
            )
        else:
            m_v, m_w = nominal.m_v, nominal.m_w
            lam, kd = _LAM, _KD
            return ComputedTorquePD(
                nominal,
                K_d=(m_v * (lam + kd), m_w * (lam + kd)),
                K_p=(kd * lam * m_v, kd * lam * m_w),
                tau_max=side_max,
            )

    def _cached_offset(self) -> float:
        """:meth:`_identify_offset` on a throwaway twin (so that every run starts from a fresh
        world), once per process and settings."""
        key = (self._urdf, self._friction, self.actuation, self.inner_kind, self.physics_rate,
               self.tau_max, self.bandwidth, self.feedforward, self.model_error,
               self.calibration)  # fmt: skip
        if key not in _OFFSETS:
            twin = BulletPlant(
                self.actuation, self.physics_rate, self.inner_kind, self.tau_max,
                model_error=self.model_error, calibration=self.calibration, ref_offset=0.0,
                bandwidth=self.bandwidth, feedforward=self.feedforward, urdf=self._urdf,
                friction=self._friction,
            )  # fmt: skip
            try:
                _OFFSETS[key] = twin._identify_offset()
            finally:
                twin.close()
        return _OFFSETS[key]

    def _identify_offset(self) -> float:
        """Body x [m] of the point with the least lateral velocity, by least squares over
        steady turns under this plant's own inner loop: ``-sum(v_y w) / sum(w^2)``."""
        num = den = 0.0
        dt = (
            0.1
            if abs(0.1 * self.physics_rate - round(0.1 * self.physics_rate)) < 1e-9
            else (1.0 / self.physics_rate)
        )
        for u in OFFSET_COMMANDS:
            self.reset(np.zeros(3))
            n = int(round(OFFSET_HOLD / dt))
            for k in range(n):
                self.advance(np.asarray(u), k * dt, dt)
            half = slice(n // 2 + 1, None)
            w = self._vel.view()[half, 1]
            vy = self._slip.view()[half, 0] - self.ref_offset * w
            num += float(vy @ w)
            den += float(w @ w)
        return -num / den if den > 0 else 0.0

    # ------------------------------------------------------------------ measurement
    def _state(self) -> tuple[float, float, float, float, float, float]:
        """Reference-point ``(x, y, theta, v, w, v_lateral)`` from the base state."""
        p, cid, body = self.world.p, self.world.cid, self.world.body
        pos, q = p.getBasePositionAndOrientation(body, physicsClientId=cid)
        lin, ang = p.getBaseVelocity(body, physicsClientId=cid)
        th = yaw_of(q)
        c, s = math.cos(th), math.sin(th)
        d = self.ref_offset
        w = ang[2]
        return (
            pos[0] + d * c,
            pos[1] + d * s,
            th,
            c * lin[0] + s * lin[1],
            w,
            -s * lin[0] + c * lin[1] + d * w,
        )

    def _wheel_speeds(self) -> tuple[float, float]:
        p, cid = self.world.p, self.world.cid
        st = p.getJointStates(self.world.body, self.world.wheels, physicsClientId=cid)
        sign = self.world._sign
        left = [s[1] for s, sg in zip(st, sign, strict=True) if sg > 0]
        right = [s[1] for s, sg in zip(st, sign, strict=True) if sg < 0]
        return sum(right) / len(right), sum(left) / len(left)

    # ------------------------------------------------------------------ interface
    def reset(self, pose0: np.ndarray, t0: float = 0.0) -> None:
        """Place the reference point at ``pose0 (3,)`` at rest; time origin ``t0`` [s]."""
        q = np.asarray(pose0, dtype=float)
        d = self.ref_offset
        self.world.place(q[0] - d * math.cos(q[2]), q[1] - d * math.sin(q[2]), q[2])
        p, cid = self.world.p, self.world.cid
        if self.actuation == "torque":
            n = len(self.world.wheels)
            p.setJointMotorControlArray(
                self.world.body, self.world.wheels, p.VELOCITY_CONTROL,
                targetVelocities=[0.0] * n, forces=[0.0] * n, physicsClientId=cid,
            )  # fmt: skip
        self.t0 = float(t0)
        self.inner.reset()
        self._iv = self._iw = 0.0
        self.rng = np.random.default_rng(self.seed)
        for buf in (
            self._vel,
            self._wheel,
            self._tau,
            self._peak,
            self._cmd,
            self._slip,
            self._true,
        ):
            buf.clear()
        x, y, th, v, w, vl = self._state()
        self._vel.append(v, w)
        self._wheel.append(*self._wheel_speeds())
        self._slip.append(vl)
        self._true.append(x, y, th)

    def advance(self, u: np.ndarray, t: float, dt: float) -> np.ndarray:
        """Hold ``u = (v, w)`` over ``[t, t + dt)``; return the measured pose ``(3,)``."""
        n = whole_steps(dt, self.physics_rate, "physics")
        vc, wc = float(u[0]), float(u[1])
        if not (math.isfinite(vc) and math.isfinite(wc)):
            raise InputError(f"the command must be finite, got {u!r}")
        p, cid, body = self.world.p, self.world.cid, self.world.body
        wheels, sign = self.world.wheels, self.world._sign
        g, cal = self.geometry, self.calibration
        r, b = g.wheel_radius, g.half_track
        h = 1.0 / self.physics_rate
        per_side, forces = len(g.left), [self.tau_max] * len(wheels)
        velocity_mode = self.actuation == "velocity"
        # PI on the body twist, tuned on a first-order model (IMC: kp = T * bw, ki = bw)
        bw = self.bandwidth
        kp_v, ki_v = max(cal.lag_v, h) * bw, bw
        kp_w, ki_w = max(cal.lag_w, h) * bw, bw
        if self.feedforward:
            ff_v, ff_w = vc / cal.speed_gain, cal.yaw_feedforward(vc, wc)
        else:
            ff_v, ff_w = vc, wc
        push = self.push
        dist_on = self.disturbance != (0.0, 0.0)
        sum_r = sum_l = peak_r = peak_l = 0.0
        for i in range(n):
            ti = t + i * h
            x, y, th, v, w, _ = self._state()
            ev, ew = vc - v, wc - w
            if velocity_mode:
                vt = ff_v + kp_v * ev + ki_v * self._iv
                wt = ff_w + kp_w * ew + ki_w * self._iw
                wr, wl = (vt + b * wt) / r, (vt - b * wt) / r
                p.setJointMotorControlArray(
                    body, wheels, p.VELOCITY_CONTROL,
                    targetVelocities=[wl if sg > 0 else wr for sg in sign],
                    forces=forces, physicsClientId=cid,
                )  # fmt: skip
                self._iv += h * ev
                self._iw += h * ew
            else:
                tR, tL = self.inner.torque(v, w, vc, wc, 0.0, 0.0, h)
                tR /= per_side
                tL /= per_side
                p.setJointMotorControlArray(
                    body, wheels, p.TORQUE_CONTROL,
                    forces=[tL if sg > 0 else tR for sg in sign], physicsClientId=cid,
                )  # fmt: skip
            if push is not None or dist_on:
                self._apply_external(ti, th, dist_on)
            p.stepSimulation(physicsClientId=cid)
            st = p.getJointStates(body, wheels, physicsClientId=cid)
            tl = sum(s[3] for s, sg in zip(st, sign, strict=True) if sg > 0)
            tr = sum(s[3] for s, sg in zip(st, sign, strict=True) if sg < 0)
            if not velocity_mode:
                tl, tr = tL * per_side, tR * per_side
            sum_r += tr
            sum_l += tl
            peak_r = max(peak_r, abs(tr))
            peak_l = max(peak_l, abs(tl))
        x, y, th, v, w, vl = self._state()
        if not all(math.isfinite(c) for c in (x, y, th, v, w)):
            raise InputError(f"the robot state became non-finite at t={t + dt:g} s")
        self._vel.append(v, w)
        self._wheel.append(*self._wheel_speeds())
        self._tau.append(sum_r / n, sum_l / n)
        self._peak.append(peak_r, peak_l)
        self._cmd.append(vc, wc)
        self._slip.append(vl)
        self._true.append(x, y, th)
        meas = np.array([x, y, th])
        if np.any(self.noise > 0):
            meas += self.noise * self.rng.standard_normal(3)
        return meas

    def _apply_external(self, ti: float, th: float, dist_on: bool) -> None:
        """The lateral push (while it lasts) and the ``sin(0.1 t)`` disturbance at time ``ti``."""
        p, cid, body = self.world.p, self.world.cid, self.world.body
        push = self.push
        if push is not None and push[0] <= ti < push[0] + push[1]:
            f = push[2]
            p.applyExternalForce(
                body, -1, (-math.sin(th) * f, math.cos(th) * f, 0.0),
                p.getBasePositionAndOrientation(body, physicsClientId=cid)[0],
                p.WORLD_FRAME, physicsClientId=cid,
            )  # fmt: skip
        if dist_on:
            sn = math.sin(0.1 * ti)
            fx = self.disturbance[0] * sn
            p.applyExternalForce(
                body, -1, (math.cos(th) * fx, math.sin(th) * fx, 0.0),
                p.getBasePositionAndOrientation(body, physicsClientId=cid)[0],
                p.WORLD_FRAME, physicsClientId=cid,
            )  # fmt: skip
            p.applyExternalTorque(
                body, -1, (0.0, 0.0, self.disturbance[1] * sn), p.WORLD_FRAME,
                physicsClientId=cid,
            )  # fmt: skip

    def log(self) -> dict:
        """Per-step arrays for the JSON (see the module docstring)."""
        return {
            "velocity": self._vel.view().copy(),
            "wheel_speed": self._wheel.view().copy(),
            "torque": self._tau.view().copy(),
            "torque_peak": self._peak.view().copy(),
            "slip": self._slip.view()[:, 0].copy(),
            "true_pose": self._true.view().copy(),
            "bullet_plant": self.describe(),
        }

    def metrics(self, t: np.ndarray, dt: float) -> dict:
        """Slip, velocity-tracking and torque metrics after ``settle_time``."""
        K = self._cmd.n
        t_end = self.t0 + dt * np.arange(1, K + 1)
        keep = t_end > self.t0 + self.settle_time + 1e-12
        err = (self._vel.view()[1:] - self._cmd.view())[keep]
        slip = np.abs(self._slip.view()[1:, 0][keep])
        peak = self._peak.view()
        nan = float("nan")
        return {
            "max_slip": float(slip.max()) if slip.size else nan,
            "rms_slip": float(np.sqrt(np.mean(slip**2))) if slip.size else nan,
            "max_velocity_tracking_error": float(np.hypot(err[:, 0], err[:, 1]).max())
            if err.size
            else nan,
            "max_torque": float(peak.max()) if peak.size else nan,
            "max_wheel_torque": float(peak.max()) / len(self.geometry.left) if peak.size else nan,
        }

    def describe(self) -> dict:
        """Plain-JSON description of the settings, the URDF geometry and the calibration."""
        return {
            "actuation": self.actuation,
            "physics_rate": self.physics_rate,
            "inner": self.inner.describe() if self.actuation == "torque" else None,
            "tau_max": self.tau_max,
            "noise": self.noise.tolist(),
            "seed": self.seed,
            "push": list(self.push) if self.push else None,
            "disturbance": list(self.disturbance),
            "model_error": list(self.model_error),
            "bandwidth": self.bandwidth,
            "feedforward": self.feedforward,
            "settle_time": self.settle_time,
            "urdf": self.world.urdf,
            "geometry": self.geometry.describe(),
            "calibration": self.calibration.describe(),
            "ref_offset": self.ref_offset,
        }

    def close(self) -> None:
        """Release the physics client."""
        self.world.close()


_OPTION_KEYS = {
    "actuation",
    "physics_rate",
    "inner",
    "tau_max",
    "noise",
    "seed",
    "push",
    "disturbance",
    "model_error",
    "bandwidth",
    "feedforward",
    "settle_time",
    "friction",
    "calibration",
    "ref_offset",
}


def build_bullet_plant(options: dict | None = None) -> BulletPlant:
    """The plant registered as ``PLANTS["bullet"]``; ``options`` keys are
    :class:`BulletPlant`'s keyword arguments (all optional)."""
    o = dict(options or {})
    unknown = set(o) - _OPTION_KEYS
    if unknown:
        raise ConfigError(f"unknown bullet-plant options: {', '.join(sorted(unknown))}")
    return BulletPlant(**o)


__all__ = [
    "ACTUATIONS",
    "BulletPlant",
    "build_bullet_plant",
]

"""A Clearpath Husky (skid-steer, four wheels) in PyBullet as a closed-loop plant.

:class:`BulletPlant` implements the plant interface of :func:`qpmpc.simulate`: each outer sample
holds the MPC's command ``u = (v, w)`` for ``dt``, while the physics runs at ``physics_rate`` and
the drive (:mod:`qpmpc.plants.bullet_drive`) runs at every physics step, closed on the measured
body twist: wheel-speed targets under a PI loop (``actuation="velocity"``) or the paper's inner
torque law with traction control (``actuation="torque"``), within the Husky's top speed.

Two body points matter. The *tracked point* (body x ``tracked_point_offset_m`` < 0, identified
once per process and settings: the point that slips least sideways) moves like the unicycle the
MPC assumes, so it is the pose the controller measures (``pose``). The *base* (the base link's
origin, the robot's centre) is what a reference describes by default (``reference_point=
"base"``): :meth:`controller_reference` turns the centre's reference into the tracked point's
(:func:`~qpmpc.model.reference_point.tracked_point_reference`), :meth:`reset` places the base at
the start pose and the run's metrics are the base's; ``reference_point="tracked"`` keeps the
reference as the tracked point's (the behaviour before).

The world's robustness knobs (``friction``, ``mass_scale``) act *after* the calibration: the
drive keeps its nominal calibration and tracked point (measured in the URDF's world) unless
``recalibrate=True``. JSON extras: :mod:`qpmpc.plants.bullet_log`.
"""

from __future__ import annotations

import math

import numpy as np

from ..core.errors import ConfigError, InputError
from ..core.validation import non_negative, positive
from ..model.reference_point import tracked_point_reference
from .bullet_calibration import BulletCalibration, calibrate
from .bullet_drive import (
    DriveLimits,
    TorqueDrive,
    VelocityDrive,
    side_ground_speeds,
    torque_law,
)
from .bullet_log import REFERENCE_POINTS, PlantLog
from .bullet_world import BulletWorld, yaw_of
from .cascade import whole_steps
from .inner import INNER_CONTROLLERS, ComputedTorquePD, SlidingModeInner

ACTUATIONS = ("velocity", "torque")
#: Steady commands ``(v, w)`` [m/s, rad/s] held ``OFFSET_HOLD`` s to identify the tracked point.
OFFSET_COMMANDS = ((0.3, 0.3), (0.3, -0.3), (0.2, 0.7), (0.45, 0.15))
OFFSET_HOLD = 4.0
_OFFSETS: dict = {}


class BulletPlant:
    """The Husky in a DIRECT-mode PyBullet world, driven by the outer ``(v, w)`` command.

    Parameters
    ----------
    actuation : {"velocity", "torque"}
        Wheel-speed targets under a PI loop on the body twist, or the paper's torque inner law.
    physics_rate : float
        Physics (and drive) rate [Hz]; ``dt * physics_rate`` must be an integer.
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
        Torque mode: scales of the inner law's nominal mass and inertia against the URDF's
        (velocity mode has no model: only ``(1, 1)`` is accepted there).
    calibration : BulletCalibration or None
        Precomputed :func:`~qpmpc.plants.bullet_calibration.calibrate` result (default:
        computed once per process in the nominal world, or in the perturbed one with
        ``recalibrate``).
    ref_offset : float or None
        Body x [m] of the tracked point; None: identified once per process and settings by
        steady turns under this plant's drive (the point that slips least sideways).
    bandwidth : float
        Velocity-mode PI bandwidth [rad/s] (0: no PI loop, the feed-forward alone).
    feedforward : bool
        Velocity mode: map ``(v, w)`` to wheel speeds through the calibrated yaw table and
        speed gain (True) or through the differential-drive formula with the URDF's track.
    settle_time : float
        Start transient excluded from the plant's metrics [s].
    urdf : str
        Robot URDF (see :class:`~qpmpc.plants.bullet_world.BulletWorld`).
    friction : float or None
        Ground friction of the world the robot drives in (None: the plane's own, 1.0).
    mass_scale : float
        Every link's mass and inertia scaled by this (1: the URDF's).
    recalibrate : bool
        Calibrate and identify the tracked point in the perturbed world (default: in the
        nominal one, so that ``friction`` and ``mass_scale`` test robustness).
    reference_point : {"base", "tracked"}
        The point a reference describes: the base origin (default) or the tracked point.
    limits : DriveLimits or None
        The drives' speed, acceleration and slip limits (default :class:`DriveLimits()`).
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
        mass_scale: float = 1.0,
        recalibrate: bool = False,
        reference_point: str = "base",
        limits: DriveLimits | None = None,
    ) -> None:
        self._check_choices(actuation, inner, reference_point)
        self.actuation, self.inner_kind, self.reference_point = actuation, inner, reference_point
        self.physics_rate = positive("physics_rate", physics_rate)
        self.tau_max = positive("tau_max", tau_max)
        self.bandwidth = non_negative("bandwidth", bandwidth)
        self.feedforward = bool(feedforward)
        self.settle_time = non_negative("settle_time", settle_time)
        self._set_perturbations(noise, seed, push, disturbance)
        self.model_error = self._model_error(model_error)
        self.friction = None if friction is None else positive("friction", friction)
        self.mass_scale = positive("mass_scale", mass_scale)
        self.recalibrate = bool(recalibrate)
        self.limits = limits if limits is not None else DriveLimits()
        if not isinstance(self.limits, DriveLimits):
            raise ConfigError(f"limits must be a DriveLimits, got {type(limits).__name__}")
        self._urdf = urdf
        cal_world = (self.friction, self.mass_scale) if self.recalibrate else (None, 1.0)
        self.calibration = calibration or calibrate(
            urdf, self.physics_rate, self.tau_max, cal_world[0], mass_scale=cal_world[1]
        )
        self.world = BulletWorld(urdf, self.physics_rate)
        self.geometry = self.world.geometry  # the URDF's: what the nominal models know
        self._build_drive()
        self.ref_offset = 0.0
        self.log_data = PlantLog()
        self.ref_offset = float(
            self._cached_offset(cal_world) if ref_offset is None else ref_offset
        )
        self.world.perturb(self.friction, self.mass_scale)  # the world the robot drives in
        self.reset(np.zeros(3))

    @staticmethod
    def _check_choices(actuation: str, inner: str, reference_point: str) -> None:
        for name, val, choices in (
            ("actuation", actuation, ACTUATIONS),
            ("inner", inner, INNER_CONTROLLERS),
            ("reference_point", reference_point, REFERENCE_POINTS),
        ):
            if val not in choices:
                raise ConfigError(f"{name} must be one of {', '.join(choices)}, got {val!r}")

    def _model_error(self, model_error) -> tuple[float, float]:
        try:
            ms, js = (positive("model_error", x) for x in model_error)
        except (TypeError, ValueError):
            raise ConfigError(f"model_error must be two numbers > 0, got {model_error!r}") from None
        if self.actuation == "velocity" and (ms, js) != (1.0, 1.0):
            raise ConfigError(
                "model_error applies to the torque inner law's nominal model; the velocity drive "
                "has no model (it is calibrated on the robot): use mass_scale to change the robot"
            )
        return ms, js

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

    def _build_drive(self) -> None:
        """The drive of the actuation mode (the torque law on the URDF's nominal model)."""
        g, h = self.geometry, 1.0 / self.physics_rate
        self.drive: VelocityDrive | TorqueDrive
        self.inner: SlidingModeInner | ComputedTorquePD | None
        if self.actuation == "velocity":
            self.drive = VelocityDrive(
                self.calibration,
                g.half_track,
                g.wheel_radius,
                h,
                self.bandwidth,
                self.feedforward,
                self.limits,
            )
            self.inner = None
            return
        law = (g, len(self.world.wheels), self.model_error, self.inner_kind, self.tau_max)
        self.inner = torque_law(*law, self.physics_rate)
        self.drive = TorqueDrive(self.inner, g.half_track, g.wheel_radius, self.limits)

    def _cached_offset(self, world_kw) -> float:
        """:meth:`_identify_offset` on a throwaway twin in the calibration's world (so that every
        run starts from a fresh world), once per process and settings."""
        key = (
            self._urdf,
            world_kw,
            self.actuation,
            self.inner_kind,
            self.physics_rate,
            self.tau_max,
            self.bandwidth,
            self.feedforward,
            self.model_error,
            self.calibration,
            self.limits,
        )
        if key not in _OFFSETS:
            twin = BulletPlant(
                self.actuation,
                self.physics_rate,
                self.inner_kind,
                self.tau_max,
                model_error=self.model_error,
                calibration=self.calibration,
                ref_offset=0.0,
                bandwidth=self.bandwidth,
                feedforward=self.feedforward,
                urdf=self._urdf,
                friction=world_kw[0],
                mass_scale=world_kw[1],
                recalibrate=True,
                reference_point="tracked",
                limits=self.limits,
            )
            try:
                _OFFSETS[key] = twin._identify_offset()
            finally:
                twin.close()
        return _OFFSETS[key]

    def _identify_offset(self) -> float:
        """Body x [m] of the point with the least lateral velocity, by least squares over
        steady turns under this plant's own drive: ``-sum(v_y w) / sum(w^2)``."""
        num = den = 0.0
        dt = whole_steps(0.1, self.physics_rate, "physics") / self.physics_rate
        for u in OFFSET_COMMANDS:
            self.reset(np.zeros(3))
            n = int(round(OFFSET_HOLD / dt))
            for k in range(n):
                self.advance(np.asarray(u), k * dt, dt)
            half = slice(n // 2 + 1, None)
            w = self.log_data.vel.view()[half, 1]
            vy = self.log_data.slip.view()[half, 0] - self.ref_offset * w
            num += float(vy @ w)
            den += float(w @ w)
        return -num / den if den > 0 else 0.0

    # ------------------------------------------------------------------ points and references
    @property
    def tracked_point_offset_m(self) -> float:
        """Body x [m] of the tracked point (the pose the controller measures)."""
        return self.ref_offset

    @property
    def metrics_point(self) -> str:
        """The point the reference describes and the metrics measure: ``"base"`` or
        ``"tracked"``."""
        return self.reference_point

    def controller_reference(self, reference, t0: float, t1: float, v_max: float, w_max: float):
        """The reference the controller must track for ``reference`` (of :attr:`metrics_point`)
        over ``[t0, t1]`` [s] with the bounds ``v_max``, ``w_max`` of ``U``: the tracked point's
        reference whose base follows ``reference`` (base), else ``reference`` itself."""
        if self.reference_point == "tracked":
            return reference
        return tracked_point_reference(reference, self.ref_offset, t0, t1, v_max, w_max)

    def start_pose(self) -> np.ndarray:
        """The pose ``(3,)`` of the tracked point right after :meth:`reset` (no noise)."""
        return self.log_data.true.view()[0].copy()

    # ------------------------------------------------------------------ measurement
    def _state(self) -> tuple[float, ...]:
        """``(x, y, theta, v, w, v_lateral, x_base, y_base)``: the tracked point's pose, the body
        twist and the tracked point's lateral velocity, and the base origin."""
        p, cid, body = self.world.p, self.world.cid, self.world.body
        pos, q = p.getBasePositionAndOrientation(body, physicsClientId=cid)
        lin, ang = p.getBaseVelocity(body, physicsClientId=cid)
        th = yaw_of(q)
        c, s = math.cos(th), math.sin(th)
        d, w = self.ref_offset, ang[2]
        return (
            pos[0] + d * c,
            pos[1] + d * s,
            th,
            c * lin[0] + s * lin[1],
            w,
            -s * lin[0] + c * lin[1] + d * w,
            pos[0],
            pos[1],
        )

    def _wheel_states(self) -> list:
        return self.world.p.getJointStates(
            self.world.body, self.world.wheels, physicsClientId=self.world.cid
        )

    def _record(self, state) -> None:
        x, y, th, v, w, vl, xb, yb = state
        st = self._wheel_states()
        sign = self.world._sign
        right = [s[1] for s, sg in zip(st, sign, strict=True) if sg < 0]
        left = [s[1] for s, sg in zip(st, sign, strict=True) if sg > 0]
        self.log_data.pose_row(
            x, y, th, v, w, vl, xb, yb, sum(right) / len(right), sum(left) / len(left)
        )

    # ------------------------------------------------------------------ interface
    def reset(self, pose0: np.ndarray, t0: float = 0.0) -> None:
        """Place the robot at rest with the point :attr:`reference_point` names at ``pose0
        (3,)``; time origin ``t0`` [s]."""
        q = np.asarray(pose0, dtype=float)
        d = self.ref_offset if self.reference_point == "tracked" else 0.0
        self.world.place(q[0] - d * math.cos(q[2]), q[1] - d * math.sin(q[2]), q[2])
        self.t0 = float(t0)
        self.drive.reset()
        self.rng = np.random.default_rng(self.seed)
        self.log_data.clear()
        self._record(self._state())

    def advance(self, u: np.ndarray, t: float, dt: float) -> np.ndarray:
        """Hold ``u = (v, w)`` over ``[t, t + dt)``; return the measured pose ``(3,)`` of the
        tracked point."""
        n = whole_steps(dt, self.physics_rate, "physics")
        vc, wc = float(u[0]), float(u[1])
        if not (math.isfinite(vc) and math.isfinite(wc)):
            raise InputError(f"the command must be finite, got {u!r}")
        self.drive.hold(vc, wc)
        hold = self.log_data.start_hold(self.tau_max)
        h = 1.0 / self.physics_rate
        external = self.push is not None or self.disturbance != (0.0, 0.0)
        for i in range(n):
            state = self._state()
            self._command_motors(state[3], state[4], h)
            if external:
                self._apply_external(t + i * h, state[2])
            self.world.p.stepSimulation(physicsClientId=self.world.cid)
            hold.step(
                self._wheel_states(),
                self.world._sign,
                self.geometry,
                *side_ground_speeds(state[3], state[4], self.geometry.half_track),
            )
        state = self._state()
        if not all(math.isfinite(c) for c in state):
            raise InputError(f"the robot state became non-finite at t={t + dt:g} s")
        self.log_data.end_hold(hold, vc, wc)
        self._record(state)
        meas = np.array(state[:3])
        if np.any(self.noise > 0):
            meas += self.noise * self.rng.standard_normal(3)
        return meas

    def _command_motors(self, v: float, w: float, h: float) -> None:
        """This physics step's motor settings from the drive (all four wheels)."""
        p, cid, body = self.world.p, self.world.cid, self.world.body
        sign = self.world._sign
        if isinstance(self.drive, VelocityDrive):  # actuation "velocity"
            wr, wl = self.drive.step(v, w)
            targets, forces = [wl if sg > 0 else wr for sg in sign], [self.tau_max] * len(sign)
        else:
            tR, tL, cR, cL = self.drive.step(v, w, h)
            per = len(self.geometry.left)
            targets = [cL if sg > 0 else cR for sg in sign]
            forces = [abs(tL) / per if sg > 0 else abs(tR) / per for sg in sign]
        p.setJointMotorControlArray(
            body,
            self.world.wheels,
            p.VELOCITY_CONTROL,
            targetVelocities=targets,
            forces=forces,
            physicsClientId=cid,
        )

    def _apply_external(self, ti: float, th: float) -> None:
        """The lateral push (while it lasts) and the ``sin(0.1 t)`` disturbance at time ``ti``."""
        p, cid, body = self.world.p, self.world.cid, self.world.body
        at = p.getBasePositionAndOrientation(body, physicsClientId=cid)[0]
        push = self.push
        if push is not None and push[0] <= ti < push[0] + push[1]:
            f = push[2]
            p.applyExternalForce(
                body,
                -1,
                (-math.sin(th) * f, math.cos(th) * f, 0.0),
                at,
                p.WORLD_FRAME,
                physicsClientId=cid,
            )
        if self.disturbance != (0.0, 0.0):
            sn = math.sin(0.1 * ti)
            fx = self.disturbance[0] * sn
            p.applyExternalForce(
                body,
                -1,
                (math.cos(th) * fx, math.sin(th) * fx, 0.0),
                at,
                p.WORLD_FRAME,
                physicsClientId=cid,
            )
            p.applyExternalTorque(
                body, -1, (0.0, 0.0, self.disturbance[1] * sn), p.WORLD_FRAME, physicsClientId=cid
            )

    def log(self) -> dict:
        """Per-step arrays for the JSON (:meth:`~qpmpc.plants.bullet_log.PlantLog.arrays`)."""
        out = self.log_data.arrays()
        out["bullet_plant"] = self.describe()
        return out

    def metrics(self, t: np.ndarray, dt: float) -> dict:
        """Slip, velocity-tracking, torque and wheel metrics after ``settle_time``."""
        return self.log_data.metrics(self.t0, dt, self.settle_time)

    def describe(self) -> dict:
        """Plain-JSON description of the settings, the URDF geometry and the calibration."""
        return {
            "actuation": self.actuation,
            "physics_rate": self.physics_rate,
            "inner": self.inner.describe() if self.inner is not None else None,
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
            "friction": self.friction,
            "mass_scale": self.mass_scale,
            "recalibrate": self.recalibrate,
            "reference_point": self.reference_point,
            "limits": self.limits.describe(),
            "geometry": self.geometry.describe(),
            "calibration": self.calibration.describe(),
            "ref_offset": self.ref_offset,
            "tracked_point_offset_m": self.ref_offset,
        }

    def close(self) -> None:
        """Release the physics client."""
        self.world.close()


_OPTION_KEYS = frozenset(
    "actuation physics_rate inner tau_max noise seed push disturbance model_error bandwidth "
    "feedforward settle_time friction calibration ref_offset mass_scale recalibrate "
    "reference_point limits".split()
)


def build_bullet_plant(options: dict | None = None) -> BulletPlant:
    """The plant registered as ``PLANTS["bullet"]``; ``options`` keys are
    :class:`BulletPlant`'s keyword arguments (all optional)."""
    o = dict(options or {})
    unknown = set(o) - _OPTION_KEYS
    if unknown:
        raise ConfigError(f"unknown bullet-plant options: {', '.join(sorted(unknown))}")
    return BulletPlant(**o)


__all__ = ["ACTUATIONS", "BulletPlant", "build_bullet_plant"]

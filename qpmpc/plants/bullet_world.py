"""The PyBullet side of the Husky plant: lazy import, a DIRECT-mode world, and what the URDF says.

Everything here talks to one private physics client (``p.connect(p.DIRECT)``, never a GUI), so
several plants can live in one process (e.g. Dask worker threads). ``pybullet`` is imported only
when a world is built; without it :func:`import_pybullet` raises a
:class:`~qpmpc.core.errors.QpmpcError` that says how to install it.
"""

from __future__ import annotations

import contextlib
import ctypes
import math
import os
import threading
from dataclasses import asdict, dataclass

import numpy as np

from ..core.errors import ConfigError, QpmpcError
from ..core.validation import positive

INSTALL_HINT = "the bullet plant needs pybullet: pip install 'qpmpc[bullet]'"
_FD_LOCK = threading.Lock()


def _flush_c_stdio() -> None:
    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):  # pragma: no cover - no C runtime to flush
        pass


@contextlib.contextmanager
def _quiet_c_output():
    """Silence what Bullet's C++ code prints on fds 1 and 2 (URDF importer warnings)."""
    with _FD_LOCK:
        try:
            saved = [os.dup(1), os.dup(2)]
        except OSError:  # no real fds (e.g. captured streams): print through
            yield
            return
        null = os.open(os.devnull, os.O_WRONLY)
        try:
            os.dup2(null, 1)
            os.dup2(null, 2)
            yield
        finally:
            _flush_c_stdio()  # what C buffered while silenced must not surface later
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            for fd in (*saved, null):
                os.close(fd)


def import_pybullet():
    """``(pybullet, pybullet_data)``; :class:`QpmpcError` with the install hint if missing, or
    with the import's own error if pybullet is there but cannot be loaded (a broken build, a
    missing shared library: the hint to install would not help)."""
    try:
        with _quiet_c_output():
            import pybullet
            import pybullet_data
    except ModuleNotFoundError as exc:
        if exc.name in ("pybullet", "pybullet_data"):
            raise QpmpcError(INSTALL_HINT) from None
        raise QpmpcError(f"pybullet is installed but cannot be imported: {exc}") from exc
    except ImportError as exc:
        raise QpmpcError(f"pybullet is installed but cannot be imported: {exc}") from exc
    return pybullet, pybullet_data


def have_pybullet() -> bool:
    """True when ``pybullet`` can be imported."""
    try:
        import_pybullet()
    except QpmpcError:
        return False
    return True


def yaw_of(q) -> float:
    """Yaw [rad] of a quaternion ``q = (x, y, z, w)`` (rotation about the world z axis)."""
    x, y, z, w = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


@dataclass(frozen=True)
class HuskyGeometry:
    """What the robot model needs, read from the loaded URDF.

    ``wheel_radius`` [m] (collision cylinder); ``half_track`` [m] (mean ``|y|`` of the wheel
    joints in the base frame); ``wheelbase`` [m]; ``mass`` [kg] (every link, as simulated);
    ``yaw_inertia`` [kg m^2] about the vertical axis through the base origin; ``wheel_inertia``
    [kg m^2] of one wheel about its axle; ``com_x`` [m] (centre of mass ahead of the base
    origin); ``left``, ``right``: joint indices of the wheels on each side.
    """

    wheel_radius: float
    half_track: float
    wheelbase: float
    mass: float
    yaw_inertia: float
    wheel_inertia: float
    com_x: float
    left: tuple[int, ...]
    right: tuple[int, ...]

    def describe(self) -> dict:
        return asdict(self)


def _world_inertia_zz(p, orn, diag) -> float:
    R = np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3)
    return float((R[2] ** 2) @ np.asarray(diag))


def read_geometry(p, body: int, cid: int) -> HuskyGeometry:
    """Read :class:`HuskyGeometry` from ``body`` in client ``cid`` of the pybullet module
    ``p``, the body standing level."""
    base_pos, base_orn = p.getBasePositionAndOrientation(body, physicsClientId=cid)
    inv_pos, inv_orn = p.invertTransform(base_pos, base_orn)
    left: list = []
    right: list = []
    ys, xs, radii, axle = [], [], [], []
    masses, coms, izz = [], [], 0.0
    info = p.getDynamicsInfo(body, -1, physicsClientId=cid)
    masses.append(info[0])
    coms.append(base_pos)
    izz += _world_inertia_zz(p, base_orn, info[2])
    for j in range(p.getNumJoints(body, physicsClientId=cid)):
        ji = p.getJointInfo(body, j, physicsClientId=cid)
        ls = p.getLinkState(body, j, computeForwardKinematics=True, physicsClientId=cid)
        di = p.getDynamicsInfo(body, j, physicsClientId=cid)
        masses.append(di[0])
        coms.append(ls[0])
        izz += _world_inertia_zz(p, ls[1], di[2])
        if ji[2] != p.JOINT_REVOLUTE or b"wheel" not in ji[12]:
            continue
        local, _ = p.multiplyTransforms(inv_pos, inv_orn, ls[4], ls[5])
        (left if local[1] > 0 else right).append(j)
        ys.append(abs(local[1]))
        xs.append(local[0])
        shape = p.getCollisionShapeData(body, j, physicsClientId=cid)
        if not shape or shape[0][2] != p.GEOM_CYLINDER:
            raise ConfigError(f"wheel link {ji[12].decode()} has no cylinder collision shape")
        radii.append(shape[0][3][1])
        # the axle is the joint axis; the wheel's local inertia about it
        axis = np.abs(np.asarray(ji[13]))
        axle.append(float(np.asarray(di[2]) @ (axis / max(axis.sum(), 1e-12))))
    if len(left) < 1 or len(left) != len(right):
        raise ConfigError(
            f"the URDF needs the same number (>= 1) of wheels on each side, got "
            f"{len(left)} left and {len(right)} right"
        )
    m = np.asarray(masses)
    c = np.asarray(coms)
    local_com = np.array(
        [p.multiplyTransforms(inv_pos, inv_orn, tuple(ci), (0, 0, 0, 1))[0] for ci in c]
    )
    d2 = local_com[:, 0] ** 2 + local_com[:, 1] ** 2
    return HuskyGeometry(
        wheel_radius=float(np.mean(radii)),
        half_track=float(np.mean(ys)),
        wheelbase=float(max(xs) - min(xs)),
        mass=float(m.sum()),
        yaw_inertia=float(izz + m @ d2),
        wheel_inertia=float(np.mean(axle)),
        com_x=float(m @ local_com[:, 0] / m.sum()),
        left=tuple(left),
        right=tuple(right),
    )


class BulletWorld:
    """A DIRECT-mode physics client with a ground plane and one robot URDF.

    Parameters
    ----------
    urdf : str
        URDF path (absolute, or inside ``pybullet_data``), default the Clearpath Husky.
    physics_rate : float
        Physics steps per second [Hz].
    friction : float or None
        Lateral friction of the ground plane (None: the plane's own, 1.0 in ``plane.urdf``).
    mass_scale : float
        Every link's mass and inertia scaled by this factor (1: the URDF's).

    :attr:`geometry` is read from the URDF as loaded, before any scaling (what a nominal model
    knows); :meth:`perturb` changes friction and mass later (the robustness knobs).
    """

    def __init__(
        self,
        urdf: str = "husky/husky.urdf",
        physics_rate: float = 240.0,
        friction: float | None = None,
        mass_scale: float = 1.0,
    ) -> None:
        p, pd = import_pybullet()
        self.p = p
        self.cid = p.connect(p.DIRECT)
        cid = self.cid
        p.setAdditionalSearchPath(pd.getDataPath(), physicsClientId=cid)
        p.setGravity(0.0, 0.0, -9.81, physicsClientId=cid)
        p.setTimeStep(1.0 / physics_rate, physicsClientId=cid)
        with _quiet_c_output():
            self.plane = p.loadURDF("plane.urdf", physicsClientId=cid)
            try:
                self.body = p.loadURDF(
                    urdf, [0.0, 0.0, 0.0], flags=p.URDF_USE_IMPLICIT_CYLINDER, physicsClientId=cid
                )
            except p.error:
                p.disconnect(cid)
                raise ConfigError(f"cannot load the URDF {urdf!r}") from None
        self.urdf = urdf
        self.geometry = read_geometry(p, self.body, cid)
        g = self.geometry
        self.wheels = [j for pair in zip(g.left, g.right, strict=True) for j in pair]
        self._sign = [1.0 if j in g.left else -1.0 for j in self.wheels]  # +1 left
        self._rest_z: float | None = None
        self._rest_state: int | None = None  # pybullet's saved state of the settled robot
        links = range(-1, p.getNumJoints(self.body, physicsClientId=cid))
        self._nominal = {
            j: p.getDynamicsInfo(self.body, j, physicsClientId=cid)[:3:2] for j in links
        }  # link -> (mass, local inertia diagonal)
        self._plane_friction = p.getDynamicsInfo(self.plane, -1, physicsClientId=cid)[1]
        self._couple_sides()
        self.friction: float | None = None
        self.mass_scale = 1.0
        self.perturb(friction, mass_scale)

    def _couple_sides(self) -> None:
        """Gear the wheels of each side together (ratio 1), as the Husky's drivetrain does: one
        motor per side drives both its wheels (the URDF models four free joints)."""
        p, cid, g = self.p, self.cid, self.geometry
        for side in (g.left, g.right):
            for j in side[1:]:
                c = p.createConstraint(
                    self.body,
                    side[0],
                    self.body,
                    j,
                    p.JOINT_GEAR,
                    [0, 1, 0],
                    [0, 0, 0],
                    [0, 0, 0],
                    physicsClientId=cid,
                )
                p.changeConstraint(c, gearRatio=-1, maxForce=1e4, physicsClientId=cid)

    def perturb(self, friction: float | None = None, mass_scale: float = 1.0) -> None:
        """Set the ground's lateral friction (None: the plane's own) and scale every link's
        mass and inertia by ``mass_scale`` against the URDF's (1: as loaded)."""
        p, cid = self.p, self.cid
        if friction is not None:
            friction = positive("friction", friction)
            p.changeDynamics(self.plane, -1, lateralFriction=friction, physicsClientId=cid)
        elif self.friction is not None:
            p.changeDynamics(
                self.plane, -1, lateralFriction=self._plane_friction, physicsClientId=cid
            )
        s = positive("mass_scale", mass_scale)
        if s != self.mass_scale:
            for j, (m, inertia) in self._nominal.items():
                p.changeDynamics(
                    self.body,
                    j,
                    mass=m * s,
                    localInertiaDiagonal=[s * x for x in inertia],
                    physicsClientId=cid,
                )
        self.friction, self.mass_scale = friction, s
        self._rest_z = None  # the suspension-free body rests at the same height; re-measured

    def total_mass(self) -> float:
        """Sum of every link's mass as simulated now [kg]."""
        p, cid = self.p, self.cid
        return float(
            sum(p.getDynamicsInfo(self.body, j, physicsClientId=cid)[0] for j in self._nominal)
        )

    def place(self, x: float, y: float, yaw: float) -> None:
        """Put the robot at rest on the ground at ``(x, y)`` heading ``yaw`` [rad]."""
        p, cid = self.p, self.cid
        if self._rest_z is None:
            p.resetBasePositionAndOrientation(
                self.body, [0, 0, 0.1], [0, 0, 0, 1], physicsClientId=cid
            )
            self._zero_joints()
            for _ in range(
                int(0.5 / p.getPhysicsEngineParameters(physicsClientId=cid)["fixedTimeStep"])
            ):
                p.stepSimulation(physicsClientId=cid)
            self._rest_z = p.getBasePositionAndOrientation(self.body, physicsClientId=cid)[0][2]
            if self._rest_state is not None:
                p.removeState(self._rest_state, physicsClientId=cid)
            self._rest_state = p.saveState(physicsClientId=cid)
        # Back to the settled state first: that also restores the solver's contact and motor
        # caches, so a run after a reset drives exactly as in a new world (a teleport alone
        # keeps the last run's cached impulses: measured 7 mm apart within 1 s).
        p.restoreState(self._rest_state, physicsClientId=cid)
        q = p.getQuaternionFromEuler([0.0, 0.0, yaw])
        p.resetBasePositionAndOrientation(self.body, [x, y, self._rest_z], q, physicsClientId=cid)
        p.resetBaseVelocity(self.body, [0, 0, 0], [0, 0, 0], physicsClientId=cid)
        self._zero_joints()

    def _zero_joints(self) -> None:
        p, cid = self.p, self.cid
        for j in range(p.getNumJoints(self.body, physicsClientId=cid)):
            p.resetJointState(self.body, j, 0.0, 0.0, physicsClientId=cid)
        p.setJointMotorControlArray(
            self.body,
            self.wheels,
            p.VELOCITY_CONTROL,
            targetVelocities=[0.0] * len(self.wheels),
            forces=[0.0] * len(self.wheels),
            physicsClientId=cid,
        )

    def close(self) -> None:
        """Disconnect the physics client (idempotent)."""
        if getattr(self, "cid", None) is not None:
            with contextlib.suppress(Exception):
                self.p.disconnect(self.cid)
            self.cid = None

    def __del__(self) -> None:
        self.close()


__all__ = [
    "INSTALL_HINT",
    "BulletWorld",
    "HuskyGeometry",
    "have_pybullet",
    "import_pybullet",
    "read_geometry",
    "yaw_of",
]

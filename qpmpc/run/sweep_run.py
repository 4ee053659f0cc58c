"""One run of a robustness campaign: build the reference, controller and plant a run spec names,
simulate, and return one flat row of parameters and metrics.

:func:`execute_run` is what a Dask worker executes; it depends only on its spec (the run's own
seed included), so a row is the same whichever worker runs it. Terminal sets come from the
worker process's shared cache (:mod:`qpmpc.terminal.cache`): built once per worker, not per run.

How the axes act on each plant (``a``: the ``disturbance`` scale, ``s``: ``model_error``):

* ``kinematic``: the applied twist is offset by ``a (0.02 m/s, 0.05 rad/s) sin(0.1 t)``; no
  model to be wrong about, ``s`` is ignored;
* ``dynamic``: the paper's disturbance ``a (2 N, 0.5 N m) sin(0.1 t)``; the inner law's nominal
  mass and inertia are ``s`` times the true ones;
* ``bullet`` (velocity actuation): the base feels ``a (9 N, 2.3 N m) sin(0.1 t)`` (the dynamic
  plant's disturbance scaled by the mass ratio, 50 kg against 11 kg); ``s`` is ignored (the
  velocity drive has no model);
* ``bullet-torque``: the same disturbance; the inner law's nominal model is ``s`` times the URDF's.

``friction`` is the Husky's ground friction and ``mass_scale`` scales the true robot's masses and
inertias (the Husky's links; the dynamic plant's platform and wheels), both *after* the
calibration: the drive and the inner law keep their nominal calibration and model unless the
campaign sets ``recalibrate``. The kinematic plant has neither; the dynamic plant no ground
friction. ``reference_point`` is the point a Husky reference describes (``base``: the metrics
are the base origin's, on its true pose).

``noise`` is the standard deviation of Gaussian noise added to every measured pose ``(x, y,
theta)`` [m, m, rad] (seeded per run); the metrics are computed on the true poses.
"""

from __future__ import annotations

import math
import time

import numpy as np

from ..core.config import MPCConfig
from ..core.errors import QpmpcError
from ..model.models import tracking_error
from ..model.references import SampledReference
from ..plants.bullet_tuning import HUSKY_PLANTS, husky_config
from ..terminal.cache import shared_builds
from .factory import build_controller, build_plant
from .scenarios import SCENARIOS, get_scenario
from .simulation import compute_metrics, controller_reference, point_metrics, simulate

#: Twist disturbance amplitude of the kinematic plant at ``disturbance = 1`` [m/s, rad/s].
KINEMATIC_DISTURBANCE = (0.02, 0.05)
#: Generalized force on the Husky at ``disturbance = 1`` [N, N m].
BULLET_DISTURBANCE = (9.0, 2.3)
#: Transient excluded from ``rms_position_error_settled`` [s] (at most half the run).
SETTLE = 5.0
#: Metric columns of every row, in table order.
METRIC_KEYS = (
    "cost",
    "rms_position_error",
    "rms_position_error_settled",
    "max_position_error",
    "final_position_error",
    "final_heading_error",
    "max_input_violation",
    "fallbacks",
    "solver_failures",
)


class DisturbedKinematicPlant:
    """The exact unicycle under ``u + a (0.02, 0.05) sin(0.1 t)`` (a twist disturbance), with
    ``a = scale``."""

    name = "kinematic"

    def __init__(self, scale: float) -> None:
        from ..plants.kinematic import KinematicPlant

        self.base = KinematicPlant()
        self.amp = np.asarray(KINEMATIC_DISTURBANCE) * float(scale)

    def reset(self, pose0, t0: float = 0.0) -> None:
        self.base.reset(pose0, t0)

    def advance(self, u, t: float, dt: float) -> np.ndarray:
        return self.base.advance(np.asarray(u) + self.amp * math.sin(0.1 * t), t, dt)

    def log(self) -> dict:
        return {}


class NoisyPlant:
    """Wraps ``plant``: the returned pose gets Gaussian noise of standard deviation ``std`` on
    each of ``(x, y, theta)`` [m, m, rad], drawn from ``seed``; the true poses are kept."""

    def __init__(self, plant, std: float, seed: int) -> None:
        self.plant = plant
        self.std = float(std)
        self.seed = int(seed)
        self.name = getattr(plant, "name", "plant")

    def reset(self, pose0, t0: float = 0.0) -> None:
        self.rng = np.random.default_rng(self.seed)
        self.plant.reset(pose0, t0)
        self.true = [np.array(pose0, dtype=float)]

    def advance(self, u, t: float, dt: float) -> np.ndarray:
        q = np.array(self.plant.advance(u, t, dt), dtype=float)
        self.true.append(q.copy())
        if self.std > 0:
            q += self.std * self.rng.standard_normal(3)
        return q

    def log(self) -> dict:
        out = dict(self.plant.log())
        out["true_pose"] = np.array(self.true)
        return out

    def metrics(self, t, dt) -> dict:
        return self.plant.metrics(t, dt) if hasattr(self.plant, "metrics") else {}

    def __getattr__(self, name):
        # the two-point protocol of the Husky (start_pose, metrics_point, controller_reference,
        # tracked_point_offset_m) passes through; any other missing attribute stays missing
        if name in _PASS_THROUGH:
            return getattr(self.plant, name)
        raise AttributeError(name)


_PASS_THROUGH = ("start_pose", "metrics_point", "controller_reference", "tracked_point_offset_m")


def _reference(spec: dict):
    """``(reference, config kwargs, pose0, duration, t0)`` of the spec's reference."""
    name = spec["reference"]
    if name in SCENARIOS:
        s = get_scenario(name)
        ref = s.reference()
        return ref, dict(s.config), tuple(s.pose0), s.duration, 0.0
    if not name.endswith(".csv"):
        raise QpmpcError(f"unknown reference {name!r}: a scenario name or a .csv file")
    ref = SampledReference.from_csv(name)
    first = ref.at([ref.t_start])[0]
    dur = max(ref.t_end - ref.t_start, 1.0)
    return ref, {}, (first[0], first[1], first[2]), dur, ref.t_start


def _start(spec: dict, ref, pose0, t0: float) -> tuple[float, float, float]:
    d = spec["start_distance"]
    if d is None:
        x, y, th = pose0
    else:
        xr, yr, thr = ref.at([t0])[0][:3]
        x, y, th = xr - d * math.sin(thr), yr + d * math.cos(thr), thr
    return (float(x), float(y), float(th + spec["start_heading"]))


def _scaled_robot(scale: float):
    """The dynamic plant's default robot with every mass and inertia scaled by ``scale``."""
    from ..plants.dynamics import RobotParameters

    p = RobotParameters()
    return p.with_changes(
        m_r=p.m_r * scale,
        m_w=p.m_w * scale,
        I_rz=p.I_rz * scale,
        I_wz=p.I_wz * scale,
        I_wy=p.I_wy * scale,
    )


def _plant(spec: dict, recalibrate: bool = False):
    kind, a, s = spec["plant"], spec["disturbance"], spec["model_error"]
    if kind == "kinematic":
        return DisturbedKinematicPlant(a)
    if kind == "dynamic":
        dyn = {"disturbance": "sin" if a > 0 else "none", "amplitude": (2.0 * a, 0.5 * a)}
        dyn["model_error"] = (s, s)
        if spec["mass_scale"] != 1.0:
            # the true robot changes; the inner law's nominal model stays the default robot's
            from ..plants.cascade import DynamicPlant
            from ..plants.dynamics import RobotParameters, SinusoidalDisturbance
            from ..plants.inner import make_inner

            dist = SinusoidalDisturbance((2.0 * a, 0.5 * a))
            inner = make_inner("smc", RobotParameters(), s, s)
            return DynamicPlant(_scaled_robot(spec["mass_scale"]), dist, inner)
        return build_plant("dynamic", {"dynamic": dyn})
    if kind in ("bullet", "bullet-torque"):
        opts = {
            "actuation": "torque" if kind == "bullet-torque" else "velocity",
            "disturbance": (BULLET_DISTURBANCE[0] * a, BULLET_DISTURBANCE[1] * a),
            "friction": spec["friction"],
            "mass_scale": spec["mass_scale"],
            "recalibrate": bool(recalibrate),
            "reference_point": spec["reference_point"],
        }
        if kind == "bullet-torque":
            opts["model_error"] = (s, s)
        return build_plant("bullet", {"bullet": opts})
    raise QpmpcError(f"unknown plant {kind!r}")


#: Campaign controller names that fix the MPC's linearization (``mpc`` is the default one).
LINEARIZATION_ALIASES = {"mpc-previous": "previous", "mpc-reference": "reference"}


def _controller(spec: dict, cfg: MPCConfig, ref):
    """The spec's controller on ``ref`` (the reference it must track)."""
    name = spec["controller"]
    if name in LINEARIZATION_ALIASES:  # the MPC with its linearization named, whatever the default
        lin = LINEARIZATION_ALIASES[name]
        return build_controller("mpc", cfg, ref, {"mpc": {"linearization": lin}})
    return build_controller(name, cfg, ref, {})


def _terminal_builds() -> int:
    """Certified terminal sets built so far in this process (all shared caches)."""
    return shared_builds()


def _metrics_reference(res) -> np.ndarray:
    """The reference samples the base error of ``res`` is against: the given positions with the
    tracked reference's heading and twist (as :func:`~qpmpc.run.simulation.simulate` does)."""
    ref = res.reference.copy()
    if "tracked_reference" in res.extras:
        ref[:, 2:] = res.extras["tracked_reference"][:, 2:]
    return ref


def execute_run(
    spec: dict,
    duration: float | None,
    success_bound: float,
    max_fallbacks: int,
    recalibrate: bool = False,
):
    """Run one campaign ``spec`` (a dict of :func:`~qpmpc.run.sweep_config.expand_runs`) for
    ``duration`` s (None: the reference's own); return ``{"row": {...}, "wall_s": float,
    "terminal_builds": int}``. ``success`` = final position error below ``success_bound`` [m]
    with at most ``max_fallbacks`` fallbacks; ``recalibrate``: the Husky recalibrates in its
    changed world.

    ``row`` holds the spec's axes, ``run_id``, ``seed``, the metrics of :data:`METRIC_KEYS` on
    the true poses, the plant's own metrics (e.g. ``max_slip``), ``success`` and ``error``
    (the message of a :class:`~qpmpc.core.errors.QpmpcError` that stopped the run, else "").
    """
    t_wall = time.perf_counter()
    row = dict(spec)
    builds0 = _terminal_builds()
    try:
        ref, cfg_kw, pose0, dur, t0 = _reference(spec)
        if spec["plant"] in HUSKY_PLANTS:
            cfg_kw = husky_config(cfg_kw)
        cfg = MPCConfig.from_terminal(spec["terminal"], **cfg_kw)
        plant = NoisyPlant(_plant(spec, recalibrate), spec["noise"], spec["seed"])
        start = _start(spec, ref, pose0, t0)
        try:
            tracked = controller_reference(ref, plant, cfg, t0, duration or dur)
            controller = _controller(spec, cfg, tracked)
            res = simulate(controller, ref, start, duration or dur, plant=plant, t0=t0)
        finally:
            close = getattr(plant.plant, "close", None)
            if close is not None:
                close()
        if res.extras["metrics_point"] == "base":  # the base pose is the truth already
            err, mref = res.error, _metrics_reference(res)
        else:
            err, mref = tracking_error(res.extras["true_pose"], res.reference), res.reference
        m = compute_metrics(
            err,
            res.command,
            mref,
            cfg,
            res.dt,
            fallbacks=int(res.fallback.sum()),
            solver_failures=int(res.solver_failure.sum()),
        )
        pos = np.hypot(err[:, 0], err[:, 1])
        k = int(round(min(SETTLE, 0.5 * res.steps * res.dt) / res.dt))
        m["rms_position_error_settled"] = float(np.sqrt(np.mean(pos[k:] ** 2)))
        for key in METRIC_KEYS:
            row[key] = m[key]
        tp = np.append(res.t, res.t[-1] + res.dt)  # the point metrics on the true poses
        base = res.extras.get("base_pose", res.extras["true_pose"])
        m.update(point_metrics(err, base[:, :2], ref, tp, res.dt))
        for key, val in m.items():
            if key not in row:
                row[key] = val
        for key, val in res.metrics.items():
            if key not in m and key not in row and isinstance(val, (int, float)):
                row[key] = val
        row["success"] = bool(
            m["final_position_error"] < success_bound and m["fallbacks"] <= max_fallbacks
        )
        row["error"] = ""
        builds = _terminal_builds() - builds0
    except QpmpcError as exc:
        for key in METRIC_KEYS:
            row.setdefault(key, float("nan"))
        row["success"] = False
        row["error"] = " ".join(str(exc).split())
        builds = 0
    return {"row": row, "wall_s": time.perf_counter() - t_wall, "terminal_builds": builds}


__all__ = ["METRIC_KEYS", "DisturbedKinematicPlant", "NoisyPlant", "execute_run"]

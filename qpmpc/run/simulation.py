"""Closed-loop simulation of a controller against a plant, with the metrics of docs/design.md §2."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from ..core.errors import InputError
from ..core.protocols import Controller, Plant, require
from ..core.result import STAGES
from ..core.validation import positive
from ..model.measurement import validate_pose
from ..model.metrics import distance_to_path, input_violation, percentiles_us, stage_costs
from ..model.models import tracking_error
from ..model.references import Reference
from ..plants.kinematic import KinematicPlant


@dataclass
class SimulationResult:
    """Arrays of a closed-loop run of ``K`` steps.

    ``t (K,)`` [s]; ``pose (K+1, 3)``; ``reference (K+1, 5)`` = (x, y, theta, v, w) at each pose
    time; ``command (K, 2)`` applied (v, w); ``error (K+1, 3)`` robot-frame error;
    ``fallback (K,)`` bool; ``solver_failure (K,)`` bool; ``iterations (K,)``;
    ``slack_active (K,)`` bool; ``step_us (K,)`` controller wall time [µs]; ``stage_us``:
    per-stage times ``(K,)`` [µs]; ``dt`` [s]; ``v_max``, ``w_max``: the bounds of ``U``;
    ``metrics`` and ``timing_us`` as in the JSON; ``extras``: the plant's arrays; ``terminal``:
    which terminal ingredients ran (:func:`terminal_summary`).

    ``pose`` is what the controller measured; ``reference``, ``error`` and ``metrics`` are of
    the point the reference describes (``extras["metrics_point"]``: ``"pose"`` when that is the
    measured point, ``"base"`` or ``"tracked"`` on a plant with two, see :func:`metrics_pose`).
    For the base, ``error`` and the cost take the heading and twist the robot needs to keep its
    centre on the path (the tracked reference's), the positions the given ``reference``'s.
    When the controller tracked another reference (the tracked point's, on the Husky),
    ``extras`` also holds it: ``tracked_reference (K+1, 5)`` and ``tracked_error (K+1, 3)``.
    """

    t: np.ndarray
    pose: np.ndarray
    reference: np.ndarray
    command: np.ndarray
    error: np.ndarray
    fallback: np.ndarray
    solver_failure: np.ndarray
    iterations: np.ndarray
    slack_active: np.ndarray
    step_us: np.ndarray
    stage_us: dict
    dt: float
    v_max: float
    w_max: float
    metrics: dict = field(default_factory=dict)
    timing_us: dict = field(default_factory=dict)
    extras: dict = field(default_factory=dict)
    terminal: dict = field(default_factory=dict)

    @property
    def steps(self) -> int:
        return int(self.t.size)


#: Start transient left out of the settled metrics [s] (at most half the run).
SETTLE_S = 5.0


def settle_time(steps: int, dt: float) -> float:
    """The settle time [s] of a run of ``steps`` samples of ``dt`` [s]: :data:`SETTLE_S`, or half
    the run when it is shorter than twice that."""
    return min(SETTLE_S, 0.5 * steps * dt)


def point_metrics(
    error: np.ndarray, base_xy: np.ndarray, reference, t: np.ndarray, dt: float
) -> dict:
    """The settled and base metrics of a run: ``error (K+1, 3)`` of the metrics point, the base
    origin ``base_xy (K+1, 2)`` [m], the ``reference`` it was given and the pose times ``t
    (K+1,)`` [s]. ``settled_rms_position_error``: rms of ``error`` after ``settle_s``;
    ``base_position_error_rms``: of the base against ``reference`` over the run;
    ``base_cross_track_rms`` / ``_max``: the base's distance to the reference's path (sampled
    every 10 ms over the run) after ``settle_s``."""
    K = t.size - 1
    settle = settle_time(K, dt)
    ref = reference.at(t)
    base_err = np.hypot(base_xy[:, 0] - ref[:, 0], base_xy[:, 1] - ref[:, 1])
    path = reference.at(np.arange(t[0], t[-1] + 1e-9, min(0.01, dt)))[:, :2]
    keep = t >= t[0] + settle - 1e-9
    ct = distance_to_path(base_xy[keep], path)
    pos = np.hypot(error[keep, 0], error[keep, 1])
    return {
        "settle_s": settle,
        "settled_rms_position_error": float(np.sqrt(np.mean(pos**2))),
        "base_position_error_rms": float(np.sqrt(np.mean(base_err**2))),
        "base_cross_track_rms": float(np.sqrt(np.mean(ct**2))),
        "base_cross_track_max": float(ct.max()),
    }


def controller_reference(reference: Reference, plant, config, t0: float, duration: float):
    """The reference a controller must be built on to make ``plant`` follow ``reference``
    (from ``t0`` for ``duration`` s with ``config``'s bounds and horizon): the plant's
    ``controller_reference(reference, t0, t1, v_max, w_max)`` if it has one (the Husky: the
    tracked point's reference whose base follows ``reference``), else ``reference``."""
    f = getattr(plant, "controller_reference", None)
    if f is None:
        return reference
    t1 = t0 + duration + (config.horizon + 2) * config.dt
    return f(reference, t0, t1, config.v_max, config.w_max)


def metrics_pose(plant, pose: np.ndarray, extras: dict) -> tuple[np.ndarray, str]:
    """``(poses (K+1, 3), name)`` of the point the run's reference describes: the base origin
    (``extras["base_pose"]``) on a plant whose ``metrics_point`` is ``"base"``, else the measured
    ``pose`` (``"tracked"`` on such a plant, ``"pose"`` on a plant with one point)."""
    point = getattr(plant, "metrics_point", None)
    if point == "base" and "base_pose" in extras:
        return extras["base_pose"], "base"
    return pose, point or "pose"


def _check_reference(controller, reference, plant):
    """The metrics reference of a run (``reference``, or the base reference the controller's
    reference was built from); an :class:`InputError` when a plant whose reference is its base
    would be driven by a controller built on the base reference itself."""
    own = controller.reference
    base = getattr(own, "base_reference", None)
    if reference is None:
        reference = base if base is not None else own
    offset = getattr(plant, "tracked_point_offset_m", 0.0)
    if getattr(plant, "metrics_point", None) == "base" and offset != 0.0:
        if base is None or abs(getattr(own, "offset", 0.0) - offset) > 1e-12:
            raise InputError(
                f"the plant measures a point {offset:+.3f} m from its base and the reference "
                "describes the base: build the controller on qpmpc.run.simulation."
                "controller_reference(reference, plant, config, t0, duration) (or use "
                "reference_point='tracked')"
            )
    return reference


def compute_metrics(
    error: np.ndarray, command: np.ndarray, reference: np.ndarray, cfg, dt: float, **counts
) -> dict:
    """The ``metrics`` dict of a run (``error``, ``reference``: K+1 rows; ``command``: K) with
    the weights and bounds of ``cfg`` (an :class:`~qpmpc.MPCConfig`), the sample time ``dt``
    [s] and the counts ``fallbacks``, ``solver_failures``, ``deadline_misses`` (default 0)."""
    K = command.shape[0]
    pos = np.hypot(error[:, 0], error[:, 1])
    v_max, w_max = cfg.v_max, cfg.w_max
    fallbacks, solver_failures, deadline_misses = (
        counts.get(k, 0) for k in ("fallbacks", "solver_failures", "deadline_misses")
    )
    return {
        "cost": float(stage_costs(error[:K], command, reference[:K], cfg.Q, cfg.P, dt).sum()),
        "rms_position_error": float(np.sqrt(np.mean(pos**2))),
        "max_position_error": float(pos.max()),
        "final_position_error": float(pos[-1]),
        "final_heading_error": float(abs(error[-1, 2])),
        "max_input_violation": input_violation(command, v_max, w_max),
        "fallbacks": int(fallbacks),
        "solver_failures": int(solver_failures),
        "deadline_misses": int(deadline_misses),
    }


def terminal_summary(
    controller,
    certified: np.ndarray,
    imposed: np.ndarray,
    slack: np.ndarray,
    cut_rounds: np.ndarray | None = None,
    cuts_exhausted: np.ndarray | None = None,
) -> dict:
    """The ``terminal`` object of a run: which terminal ingredients actually ran.

    ``mode``: the configured terminal set (``"lqr"`` certified, ``"paper"``, ``"none"``);
    ``terminal_set``: whether the controller has terminal rows at all; per-step counts
    ``steps_certified`` (the horizon-end twist had a certified set), ``steps_imposed`` (its rows
    were in the problem), ``steps_slack_active``, ``steps_uncertified`` (the certified default
    was wanted but no set existed for the twist); ``cells``: certified twist cells available;
    with the slot rows' per-step ``cut_rounds (K,)`` and ``cuts_exhausted (K,)``
    (:mod:`qpmpc.mpc.terminal_slots`): ``cut_rounds`` (their sum), ``steps_cut`` (steps with a
    cut round) and ``steps_cuts_exhausted`` (steps left with a violated row).
    """
    provider = controller.terminal  # None for the explicit laws
    n_rows = provider.n_rows if provider is not None else 0
    mode = controller.config.terminal_set if provider is not None else "none"
    K = int(certified.size)
    n_cert = int(np.count_nonzero(certified))
    return {
        "mode": mode,
        "terminal_set": bool(n_rows > 0),
        "steps": K,
        "steps_certified": n_cert,
        "steps_imposed": int(np.count_nonzero(imposed)),
        "steps_slack_active": int(np.count_nonzero(slack)),
        "steps_uncertified": K - n_cert if mode == "lqr" and n_rows > 0 else 0,
        "cells": int(provider.cells) if provider is not None else 0,
        "cut_rounds": int(cut_rounds.sum()) if cut_rounds is not None else 0,
        "steps_cut": int(np.count_nonzero(cut_rounds)) if cut_rounds is not None else 0,
        "steps_cuts_exhausted": (
            int(np.count_nonzero(cuts_exhausted)) if cuts_exhausted is not None else 0
        ),
    }


@dataclass(frozen=True)
class RunRecord:
    """What a closed-loop run measured: ``pose (K+1, 3)`` at the times ``t (K,)`` and one sample
    later, every ``dt`` s; per step the ``command (K, 2)``, the ``fallback`` and
    ``solver_failure`` flags ``(K,)``, ``step_us (K,)`` and ``stage_us`` (stage -> ``(K,)``,
    NaN where not measured); the run's ``deadline_misses``."""

    t: np.ndarray
    dt: float
    pose: np.ndarray
    command: np.ndarray
    fallback: np.ndarray
    solver_failure: np.ndarray
    deadline_misses: int
    step_us: np.ndarray
    stage_us: dict


def summarize_run(
    reference: Reference,
    cfg,
    plant,
    run: RunRecord,
    heading_from: Reference | None = None,
) -> tuple[np.ndarray, np.ndarray, dict, dict]:
    """The end of a closed-loop run: reference ``(K+1, 5)`` and error ``(K+1, 3)`` at the pose
    times, the ``metrics`` (plus the plant's own, if it has ``metrics(t, dt)``) and the timing
    percentiles of the step and of every stage that was measured. ``heading_from``: a reference
    whose heading and twist the error and the cost use instead of ``reference``'s (positions
    stay ``reference``'s; the Husky's base: the heading and twist its tracked point needs to keep
    the centre on the given path)."""
    t, dt = run.t, run.dt
    ref = reference.at(np.append(t, t[-1] + dt))
    mref = ref
    if heading_from is not None:
        mref = ref.copy()
        mref[:, 2:] = heading_from.at(np.append(t, t[-1] + dt))[:, 2:]
    error = tracking_error(run.pose, mref)
    metrics = compute_metrics(
        error,
        run.command,
        mref,
        cfg,
        dt,
        fallbacks=int(run.fallback.sum()),
        solver_failures=int(run.solver_failure.sum()),
        deadline_misses=run.deadline_misses,
    )
    metrics.update(plant.metrics(t, dt))
    timing = {"step": percentiles_us(run.step_us)}
    for s, arr in run.stage_us.items():
        if np.any(np.isfinite(arr)):
            timing[s] = percentiles_us(arr)
    return ref, error, metrics, timing


def _echo(extras: dict, controller, point: str) -> None:
    """The run's settings the JSON echoes: the metrics point and the linearization (possibly the
    default one) of a controller that has one."""
    extras["metrics_point"] = point
    lin = linearization_of(controller)
    if lin is not None:
        extras["linearization"] = lin


def linearization_of(controller) -> str | None:
    """The linearization a controller runs (``"reference"``/``"previous"``; a generated one: what
    it was generated with), ``None`` for controllers without one (NMPC, laws)."""
    lin = getattr(controller, "linearization", None)
    if lin is None:
        manifest = getattr(getattr(controller, "project", None), "manifest", None) or {}
        lin = manifest.get("linearization")
    return lin if isinstance(lin, str) else None


def start_run(controller, reference, plant, q0: np.ndarray, t0: float):
    """Check and reset a run: ``(metrics reference, start pose (3,))``. The metrics reference is
    ``reference`` or the one the controller's was built from (:func:`_check_reference`); the
    plant and the controller are reset, the plant at ``q0`` (the Husky: its base, or its tracked
    point with ``reference_point="tracked"``); the start pose is what the controller measures
    first (the plant's ``start_pose()`` if it has one, else ``q0``)."""
    reference = _check_reference(controller, reference, plant)
    plant.reset(q0, t0)
    controller.reset()
    start = getattr(plant, "start_pose", None)
    return reference, (np.asarray(start(), dtype=float) if start is not None else q0)


def finish_run(
    controller, reference: Reference, plant, run: RunRecord
) -> tuple[np.ndarray, np.ndarray, dict, dict, dict]:
    """``(reference (K+1, 5), error (K+1, 3), metrics, timing, extras)`` of a measured ``run``:
    :func:`summarize_run` on the point the reference describes
    (:func:`metrics_pose`), the settled and base metrics (:func:`point_metrics`), the plant's
    arrays, the echoed settings and, when the controller tracked another reference, that
    reference and its error. Shared by :func:`simulate` and the fixed-rate loop."""
    pose, dt = run.pose, run.dt
    extras = dict(plant.log())
    mpose, point = metrics_pose(plant, pose, extras)
    own = controller.reference
    heading = own if point == "base" and getattr(own, "base_reference", None) is not None else None
    ref, error, metrics, timing = summarize_run(
        reference, controller.config, plant, replace(run, pose=mpose), heading_from=heading
    )
    tp = np.append(run.t, run.t[-1] + dt)
    metrics.update(point_metrics(error, extras.get("base_pose", pose)[:, :2], reference, tp, dt))
    _echo(extras, controller, point)
    if own is not reference:
        tracked = own.at(tp)
        extras["tracked_reference"] = tracked
        extras["tracked_error"] = tracking_error(pose, tracked)
    return ref, error, metrics, timing, extras


def simulate(
    controller,
    reference: Reference | None = None,
    pose0=(0.0, 0.0, 0.0),
    duration: float = 10.0,
    plant=None,
    t0: float = 0.0,
    progress: Callable[[int, int], None] | None = None,
) -> SimulationResult:
    """Run ``controller`` in closed loop for ``duration`` s (``K = round(duration/dt)`` steps).

    ``controller`` is a :class:`~qpmpc.core.protocols.Controller` (``config`` for ``dt``, bounds,
    weights; ``step(pose, t) -> StepResult``); the run starts at ``pose0 (3,)`` at time ``t0``
    [s] (on a plant with ``start_pose()``, the pose its ``reset`` placed: the Husky's base);
    ``reference`` (what the metrics measure against) defaults to ``controller.reference`` (or the
    base reference it was built from by :func:`controller_reference`);
    ``plant`` defaults to the exact kinematic unicycle; a plant may add metrics through an
    optional ``metrics(t, dt) -> dict`` and arrays through ``log() -> dict`` (JSON extras).
    ``progress(k, K)`` is called every step.
    """
    require(controller, Controller, "controller")
    cfg = controller.config
    dt = cfg.dt
    dur = positive("duration [s]", duration, error=InputError)
    K = max(1, int(round(dur / dt)))
    q0 = validate_pose(pose0)
    plant = plant if plant is not None else KinematicPlant()
    require(plant, Plant, "plant")
    reference, start = start_run(controller, reference, plant, q0, t0)

    t = t0 + dt * np.arange(K)
    pose = np.empty((K + 1, 3))
    pose[0] = start  # the start the controller measures
    command = np.empty((K, 2))
    rec = {
        n: np.zeros(K, dtype=bool) for n in ("fallback", "failure", "slack", "cert", "imp", "exh")
    }
    iters, cuts = np.zeros(K, dtype=np.int64), np.zeros(K, dtype=np.int64)
    step_us = np.empty(K)
    stage_us = {s: np.full(K, np.nan) for s in STAGES}
    for k in range(K):
        res = controller.step(pose[k], t[k])
        command[k] = res.u
        rec["fallback"][k] = res.fallback
        rec["failure"][k] = res.fallback and res.status_val != 0
        rec["slack"][k] = res.slack_active
        rec["cert"][k] = res.terminal_certified
        rec["imp"][k] = res.terminal_imposed
        cuts[k], rec["exh"][k] = res.terminal_cut_rounds, res.terminal_cuts_exhausted
        iters[k] = res.iterations
        step_us[k] = res.timings_us.get("total", np.nan)
        for s in STAGES:
            if s in res.timings_us:
                stage_us[s][k] = res.timings_us[s]
        pose[k + 1] = plant.advance(command[k], t[k], dt)
        if progress is not None:
            progress(k + 1, K)
    run = RunRecord(t, dt, pose, command, rec["fallback"], rec["failure"], 0, step_us, stage_us)
    ref, error, metrics, timing, extras = finish_run(controller, reference, plant, run)
    return SimulationResult(
        t=t, pose=pose, reference=ref, command=command, error=error, fallback=rec["fallback"],
        solver_failure=rec["failure"], iterations=iters, slack_active=rec["slack"],
        step_us=step_us, stage_us={s: a for s, a in stage_us.items() if np.any(np.isfinite(a))},
        dt=dt, v_max=cfg.v_max, w_max=cfg.w_max, metrics=metrics, timing_us=timing,
        extras=extras,
        terminal=terminal_summary(
            controller, rec["cert"], rec["imp"], rec["slack"], cuts, rec["exh"]
        ),
    )  # fmt: skip

"""Closed-loop simulation of a controller against a plant, with the metrics of design.md §2."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .controller import validate_pose
from .errors import InputError
from .metrics import input_violation, percentiles_us, stage_costs
from .models import tracking_error
from .plants import KinematicPlant
from .references import Reference
from .result import STAGES


@dataclass
class SimulationResult:
    """Arrays of a closed-loop run of ``K`` steps.

    ``t (K,)`` [s]; ``pose (K+1, 3)``; ``reference (K+1, 5)`` = (x, y, theta, v, w) at each pose
    time; ``command (K, 2)`` applied (v, w); ``error (K+1, 3)`` robot-frame error;
    ``fallback (K,)`` bool; ``iterations (K,)``; ``step_us (K,)`` controller wall time [µs];
    ``stage_us``: per-stage times ``(K,)`` [µs]; ``metrics`` and ``timing_us`` as in the JSON.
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

    @property
    def steps(self) -> int:
        return int(self.t.size)


def compute_metrics(
    error: np.ndarray,
    command: np.ndarray,
    reference: np.ndarray,
    Q: np.ndarray,
    P: np.ndarray,
    dt: float,
    v_max: float,
    w_max: float,
    fallbacks: int = 0,
    solver_failures: int = 0,
    deadline_misses: int = 0,
) -> dict:
    """The ``metrics`` dict of a run (``error``, ``reference``: K+1 rows; ``command``: K)."""
    K = command.shape[0]
    pos = np.hypot(error[:, 0], error[:, 1])
    return {
        "cost": float(stage_costs(error[:K], command, reference[:K], Q, P, dt).sum()),
        "rms_position_error": float(np.sqrt(np.mean(pos**2))),
        "max_position_error": float(pos.max()),
        "final_position_error": float(pos[-1]),
        "final_heading_error": float(abs(error[-1, 2])),
        "max_input_violation": input_violation(command, v_max, w_max),
        "fallbacks": int(fallbacks),
        "solver_failures": int(solver_failures),
        "deadline_misses": int(deadline_misses),
    }


def summarize_run(
    reference: Reference,
    cfg,
    plant,
    t: np.ndarray,
    dt: float,
    pose: np.ndarray,
    command: np.ndarray,
    fallback: np.ndarray,
    solver_failure: np.ndarray,
    deadline_misses: int,
    step_us: np.ndarray,
    stage_us: dict,
) -> tuple[np.ndarray, np.ndarray, dict, dict]:
    """The end of a closed-loop run: reference ``(K+1, 5)`` and error ``(K+1, 3)`` at the pose
    times, the ``metrics`` (plus the plant's own, if it has ``metrics(t, dt)``) and the timing
    percentiles of the step and of every stage that was measured."""
    ref = reference.at(np.append(t, t[-1] + dt))
    error = tracking_error(pose, ref)
    metrics = compute_metrics(
        error,
        command,
        ref,
        cfg.Q,
        cfg.P,
        dt,
        cfg.v_max,
        cfg.w_max,
        fallbacks=int(fallback.sum()),
        solver_failures=int(solver_failure.sum()),
        deadline_misses=deadline_misses,
    )
    if hasattr(plant, "metrics"):
        metrics.update(plant.metrics(t, dt))
    timing = {"step": percentiles_us(step_us)}
    for s, arr in stage_us.items():
        if np.any(np.isfinite(arr)):
            timing[s] = percentiles_us(arr)
    return ref, error, metrics, timing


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

    ``controller`` is anything with ``config`` (for ``dt``, bounds, weights) and
    ``step(pose, t) -> StepResult``; ``reference`` defaults to ``controller.reference``;
    ``plant`` defaults to the exact kinematic unicycle; a plant may add metrics through an
    optional ``metrics(t, dt) -> dict`` and arrays through ``log() -> dict`` (JSON extras).
    ``progress(k, K)`` is called every step.
    """
    cfg = controller.config
    reference = reference if reference is not None else controller.reference
    dt = cfg.dt
    try:
        dur = float(duration)
    except (TypeError, ValueError):
        raise InputError(f"duration must be a number of seconds, got {duration!r}") from None
    if not math.isfinite(dur) or dur <= 0:
        raise InputError(f"duration must be a finite number > 0 s, got {duration!r}")
    K = max(1, int(round(dur / dt)))
    q0 = validate_pose(pose0)
    plant = plant if plant is not None else KinematicPlant()
    plant.reset(q0, t0)
    if hasattr(controller, "reset"):
        controller.reset()

    t = t0 + dt * np.arange(K)
    pose = np.empty((K + 1, 3))
    command = np.empty((K, 2))
    fallback = np.zeros(K, dtype=bool)
    solver_failure = np.zeros(K, dtype=bool)
    slack = np.zeros(K, dtype=bool)
    iters = np.zeros(K, dtype=np.int64)
    step_us = np.empty(K)
    stage_us = {s: np.full(K, np.nan) for s in STAGES}
    pose[0] = q0
    for k in range(K):
        res = controller.step(pose[k], t[k])
        command[k] = res.u
        fallback[k] = res.fallback
        solver_failure[k] = res.fallback and res.status_val != 0
        slack[k] = res.slack_active
        iters[k] = res.iterations
        step_us[k] = res.timings_us.get("total", np.nan)
        for s in STAGES:
            if s in res.timings_us:
                stage_us[s][k] = res.timings_us[s]
        pose[k + 1] = plant.advance(command[k], t[k], dt)
        if progress is not None:
            progress(k + 1, K)
    ref, error, metrics, timing = summarize_run(
        reference, cfg, plant, t, dt, pose, command, fallback, solver_failure, 0, step_us, stage_us
    )
    stage_us = {s: a for s, a in stage_us.items() if np.any(np.isfinite(a))}
    return SimulationResult(
        t=t,
        pose=pose,
        reference=ref,
        command=command,
        error=error,
        fallback=fallback,
        solver_failure=solver_failure,
        iterations=iters,
        slack_active=slack,
        step_us=step_us,
        stage_us=stage_us,
        dt=dt,
        v_max=cfg.v_max,
        w_max=cfg.w_max,
        metrics=metrics,
        timing_us=timing,
        extras=plant.log(),
    )

"""Controllers stepped in turns, each on its own closed loop, in one process.

Host noise (another process, a frequency change) hits whatever runs at that moment; taking turns
in blocks of steps spreads it over every controller, so that the ratios of their times are
meaningful even when the absolute times drift. Each controller drives its own exact unicycle from
the same start on the same reference; its step is timed from outside (``perf_counter_ns`` around
``step``), so every controller is charged the same way, and its per-stage ``timings_us`` and, for
OSQP-based controllers, the time OSQP itself reports for its update and solve are kept too.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from qpmpc.model.metrics import stage_costs
from qpmpc.model.models import tracking_error, unicycle_step

_ns = time.perf_counter_ns
_cpu_ns = time.thread_time_ns


def osqp_own_us(controller) -> float:
    """OSQP's own update + solve time [µs] of the controller's last solve (NaN if unknown)."""
    info = getattr(controller, "last_info", None)
    if info is None:
        qp = getattr(controller, "qp", None)
        solver = getattr(qp, "solver", None)
        ext = getattr(solver, "_solver", None)
        info = getattr(ext, "info", None)
    if info is None:
        return float("nan")
    return (float(info.update_time) + float(info.solve_time)) * 1e6


@dataclass
class Run:
    """One controller's closed loop: ``steps`` steps of ``dt`` from ``pose0`` at ``t = 0``.

    ``make`` builds the controller; after :func:`interleave` the arrays hold per-step wall time
    ``step_us (K,)``, the thread's CPU time ``cpu_us (K,)`` (robust to other processes on a
    loaded machine; it includes the wall-time reads), stage times ``stage_us`` (name ->
    ``(K,)``), OSQP's own time ``osqp_us (K,)``, iterations, fallbacks, poses ``(K+1, 3)`` and
    commands ``(K, 2)``.
    """

    name: str
    make: Callable[[], object]
    steps: int
    pose0: tuple[float, float, float]
    controller: object = None
    k: int = 0
    step_us: np.ndarray = field(default=None, repr=False)
    cpu_us: np.ndarray = field(default=None, repr=False)
    osqp_us: np.ndarray = field(default=None, repr=False)
    iterations: np.ndarray = field(default=None, repr=False)
    fallback: np.ndarray = field(default=None, repr=False)
    pose: np.ndarray = field(default=None, repr=False)
    command: np.ndarray = field(default=None, repr=False)
    stage_us: dict = field(default_factory=dict, repr=False)
    error: str | None = None

    def start(self) -> None:
        """Build the controller and the arrays."""
        self.controller = self.make()
        K = self.steps
        self.step_us = np.full(K, np.nan)
        self.cpu_us = np.full(K, np.nan)
        self.osqp_us = np.full(K, np.nan)
        self.iterations = np.zeros(K, dtype=np.int64)
        self.fallback = np.zeros(K, dtype=bool)
        self.pose = np.empty((K + 1, 3))
        self.pose[0] = self.pose0
        self.command = np.empty((K, 2))

    @property
    def done(self) -> bool:
        return self.k >= self.steps or self.error is not None

    def advance(self, n: int, dt: float) -> None:
        """Run up to ``n`` more closed-loop steps."""
        ctl = self.controller
        for _ in range(min(n, self.steps - self.k)):
            k = self.k
            q = self.pose[k]
            c0 = _cpu_ns()
            t0 = _ns()
            res = ctl.step(q, k * dt)
            t1 = _ns()
            self.cpu_us[k] = (_cpu_ns() - c0) * 1e-3
            self.step_us[k] = (t1 - t0) * 1e-3
            self.osqp_us[k] = osqp_own_us(ctl)
            self.iterations[k] = res.iterations
            self.fallback[k] = res.fallback
            for s, v in res.timings_us.items():
                arr = self.stage_us.get(s)
                if arr is None:
                    arr = self.stage_us[s] = np.full(self.steps, np.nan)
                arr[k] = v
            self.command[k] = res.u
            self.pose[k + 1] = unicycle_step(q, res.u, dt)
            self.k += 1

    def cost(self, reference, config, steps: int) -> float:
        """Closed-loop cost ``sum dt (p'Qp + u_e'P u_e)`` over the first ``steps`` steps."""
        K = min(steps, self.k)
        t = config.dt * np.arange(K)
        ref = reference.at(t)
        err = tracking_error(self.pose[:K], ref)
        return float(stage_costs(err, self.command[:K], ref, config.Q, config.P, config.dt).sum())


def interleave(runs: list[Run], dt: float, block: int = 50, log=None) -> None:
    """Step every run in turns, ``block`` steps each (scaled to its length, so that runs of
    different lengths end together), until all are done. A run whose controller raises is
    stopped and keeps the message in ``error``."""
    longest = max(r.steps for r in runs)
    for r in runs:
        if r.controller is None:
            r.start()
    while not all(r.done for r in runs):
        for r in runs:
            if r.done:
                continue
            n = max(1, int(round(block * r.steps / longest)))
            try:
                r.advance(n, dt)
            except Exception as exc:  # report, do not lose the other controllers' figures
                r.error = f"{type(exc).__name__}: {exc}"
                if log:
                    log(f"  {r.name}: stopped at step {r.k}: {r.error}")

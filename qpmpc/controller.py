"""The kinematic tracking MPC: one warm-started OSQP solve per sample (design.md §3-4)."""

from __future__ import annotations

import math
import time

import numpy as np

from .config import MPCConfig
from .discretization import discretize_reference
from .errors import ConfigError, InputError
from .lqr import LQRCache
from .models import tracking_error, tracking_error_single
from .qp import OSQP_MAX_ITER, OSQP_SOLVED, OSQP_SOLVED_INACCURATE, TrackingQP
from .references import Reference, held_twists
from .relinearize import METHODS as RELIN_METHODS
from .relinearize import Relinearizer
from .result import StepResult
from .terminal import TerminalProvider, make_terminal_provider

_ns = time.perf_counter_ns


def validate_pose(pose) -> np.ndarray:
    """Return ``pose`` as a float array ``(3,)`` or raise :class:`InputError`."""
    try:
        q = np.asarray(pose, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"pose must be numeric (x, y, theta), got {pose!r}") from None
    if q.shape != (3,):
        raise InputError(f"pose must have shape (3,) = (x, y, theta), got shape {q.shape}")
    if not np.all(np.isfinite(q)):
        raise InputError(f"pose must be finite, got {q.tolist()}")
    return q


def validate_time(t) -> float:
    try:
        tf = float(t)
    except (TypeError, ValueError):
        raise InputError(f"t must be a number [s], got {t!r}") from None
    if not math.isfinite(tf):
        raise InputError(f"t must be finite, got {t!r}")
    return tf


def sample_reference(
    reference: Reference, pose, t, dt: float, N: int, out: np.ndarray
) -> tuple[np.ndarray, float, np.ndarray]:
    """Validated ``pose (3,)`` and ``t`` [s], and the reference over the horizon written into
    ``out (N+1, 5)``; :class:`InputError` on bad input or a non-finite reference sample."""
    q = validate_pose(pose)
    t = validate_time(t)
    ref = reference.horizon(t, dt, N, out=out)
    if not np.all(np.isfinite(ref)):
        raise InputError(f"reference is not finite at t={t:g} s")
    return q, t, ref


def saturate(u: np.ndarray, v_max: float, w_max: float) -> np.ndarray:
    """Project ``u = (v, w)`` (2,) onto ``U`` in place; NaN becomes 0, so the result is in ``U``."""
    v, w = float(u[0]), float(u[1])
    u[0] = min(max(v, 0.0), v_max) if v == v else 0.0
    u[1] = min(max(w, -w_max), w_max) if w == w else 0.0
    return u


class TrackingMPC:
    """Linearized tracking MPC for a unicycle, solved with OSQP.

    Parameters
    ----------
    config : MPCConfig
        Horizon, sample time, weights, bounds, terminal options and solver settings.
    reference : Reference
        The trajectory to track; rejected if its twist leaves ``U`` anywhere.
    linearization : {"reference", "previous"}
        ``"reference"``: linearize around the reference (design.md §3; the QP cost uses
        ``u_e ~ -du``). ``"previous"`` (RTI): linearize the exact sampled-data error map around the
        shifted previous prediction (states and inputs; stage 0 at the measured error) with its
        affine term, and give the QP the exact gradient of the cost with the exact ``u_e`` through
        a linear term (:mod:`qpmpc.relinearize`); the first step, or one after a fallback, uses
        the reference linearization.
    sqp_iterations : int
        QP solves per step (default 1, i.e. RTI); each extra one re-linearizes around the last
        QP solution. Converged SQP iterations reach the NMPC's KKT point.
    cold_start_iterations : int
        With ``"previous"``: SQP iterations on a step without a usable previous plan (the first
        one), which starts from the reference linearization (default 10; stops early when the
        iterates stop moving). Set 1 to bound the first step's time like the others.
    prepare_terminal : bool
        Build the terminal sets for all twists of the reference at construction (default), so
        that no step pays for a set construction; ``False`` builds them lazily.
    relinearization : {"exact", "zoh"}
        Model used by ``"previous"`` and by extra SQP iterations: Jacobians of the exact sampled
        map, or the ZOH (augmented ``expm``) of the continuous linearization frozen at each stage
        start.

    Each :meth:`step` samples the reference over the horizon, forms the robot-frame error,
    linearizes around the reference with the twist held over each stage taken as the mean of
    the twists at its ends (:func:`~qpmpc.references.held_twists`; closed-form ZOH, only
    recomputed when the twists change),
    updates the QP in place, solves warm-started from the shifted previous solution and gates
    the result. The command is always inside ``U``; when the solve is unusable the next input of
    the previous plan, else the LQR law saturated to ``U``, is applied and ``fallback`` is set.
    """

    def __init__(
        self,
        config: MPCConfig,
        reference: Reference,
        linearization: str = "reference",
        sqp_iterations: int = 1,
        relinearization: str = "exact",
        cold_start_iterations: int = 10,
        prepare_terminal: bool = True,
    ) -> None:
        if linearization not in ("reference", "previous"):
            raise ConfigError(
                f"linearization must be 'reference' or 'previous', got {linearization!r}"
            )
        for name, val in (
            ("sqp_iterations", sqp_iterations),
            ("cold_start_iterations", cold_start_iterations),
        ):
            if isinstance(val, bool) or not isinstance(val, (int, np.integer)) or val < 1:
                raise ConfigError(f"{name} must be an integer >= 1, got {val!r}")
        if relinearization not in RELIN_METHODS:
            raise ConfigError(
                f"relinearization must be one of {', '.join(RELIN_METHODS)}, got "
                f"{relinearization!r}"
            )
        self.linearization = linearization
        self.sqp_iterations = int(sqp_iterations)
        self.cold_start_iterations = int(cold_start_iterations)
        if not isinstance(config, MPCConfig):
            raise TypeError(f"config must be an MPCConfig, got {type(config).__name__}")
        if not isinstance(reference, Reference):
            raise TypeError(f"reference must be a qpmpc Reference, got {type(reference).__name__}")
        reference.check_input_bounds(config.v_max, config.w_max)
        self.config = config
        self.reference = reference
        self.terminal: TerminalProvider = make_terminal_provider(config)
        if prepare_terminal and hasattr(self.terminal, "prepare"):
            # Build the certified sets for every twist the reference visits now, not on the
            # first step that reaches a new twist cell (up to ~0.7 s each).
            self.terminal.prepare(reference.twist_samples())
        N = config.horizon
        self.qp = TrackingQP(
            N,
            config.dt,
            config.Q,
            config.P,
            n_terminal_rows=self.terminal.n_rows,
            soft_terminal=config.terminal_soft,
            terminal_penalty=config.terminal_penalty,
            settings=config.solver,
        )
        self._fallback_lqr = LQRCache(
            config.dt, config.Q, config.P, resolution=1e-3, v_floor=0.05 * config.v_max
        )
        # Preallocated per-step buffers.
        self._ref = np.empty((N + 1, 5))
        self._A = np.zeros((N, 3, 3))
        self._B = np.zeros((N, 3, 2))
        self._twist = np.empty((N, 2))  # twist held over each stage
        self._twist_lin = np.full((N, 2), np.nan)  # twists the current A, B were built for
        self._lo = np.empty((N, 2))
        self._hi = np.empty((N, 2))
        self._u_plan_buf = np.empty((N, 2))
        self._u_lo = np.array([0.0, -config.w_max])
        self._u_hi = np.array([config.v_max, config.w_max])
        self._relin = Relinearizer(N, config.dt, config.Q, config.P, method=relinearization)
        self._relin_const = 0.0  # QP objective + this = quadratic model of J
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget the warm start and the stored plan (call before a new run)."""
        N = self.config.horizon
        self._x_prev: np.ndarray | None = None
        self._y_prev: np.ndarray | None = None
        self._plan_u = np.full((N, 2), np.nan)
        self._plan_t: float | None = None
        self._p_hint: np.ndarray | None = None
        self.terminal.reset()

    def set_max_iter(self, max_iter: int) -> None:
        """Change OSQP's iteration cap at run time (the fixed-rate loop sets it from a budget)."""
        if isinstance(max_iter, bool) or int(max_iter) != max_iter or max_iter < 1:
            raise InputError(f"max_iter must be an integer >= 1, got {max_iter!r}")
        self.qp.solver.update_settings(max_iter=int(max_iter))

    @property
    def horizon(self) -> int:
        return self.config.horizon

    # ------------------------------------------------------------------ step
    def step(self, pose, t: float) -> StepResult:
        """Command for the measured ``pose (3,)`` = (x [m], y [m], theta [rad]) at time ``t`` [s].

        Raises :class:`~qpmpc.errors.InputError` on a malformed pose or time (use
        :meth:`fallback_command` to obtain a safe command in that case).
        """
        t0 = _ns()
        cfg = self.config
        N, dt = cfg.horizon, cfg.dt
        timings: dict[str, float] = {}
        q, t, ref = sample_reference(self.reference, pose, t, dt, N, self._ref)
        t1 = _ns()
        timings["reference"] = (t1 - t0) * 1e-3

        p0 = tracking_error_single(q, ref[0], np.empty(3))
        twist = held_twists(ref, out=self._twist)
        n_sqp = self.sqp_iterations
        if self.linearization != "previous":
            warm_relin = False
        else:
            warm_relin = (
                self._x_prev is not None
                and self._plan_t is not None
                and round((t - self._plan_t) / dt) == 1
            )
            if not warm_relin:
                n_sqp = max(n_sqp, self.cold_start_iterations)
        if warm_relin:
            relin = self._relin
            relin.shift_previous(
                p0, self.qp.states(self._x_prev), self._plan_u, twist, cfg.v_max, cfg.w_max
            )
            relin.linearize(twist)
            relin.load(self.qp)
            self._relin_const = relin.const
            self._twist_lin.fill(np.nan)  # the QP no longer holds the reference model
        else:
            if self._relin.loaded:
                self._relin.unload(self.qp)
                self._relin_const = 0.0
            if not np.array_equal(twist, self._twist_lin):
                discretize_reference(twist[:, 0], twist[:, 1], dt, out=(self._A, self._B))
                self._twist_lin[...] = twist
                self.qp.set_dynamics(self._A, self._B)
        t2 = _ns()
        timings["linearize"] = (t2 - t1) * 1e-3

        qp = self.qp
        qp.set_initial_error(p0)
        np.negative(twist, out=self._lo)
        self._lo[:, 1] -= cfg.w_max
        self._hi[:, 0] = cfg.v_max - twist[:, 0]
        self._hi[:, 1] = cfg.w_max - twist[:, 1]
        qp.set_input_box(self._lo, self._hi)
        term = self.terminal.ingredients(ref[N, 3], ref[N, 4], self._p_hint)
        qp.set_terminal(term.P_f, term.H, term.h, imposed=term.imposed)
        if self._x_prev is not None and cfg.solver.warm_start:
            qp.warm_start_shifted(self._x_prev, self._y_prev)
        t3 = _ns()
        timings["qp_update"] = (t3 - t2) * 1e-3

        sol = qp.solve()
        if n_sqp > 1:
            sol = self._sqp_iterate(sol, twist, n_sqp)
        t4 = _ns()
        timings["solve"] = (t4 - t3) * 1e-3

        reason = self._gate(sol)
        if reason is None:
            x = sol.x
            du = qp.inputs(x)
            # OSQP meets the box only to its tolerance: project the whole plan onto U.
            u_plan = np.add(twist, du, out=self._u_plan_buf)
            np.clip(u_plan, self._u_lo, self._u_hi, out=u_plan)
            u = u_plan[0].copy()
            self._x_prev, self._y_prev = x.copy(), sol.y.copy()
            self._plan_u[...] = u_plan
            self._plan_t = t
            states = qp.states(x).copy()
            self._p_hint = states[N]
            slack = qp.slacks(x)
            slack_max = float(slack.max()) if slack.size else 0.0
            result = StepResult(
                u=u,
                status=sol.status,
                status_val=sol.status_val,
                iterations=sol.iterations,
                error=p0,
                predicted_states=states,
                predicted_inputs=u_plan.copy(),
                cost=sol.objective + self._relin_const,
                # Above OSQP's resolution: at eps 1e-5 an inactive slack reads up to ~6e-6.
                slack_active=slack_max > 10.0 * (cfg.solver.eps_abs + cfg.solver.eps_rel),
                slack_max=slack_max,
            )
        else:
            # Do not warm start from garbage next time.
            self._x_prev = self._y_prev = None
            u, source = self._fallback(t, q, ref[0])
            result = StepResult(
                u=u,
                status=sol.status,
                status_val=sol.status_val,
                iterations=sol.iterations,
                error=p0,
                fallback=True,
                fallback_reason=reason,
                fallback_source=source,
            )
        t5 = _ns()
        timings["post"] = (t5 - t4) * 1e-3
        timings["total"] = (t5 - t0) * 1e-3
        result.timings_us = timings
        return result

    def _sqp_iterate(self, sol, twist: np.ndarray, n_sqp: int):
        """SQP iterations 2..``n_sqp``: re-linearize around the last QP solution and solve again
        (OSQP warm-starts from it). Stops early on an unusable solve or once the iterate moves
        less than ``10 * max(eps_abs, eps_rel)`` (OSQP's own resolution)."""
        qp, relin, iters = self.qp, self._relin, sol.iterations
        s = self.config.solver
        tol = 10.0 * max(s.eps_abs, s.eps_rel)
        for _ in range(n_sqp - 1):
            if self._gate(sol) is not None:
                break
            states, du = qp.states(sol.x), qp.inputs(sol.x)
            step = max(
                float(np.max(np.abs(states[: self.config.horizon] - relin.p_bar))),
                float(np.max(np.abs(du + twist - relin.u_bar))),
            )
            if relin.loaded and step < tol:
                break
            relin.set_trajectory(states, du + twist)
            relin.linearize(twist)
            relin.load(qp)
            self._relin_const = relin.const
            self._twist_lin.fill(np.nan)
            sol = qp.solve()
            iters += sol.iterations
        sol.iterations = iters
        return sol

    def _gate(self, sol) -> str | None:
        """``None`` if the solution is usable, else the reason it is not."""
        s = self.config.solver
        ok = (
            sol.status_val == OSQP_SOLVED
            or (s.accept_inaccurate and sol.status_val == OSQP_SOLVED_INACCURATE)
            or (
                s.accept_max_iter
                and sol.status_val == OSQP_MAX_ITER
                and sol.primal_residual <= 10 * s.eps_abs
            )
        )
        if not ok:
            return f"solver status {sol.status}"
        x = sol.x
        if x is None or not np.all(np.isfinite(x)):
            return "non-finite solution"
        du = self.qp.inputs(x)
        tol = 1e2 * (s.eps_abs + s.eps_rel)
        if np.any(du < self._lo - tol) or np.any(du > self._hi + tol):
            return "solution violates the input box"
        return None

    # ------------------------------------------------------------------ fallback
    def fallback_command(self, t: float, pose=None) -> tuple[np.ndarray, str]:
        """A safe command in ``U`` without solving: ``(u (2,), source)``.

        Sources in order: ``"shifted"`` (next input of the last plan, while it lasts),
        ``"terminal_law"`` (LQR law on the current error, saturated; needs a finite pose),
        ``"feedforward"`` (the reference twist, which is in ``U``).
        """
        t = validate_time(t)
        ref0 = self.reference.at(np.array([t]))[0]
        q = None
        if pose is not None:
            q = np.asarray(pose, dtype=float)
            if q.shape != (3,) or not np.all(np.isfinite(q)):
                q = None
        return self._fallback(t, q, ref0)

    def _fallback(self, t: float, q: np.ndarray | None, ref0: np.ndarray) -> tuple[np.ndarray, str]:
        cfg = self.config
        if self._plan_t is not None:
            j = int(round((t - self._plan_t) / cfg.dt))
            if 1 <= j < cfg.horizon and np.all(np.isfinite(self._plan_u[j])):
                return saturate(self._plan_u[j].copy(), cfg.v_max, cfg.w_max), "shifted"
        if q is not None:
            p = tracking_error(q, ref0)
            K = self._fallback_lqr.get(ref0[3], ref0[4]).K
            ue = K @ p
            u = np.array([ref0[3] * math.cos(p[2]) - ue[0], ref0[4] - ue[1]])
            return saturate(u, cfg.v_max, cfg.w_max), "terminal_law"
        return saturate(ref0[3:5].copy(), cfg.v_max, cfg.w_max), "feedforward"

"""The kinematic tracking MPC: one warm-started OSQP solve per sample (docs/design.md §3-4)."""

from __future__ import annotations

import math
import time

import numpy as np

from ..core.config import LinearizationSettings, MPCConfig
from ..core.errors import ConfigError, InputError
from ..core.result import STAGES, FallbackReason, SolverStatus, StepResult, stage_timings
from ..core.validation import integer
from ..model.measurement import finite_pose_or_none, reference_at, sample_reference, validate_time
from ..model.models import tracking_error_single
from ..model.references import Reference
from ..model.saturation import clip_into
from ..model.stage import StageData
from ..terminal.choose import make_terminal_provider
from ..terminal.providers import TerminalIngredients, TerminalProvider
from .fallback import SafeCommand
from .legacy_options import fold_legacy_options
from .linearization import LinearModel, ReferenceLinearization
from .osqp_calls import finite_test_weights
from .plan import Plan
from .qp import (
    OSQP_MAX_ITER,
    OSQP_SOLVED,
    OSQP_SOLVED_INACCURATE,
    QPSolution,
    TrackingQP,
    osqp_outcome,
)
from .relinearize import Relinearizer
from .rescue import RescueSolver
from .scaling import controller_scaling

__all__ = ["TrackingMPC"]

_ns = time.perf_counter_ns


class TrackingMPC:
    """Linearized tracking MPC for a unicycle, solved with OSQP.

    Parameters
    ----------
    config : MPCConfig
        Horizon, sample time, weights, bounds, terminal options and solver settings.
    reference : Reference
        The trajectory to track; rejected if its twist leaves ``U`` anywhere.
    *legacy, linearization, sqp_iterations, relinearization, cold_start_iterations, settings
        Deprecated (until the next release, with a ``DeprecationWarning``): the linearization
        options, now fields of :class:`~qpmpc.MPCConfig` (``config.linearization`` etc.); given
        here (positionally as before, as keywords, or as ``settings=LinearizationSettings(...)``,
        which takes precedence) they are set on the config (:mod:`qpmpc.mpc.legacy_options`).
    prepare_terminal : bool
        Build the terminal sets for all twists of the reference at construction (default), so
        that no step pays for a set construction; ``False`` builds them lazily.
    terminal_rows : int, optional
        Terminal rows of the QP (its sparsity is fixed). Default: the most rows among the
        certified sets prepared at construction; whenever the provider hands out a set with
        more, the QP is set up again with that many (a one-off cost, counted in
        :attr:`qp_rebuilds`). Pass the rows of a generated C controller
        (``project.manifest["terminal_rows"]``) to solve the same QP as it from the start.

    Each :meth:`step` samples the reference over the horizon, forms the robot-frame error, takes
    the reference's own motion over each stage and the twist that stands in for it
    (:mod:`qpmpc.model.stage`), linearizes, updates the QP in place, solves warm-started from the
    shifted previous solution and gates the result. The stage cost uses the twist sampled at each
    stage start, as the closed-loop metric does. The command is always inside ``U``; when the
    solve is unusable the fallback chain of :mod:`qpmpc.mpc.fallback` applies and ``fallback`` is
    set.
    """

    def __init__(
        self,
        config: MPCConfig,
        reference: Reference,
        *legacy: object,
        prepare_terminal: bool | None = None,
        terminal_rows: int | None = None,
        settings: LinearizationSettings | None = None,
        **legacy_options: object,
    ) -> None:
        if not isinstance(config, MPCConfig):
            raise TypeError(f"config must be an MPCConfig, got {type(config).__name__}")
        config, old_prepare = fold_legacy_options(config, legacy, legacy_options, settings)
        if old_prepare is not None:
            if prepare_terminal is not None:
                raise TypeError("TrackingMPC got multiple values for argument 'prepare_terminal'")
            prepare_terminal = bool(old_prepare)
        if not isinstance(reference, Reference):
            raise TypeError(f"reference must be a qpmpc Reference, got {type(reference).__name__}")
        reference.check_input_bounds(config.v_max, config.w_max)
        self.linearization = config.linearization
        self.sqp_iterations = config.sqp_iterations
        self.cold_start_iterations = config.cold_start_iterations
        self.config = config
        self.reference = reference
        self.terminal: TerminalProvider = make_terminal_provider(config)
        if prepare_terminal is None or prepare_terminal:
            # Build the certified sets for every twist the reference visits now, not on the
            # first step that reaches a new twist cell.
            self.terminal.prepare(reference.twist_samples())
        N = config.horizon
        self.qp = self._make_qp(terminal_rows)
        self.qp_rebuilds = 0
        self.rescue = RescueSolver(config.solver.rescue) if config.solver.rescue else None
        self.plan = Plan(N)
        # A grid provider's LQR grid is also the fallback law's table (as in the generated C).
        self.safe = SafeCommand(config, self.plan, getattr(self.terminal, "fallback_lqr", None))
        self.stage = StageData(N, config.dt, config.v_max, config.w_max)
        self._ref = np.empty((N + 1, 5))
        self._p0 = np.empty(3)
        self._lo = np.empty((N, 2))
        self._hi = np.empty((N, 2))
        # U's bounds per stage (N, 2): a clip of same-shape arrays is one flat loop.
        self._u_lo = np.tile([0.0, -config.w_max], (N, 1))
        self._u_hi = np.tile([config.v_max, config.w_max], (N, 1))
        # Gate buffers: the box widened by the gate's tolerance, and the margins to it.
        s = config.solver
        self._box_tol = s.box_tolerance
        self._lo_tol = np.empty((N, 2))
        self._hi_tol = np.empty((N, 2))
        margin = np.empty((2, N, 2))  # contiguous halves: same-shape ufuncs are flat loops
        self._margin = (margin, margin[0], margin[1])
        self._below = np.empty((2, N, 2), dtype=bool)
        self._slack_tol = s.slack_tolerance
        lay = self.qp.layout
        self._ix_u, self._ix_s, self._nx = lay.ix_u, lay.ix_s, lay.nx
        self._slack_max = lay.slack_max
        self._finite_w = finite_test_weights(lay.n)
        self._reflin = ReferenceLinearization(N, config.dt, config.P)
        self._relin = Relinearizer(N, config.dt, config.Q, config.P, method=config.relinearization)
        self._relin_loaded = False  # whether the QP holds an RTI model (affine + linear cost)
        self._qp_terminal: TerminalIngredients | None = None  # what the QP's terminal data is
        self._const = 0.0  # QP objective + this = quadratic model of J
        self._solve_cap = int(config.solver.max_iter)  # per solve (set_max_iter)
        self._step_budget: int | None = None  # per step (set_step_iteration_budget)
        self.reset()

    @property
    def settings(self) -> LinearizationSettings:
        """The linearization options of :attr:`config` as one object (kept for callers of the
        former ``settings`` attribute)."""
        return self.config.linearization_settings

    def _make_qp(self, terminal_rows: int | None) -> TrackingQP:
        """The QP: as many terminal rows as reserved or as the provider's largest set so far,
        the configuration's fixed scaling."""
        c = self.config
        reserved = 0 if terminal_rows is None else integer("terminal_rows", terminal_rows, 0)
        if reserved and c.terminal_set == "none":
            raise ConfigError("terminal_rows needs a terminal set (terminal_set is 'none')")
        slots = c.terminal_set == "lqr" and c.terminal_slots > 0
        return TrackingQP(
            c.horizon, c.dt, c.Q, c.P,
            n_terminal_rows=self.qp_terminal_rows(max(reserved, self.terminal.max_set_rows)),
            soft_terminal=c.terminal_soft, terminal_penalty=c.terminal_penalty,
            settings=c.solver, scaling=controller_scaling(c),
            cut_rounds=c.terminal_cut_rounds if slots else None,
        )  # fmt: skip

    def qp_terminal_rows(self, rows: int) -> int:
        """Terminal rows of a QP (also the generated C's) for sets of ``rows`` rows: at most
        ``terminal_slots`` (slot rows, :mod:`qpmpc.mpc.terminal_slots`) with certified sets."""
        c = self.config
        return min(rows, c.terminal_slots) if c.terminal_set == "lqr" and c.terminal_slots else rows

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget the warm start and the stored plan and restore the QP as set up
        (:meth:`TrackingQP.restore`; call before a new run): a run after ``reset`` is the run
        of a fresh controller."""
        self.plan.clear()
        self.terminal.reset()
        self.qp.restore()
        self._reflin.invalidate()  # the QP holds none of the models built so far
        self._relin_loaded = False
        self._qp_terminal = None

    def set_max_iter(self, max_iter: int) -> None:
        """Change OSQP's iteration cap of one QP solve at run time."""
        n = integer("max_iter", max_iter, minimum=1, error=InputError)
        self._solve_cap = n
        self.qp.set_max_iter(self._first_cap())

    def set_step_iteration_budget(self, iterations: int | None) -> None:
        """Cap OSQP's iterations summed over all the QP solves of one step (``None``: no such
        cap, each solve is capped by :meth:`set_max_iter` alone).

        A step may solve several QPs (RTI's cold start: up to ``cold_start_iterations``; SQP:
        ``sqp_iterations``); each solve after the first gets what the step has left, and no
        further solve starts once it is spent. The fixed-rate loop sets this from its budget.
        """
        n = None if iterations is None else integer("iterations", iterations, minimum=1,
                                                    error=InputError)  # fmt: skip
        self._step_budget = n
        self.qp.set_max_iter(self._first_cap())

    def _first_cap(self) -> int:
        """Iteration cap of a step's first solve."""
        if self._step_budget is None:
            return self._solve_cap
        return min(self._solve_cap, self._step_budget)

    #: :meth:`set_max_iter` bounds OSQP's work (the fixed-rate loop relies on it).
    iteration_cap = True

    @property
    def horizon(self) -> int:
        """Prediction horizon ``N`` (stages)."""
        return self.config.horizon

    # ------------------------------------------------------------------ step
    def step(self, pose, t: float) -> StepResult:
        """Command for the measured ``pose (3,)`` = (x [m], y [m], theta [rad]) at time ``t`` [s].

        Raises :class:`~qpmpc.core.errors.InputError` on a malformed pose or time (use
        :meth:`fallback_command` to obtain a safe command in that case).
        """
        t0 = _ns()
        cfg = self.config
        N = cfg.horizon
        q, t, ref = sample_reference(self.reference, pose, t, cfg.dt, N, self._ref)
        p0 = tracking_error_single(q, ref[0], self._p0)
        stage = self.stage.update(ref)
        t1 = _ns()
        n_sqp = self._linearize(p0, t)
        t2 = _ns()
        term = self._update_qp(p0, ref)
        t3 = _ns()
        cuts0 = 0 if self.qp.slots is None else self.qp.slots.rounds  # cut rounds so far
        sol = self._solve(n_sqp)
        reason = self._gate(sol)
        if reason is not None and self.rescue is not None:
            sol, reason = self._rescue(sol, reason)
        t4 = _ns()
        if reason is None and sol is not None:  # (the gate passes no missing solution)
            result = self._accept(sol, t, p0, stage, term)
        else:
            why = FallbackReason.SOLVER_ERROR if reason is None else reason
            result = self._reject(sol, why, t, q, ref[0], p0, term)
        result.terminal_cut_rounds = 0 if self.qp.slots is None else self.qp.slots.rounds - cuts0
        t5 = _ns()
        result.timings_us = stage_timings(STAGES, (t0, t1, t2, t3, t4, t5))
        return result

    def _load(self, model: LinearModel) -> None:
        """Write a linear model into the QP (only what changed)."""
        qp = self.qp
        if model.dynamics_changed:
            qp.set_dynamics(model.A, model.B)
        qp.set_affine(model.c)
        if model.cost_changed:
            qp.set_linear_cost(model.q_p, model.q_du)
        self._const = model.const

    def _linearize(self, p0: np.ndarray, t: float) -> int:
        """Give the QP its linear model for this step; returns the number of QP solves."""
        cfg, stage = self.config, self.stage
        n_sqp = self.sqp_iterations
        warm_relin = False
        if self.linearization == "previous":
            warm_relin = self.plan.follows(t, cfg.dt)
            if not warm_relin:
                n_sqp = max(n_sqp, self.cold_start_iterations)
        if warm_relin:
            relin = self._relin
            relin.shift_previous(
                p0, self.plan.states, self.plan.inputs, stage, cfg.v_max, cfg.w_max
            )
            self._load(relin.linearize(stage))
            self._reflin.invalidate()  # the QP no longer holds the reference model
            self._relin_loaded = True
        else:
            if self._relin_loaded:
                self._reflin.invalidate()
                self._relin_loaded = False
            model = self._reflin.linearize(stage)
            self._load(model)
            if not model.dynamics_changed:
                # Within the reuse tolerance the QP's model is the one of the cached held
                # twists (when rebuilt, they are the stage's already).
                stage.held[...] = self._reflin.held
                np.subtract(stage.cost_twist, stage.held, out=stage.offset)
        return n_sqp

    def _update_qp(self, p0: np.ndarray, ref: np.ndarray) -> TerminalIngredients:
        """Initial error, input box, terminal ingredients and warm start."""
        cfg, qp, held = self.config, self.qp, self.stage.held
        qp.set_initial_error(p0)
        lo, hi = qp.layout.box_bounds(held, cfg.v_max, cfg.w_max, (self._lo, self._hi))
        qp.set_input_box(lo, hi)
        np.subtract(lo, self._box_tol, out=self._lo_tol)
        np.add(hi, self._box_tol, out=self._hi_tol)
        N = cfg.horizon
        term = self.terminal.ingredients(ref[N, 3], ref[N, 4], self.plan.terminal_state)
        if term is not self._qp_terminal:
            # Providers return the same (unchanged) object for the same set and activation; the
            # QP still holds it then (only this method writes the QP's terminal data). A new
            # set may have more rows than the QP.
            rows = self.qp_terminal_rows(self.terminal.max_set_rows)
            if rows > qp.m:
                qp = self._grow_qp(rows)
            qp.set_terminal(term.P_f, term.H, term.h, imposed=term.imposed, rows=term.rows,
                            key=term, hint=self.plan.terminal_state)  # fmt: skip
            self._qp_terminal = term
        if self.plan.warm is not None and cfg.solver.warm_start:
            x, y = self.plan.warm
            qp.warm_start_shifted(x, y)
        return term

    def _grow_qp(self, m: int) -> TrackingQP:
        """Set the QP up again with ``m`` terminal rows (a set with more rows than it has was
        handed out); data and warm start carried over."""
        old = self.qp
        self.qp = qp = old.with_terminal_rows(m)
        self.qp_rebuilds += 1
        self._qp_terminal = None  # the new QP's terminal data is not set yet
        lay = qp.layout
        self._ix_u, self._ix_s, self._nx = lay.ix_u, lay.ix_s, lay.nx
        self._slack_max = lay.slack_max
        self._finite_w = finite_test_weights(lay.n)
        if self.plan.warm is not None:
            x, y = self.plan.warm
            self.plan.warm = qp.carry_solution(x, y, old.layout)
        return qp

    def _solve(self, n_sqp: int) -> QPSolution | None:
        """Solve (and iterate SQP); ``None`` if the solver raised."""
        try:
            sol = self.qp.solve()
            if n_sqp > 1:
                sol = self._sqp_iterate(sol, n_sqp)
        except (ValueError, RuntimeError, FloatingPointError, ArithmeticError):
            return None
        return sol

    def _sqp_iterate(self, sol: QPSolution, n_sqp: int) -> QPSolution:
        """SQP iterations 2..``n_sqp``: re-linearize around the last QP solution and solve again
        (OSQP warm-starts from it). Stops early on an unusable solve or once the iterate moves
        less than ``SolverSettings.step_tolerance``."""
        qp, relin, iters, stage = self.qp, self._relin, sol.iterations, self.stage
        tol = self.config.solver.step_tolerance
        budget = self._step_budget
        capped = cut = False  # the QP's cap lowered to the step's remaining budget (now, last)
        good, good_const = sol, self._const  # the last solve that passed the gate
        for _ in range(n_sqp - 1):
            if self._gate(sol) is not None:
                break
            good, good_const = sol, self._const
            if budget is not None:
                left = budget - iters
                if left < 1:
                    break
                cut = left < self._solve_cap
                if cut:
                    qp.set_max_iter(left)
                    capped = True
            states, du = qp.states(sol.x), qp.inputs(sol.x)
            step = max(
                float(np.max(np.abs(states[: self.config.horizon] - relin.p_bar))),
                float(np.max(np.abs(du + stage.held - relin.u_bar))),
            )
            if self._relin_loaded and step < tol:
                break
            relin.set_trajectory(states, du + stage.held)
            self._load(relin.linearize(stage))
            self._reflin.invalidate()
            self._relin_loaded = True
            sol = qp.solve()
            iters += sol.iterations
        if capped:
            qp.set_max_iter(self._first_cap())
            if cut and good is not sol and self._gate(sol) is not None:
                # The step's budget cut the last solve short: keep the previous SQP iterate,
                # a solution of the QP one linearization back.
                sol, self._const = good, good_const
        sol.iterations = iters
        return sol

    def _rescue(self, sol, reason: FallbackReason):
        """Re-solve the QP OSQP holds with the rescue solver; keep OSQP's outcome if that fails
        too (the rescue's iteration count is not OSQP's: the step reports OSQP's)."""
        if self.rescue is None:
            return sol, reason
        try:
            alt = self.rescue.solve(self.qp)
        except (ValueError, RuntimeError, ArithmeticError):
            alt = None
        if alt is None or self._gate(alt) is not None:
            return sol, reason
        if sol is not None:
            alt.iterations = sol.iterations
        return alt, None

    def _gate(self, sol: QPSolution | None) -> FallbackReason | None:
        """``None`` if the solution is usable, else the reason it is not."""
        if sol is None:
            return FallbackReason.SOLVER_ERROR
        s = self.config.solver
        ok = (
            sol.status_val == OSQP_SOLVED
            or (s.accept_inaccurate and sol.status_val == OSQP_SOLVED_INACCURATE)
            or (
                s.accept_max_iter
                and sol.status_val == OSQP_MAX_ITER
                and sol.primal_residual <= s.max_iter_residual
            )
        )
        if not ok:
            return FallbackReason.SOLVER_STATUS
        x = sol.x
        if x is None:
            return FallbackReason.NON_FINITE
        # One call: the terms scaled by a power of two (exact) cannot overflow their sum, so it
        # is finite exactly when every entry is (a nan or an inf makes it nan or +-inf), and
        # entries near the float limit raise no overflow warning.
        if not math.isfinite(np.dot(x, self._finite_w)):
            return FallbackReason.NON_FINITE
        du = x[self._ix_u : self._ix_s].reshape(-1, 2)
        # du < lo - tol  <=>  du - (lo - tol) < 0 (exact sign of a float difference).
        m, m_lo, m_hi = self._margin
        np.subtract(du, self._lo_tol, out=m_lo)
        np.subtract(self._hi_tol, du, out=m_hi)
        if np.count_nonzero(np.less(m, 0.0, out=self._below)):  # (cheaper than a min reduction)
            return FallbackReason.INPUT_BOX
        return None

    def _accept(
        self, sol: QPSolution, t: float, p0: np.ndarray, stage: StageData, term
    ) -> StepResult:
        """Store the plan and report the fresh optimum."""
        x = sol.x
        # OSQP meets the box only to its tolerance: project the whole plan onto U.
        u_plan = np.add(stage.held, x[self._ix_u : self._ix_s].reshape(-1, 2))
        clip_into(u_plan, self._u_lo, self._u_hi, out=u_plan)
        states = x[: self._nx].reshape(-1, 3)
        # The solution's x, y are its own arrays (no solver buffer), read only by the next
        # step's warm start: kept without a copy. What the result gets is copied.
        self.plan.store(t, u_plan, states, (x, sol.y))
        slack_max = self._slack_max(x)
        if sol.cuts_exhausted:  # the slack's meaning: the set's largest violation
            slack_max = max(slack_max, sol.terminal_violation)
        return StepResult(
            u=u_plan[0].copy(),
            status=sol.status,
            status_val=sol.status_val,
            iterations=sol.iterations,
            error=p0.copy(),
            predicted_states=states.copy(),
            predicted_inputs=u_plan,
            cost=sol.objective + self._const,
            # Above OSQP's resolution: at eps 1e-5 an inactive slack reads up to ~6e-6.
            slack_active=slack_max > self._slack_tol,
            slack_max=slack_max,
            terminal_certified=term.certified,
            terminal_imposed=bool(term.imposed and term.H.shape[0] > 0),
            solver_status=osqp_outcome(sol.status_val),
            terminal_cuts_exhausted=sol.cuts_exhausted,
        )

    def _reject(
        self, sol, reason: FallbackReason, t: float, q, ref0: np.ndarray, p0: np.ndarray, term
    ) -> StepResult:
        """Apply the fallback chain; never warm start from an unusable solution."""
        self.plan.drop_warm_start()
        self.terminal.solve_failed()
        u, source = self.safe(t, q, ref0)
        return StepResult(
            u=u,
            status=sol.status if sol is not None else "solver error",
            status_val=sol.status_val if sol is not None else 0,
            iterations=sol.iterations if sol is not None else 0,
            error=p0.copy(),
            fallback=True,
            fallback_reason=reason,
            fallback_source=source,
            terminal_certified=term.certified,
            terminal_imposed=bool(term.imposed and term.H.shape[0] > 0),
            solver_status=osqp_outcome(sol.status_val) if sol is not None else SolverStatus.FAILED,
        )

    # ------------------------------------------------------------------ fallback
    def fallback_command(self, t: float, pose=None) -> tuple[np.ndarray, str]:
        """A safe command in ``U`` without solving: ``(u (2,), source)``.

        Sources in order (:class:`~qpmpc.core.result.FallbackSource`): ``"shifted"`` (next input of
        the last plan, while it lasts), ``"lqr_law"`` (LQR law at the current reference twist on
        the current error, saturated; needs a finite pose), ``"feedforward"`` (the reference
        twist, which is in ``U``).
        """
        return self.safe(
            validate_time(t), finite_pose_or_none(pose), reference_at(self.reference, t)
        )

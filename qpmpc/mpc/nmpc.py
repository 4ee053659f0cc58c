"""Full nonlinear tracking MPC: the reference that the linearized controller is measured against.

Same problem as :class:`~qpmpc.TrackingMPC` (design.md §2), without linearization::

    min  sum_{k<N} dt (p_k' Q p_k + u_e,k' P u_e,k) + p_N' P_f p_N  (+ rho * sum(s))
    s.t. p_0 = p_e(t),  p_{k+1} = F(p_k, u_k; v_r,k, w_r,k),  u_k in U,  H p_N <= h (+ s), s >= 0

with the *exact* ``u_e = (v_r cos(the) - v, w_r - w)`` at the twist sampled at each stage
start (as the closed-loop metric), ``F`` the exact sampled-data error map
(:func:`~qpmpc.model.models.error_map`: the robot holds its input over each sample, the reference
moves
by its own relative pose, :mod:`qpmpc.model.stage`, as in ``TrackingMPC``),
and ``P_f``, ``H``, ``h`` from the same terminal provider as ``TrackingMPC``.

Backends
--------
``"casadi"``: multiple shooting, CasADi + IPOPT (optional extra ``pip install qpmpc[nmpc]``),
warm-started in primal and dual variables from the shifted previous solution.
``"scipy"``: single shooting (condensed: the states are a function of the inputs), SciPy's
SLSQP with analytic gradients by the adjoint recursion over
:func:`~qpmpc.mpc.relinearize.error_map_jacobians`; needs nothing extra, but is one to two orders of
magnitude slower.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from ..core.config import MPCConfig
from ..core.errors import InputError
from ..core.result import FallbackReason, SolverStatus, StepResult, stage_timings
from ..core.validation import integer, one_of, positive
from ..model.lqr import lqr_command
from ..model.measurement import finite_pose_or_none, reference_at, sample_reference, validate_time
from ..model.models import rollout, tracking_error
from ..model.references import Reference
from ..model.saturation import saturate
from ..model.stage import StageData
from ..terminal.choose import make_terminal_provider
from ..terminal.providers import TerminalIngredients, TerminalProvider
from .fallback import SafeCommand
from .nlp import MissingExtraError, NLPSolution, trajectory_cost
from .nmpc_casadi import CasadiBackend
from .nmpc_scipy import ScipyBackend
from .plan import Plan

__all__ = [
    "BACKENDS",
    "NLP_FAILED",
    "NLP_SOLVED",
    "MissingExtraError",
    "NLPSolution",
    "NonlinearMPC",
    "trajectory_cost",
]

_ns = time.perf_counter_ns

BACKENDS = ("casadi", "scipy")
_NLP_STAGES = ("reference", "qp_update", "solve", "post")  # no linearization stage
#: ``StepResult.status_val`` of a usable NLP solution (and of a failed one).
NLP_SOLVED, NLP_FAILED = 1, -1


class NonlinearMPC:
    """Full nonlinear tracking MPC with the ``step`` API of :class:`~qpmpc.TrackingMPC`.

    Parameters
    ----------
    config : MPCConfig
        Same configuration as ``TrackingMPC`` (horizon, dt, Q, P, bounds, terminal options);
        ``config.solver`` (OSQP settings) is not used.
    reference : Reference
        The trajectory to track; rejected if its twist leaves ``U`` anywhere.
    backend : {"casadi", "scipy"}
        NLP solver (see the module docstring).
    tol : float, optional
        Solver tolerance: IPOPT's ``tol`` (default 1e-8) or SLSQP's ``ftol`` (default 1e-12).
    max_iter : int
        Iteration cap per solve.
    ipopt_options : dict, optional
        Extra CasADi ``nlpsol`` options (e.g. ``{"ipopt.linear_solver": "ma27"}``).
    prepare_terminal : bool
        Build the terminal sets for all twists of the reference at construction (default), as
        ``TrackingMPC`` does.

    ``step`` returns a :class:`~qpmpc.StepResult`: ``status`` is the solver's message,
    ``status_val`` is :data:`NLP_SOLVED` or :data:`NLP_FAILED`, ``cost`` the NLP optimum; on a
    failed solve the next input of the previous plan, else the LQR law saturated to ``U``, is
    applied.
    """

    def __init__(
        self,
        config: MPCConfig,
        reference: Reference,
        backend: str = "casadi",
        *,
        tol: float | None = None,
        max_iter: int = 300,
        ipopt_options: dict | None = None,
        prepare_terminal: bool = True,
    ) -> None:
        if not isinstance(config, MPCConfig):
            raise TypeError(f"config must be an MPCConfig, got {type(config).__name__}")
        if not isinstance(reference, Reference):
            raise TypeError(f"reference must be a qpmpc Reference, got {type(reference).__name__}")
        one_of("backend", backend, BACKENDS)
        max_iter = integer("max_iter", max_iter, minimum=1)
        if tol is not None:
            tol = positive("tol", tol)
        reference.check_input_bounds(config.v_max, config.w_max)
        self.config = config
        self.reference = reference
        self.backend = backend
        self.terminal: TerminalProvider = make_terminal_provider(config)
        if prepare_terminal:
            self.terminal.prepare(reference.twist_samples())
        m = self.terminal.n_rows
        soft = bool(config.terminal_soft and m > 0)
        self._nlp: CasadiBackend | ScipyBackend
        if backend == "casadi":
            self._nlp = CasadiBackend(
                config, m, soft, 1e-8 if tol is None else tol, max_iter, dict(ipopt_options or {})
            )
        else:
            self._nlp = ScipyBackend(config, m, soft, 1e-12 if tol is None else tol, max_iter)
        self._ns = m if soft else 0
        N = config.horizon
        self.plan = Plan(N)
        self.safe = SafeCommand(config, self.plan)
        self.stage = StageData(N, config.dt, config.v_max, config.w_max)
        self._ref = np.empty((N + 1, 5))
        self.reset()

    #: IPOPT's iteration cap is fixed at construction (``max_iter``).
    iteration_cap = False

    @property
    def horizon(self) -> int:
        """Prediction horizon ``N`` (stages)."""
        return self.config.horizon

    def set_max_iter(self, max_iter: int) -> None:
        """Ignored: the NLP's iteration cap is ``max_iter`` of the constructor."""

    def reset(self) -> None:
        """Forget the warm start and the stored plan (call before a new run)."""
        self.plan.clear()  # plan.warm: the last usable NLPSolution
        self.terminal.reset()

    # ------------------------------------------------------------------ guesses
    def initial_guess(
        self, p0: np.ndarray, stage: StageData
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cold-start guess ``(states (N+1, 3), inputs (N, 2), slack (m,))``: rollout of the LQR
        law of the first cost twist, saturated to ``U``."""
        cfg = self.config
        N, dt = cfg.horizon, cfg.dt
        tw = stage.cost_twist
        K = self.safe.lqr.get(tw[0, 0], tw[0, 1]).K
        X = np.empty((N + 1, 3))
        U = np.empty((N, 2))
        X[0] = p0
        for k in range(N):  # cold start only
            U[k] = lqr_command(X[k], K, tw[k, 0], tw[k, 1])
            saturate(U[k], cfg.v_max, cfg.w_max)
            X[k + 1] = rollout(X[k], U[k : k + 1], stage.motion[k : k + 1], dt)[1]
        return X, U, np.zeros(self._ns)

    def _shifted_guess(self, p0: np.ndarray, stage: StageData):
        """The previous solution shifted one sample; the new last input is ``u_e = 0`` at the old
        terminal state (``v = v_r cos(the)``, ``w = w_r``, saturated), which needs no DARE."""
        prev: NLPSolution = self.plan.warm
        cfg = self.config
        N, dt = cfg.horizon, cfg.dt
        U = np.empty((N, 2))
        U[: N - 1] = prev.inputs[1:]
        pN = prev.states[N]
        U[N - 1, 0] = stage.cost_twist[N - 1, 0] * math.cos(pN[2])
        U[N - 1, 1] = stage.cost_twist[N - 1, 1]
        saturate(U[N - 1], cfg.v_max, cfg.w_max)
        X = np.empty((N + 1, 3))
        X[0] = p0
        X[1:N] = prev.states[2:]
        X[N] = rollout(pN, U[N - 1 :], stage.motion[N - 1 :], dt)[1]
        return X, U, prev.slack.copy(), self._nlp.shift_duals(prev.duals)

    # ------------------------------------------------------------------ solve
    def solve(
        self,
        p0: np.ndarray,
        stage: StageData,
        terminal: TerminalIngredients,
        guess: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
        duals=None,
    ) -> NLPSolution:
        """Solve the NLP for the error ``p0 (3,)`` and the stage data ``stage``
        (:class:`~qpmpc.model.stage.StageData`, e.g. ``self.stage.update(ref)`` for a reference
        window
        ``ref (N+1, 5)``).

        ``guess = (states, inputs, slack)`` defaults to :meth:`initial_guess`; ``duals`` (CasADi
        only) switches to the warm-started IPOPT instance.
        """
        p0 = np.asarray(p0, dtype=float)
        N = self.config.horizon
        if p0.shape != (3,) or not isinstance(stage, StageData) or stage.N != N:
            raise InputError(
                f"need p0 (3,) and the StageData of horizon {N}, got {p0.shape} and "
                f"{type(stage).__name__}"
            )
        X0, U0, S0 = guess if guess is not None else self.initial_guess(p0, stage)
        return self._nlp.solve(p0, stage, terminal, X0, U0, S0, duals)

    def step(self, pose, t: float) -> StepResult:
        """Command for the measured ``pose (3,)`` = (x, y [m], theta [rad]) at time ``t`` [s]."""
        t0 = _ns()
        cfg = self.config
        N, dt = cfg.horizon, cfg.dt
        q, t, ref = sample_reference(self.reference, pose, t, dt, N, self._ref)
        p0 = tracking_error(q, ref[0])
        stage = self.stage.update(ref)  # same stage data as TrackingMPC
        t1 = _ns()
        term = self.terminal.ingredients(ref[N, 3], ref[N, 4], self.plan.terminal_state)
        if self.plan.follows(t, dt):
            X0, U0, S0, duals = self._shifted_guess(p0, stage)
        else:
            (X0, U0, S0), duals = self.initial_guess(p0, stage), None
        t2 = _ns()
        try:
            sol = self._nlp.solve(p0, stage, term, X0, U0, S0, duals)
        except (ValueError, RuntimeError, ArithmeticError):
            sol = None
        t3 = _ns()
        reason = self._gate(sol)
        common: dict[str, Any] = dict(
            error=p0,
            terminal_certified=term.certified,
            terminal_imposed=bool(term.imposed and term.H.shape[0] > 0),
        )
        if reason is None and sol is not None:  # (the gate passes no missing solution)
            u = saturate(sol.inputs[0].copy(), cfg.v_max, cfg.w_max)
            self.plan.store(t, sol.inputs, sol.states, sol)
            slack_max = float(sol.slack.max()) if sol.slack.size else 0.0
            result = StepResult(
                u=u,
                status=sol.status,
                status_val=NLP_SOLVED,
                iterations=sol.iterations,
                predicted_states=sol.states.copy(),
                predicted_inputs=sol.inputs.copy(),
                cost=sol.cost,
                slack_active=slack_max > 1e-6,
                slack_max=slack_max,
                solver_status=SolverStatus.SOLVED,
                **common,
            )
        else:
            self.plan.drop_warm_start()
            self.terminal.solve_failed()
            u, source = self.safe(t, q, ref[0])
            result = StepResult(
                u=u,
                status=sol.status if sol is not None else "solver error",
                status_val=NLP_FAILED,
                iterations=sol.iterations if sol is not None else 0,
                fallback=True,
                fallback_reason=reason,
                fallback_source=source,
                solver_status=SolverStatus.FAILED,
                **common,
            )
        t4 = _ns()
        result.timings_us = stage_timings(_NLP_STAGES, (t0, t1, t2, t3, t4))
        return result

    def _gate(self, sol: NLPSolution | None) -> FallbackReason | None:
        if sol is None:
            return FallbackReason.SOLVER_ERROR
        if not sol.success:
            return FallbackReason.SOLVER_STATUS
        if not (np.all(np.isfinite(sol.inputs)) and np.all(np.isfinite(sol.states))):
            return FallbackReason.NON_FINITE
        v, w = sol.inputs[:, 0], sol.inputs[:, 1]
        tol = 1e-6
        if (
            np.any(v < -tol)
            or np.any(v > self.config.v_max + tol)
            or np.any(np.abs(w) > self.config.w_max + tol)
        ):
            return FallbackReason.INPUT_BOX
        return None

    # ------------------------------------------------------------------ fallback
    def fallback_command(self, t: float, pose=None) -> tuple[np.ndarray, str]:
        """A safe command in ``U`` without solving: ``(u (2,), source)`` (as ``TrackingMPC``)."""
        ref0 = reference_at(self.reference, t)
        return self.safe(validate_time(t), finite_pose_or_none(pose), ref0)

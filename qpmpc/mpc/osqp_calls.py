"""The OSQP calls of the tracking QP: outcomes, the solution record, and the direct path to
OSQP's extension object with the termination schedule of :class:`~qpmpc.core.config.
SolverSettings` (``first_check``, then every ``check_termination`` iterations)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import osqp

from ..core.result import SolverStatus

OSQP_SOLVED = osqp.SolverStatus.OSQP_SOLVED.value
OSQP_SOLVED_INACCURATE = osqp.SolverStatus.OSQP_SOLVED_INACCURATE.value
OSQP_MAX_ITER = osqp.SolverStatus.OSQP_MAX_ITER_REACHED.value
_OUTCOMES = {
    OSQP_SOLVED: ("solved", SolverStatus.SOLVED),
    OSQP_SOLVED_INACCURATE: ("solved inaccurate", SolverStatus.SOLVED_INACCURATE),
    OSQP_MAX_ITER: ("maximum iterations reached", SolverStatus.MAX_ITER),
}


def osqp_outcome(status_val: int) -> SolverStatus:
    """:class:`~qpmpc.core.result.SolverStatus` of an OSQP status code."""
    return _OUTCOMES.get(int(status_val), (None, SolverStatus.FAILED))[1]


def osqp_status_name(status_val: int) -> str:
    """OSQP's name of a status code (as ``info.status``), for the codes the gate knows."""
    return _OUTCOMES.get(int(status_val), (f"osqp status {status_val}",))[0]


def finite_test_weights(n: int) -> np.ndarray:
    """``(n,)`` weights ``2^-k`` with ``n < 2^(k-1)``: ``x . w`` of ``n`` finite floats is at most
    ``n 2^-k`` times the largest float, so it cannot overflow, and it is finite exactly when
    every ``x_i`` is (the gate's one-call finite test of a solution)."""
    return np.full(n, 2.0 ** -(int(n).bit_length() + 1))


@dataclass
class QPSolution:
    """Outcome of one OSQP solve: ``x (n,)``, ``y (n_con,)`` primal and dual solutions and the
    objective in original units; ``primal_residual`` is OSQP's, of the scaled problem it
    solves (rows scaled by the layout's ``scale_bounds``). Terminal slot rows
    (:mod:`qpmpc.mpc.terminal_slots`): ``cuts_exhausted`` when a violation was left,
    ``terminal_violation`` the set's largest violation then (else 0)."""

    x: np.ndarray
    y: np.ndarray
    status: str
    status_val: int
    iterations: int
    objective: float
    primal_residual: float
    solve_time_s: float
    cuts_exhausted: bool = False
    terminal_violation: float = 0.0


class OSQPDirect:
    """The few calls the MPC makes per step, on OSQP's extension object (``osqp.OSQP._solver``).

    Arrays must be float64, contiguous, of the set-up sizes, with infinities clipped to
    :data:`~qpmpc.mpc.layout.INFTY` (the wrapper's ``update`` checks and clips; this does not).
    ``schedule`` is the :class:`TerminationSchedule` of the solves; it owns the solver's
    iteration cap (change it with :meth:`set_max_iter`).
    """

    def __init__(self, solver: osqp.OSQP, schedule: TerminationSchedule) -> None:
        self.wrapper = solver
        self.ext = solver._solver
        self.schedule = schedule
        # The solver's own settings (``get_settings`` returns the live object): a phased solve
        # sets its iteration cap and check interval per phase, nothing else.
        self._live = self.ext.get_settings()
        #: Whether the next solve may make the early test (its matrices did not change).
        self.early = True
        self.set_max_iter(schedule.max_iter)

    def set_max_iter(self, max_iter: int) -> None:
        """The iteration cap of a whole solve (both phases)."""
        self.schedule.max_iter = int(max_iter)
        self._phases = self.schedule.phases()
        if not self.schedule.phased:
            self.wrapper.update_settings(max_iter=self.schedule.max_iter)

    def _use(self, max_iter: int, check_termination: int) -> None:
        st = self._live
        st.max_iter = max_iter
        st.check_termination = check_termination

    def update_bounds(self, lower: np.ndarray, upper: np.ndarray) -> None:
        """Row bounds ``lower, upper (n_con,)``."""
        self.ext.update_data_vec(None, lower, upper)

    def update_qvec(self, qvec: np.ndarray) -> None:
        """Linear cost ``(n,)``."""
        self.ext.update_data_vec(qvec, None, None)

    def update_vectors(self, qvec: np.ndarray | None, lower, upper) -> None:
        """Any of linear cost and bounds in one call (``None``: unchanged)."""
        self.ext.update_data_vec(qvec, lower, upper)

    def update_matrices(self, hess_x: np.ndarray | None, Ax: np.ndarray | None) -> None:
        """All nonzeros of the cost matrix and/or the constraint matrix (``None``: unchanged)."""
        self.ext.update_data_mat(hess_x, None, Ax, None)

    def warm_start(self, x: np.ndarray, y: np.ndarray) -> None:
        """Primal ``x (n,)`` and dual ``y (n_con,)`` starting point."""
        self.ext.warm_start(x, y)

    def solve(self) -> QPSolution:
        """Solve (in the schedule's phases if :attr:`early`, which the caller sets per solve);
        ``x``/``y`` are fresh copies owned by the result."""
        ext = self.ext
        (f, fk), (r, rk) = self._phases
        if not (self.early and self.schedule.phased):
            if self.schedule.phased:
                self._use(r + f, rk)  # one plain solve with the whole cap
            ext.solve()
            return self._result(0, 0.0)
        self._use(f, fk)
        ext.solve()
        info = ext.info
        if info.status_val == OSQP_SOLVED:
            return self._result(0, 0.0)
        done, t = info.iter, info.solve_time
        self._use(r, rk)
        ext.solve()
        return self._result(done, t)

    def _result(self, done: int, t: float) -> QPSolution:
        info = self.ext.info
        sol = self.ext.solution
        return QPSolution(
            x=sol.x,
            y=sol.y,
            status=info.status,
            status_val=info.status_val,
            iterations=done + info.iter,
            objective=info.obj_val,
            primal_residual=info.prim_res,
            solve_time_s=t + info.solve_time,
        )


@dataclass
class TerminationSchedule:
    """When OSQP tests termination: after ``first_check`` iterations (0: not specially), then
    every ``check_termination`` iterations, at most ``max_iter`` in all.

    OSQP only tests at multiples of its ``check_termination``; a warm start at the optimum
    (constant references in steady state: nearly every step) converges in one iteration but
    is only noticed at the first multiple. With ``first_check`` a solve whose matrices did not
    change since the last one (only then can the shifted optimum be this one's) runs in two
    phases: ``first_check`` iterations with a test at the end, and, unless solved, the rest
    continuing from OSQP's iterate (ADMM keeps its ``x, z, y``), with tests every
    ``check_termination``. Where the matrices changed (time-varying references, RTI) the first
    test never succeeds (measured: 0 of 600 figure8 steps) and would only cost: one plain solve.
    """

    check_termination: int
    first_check: int
    max_iter: int

    @property
    def phased(self) -> bool:
        """Whether a solve runs in two phases."""
        return 0 < self.first_check < self.max_iter

    def phases(self) -> tuple[tuple[int, int], tuple[int, int]]:
        """``((max_iter, check_termination) of phase 1, (..) of phase 2)``; phase 1 is
        ``(0, 0)`` when the solve is not phased."""
        if not self.phased:
            return (0, 0), (self.max_iter, self.check_termination)
        f = self.first_check
        return (f, f), (self.max_iter - f, self.check_termination)


def wrapper_solve(solver: osqp.OSQP, schedule: TerminationSchedule, early: bool) -> QPSolution:
    """One solve through the public ``osqp.OSQP`` wrapper in the schedule's phases (the early
    test only if ``early``), data and warm start already given (the reference the direct path
    is tested against); ``x``, ``y`` copied, in the solver's units."""
    (f, fk), (r, rk) = schedule.phases()
    done, t, phased = 0, 0.0, early and schedule.phased
    if phased:
        solver.update_settings(max_iter=f, check_termination=fk)
        res = solver.solve(raise_error=False)
        if res.info.status_val == OSQP_SOLVED:
            f = r = 0  # done in phase 1
        else:
            done, t = int(res.info.iter), float(res.info.solve_time)
    if not phased or r:
        solver.update_settings(max_iter=r if phased else r + f, check_termination=rk)
        res = solver.solve(raise_error=False)
    info = res.info
    return QPSolution(
        x=np.array(res.x, float),
        y=np.array(res.y, float),
        status=str(info.status),
        status_val=int(info.status_val),
        iterations=done + int(info.iter),
        objective=float(info.obj_val),
        primal_residual=float(info.prim_res),
        solve_time_s=t + float(info.solve_time),
    )

"""A second QP solver for the problems OSQP cannot finish: the same QP, solved through qpsolvers.

ADMM converges slowly when a terminal slack must be active (the row multipliers climb to the L1
penalty), so OSQP returns "maximum iterations" on QPs whose terminal set cannot be reached within
the horizon - every step of the paper's reproduction mode on its own scenarios. An interior-point
solver (Clarabel by default) solves those in a few tens of iterations. The rescue reads the
problem OSQP holds (:meth:`~qpmpc.mpc.qp.TrackingQP.matrices`), so both solve the same numbers; it
costs milliseconds, so it is off by default (``SolverSettings(rescue="clarabel")``).
"""

from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp

from ..core.errors import ConfigError
from .qp import OSQP_SOLVED, QPSolution, TrackingQP
from .terminal_slots import check_all_rows


def _qpsolvers():
    try:
        import qpsolvers
    except ImportError:
        raise ConfigError(
            "SolverSettings(rescue=...) needs qpsolvers: pip install 'qpmpc[rescue]'"
        ) from None
    return qpsolvers


class RescueSolver:
    """Solves a :class:`~qpmpc.mpc.qp.TrackingQP` with the qpsolvers backend ``name``."""

    def __init__(self, name: str) -> None:
        qps = _qpsolvers()
        if name not in qps.available_solvers:
            raise ConfigError(
                f"rescue solver {name!r} is not installed; qpsolvers has "
                f"{', '.join(qps.available_solvers) or 'none'}"
            )
        self.name = name
        self._qps = qps
        self.calls = 0

    def solve(self, qp: TrackingQP) -> QPSolution | None:
        """The solution of the QP ``qp`` holds, with OSQP-convention duals ``y`` (one per row,
        positive where the upper bound is active); ``None`` if the backend finds none. With
        terminal slot rows, ``cuts_exhausted`` says whether a row of the set outside the slots
        is violated (:func:`~qpmpc.mpc.terminal_slots.check_all_rows`)."""
        self.calls += 1
        t0 = time.perf_counter()
        P_up, q, A, lo, hi = qp.matrices()
        P = (P_up + P_up.T - sp.diags(P_up.diagonal())).tocsc()
        eq = np.isfinite(lo) & (lo == hi)
        up = np.isfinite(hi) & ~eq
        dn = np.isfinite(lo) & ~eq
        A = A.tocsr()
        G = sp.vstack([A[up], -A[dn]]).tocsc()
        h = np.concatenate([hi[up], -lo[dn]])
        prob = self._qps.Problem(P, q, G, h, A[eq].tocsc(), hi[eq])
        sol = self._qps.solve_problem(prob, solver=self.name)
        if not sol.found or sol.x is None or not np.all(np.isfinite(sol.x)):
            return None
        y = np.zeros(lo.size)
        y[eq] = sol.y  # both conventions: P x + q + A' y (+ G' z) = 0
        z = sol.z
        y[up] += z[: int(up.sum())]
        y[dn] -= z[int(up.sum()) :]
        x = np.asarray(sol.x, dtype=float)
        viol = max(
            float(np.max(np.abs(A[eq] @ x - hi[eq]), initial=0.0)),
            float(np.max(G @ x - h, initial=0.0)),
        )
        out = QPSolution(
            x=x,
            y=y,
            status=f"solved (rescue: {self.name})",
            status_val=OSQP_SOLVED,
            iterations=0,
            objective=float(0.5 * x @ (P @ x) + q @ x),
            primal_residual=viol,
            solve_time_s=time.perf_counter() - t0,
        )
        # The QP holds the terminal set's slot rows only: the set's other rows are checked (a
        # violation is reported as when the cut rounds run out; no rounds with this solver).
        check_all_rows(qp, out)
        return out

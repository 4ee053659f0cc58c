"""The sparse tracking QP on OSQP: built once, updated in place through index maps (design.md §4).

Variables ``z = (p_0..p_N, du_0..du_{N-1}, sigma_1..sigma_m)``: errors ``(N+1, 3)``, input
deviations ``du = (v - v_r, w - w_r)`` ``(N, 2)``, and (soft terminal set only) one scaled slack
``sigma = rho s`` per terminal row (``rho``: the L1 penalty; :meth:`TrackingQP.slacks` returns
``s``).

Rows, in order:
  ``p_0 = p_init``;  ``A_k p_k + B_k du_k - p_{k+1} = -c_k`` (``k < N``);
  ``lo_k <= du_k <= hi_k`` (exact box for ``U``);  ``H p_N - sigma / rho <= h``;  ``sigma >= 0``.
Cost ``sum_k dt (p_k' Q p_k + du_k' P du_k) + p_N' P_f p_N + rho * sum(s)`` (``u_e ~ -du``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp

from .config import SolverSettings

# Structural nonzeros of A_d (row 2 is always (0, 0, 1)) and B_d (B_d[2, 0] is always 0).
A_PATTERN = ((0, 0), (0, 1), (0, 2), (1, 0), (1, 1), (1, 2), (2, 2))
B_PATTERN = ((0, 0), (0, 1), (1, 0), (1, 1), (2, 1))
_A_ROWS, _A_COLS = (np.array(x) for x in zip(*A_PATTERN, strict=True))
_B_ROWS, _B_COLS = (np.array(x) for x in zip(*B_PATTERN, strict=True))
_TRIU3 = np.triu_indices(3)
_TRIU2 = np.triu_indices(2)

OSQP_SOLVED = osqp.SolverStatus.OSQP_SOLVED.value
OSQP_SOLVED_INACCURATE = osqp.SolverStatus.OSQP_SOLVED_INACCURATE.value
OSQP_MAX_ITER = osqp.SolverStatus.OSQP_MAX_ITER_REACHED.value


@dataclass
class QPSolution:
    """Raw outcome of one OSQP solve: ``x``/``y`` are views into OSQP's result arrays."""

    x: np.ndarray
    y: np.ndarray
    status: str
    status_val: int
    iterations: int
    objective: float
    primal_residual: float
    solve_time_s: float


class TrackingQP:
    """The tracking QP for horizon ``N`` with ``m`` terminal rows, set up once on OSQP.

    Update the numbers with :meth:`set_initial_error`, :meth:`set_dynamics`, :meth:`set_input_box`,
    :meth:`set_terminal`; call :meth:`solve`. Only what changed is sent to OSQP.
    """

    def __init__(
        self,
        N: int,
        dt: float,
        Q: np.ndarray,
        P: np.ndarray,
        n_terminal_rows: int = 0,
        soft_terminal: bool = True,
        terminal_penalty: float = 1e3,
        settings: SolverSettings | None = None,
    ) -> None:
        self.N, self.dt, self.m = N, dt, n_terminal_rows
        self.soft = soft_terminal and n_terminal_rows > 0
        self.penalty = float(terminal_penalty)
        self.settings = settings or SolverSettings()
        ns = self.m if self.soft else 0
        nx, nu = 3 * (N + 1), 2 * N
        self.nx, self.nu, self.ns = nx, nu, ns
        self.n = nx + nu + ns
        # Offsets of variable blocks and row blocks.
        self.ix_p, self.ix_u, self.ix_s = 0, nx, nx + nu
        self.ir_dyn, self.ir_box = 0, nx
        self.ir_term = nx + nu
        self.ir_slack = self.ir_term + self.m
        self.n_con = self.ir_slack + ns

        self._build_constraints()
        self._build_cost(np.asarray(Q, float), np.asarray(P, float))
        self._build_shift_maps()

        self.l = np.zeros(self.n_con)
        self.u = np.zeros(self.n_con)
        self.u[self.ir_term : self.ir_slack] = 1e30  # placeholder: set_terminal fills it
        self.l[self.ir_term : self.ir_slack] = -np.inf
        self.l[self.ir_slack :] = 0.0
        self.u[self.ir_slack :] = np.inf
        self.l[self.ir_box : self.ir_term] = -1.0
        self.u[self.ir_box : self.ir_term] = 1.0

        self.solver = osqp.OSQP()
        self.solver.setup(
            P=self._P_csc,
            q=self.q,
            A=self._A_csc,
            l=self.l,
            u=self.u,
            **self.settings.osqp_kwargs(),
        )
        self._dirty_A = self._dirty_P = self._dirty_q = False
        self._dirty_bounds = False
        self.has_solution = False

    # ------------------------------------------------------------------ construction
    def _build_constraints(self) -> None:
        N, m = self.N, self.m
        rows, cols, vals = [], [], []

        def add(r, c, v):
            rows.append(np.asarray(r).ravel())
            cols.append(np.asarray(c).ravel())
            vals.append(np.broadcast_to(np.asarray(v, float), np.asarray(r).shape).ravel())

        k = np.arange(N)
        # p_0 = p_init and -p_{k+1} terms: identity / minus identity on every p block.
        add(np.arange(3), np.arange(3), 1.0)
        r_next = 3 * (k[:, None] + 1) + np.arange(3)
        add(r_next, r_next, -1.0)
        # A_k p_k blocks (N, 7) and B_k du_k blocks (N, 5): first in the list so that their
        # positions are easy to recover.
        a_start = sum(x.size for x in rows)
        add(3 * (k[:, None] + 1) + _A_ROWS, 3 * k[:, None] + _A_COLS, 1.0)
        b_start = sum(x.size for x in rows)
        add(3 * (k[:, None] + 1) + _B_ROWS, self.ix_u + 2 * k[:, None] + _B_COLS, 1.0)
        # Input box: identity on du.
        add(self.ir_box + np.arange(2 * N), self.ix_u + np.arange(2 * N), 1.0)
        # Terminal rows H p_N (dense m x 3), minus slack.
        h_start = sum(x.size for x in rows)
        if m:
            add(
                self.ir_term + np.repeat(np.arange(m), 3),
                np.tile(3 * N + np.arange(3), m),
                1.0,
            )
            if self.soft:
                # The QP variable is sigma = rho * s (cost 1 per unit): with the penalty rho in
                # the cost instead, OSQP's cost scaling is dominated by it and ADMM needs ~4x
                # the iterations on figure8 (47 vs 11 mean, p99 270 vs 40).
                add(self.ir_term + np.arange(m), self.ix_s + np.arange(m), -1.0 / self.penalty)
                add(self.ir_slack + np.arange(m), self.ix_s + np.arange(m), 1.0)
        r = np.concatenate(rows)
        c = np.concatenate(cols)
        v = np.concatenate(vals)
        nnz = r.size
        # Map every COO entry to its slot in the CSC data array via unique markers.
        marker = sp.csc_matrix(
            (np.arange(1, nnz + 1, dtype=float), (r, c)), shape=(self.n_con, self.n)
        )
        marker.sort_indices()
        assert marker.nnz == nnz, "duplicate entries in the constraint pattern"
        pos = np.empty(nnz, dtype=np.int64)
        pos[marker.data.astype(np.int64) - 1] = np.arange(nnz)
        self.Ax = np.empty(nnz)
        self.Ax[pos] = v
        self._A_csc = sp.csc_matrix(
            (self.Ax.copy(), marker.indices, marker.indptr), shape=marker.shape
        )
        self.idx_A = pos[a_start : a_start + 7 * N].reshape(N, 7)
        self.idx_B = pos[b_start : b_start + 5 * N].reshape(N, 5)
        self.idx_H = pos[h_start : h_start + 3 * m].reshape(m, 3)

    def _build_cost(self, Q: np.ndarray, P: np.ndarray) -> None:
        N = self.N
        rows, cols, vals = [], [], []
        for k in range(N):  # one-off construction, not the hot path
            o = 3 * k
            rows.append(o + _TRIU3[0])
            cols.append(o + _TRIU3[1])
            vals.append(2 * self.dt * Q[_TRIU3])
        pf_start = sum(x.size for x in rows)
        o = 3 * N
        rows.append(o + _TRIU3[0])
        cols.append(o + _TRIU3[1])
        vals.append(np.eye(3)[_TRIU3])
        for k in range(N):
            o = self.ix_u + 2 * k
            rows.append(o + _TRIU2[0])
            cols.append(o + _TRIU2[1])
            vals.append(2 * self.dt * P[_TRIU2])
        r, c, v = (np.concatenate(x) for x in (rows, cols, vals))
        nnz = r.size
        marker = sp.csc_matrix((np.arange(1, nnz + 1, dtype=float), (r, c)), shape=(self.n, self.n))
        marker.sort_indices()
        pos = np.empty(nnz, dtype=np.int64)
        pos[marker.data.astype(np.int64) - 1] = np.arange(nnz)
        self.Px = np.empty(nnz)
        self.Px[pos] = v
        self._P_csc = sp.csc_matrix(
            (self.Px.copy(), marker.indices, marker.indptr), shape=marker.shape
        )
        self.idx_Pf = pos[pf_start : pf_start + 6]
        self.q = np.zeros(self.n)
        self.q[self.ix_s :] = 1.0

    def _build_shift_maps(self) -> None:
        """Index maps that shift a solution one stage forward (last stage repeated)."""
        N = self.N
        k_next = np.minimum(np.arange(N + 1) + 1, N)
        xp = (3 * k_next[:, None] + np.arange(3)).ravel()
        ku = np.minimum(np.arange(N) + 1, N - 1)
        xu = self.ix_u + (2 * ku[:, None] + np.arange(2)).ravel()
        xs = self.ix_s + np.arange(self.ns)
        self._shift_x = np.concatenate([xp, xu, xs])
        yd = xp  # dynamics rows are stage-indexed like p
        yb = self.ir_box + (2 * ku[:, None] + np.arange(2)).ravel()
        yt = self.ir_term + np.arange(self.m + self.ns)
        self._shift_y = np.concatenate([yd, yb, yt])

    # ------------------------------------------------------------------ per-step updates
    def set_initial_error(self, p0: np.ndarray) -> None:
        """``p_0 = p0`` (3,)."""
        self.l[:3] = p0
        self.u[:3] = p0
        self._dirty_bounds = True

    def set_dynamics(self, A: np.ndarray, B: np.ndarray, c: np.ndarray | None = None) -> None:
        """Stage models ``A (N, 3, 3)``, ``B (N, 3, 2)``, optional affine term ``c (N, 3)``."""
        self.Ax[self.idx_A] = A[:, _A_ROWS, _A_COLS]
        self.Ax[self.idx_B] = B[:, _B_ROWS, _B_COLS]
        self._dirty_A = True
        if c is not None:
            self.set_affine(c)

    def set_affine(self, c: np.ndarray) -> None:
        """Affine terms ``c (N, 3)`` of the stage models (rows read ``... = -c_k``)."""
        self.l[3 : self.nx] = -c.ravel()
        self.u[3 : self.nx] = -c.ravel()
        self._dirty_bounds = True

    def set_input_box(self, lo: np.ndarray, hi: np.ndarray) -> None:
        """Bounds on ``du``: ``lo (N, 2) <= du <= hi (N, 2)``."""
        self.l[self.ir_box : self.ir_term] = lo.ravel()
        self.u[self.ir_box : self.ir_term] = hi.ravel()
        self._dirty_bounds = True

    def set_terminal(
        self,
        P_f: np.ndarray,
        H: np.ndarray | None = None,
        h: np.ndarray | None = None,
        imposed: bool = True,
    ) -> None:
        """Terminal cost ``p' P_f p`` (``P_f (3, 3)``) and rows ``H (m, 3) p_N <= h (m,)``.

        With ``imposed=False`` the rows are switched off through their bounds only (upper bound
        +inf, slacks fixed at 0): ``Ax`` is not touched, so OSQP does not refactorize, and the
        slacks with their large linear cost do not slow ADMM down.
        """
        new_pf = 2.0 * P_f[_TRIU3]
        if not np.array_equal(self.Px[self.idx_Pf], new_pf):
            self.Px[self.idx_Pf] = new_pf
            self._dirty_P = True
        if not self.m:
            return
        if imposed:
            if not np.array_equal(self.Ax[self.idx_H], H):
                self.Ax[self.idx_H] = H
                self._dirty_A = True
            self.u[self.ir_term : self.ir_slack] = h
            self.u[self.ir_slack :] = np.inf
        else:
            self.u[self.ir_term : self.ir_slack] = np.inf
            self.u[self.ir_slack :] = 0.0
        self._dirty_bounds = True

    def set_linear_cost(
        self, q_p: np.ndarray | None = None, q_du: np.ndarray | None = None
    ) -> None:
        """Linear cost on the states ``q_p (N+1, 3)`` and input deviations ``q_du (N, 2)``.

        ``None`` sets a block to zero; the slack penalty is kept.
        """
        if q_p is None:
            self.q[: self.nx] = 0.0
        else:
            self.q[: self.nx] = q_p.ravel()
        if q_du is None:
            self.q[self.ix_u : self.ix_s] = 0.0
        else:
            self.q[self.ix_u : self.ix_s] = q_du.ravel()
        self._dirty_q = True

    def warm_start_shifted(self, x: np.ndarray, y: np.ndarray) -> None:
        """Warm start from a previous solution shifted one stage forward."""
        self.solver.warm_start(x=x[self._shift_x], y=y[self._shift_y])

    # ------------------------------------------------------------------ solve
    def solve(self) -> QPSolution:
        """Push pending updates to OSQP and solve."""
        kw = {}
        if self._dirty_bounds:
            kw["l"], kw["u"] = self.l, self.u
        if self._dirty_A:
            kw["Ax"] = self.Ax
        if self._dirty_P:
            kw["Px"] = self.Px
        if self._dirty_q:
            kw["q"] = self.q
        if kw:
            self.solver.update(**kw)
        self._dirty_A = self._dirty_P = self._dirty_bounds = self._dirty_q = False
        res = self.solver.solve(raise_error=False)
        info = res.info
        return QPSolution(
            x=res.x,
            y=res.y,
            status=str(info.status),
            status_val=int(info.status_val),
            iterations=int(info.iter),
            objective=float(info.obj_val),
            primal_residual=float(info.prim_res),
            solve_time_s=float(info.solve_time),
        )

    # ------------------------------------------------------------------ views
    def states(self, x: np.ndarray) -> np.ndarray:
        """Predicted errors ``(N+1, 3)`` from a solution vector."""
        return x[: self.nx].reshape(self.N + 1, 3)

    def inputs(self, x: np.ndarray) -> np.ndarray:
        """Input deviations ``du (N, 2)`` from a solution vector."""
        return x[self.ix_u : self.ix_s].reshape(self.N, 2)

    def slacks(self, x: np.ndarray) -> np.ndarray:
        """Terminal slacks ``(m,)`` (empty when the terminal set is hard or absent)."""
        return x[self.ix_s :] / self.penalty

    def matrices(self) -> tuple[sp.csc_matrix, np.ndarray, sp.csc_matrix, np.ndarray, np.ndarray]:
        """The current QP ``(P, q, A, l, u)`` as scipy/numpy objects (``P`` upper triangular)."""
        P = sp.csc_matrix(
            (self.Px.copy(), self._P_csc.indices, self._P_csc.indptr), shape=self._P_csc.shape
        )
        A = sp.csc_matrix(
            (self.Ax.copy(), self._A_csc.indices, self._A_csc.indptr), shape=self._A_csc.shape
        )
        return P, self.q.copy(), A, self.l.copy(), self.u.copy()

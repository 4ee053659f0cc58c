"""Solver-independent layout of the sparse tracking QP (docs/design.md §4).

:class:`QPLayout` owns everything about the QP that does not depend on the solver: dimensions,
variable and row offsets, the CSC structure of the constraint matrix and of the cost Hessian,
the index maps from the stage models, terminal rows and terminal cost into their data arrays,
the warm-start shift maps, the constant bounds and the input-box rows. The OSQP adapter
(:class:`qpmpc.mpc.qp.TrackingQP`) and the C generator (:mod:`qpmpc.codegen`) both read it, so the
Python solver and the generated C index the same arrays the same way.

Variables ``z = (p_0..p_N, du_0..du_{N-1}, sigma)``: errors ``(N+1, 3)``, input deviations
``du = u - held`` ``(N, 2)`` from the twist ``held_k`` held over each stage, and (soft terminal set
only) ONE scaled slack ``sigma = penalty * s`` shared by every terminal row.

Rows, in order:
  ``p_0 = p_init``;  ``A_k p_k + B_k du_k - p_{k+1} = -c_k`` (``k < N``);
  ``lo_k <= du_k <= hi_k`` (exact box for ``U``);  ``H p_N - sigma / penalty <= h``;
  ``sigma >= 0``.
The shared slack is an exact L-infinity penalty: ``s`` is the largest violation of any
terminal row, charged ``penalty * s`` (exact when ``penalty`` exceeds the L1 norm of the hard
problem's terminal multipliers). A set with fewer rows than the QP's ``m`` repeats its own rows
(:meth:`QPLayout.padded_rows`): the same constraint again, so no row is there only to be
inactive.
Cost ``1/2 z' Hess z + qvec' z`` with ``Hess`` block-diagonal: ``2 dt Q`` per state stage
``k < N``, ``2 P_f`` for ``p_N``, ``2 dt P`` per input stage (``P``: the input weight, as in
the paper and :class:`~qpmpc.core.config.MPCConfig`); the slack cost is linear (1 per
unit of ``sigma``). Only the upper triangle of ``Hess`` is stored (OSQP's convention).

Scaling (:mod:`qpmpc.mpc.scaling`): the layout carries the fixed diagonal scaling the solver
sees (``scale_*``: original -> scaled, ``unscale_*``: scaled -> original, per entry of every
array the step writes); the data held here and everything reported are in original units.

Infinite bounds are stored as ``INFTY = 1e30``, OSQP's own infinity (the OSQP Python wrapper
clips to it anyway; the direct call path and the generated C do not).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import scipy.sparse as sp


class ScalingFactors(Protocol):
    """What the layout needs of a fixed scaling (:class:`qpmpc.mpc.scaling.QPScaling`): its
    factors for a layout. Declared here so that the layout imports nothing of the scaling that
    is built on it (data flows one way)."""

    def expand(self, lay: QPLayout) -> tuple[np.ndarray, np.ndarray, float]: ...


#: OSQP's infinity (``OSQP_INFTY``): bounds at or beyond it are treated as absent.
INFTY = 1e30

# Structural nonzeros of A_d (row 2 is always (0, 0, 1)) and B_d (B_d[2, 0] is always 0).
A_PATTERN = ((0, 0), (0, 1), (0, 2), (1, 0), (1, 1), (1, 2), (2, 2))
B_PATTERN = ((0, 0), (0, 1), (1, 0), (1, 1), (2, 1))
A_ROWS, A_COLS = (np.array(x) for x in zip(*A_PATTERN, strict=True))
_F64 = np.dtype(np.float64)
B_ROWS, B_COLS = (np.array(x) for x in zip(*B_PATTERN, strict=True))
TRIU3 = np.triu_indices(3)
TRIU2 = np.triu_indices(2)


def terminal_cost_entries(P_f: np.ndarray) -> np.ndarray:
    """The 6 Hessian entries ``2 P_f[triu]`` of the terminal cost ``p' P_f p`` (row-major upper
    triangle; the Python QP and the C tables both take them from here)."""
    return 2.0 * np.asarray(P_f, float)[TRIU3]


def fill_rows(rows: int, m: int) -> np.ndarray:
    """Which of a terminal set's ``rows`` rows fills each of ``m`` QP rows: the set's own rows
    repeated, ``(m,)`` (a repeated row is the same constraint again; with the shared slack it
    changes neither the solution nor the slack)."""
    if not 0 < rows <= m:
        raise ValueError(f"a terminal set of {rows} rows does not fit the QP's {m} rows")
    return np.arange(m) % rows


def _coo_to_csc(
    rows: np.ndarray, cols: np.ndarray, vals: np.ndarray, shape: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """CSC ``(indices, indptr, data)`` of the COO entries and ``pos``: entry ``i`` -> slot."""
    nnz = rows.size
    marker = sp.csc_matrix((np.arange(1, nnz + 1, dtype=float), (rows, cols)), shape=shape)
    marker.sort_indices()
    if marker.nnz != nnz:
        raise ValueError("duplicate entries in a QP sparsity pattern")
    pos = np.empty(nnz, dtype=np.int64)
    pos[marker.data.astype(np.int64) - 1] = np.arange(nnz)
    data = np.empty(nnz)
    data[pos] = vals
    return marker.indices.astype(np.int64), marker.indptr.astype(np.int64), data, pos


class QPLayout:
    """Dimensions, sparsity, index maps and constant data of the tracking QP.

    Parameters
    ----------
    N : int
        Horizon (stages).
    dt : float
        Sample time [s].
    Q : ndarray (3, 3)
        State weight.
    P : ndarray (2, 2)
        Input weight (``MPCConfig.P``).
    n_terminal_rows : int
        Number ``m`` of terminal rows ``H p_N <= h`` (fixed, so the sparsity never changes).
    soft_terminal : bool
        Add one slack shared by the terminal rows (exact L-infinity penalty).
    terminal_penalty : float
        The penalty (cost per unit of the largest terminal-row violation).
    scaling : ScalingFactors (e.g. qpmpc.mpc.scaling.QPScaling), optional
        The fixed scaling the solver sees (:mod:`qpmpc.mpc.scaling`); default none (identity).

    Attributes (offsets): ``ix_p, ix_u, ix_s`` (variable blocks), ``ir_dyn, ir_box, ir_term,
    ir_slack`` (row blocks), ``n`` variables, ``n_con`` rows. Index maps into the data arrays:
    ``idx_A (N, 7)``, ``idx_B (N, 5)`` (entries of :data:`A_PATTERN`, :data:`B_PATTERN`),
    ``idx_H (m, 3)`` into ``Ax0``; ``idx_Pf (6,)`` (upper triangle of ``P_f``, row-major) into
    ``hess_x0``. Shift maps ``shift_x (n,)``, ``shift_y (n_con,)``: ``x[shift_x]`` is ``x`` one
    stage forward with the last stage repeated. Scaling factors (all ones without a scaling):
    ``scale_Ax (nnz_A,)``, ``scale_hess (nnz_hess,)``, ``scale_q (n,)``, ``scale_bounds
    (n_con,)``, ``scale_x (n,)``, ``scale_y (n_con,)`` (original -> scaled), ``unscale_x``,
    ``unscale_y``, ``unscale_obj`` (scaled -> original); ``scaled``: whether any is not 1.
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
        scaling: ScalingFactors | None = None,
    ) -> None:
        self.N, self.dt, self.m = int(N), float(dt), int(n_terminal_rows)
        self.Q = np.asarray(Q, float)
        self.P = np.asarray(P, float)
        self.soft_requested = bool(soft_terminal)
        self.soft = self.soft_requested and self.m > 0
        self.penalty = float(terminal_penalty)
        N, m = self.N, self.m
        self.nx, self.nu = 3 * (N + 1), 2 * N
        self.ns = 1 if self.soft else 0
        self.n = self.nx + self.nu + self.ns
        self.ix_p, self.ix_u, self.ix_s = 0, self.nx, self.nx + self.nu
        self.ir_dyn, self.ir_box = 0, self.nx
        self.ir_term = self.nx + self.nu
        self.ir_slack = self.ir_term + m
        self.n_con = self.ir_slack + self.ns
        self._build_constraints()
        self._build_hessian()
        self._build_shift_maps()
        self._build_bounds()
        self._build_scaling(scaling)
        self._box_key: tuple = (np.nan, np.nan, ())
        self._box_shift = (np.zeros(2), np.zeros(2))

    # ------------------------------------------------------------------ construction
    def _build_constraints(self) -> None:
        N, m = self.N, self.m
        rows: list[np.ndarray] = []
        cols: list[np.ndarray] = []
        vals: list[np.ndarray] = []

        def add(r, c, v) -> int:
            start = sum(x.size for x in rows)
            r = np.asarray(r).ravel()
            rows.append(r)
            cols.append(np.asarray(c).ravel())
            vals.append(np.broadcast_to(np.asarray(v, float), r.shape).ravel())
            return start

        k = np.arange(N)
        add(np.arange(3), np.arange(3), 1.0)  # p_0 = p_init
        r_next = 3 * (k[:, None] + 1) + np.arange(3)
        add(r_next, r_next, -1.0)  # -p_{k+1}
        a_start = add(3 * (k[:, None] + 1) + A_ROWS, 3 * k[:, None] + A_COLS, 1.0)
        b_start = add(3 * (k[:, None] + 1) + B_ROWS, self.ix_u + 2 * k[:, None] + B_COLS, 1.0)
        add(self.ir_box + np.arange(2 * N), self.ix_u + np.arange(2 * N), 1.0)  # input box
        h_start = add(
            self.ir_term + np.repeat(np.arange(m), 3), np.tile(3 * N + np.arange(3), m), 1.0
        )
        if self.soft:
            # The variable is sigma = penalty * s (cost 1 per unit): with the penalty in the
            # cost instead, OSQP's cost scaling is dominated by it and ADMM needs several times
            # the iterations.
            add(self.ir_term + np.arange(m), np.full(m, self.ix_s), -1.0 / self.penalty)
            add(self.ir_slack, self.ix_s, 1.0)
        r, c, v = (np.concatenate(x) for x in (rows, cols, vals))
        self.A_indices, self.A_indptr, self.Ax0, pos = _coo_to_csc(r, c, v, (self.n_con, self.n))
        self.idx_A = pos[a_start : a_start + 7 * N].reshape(N, 7)
        self.idx_B = pos[b_start : b_start + 5 * N].reshape(N, 5)
        # write_dynamics' gather (flat positions in A (N, 3, 3) and B (N, 3, 2)) and scatter
        # (their slots in Ax), each in one call.
        k = np.arange(N)[:, None]
        self._dyn_from = (
            (9 * k + 3 * A_ROWS + A_COLS).ravel(),
            (6 * k + 2 * B_ROWS + B_COLS).ravel(),
        )
        self._dyn_to = np.concatenate([self.idx_A.ravel(), self.idx_B.ravel()])
        self._dyn_vals = np.empty(12 * N)
        self._dyn_parts = (self._dyn_vals[: 7 * N], self._dyn_vals[7 * N :])
        self.idx_H = pos[h_start : h_start + 3 * m].reshape(m, 3)
        self._tail_A = tuple(int(i) for i in self.idx_A[N - 1])  # last stage, as Python ints
        self._tail_B = tuple(int(i) for i in self.idx_B[N - 1])
        # predict_last_state's reads in one take each: A's 7 and B's 5 entries; p_{N-1}, du_{N-1}.
        self._tail_AB = np.array(self._tail_A + self._tail_B, dtype=np.intp)
        self._tail_x = np.array(
            [3 * N - 3, 3 * N - 2, 3 * N - 1, self.ix_u + 2 * N - 2, self.ix_u + 2 * N - 1],
            dtype=np.intp,
        )

    def _build_hessian(self) -> None:
        N, dt = self.N, self.dt
        rows, cols, vals = [], [], []
        for k in range(N):  # one-off construction
            rows.append(3 * k + TRIU3[0])
            cols.append(3 * k + TRIU3[1])
            vals.append(2 * dt * self.Q[TRIU3])
        pf_start = sum(x.size for x in rows)
        rows.append(3 * N + TRIU3[0])
        cols.append(3 * N + TRIU3[1])
        vals.append(np.eye(3)[TRIU3])  # placeholder P_f = I / 2
        for k in range(N):
            rows.append(self.ix_u + 2 * k + TRIU2[0])
            cols.append(self.ix_u + 2 * k + TRIU2[1])
            vals.append(2 * dt * self.P[TRIU2])
        r, c, v = (np.concatenate(x) for x in (rows, cols, vals))
        self.hess_indices, self.hess_indptr, self.hess_x0, pos = _coo_to_csc(
            r, c, v, (self.n, self.n)
        )
        self.idx_Pf = pos[pf_start : pf_start + 6]
        self.qvec0 = np.zeros(self.n)
        self.qvec0[self.ix_s :] = 1.0

    def _build_shift_maps(self) -> None:
        N = self.N
        k_next = np.minimum(np.arange(N + 1) + 1, N)
        xp = (3 * k_next[:, None] + np.arange(3)).ravel()
        ku = np.minimum(np.arange(N) + 1, N - 1)
        xu = self.ix_u + (2 * ku[:, None] + np.arange(2)).ravel()
        xs = self.ix_s + np.arange(self.ns)
        self.shift_x = np.concatenate([xp, xu, xs]).astype(np.int64)
        yd = xp  # dynamics rows are stage-indexed like p
        yb = self.ir_box + (2 * ku[:, None] + np.arange(2)).ravel()
        yt = self.ir_term + np.arange(self.m + self.ns)  # terminal rows and the slack row
        self.shift_y = np.concatenate([yd, yb, yt]).astype(np.int64)

    def _build_bounds(self) -> None:
        lo = np.zeros(self.n_con)
        hi = np.zeros(self.n_con)
        lo[self.ir_box : self.ir_term] = -1.0
        hi[self.ir_box : self.ir_term] = 1.0
        lo[self.ir_term : self.ir_slack] = -INFTY
        hi[self.ir_term : self.ir_slack] = INFTY  # set_terminal fills it
        lo[self.ir_slack :] = 0.0
        hi[self.ir_slack :] = INFTY
        self.lower0, self.upper0 = lo, hi

    def _build_scaling(self, scaling: ScalingFactors | None) -> None:
        self.scaling = scaling
        if scaling is None:
            D, E, c = np.ones(self.n), np.ones(self.n_con), 1.0
        else:
            D, E, c = scaling.expand(self)
        self.scaled = not (np.all(D == 1.0) and np.all(E == 1.0) and c == 1.0)
        a_cols = np.repeat(np.arange(self.n), np.diff(self.A_indptr))
        h_cols = np.repeat(np.arange(self.n), np.diff(self.hess_indptr))
        self.scale_Ax = E[self.A_indices] * D[a_cols]
        self.scale_hess = c * D[self.hess_indices] * D[h_cols]
        self.scale_q = c * D
        self.scale_bounds = E
        self.scale_x = 1.0 / D
        self.scale_y = c / E
        self.unscale_x = D
        self.unscale_y = E / c
        self.unscale_obj = 1.0 / c

    # ------------------------------------------------------------------ row / column blocks
    @property
    def rows_init(self) -> slice:
        """Rows of ``p_0 = p_init``."""
        return slice(0, 3)

    @property
    def rows_dyn(self) -> slice:
        """Rows of the stage models (``= -c_k``)."""
        return slice(3, self.nx)

    @property
    def rows_box(self) -> slice:
        """Rows of the input box."""
        return slice(self.ir_box, self.ir_term)

    @property
    def rows_term(self) -> slice:
        """Terminal rows ``H p_N - sigma / penalty <= h``."""
        return slice(self.ir_term, self.ir_slack)

    @property
    def rows_slack(self) -> slice:
        """Row ``sigma >= 0`` (empty when the set is hard or absent)."""
        return slice(self.ir_slack, self.n_con)

    def padded_rows(self, rows: int) -> np.ndarray:
        """:func:`fill_rows` for this QP's ``m`` terminal rows."""
        return fill_rows(rows, self.m)

    def predict_last_state(self, x: np.ndarray, Ax: np.ndarray, lower: np.ndarray) -> None:
        """Set ``p_N`` of the warm start ``x (n,)`` (in place) to what the QP's last stage
        predicts: ``A_{N-1} p_{N-1} + B_{N-1} du_{N-1} + c_{N-1}``, from the constraint data
        ``Ax`` and the dynamics rows' bounds ``lower`` (``= -c``). A shifted plan repeats its
        last stage, which breaks that row; made consistent, ADMM needs 15-20 % fewer
        iterations on time-varying references (docs/codegen.md). Scalar arithmetic in a fixed
        order, which the generated C repeats exactly."""
        # Python floats (IEEE doubles, the same operations in the same order as on numpy
        # scalars, several times faster).
        a0, a1, a2, a3, a4, a5, a6, b0, b1, b2, b3, b4 = Ax.take(self._tail_AB).tolist()
        p0, p1, p2, u0, u1 = x.take(self._tail_x).tolist()
        r = 3 * self.N
        l0, l1, l2 = lower[r : r + 3].tolist()
        x[r : r + 3] = (
            a0 * p0 + a1 * p1 + a2 * p2 + b0 * u0 + b1 * u1 - l0,
            a3 * p0 + a4 * p1 + a5 * p2 + b2 * u0 + b3 * u1 - l1,
            a6 * p2 + b4 * u1 - l2,
        )

    # ------------------------------------------------------------------ data writers
    def write_dynamics(self, Ax: np.ndarray, A: np.ndarray, B: np.ndarray) -> None:
        """Stage models ``A (N, 3, 3)``, ``B (N, 3, 2)`` into the constraint data ``Ax``."""
        (ia, ib), (va, vb) = self._dyn_from, self._dyn_parts
        if type(A) is not np.ndarray or A.dtype != _F64:
            A = np.asarray(A, dtype=float)
        if type(B) is not np.ndarray or B.dtype != _F64:
            B = np.asarray(B, dtype=float)
        A.take(ia, out=va)  # flat (C-order) positions: any memory layout of A, B
        B.take(ib, out=vb)
        Ax.put(self._dyn_to, self._dyn_vals)

    def terminal_cost_data(self, P_f: np.ndarray) -> np.ndarray:
        """Hessian entries ``(6,)`` of the terminal cost ``p' P_f p`` (at :attr:`idx_Pf`)."""
        return terminal_cost_entries(P_f)

    def box_bounds(
        self,
        held_twist: np.ndarray,
        v_max: float,
        w_max: float,
        out: tuple[np.ndarray, np.ndarray],
    ) -> tuple[np.ndarray, np.ndarray]:
        """Exact box on ``du = u - held`` for ``u in U``: ``lo = (-v_h, -w_h - w_max)``, ``hi =
        (v_max - v_h, w_max - w_h)``; ``held_twist (N, 2)`` [m/s, rad/s], written into ``out =
        (lo (N, 2), hi (N, 2))``."""
        lo, hi = out
        key = (v_max, w_max, held_twist.shape)
        if key != self._box_key:  # the bounds as arrays of held's shape (no broadcast), per U
            self._box_key = key
            shape = held_twist.shape
            self._box_shift = (
                np.broadcast_to(np.array([-0.0, -w_max]), shape).copy(),
                np.broadcast_to(np.array([v_max, w_max]), shape).copy(),
            )
        # (-0 - v_h, -w_max - w_h): bit for bit (-v_h - 0, -w_h - w_max), in one operation.
        np.subtract(self._box_shift[0], held_twist, out=lo)
        np.subtract(self._box_shift[1], held_twist, out=hi)
        return lo, hi

    @staticmethod
    def box_violation(du: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
        """Largest violation ``max(lo - du, du - hi, 0)`` of the box by ``du (N, 2)``."""
        return max(float(np.max(lo - du)), float(np.max(du - hi)), 0.0)

    # ------------------------------------------------------------------ views
    def constraint_matrix(self, Ax: np.ndarray) -> sp.csc_matrix:
        """The constraint matrix with data ``Ax`` (copied)."""
        return sp.csc_matrix(
            (np.array(Ax, float), self.A_indices, self.A_indptr), shape=(self.n_con, self.n)
        )

    def hessian(self, hess_x: np.ndarray) -> sp.csc_matrix:
        """The upper triangle of the cost Hessian with data ``hess_x`` (copied)."""
        return sp.csc_matrix(
            (np.array(hess_x, float), self.hess_indices, self.hess_indptr), shape=(self.n, self.n)
        )

    def states(self, x: np.ndarray) -> np.ndarray:
        """Predicted errors ``(N+1, 3)`` (a view of ``x``)."""
        return x[: self.nx].reshape(self.N + 1, 3)

    def inputs(self, x: np.ndarray) -> np.ndarray:
        """Input deviations ``du (N, 2)`` (a view of ``x``)."""
        return x[self.ix_u : self.ix_s].reshape(self.N, 2)

    def slacks(self, x: np.ndarray) -> np.ndarray:
        """Terminal slack ``s (1,)``, the largest terminal-row violation (empty when the set is
        hard or absent)."""
        return x[self.ix_s :] / self.penalty

    def slack_max(self, x: np.ndarray) -> float:
        """The largest terminal slack of ``x`` (0 when the set is hard or absent); the one
        L-infinity slack read without forming :meth:`slacks`' array (the step's hot path)."""
        if self.ns == 1:
            return float(x[self.ix_s]) / self.penalty
        if not self.ns:
            return 0.0
        s = self.slacks(x)
        return float(np.maximum.reduce(s)) if s.size else 0.0

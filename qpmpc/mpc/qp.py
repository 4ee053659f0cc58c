"""The tracking QP on OSQP: a thin adapter over :class:`~qpmpc.mpc.layout.QPLayout`.

The layout (dimensions, sparsity, index maps, shift maps, constant bounds, the fixed scaling)
lives in :mod:`qpmpc.mpc.layout`; this module holds the numbers of the current QP in original
units and pushes only what changed to OSQP, scaled by the layout's fixed factors (OSQP's own
scaling is off: :mod:`qpmpc.mpc.scaling`); solutions come back in original units. Per step
it calls OSQP's extension object directly (:class:`OSQPDirect`): the ``osqp.OSQP`` wrapper's
``update``/``solve`` rebuild a result namespace and look constants up on every call, which
costs more than the solver's own bookkeeping on this problem.

Naming: ``hess_x`` is the data of OSQP's cost matrix (OSQP calls it ``P``; here ``P`` is the
input weight), ``qvec`` its linear cost, ``lower``/``upper`` the row bounds (OSQP's ``l``/``u``;
``u`` is the command elsewhere).
"""

from __future__ import annotations

import numpy as np
import osqp
import scipy.sparse as sp

from ..core.config import SolverSettings
from .layout import A_PATTERN, B_PATTERN, INFTY, QPLayout, ScalingFactors
from .osqp_calls import (
    OSQP_MAX_ITER,
    OSQP_SOLVED,
    OSQP_SOLVED_INACCURATE,
    OSQPDirect,
    QPSolution,
    TerminationSchedule,
    osqp_outcome,
    osqp_status_name,
    wrapper_solve,
)
from .scaling import QPScaling, representative_scaling
from .terminal_entries import TerminalEntries
from .terminal_entries import write_entries as _write_entries
from .terminal_slots import TerminalSlots, solve_with_cuts, write_slots

__all__ = [
    "A_PATTERN",
    "B_PATTERN",
    "OSQP_MAX_ITER",
    "OSQP_SOLVED",
    "OSQP_SOLVED_INACCURATE",
    "OSQPDirect",
    "QPSolution",
    "TerminationSchedule",
    "TrackingQP",
    "osqp_outcome",
    "osqp_status_name",
]

_TINY = np.finfo(float).tiny  # smallest normal float64


class TrackingQP:
    """The tracking QP for horizon ``N`` with ``m`` terminal rows, set up once on OSQP.

    Update the numbers with :meth:`set_initial_error`, :meth:`set_dynamics`, :meth:`set_affine`,
    :meth:`set_input_box`, :meth:`set_terminal`, :meth:`set_linear_cost`; call :meth:`solve`.
    Only what changed is sent to OSQP. ``layout_args`` are those of
    :class:`~qpmpc.mpc.layout.QPLayout` (``N``, ``dt``, ``Q``, ``P`` = the input weight
    ``MPCConfig.P``, ``n_terminal_rows``, ``soft_terminal``, ``terminal_penalty``);
    ``settings``: the OSQP settings (their ``check_termination``, ``first_check`` and
    ``max_iter`` make the :class:`~qpmpc.mpc.osqp_calls.TerminationSchedule`; change the cap with
    :meth:`set_max_iter`). ``scaling``: the fixed :class:`~qpmpc.mpc.scaling.QPScaling` the
    solver sees (default: :func:`~qpmpc.mpc.scaling.representative_scaling` with
    ``settings.scaling`` passes). With ``direct=False`` every call goes through the public
    ``osqp.OSQP`` wrapper (the reference the direct path is tested against). ``cut_rounds``: the
    ``m`` terminal rows are slots for sets of more rows, made exact by at most that many
    cutting-plane rounds per solve (:mod:`qpmpc.mpc.terminal_slots`); ``None``: every set must
    fit the ``m`` rows.
    """

    def __init__(
        self,
        *layout_args,
        settings: SolverSettings | None = None,
        direct: bool = True,
        scaling: ScalingFactors | None = None,
        cut_rounds: int | None = None,
        **layout_kw,
    ) -> None:
        self.settings = settings = settings or SolverSettings()
        if scaling is None:
            probe = QPLayout(*layout_args, **layout_kw)
            scaling = representative_scaling(
                probe.N,
                probe.dt,
                probe.Q,
                probe.P,
                settings.scaling,
                terminal_rows=probe.m > 0,
                soft_terminal=probe.soft,
                terminal_penalty=probe.penalty,
            )
        self.layout = lay = QPLayout(*layout_args, **{**layout_kw, "scaling": scaling})
        self.Ax = lay.Ax0.copy()
        self.hess_x = lay.hess_x0.copy()
        self.qvec = lay.qvec0.copy()
        self.lower = lay.lower0.copy()
        self.upper = lay.upper0.copy()
        # What OSQP holds: the scaled copies (the same arrays as above without a scaling).
        self._scaled = sc = lay.scaled
        self._Ax_s = np.empty_like(self.Ax) if sc else self.Ax
        self._hess_s = np.empty_like(self.hess_x) if sc else self.hess_x
        self._q_s = np.empty_like(self.qvec) if sc else self.qvec
        self._lo_s = np.empty_like(self.lower) if sc else self.lower
        self._hi_s = np.empty_like(self.upper) if sc else self.upper
        self._inf_mask = np.empty(lay.n_con, dtype=bool)
        self._rows_dyn, self._rows_box = lay.rows_dyn, lay.rows_box  # (slices made once)
        self._scale_all()
        self.solver = osqp.OSQP()
        self.solver.setup(
            P=lay.hessian(self._hess_s),
            q=self._q_s,
            A=lay.constraint_matrix(self._Ax_s),
            l=self._lo_s,
            u=self._hi_s,
            **settings.osqp_kwargs(),
        )
        self.schedule = TerminationSchedule(
            settings.check_termination, settings.first_check, settings.max_iter
        )
        self.direct = OSQPDirect(self.solver, self.schedule) if direct else None
        self._dirty_A = self._dirty_hess = self._dirty_q = self._dirty_bounds = False
        # One buffer for the warm start's x and y: the subnormal flush is one pass over both.
        self._warm_xy = np.empty(lay.n + lay.n_con)
        self._warm_x, self._warm_y = self._warm_xy[: lay.n], self._warm_xy[lay.n :]
        self._warm_pending = False
        self._terminal_data = TerminalEntries(lay)  # set_terminal's entries per set
        self.cut_rounds = cut_rounds
        tol = settings.terminal_cut_tolerance
        self.slots = None if cut_rounds is None else TerminalSlots(lay, cut_rounds, tol)
        self.max_iter: int | None = None  # set_max_iter's cap, if any

    # ------------------------------------------------------------------ scaling
    def _scale_all(self) -> None:
        self._scale(True, True, True, True)

    def _scale(self, A: bool, hess: bool, q: bool, bounds: bool) -> None:
        """Scaled copies of the changed data (nothing to do without a scaling)."""
        lay = self.layout
        if not lay.scaled:
            return
        if A:
            np.multiply(self.Ax, lay.scale_Ax, out=self._Ax_s)
        if hess:
            np.multiply(self.hess_x, lay.scale_hess, out=self._hess_s)
        if q:
            np.multiply(self.qvec, lay.scale_q, out=self._q_s)
        if bounds:
            # Infinite bounds stay OSQP's infinity whatever the row's factor.
            mask = self._inf_mask
            np.multiply(self.lower, lay.scale_bounds, out=self._lo_s)
            np.less_equal(self.lower, -INFTY, out=mask)
            np.copyto(self._lo_s, -INFTY, where=mask)
            np.multiply(self.upper, lay.scale_bounds, out=self._hi_s)
            np.greater_equal(self.upper, INFTY, out=mask)
            np.copyto(self._hi_s, INFTY, where=mask)

    def _unscale(self, sol: QPSolution) -> QPSolution:
        """The solution of the scaled problem in original units (in place)."""
        lay = self.layout
        if lay.scaled and sol.x is not None:
            np.multiply(sol.x, lay.unscale_x, out=sol.x)
            np.multiply(sol.y, lay.unscale_y, out=sol.y)
            sol.objective = sol.objective * lay.unscale_obj
        return sol

    # Dimensions and offsets of the layout (read-only views kept for callers).
    N = property(lambda self: self.layout.N)
    dt = property(lambda self: self.layout.dt)
    m = property(lambda self: self.layout.m)
    n = property(lambda self: self.layout.n)
    n_con = property(lambda self: self.layout.n_con)
    nx = property(lambda self: self.layout.nx)
    nu = property(lambda self: self.layout.nu)
    ns = property(lambda self: self.layout.ns)
    ix_u = property(lambda self: self.layout.ix_u)
    ix_s = property(lambda self: self.layout.ix_s)
    ir_box = property(lambda self: self.layout.ir_box)
    ir_term = property(lambda self: self.layout.ir_term)
    ir_slack = property(lambda self: self.layout.ir_slack)
    soft = property(lambda self: self.layout.soft)
    penalty = property(lambda self: self.layout.penalty)

    # ------------------------------------------------------------------ per-step updates
    def set_initial_error(self, p0: np.ndarray) -> None:
        """``p_0 = p0`` (3,)."""
        self.lower[:3] = p0
        self.upper[:3] = p0
        self._dirty_bounds = True

    def set_dynamics(self, A: np.ndarray, B: np.ndarray, c: np.ndarray | None = None) -> None:
        """Stage models ``A (N, 3, 3)``, ``B (N, 3, 2)``, optional affine term ``c (N, 3)``."""
        self.layout.write_dynamics(self.Ax, A, B)
        self._dirty_A = True
        if c is not None:
            self.set_affine(c)

    def set_affine(self, c: np.ndarray) -> None:
        """Affine terms ``c (N, 3)`` of the stage models (rows read ``... = -c_k``)."""
        rows = self._rows_dyn
        np.negative(c.reshape(-1), out=self.lower[rows])
        self.upper[rows] = self.lower[rows]
        self._dirty_bounds = True

    def set_input_box(self, lo: np.ndarray, hi: np.ndarray) -> None:
        """Bounds on ``du``: ``lo (N, 2) <= du <= hi (N, 2)``."""
        rows = self._rows_box
        self.lower[rows] = lo.reshape(-1)
        self.upper[rows] = hi.reshape(-1)
        self._dirty_bounds = True

    def set_terminal(
        self,
        P_f: np.ndarray,
        H: np.ndarray | None = None,
        h: np.ndarray | None = None,
        imposed: bool = True,
        rows: int | None = None,
        key: object = None,
        hint: np.ndarray | None = None,
    ) -> None:
        """Terminal cost ``p' P_f p`` (``P_f (3, 3)``) and the set ``H (r, 3) p_N <= h (r,)``.

        ``rows``: use the first ``rows`` rows of ``H``, ``h`` (a provider's padded arrays); the
        set's ``r <= m`` rows fill the QP's ``m`` by repetition
        (:meth:`~qpmpc.mpc.layout.QPLayout.padded_rows`). With ``imposed=False`` the rows are
        switched off through their bounds only (upper bound +inf, slack fixed at 0): ``Ax`` is
        not touched, so OSQP does not refactorize, and the slack with its large linear cost
        does not slow ADMM down.

        ``key``: an object that stands for these arguments' contents, which must then never
        change (the controller passes the provider's :class:`TerminalIngredients`): the QP's
        entries of each key are made once. ``None``: made from the arrays every call. In slot
        mode a set of more rows than ``m`` goes into the slots (``hint (3,)``: the previous
        ``p_N``, which picks the rows on entering the set; :mod:`~qpmpc.mpc.terminal_slots`).
        """
        lay = self.layout
        if imposed and lay.m and (H is None or h is None):
            raise ValueError("an imposed terminal set needs H and h")
        te = self._terminal_data
        r = 0 if H is None else (H.shape[0] if rows is None else int(rows))
        slotted = self.slots is not None and imposed and r > lay.m > 0
        if self.slots is not None and not slotted:
            self.slots.clear()
        new_pf, H_fill, h_fill, canon = te.get(P_f, H, h, rows, imposed and not slotted, key)
        # Memoized entries are canonical (one array per content): the entries last written
        # (only this method, restore and a new QP write them) equal a canonical array exactly
        # when they are that array. Anything else is compared.
        changed, te.pf_written = _write_entries(
            self.hess_x, lay.idx_Pf, new_pf, te.pf_written, canon
        )
        self._dirty_hess |= changed
        if not lay.m:
            return
        if slotted:
            assert H is not None and h is not None
            self._dirty_A |= write_slots(self, H, h, r, hint)
        elif imposed:
            changed, te.H_written = _write_entries(self.Ax, lay.idx_H, H_fill, te.H_written, canon)
            self._dirty_A |= changed
            self.upper[lay.rows_term] = h_fill
            self.upper[lay.rows_slack] = INFTY
        else:
            self.upper[lay.rows_term] = INFTY
            self.upper[lay.rows_slack] = 0.0
        self._dirty_bounds = True

    def set_linear_cost(
        self, q_p: np.ndarray | None = None, q_du: np.ndarray | None = None
    ) -> None:
        """Linear cost on the states ``q_p (N+1, 3)`` and input deviations ``q_du (N, 2)``.

        ``None`` sets a block to zero; the slack penalty is kept.
        """
        lay = self.layout
        self.qvec[: lay.nx] = 0.0 if q_p is None else q_p.reshape(-1)
        self.qvec[lay.ix_u : lay.ix_s] = 0.0 if q_du is None else q_du.reshape(-1)
        self._dirty_q = True

    def warm_start(self, x: np.ndarray, y: np.ndarray) -> None:
        """Start the next :meth:`solve` from primal ``x (n,)`` and dual ``y (n_con,)`` (copied).

        Handed to OSQP (scaled) in :meth:`solve` *after* the data updates: OSQP forms
        ``z = A x`` with its current ``A``, so a warm start given before a matrix update starts
        ADMM from a slightly wrong point (at the exact optimum: 25-30 iterations instead of 5).
        """
        self._warm_x[...] = x
        self._warm_y[...] = y
        self._warm_pending = True

    def warm_start_shifted(self, x: np.ndarray, y: np.ndarray) -> None:
        """:meth:`warm_start` from a previous solution ``x (n,)``, ``y (n_con,)`` shifted one
        stage forward, its last state predicted by the current last stage
        (:meth:`~qpmpc.mpc.layout.QPLayout.predict_last_state`: call after the stage models)."""
        xs, ys = self._warm_x, self._warm_y
        # Fancy indexing, not np.take(..., out=): the same copies without np.take's wrapper.
        xs[...] = x[self.layout.shift_x]
        ys[...] = y[self.layout.shift_y]
        # Subnormals to zero: ADMM iterates decaying towards zero (slacks fixed at 0, inactive
        # multipliers) otherwise reach the subnormal range, where arithmetic is many times
        # slower. The generated C does the same.
        xy = self._warm_xy
        xy[np.abs(xy) < _TINY] = 0.0
        self.layout.predict_last_state(xs, self.Ax, self.lower)
        self._warm_pending = True

    def set_max_iter(self, max_iter: int) -> None:
        """OSQP's iteration cap of a whole solve (a positive int)."""
        self.max_iter = int(max_iter)
        if self.direct is not None:
            self.direct.set_max_iter(self.max_iter)
        else:
            self.schedule.max_iter = self.max_iter

    def restore(self) -> None:
        """The QP and its solver as set up: the layout's initial data (every stage model, bound
        and cost of the construction), rho at its set-up value, OSQP's iterate at zero and no
        pending warm start, so a new run starts from the same state as a fresh QP (the
        generated C's ``reset`` does the same)."""
        lay = self.layout
        self.Ax[:] = lay.Ax0
        self.hess_x[:] = lay.hess_x0
        self._terminal_data.forget_written()
        if self.slots is not None:
            self.slots.clear()
        self.qvec[:] = lay.qvec0
        self.lower[:] = lay.lower0
        self.upper[:] = lay.upper0
        self._dirty_A = self._dirty_hess = self._dirty_q = self._dirty_bounds = True
        self.push()
        ext = self.solver._solver
        ext.update_rho(float(self.settings.rho))
        if self.settings.warm_start:
            # OSQP's cold start (x, y, z = 0). Not without warm starting: OSQP's warm_start
            # switches it on, and a solve without it starts from zero anyway.
            ext.warm_start(np.zeros(lay.n), np.zeros(lay.n_con))
        self._warm_pending = False

    # ------------------------------------------------------------------ more terminal rows
    def with_terminal_rows(self, m: int) -> TrackingQP:
        """A new QP (own OSQP set-up) like this one with ``m`` terminal rows: the same settings,
        scaling, iteration cap, stage models, bounds and costs; the terminal rows are off until
        :meth:`set_terminal` is called again."""
        lay = self.layout
        new = TrackingQP(
            lay.N,
            lay.dt,
            lay.Q,
            lay.P,
            n_terminal_rows=int(m),
            soft_terminal=lay.soft_requested,
            terminal_penalty=lay.penalty,
            settings=self.settings,
            direct=self.direct is not None,
            scaling=lay.scaling if lay.scaling is not None else QPScaling(),
            cut_rounds=self.cut_rounds,
        )
        nl = new.layout
        new.Ax[nl.idx_A] = self.Ax[lay.idx_A]
        new.Ax[nl.idx_B] = self.Ax[lay.idx_B]
        new.hess_x[nl.idx_Pf] = self.hess_x[lay.idx_Pf]
        new.qvec[: nl.ix_s] = self.qvec[: lay.ix_s]
        new.lower[: nl.ir_term] = self.lower[: lay.ir_term]
        new.upper[: nl.ir_term] = self.upper[: lay.ir_term]
        new._dirty_A = new._dirty_hess = new._dirty_q = new._dirty_bounds = True
        if self.max_iter is not None:
            new.set_max_iter(self.max_iter)
        return new

    def carry_solution(
        self, x: np.ndarray, y: np.ndarray, old: QPLayout
    ) -> tuple[np.ndarray, np.ndarray]:
        """A solution ``x, y`` of a QP with layout ``old`` as a starting point for this one:
        states, inputs and the rows up to the terminal block carried over, terminal duals 0,
        the slack carried if both have one."""
        lay = self.layout
        xn, yn = np.zeros(lay.n), np.zeros(lay.n_con)
        xn[: lay.ix_s] = x[: old.ix_s]
        yn[: lay.ir_term] = y[: old.ir_term]
        if lay.ns and old.ns:
            xn[lay.ix_s] = x[old.ix_s]
        return xn, yn

    # ------------------------------------------------------------------ solve
    def solve(self) -> QPSolution:
        """Push pending updates to OSQP, then the pending warm start, and solve; in slot mode
        with a set of more rows than slots, with the cutting-plane rounds (all within the
        iteration cap)."""
        sol = self.solve_once()
        if self.slots is not None and self.slots.H is not None:
            return solve_with_cuts(self, sol)
        return sol

    def cap_solve(self, max_iter: int) -> None:
        """OSQP's iteration cap of the next solves, without changing :attr:`max_iter`."""
        if self.direct is not None:
            self.direct.set_max_iter(max_iter)
        else:
            self.schedule.max_iter = int(max_iter)

    def solve_once(self) -> QPSolution:
        """One OSQP solve: push pending updates, then the pending warm start."""
        # Taken now: a warm start never outlives the solve it was meant for (even one that
        # raises).
        warm, self._warm_pending = self._warm_pending, False
        # The early test only where the last optimum may be this one's: same matrices.
        early = not (self._dirty_A or self._dirty_hess)
        if self.direct is None:
            return self._solve_wrapper(warm, early)
        d = self.direct
        self.push()
        if warm:
            if self._scaled:
                self._scale_warm()
            d.warm_start(self._warm_x, self._warm_y)
        d.early = early
        sol = d.solve()
        return self._unscale(sol) if self._scaled else sol

    def push(self) -> None:
        """Send the pending data updates (scaled) to OSQP without solving."""
        if self.direct is None:
            self._push_wrapper()
            return
        d = self.direct
        if self._scaled:
            self._scale(self._dirty_A, self._dirty_hess, self._dirty_q, self._dirty_bounds)
        if self._dirty_q or self._dirty_bounds:
            d.update_vectors(
                self._q_s if self._dirty_q else None,
                self._lo_s if self._dirty_bounds else None,
                self._hi_s if self._dirty_bounds else None,
            )
        if self._dirty_A or self._dirty_hess:
            d.update_matrices(
                self._hess_s if self._dirty_hess else None, self._Ax_s if self._dirty_A else None
            )
        self._dirty_A = self._dirty_hess = self._dirty_bounds = self._dirty_q = False

    def _scale_warm(self) -> None:
        lay = self.layout
        if lay.scaled:
            np.multiply(self._warm_x, lay.scale_x, out=self._warm_x)
            np.multiply(self._warm_y, lay.scale_y, out=self._warm_y)

    def _push_wrapper(self) -> None:
        self._scale(self._dirty_A, self._dirty_hess, self._dirty_q, self._dirty_bounds)
        kw = {}
        if self._dirty_bounds:
            kw["l"], kw["u"] = self._lo_s, self._hi_s
        if self._dirty_A:
            kw["Ax"] = self._Ax_s
        if self._dirty_hess:
            kw["Px"] = self._hess_s
        if self._dirty_q:
            kw["q"] = self._q_s
        if kw:
            self.solver.update(**kw)
        self._dirty_A = self._dirty_hess = self._dirty_bounds = self._dirty_q = False

    def _solve_wrapper(self, warm: bool, early: bool) -> QPSolution:
        self._push_wrapper()
        if warm:
            if self._scaled:
                self._scale_warm()
            self.solver.warm_start(x=self._warm_x, y=self._warm_y)
        sol = wrapper_solve(self.solver, self.schedule, early)
        return self._unscale(sol) if self._scaled else sol

    # ------------------------------------------------------------------ views
    def states(self, x: np.ndarray) -> np.ndarray:
        """Predicted errors ``(N+1, 3)`` from a solution vector."""
        return self.layout.states(x)

    def inputs(self, x: np.ndarray) -> np.ndarray:
        """Input deviations ``du (N, 2)`` from a solution vector."""
        return self.layout.inputs(x)

    def slacks(self, x: np.ndarray) -> np.ndarray:
        """Terminal slack ``(1,)`` (empty when the terminal set is hard or absent)."""
        return self.layout.slacks(x)

    def matrices(self) -> tuple[sp.csc_matrix, np.ndarray, sp.csc_matrix, np.ndarray, np.ndarray]:
        """The current QP ``(hess, qvec, A, lower, upper)`` held on the Python side (``hess``
        upper triangular; bounds at :data:`~qpmpc.mpc.layout.INFTY` returned as ``inf``)."""
        lo = np.where(self.lower <= -INFTY, -np.inf, self.lower)
        hi = np.where(self.upper >= INFTY, np.inf, self.upper)
        return (
            self.layout.hessian(self.hess_x),
            self.qvec.copy(),
            self.layout.constraint_matrix(self.Ax),
            lo,
            hi,
        )

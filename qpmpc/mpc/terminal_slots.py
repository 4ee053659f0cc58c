"""Terminal slot rows: a QP with ``K`` terminal rows for a set of more, made exact by cutting
planes (docs/terminal.md, "Slot rows").

The certified sets have up to 64 rows, almost never active, but every row of the QP costs work
in every ADMM iteration. With ``MPCConfig.terminal_slots = K`` the QP carries ``K`` *slot* rows
(``H_j p_N - s <= h_j``, the shared slack as before). On entering a set (rows imposed again, or
a new set) the slots get the ``K`` rows of largest ``H_i p_hint / h_i`` (``p_hint``: the
previous plan's terminal state); while the set stays, they keep their rows, so the constraint
matrix does not change. After each solve every row of the set is checked at the solution:
``max_i (H_i p_N - h_i) - s <= tol`` (``s`` the slack, 0 for a hard set; ``tol``:
:attr:`~qpmpc.core.config.SolverSettings.terminal_cut_tolerance`) accepts it, since the
optimum of a relaxation that satisfies all rows is the optimum of the whole problem. Otherwise
the violated rows go into slots whose rows are inactive (strictly inside by more than ``tol``
at the solution, oldest first; if none, the slot of the smallest dual takes the most violated
row) and the QP is solved again,
warm-started from the last iterate (the new rows' duals 0), within the same iteration cap, at
most ``rounds`` times. When the rounds or the cap run out the last solution stands (its input
box holds: every round's QP has it) and the step reports ``cuts_exhausted`` with the set's
largest violation as the slack (its meaning, "the largest violation", kept).

A set with at most ``K`` rows fills the slots by repetition (:func:`~qpmpc.mpc.layout.fill_rows`)
and needs no check. The generated C (``codegen/templates/step.c.in``) does the same, in the same
order.
"""

from __future__ import annotations

import math

import numpy as np

from .layout import QPLayout
from .osqp_calls import OSQP_MAX_ITER, OSQP_SOLVED, OSQP_SOLVED_INACCURATE

#: OSQP statuses whose solution is checked against the set (solved, inaccurate, cap reached).
CHECKED_STATUS = (OSQP_SOLVED, OSQP_SOLVED_INACCURATE, OSQP_MAX_ITER)


class TerminalSlots:
    """Which set row each of the QP's ``m`` slot rows holds, and the check of a solution.

    ``H (r, 3)``, ``h (r,)``: the set being imposed when it has more rows than slots (``None``
    otherwise: nothing to check); ``rows (m,)``: the set's row in each slot; ``stamp (m,)``:
    when each was put there (larger: later). Counters: ``rounds`` (cut rounds, cumulative),
    ``exhausted`` (solves left with a violation).
    """

    def __init__(self, layout: QPLayout, rounds: int, tol: float) -> None:
        self.layout = layout
        self.max_rounds = int(rounds)
        self.tol = float(tol)
        m = layout.m
        self.rows = np.zeros(m, dtype=np.intp)
        self.stamp = np.zeros(m, dtype=np.int64)
        self.clock = 0
        self._first, self._stamp0 = np.arange(m), np.arange(m, 0, -1)
        self.H: np.ndarray | None = None
        self.h: np.ndarray | None = None
        self._set_id: tuple | None = None
        self._cols: tuple = ()  # the set's columns of H, contiguous (the check's hot path)
        self._norm = math.inf  # max_i |H_i| / h_i of the set
        self._sets: dict[tuple, tuple] = {}  # (id(H), rows) -> (H, columns, max row norm)
        self.rounds = 0
        self.exhausted = 0
        r = 3 * layout.N
        self._pN = slice(r, r + 3)
        self.idx_H, self.term, self.slack_row = layout.idx_H, layout.rows_term, layout.rows_slack

    def clear(self) -> None:
        """No set in the slots (rows switched off, or the QP restored)."""
        self.H = self.h = None
        self._set_id = None

    def holds(self, H: np.ndarray, rows: int) -> bool:
        """Whether the slots hold rows of the set of ``H``'s first ``rows`` rows (the same
        array: a provider's sets never change)."""
        key = self._set_id
        return key is not None and key[0] is H and key[1] == rows

    def enter(self, H: np.ndarray, h: np.ndarray, rows: int, hint: np.ndarray | None) -> None:
        """Fill the slots with rows of the set of the first ``rows`` (> m) rows of ``H (., 3)
        p <= h``: the ``m`` of largest ``H_i hint / h_i`` (ties: lower index; without a finite
        ``hint``: the first ``m``)."""
        m = self.layout.m
        key = (id(H), rows)
        hit = self._sets.get(key)
        if hit is None or hit[0] is not H:
            Hr, hr = H[:rows], h[:rows]
            cols = tuple(np.ascontiguousarray(Hr[:, c]) for c in range(3)) + (hr.copy(),)
            norm = float(np.max(np.sqrt(cols[0] ** 2 + cols[1] ** 2 + cols[2] ** 2) / hr))
            if len(self._sets) >= 1024:
                self._sets.clear()
            hit = self._sets[key] = (H, Hr, hr, cols, norm)
        _, self.H, self.h, self._cols, self._norm = hit
        self._set_id = (H, rows)
        c0, c1, c2, hr = self._cols
        if hint is None:
            p = [math.nan] * 3
        else:
            p = (hint if type(hint) is np.ndarray else np.asarray(hint, float)).tolist()
        if len(p) == 3 and math.isfinite(p[0]) and math.isfinite(p[1]) and math.isfinite(p[2]):
            g = (c0 * p[0] + c1 * p[1] + c2 * p[2]) / hr
            self.rows[:] = np.argsort(-g, kind="stable")[:m]
        else:
            self.rows[:] = self._first
        self.stamp[:] = self._stamp0  # the largest gauge the most recent
        self.clock = m

    def surely_inside(self, x: np.ndarray) -> bool:
        """Whether every row of the set holds at ``x`` by Cauchy-Schwarz (``H_i p <= |H_i| |p|
        <= h_i`` when ``|p| max_i |H_i| / h_i < 1``, the slack not below ``-tol``): the check's
        outcome without the rows (a plan deep inside its set, the usual case)."""
        a, b, c = x[self._pN].tolist()
        slack = self.layout.slack_max(x)
        return math.sqrt(a * a + b * b + c * c) * self._norm <= 1.0 - 1e-9 and slack >= -self.tol

    def violation(self, x: np.ndarray, slotted: bool = False) -> tuple[np.ndarray, float]:
        """``(v (r,), max)``: ``v_i = H_i p_N - h_i - s`` at the solution ``x (n,)`` (original
        units), the slotted rows at ``-inf`` unless ``slotted``; ``max`` its largest entry."""
        c0, c1, c2, hr = self._cols
        p0, p1, p2 = x[self._pN].tolist()
        s = self.layout.slack_max(x)
        v = c0 * p0 + c1 * p1 + c2 * p2 - hr - s
        if not slotted:
            v[self.rows] = -np.inf
        return v, float(np.max(v))

    def cut(self, v: np.ndarray, x: np.ndarray, y_slots: np.ndarray) -> list[tuple[int, int]]:
        """Put the rows violated beyond ``tol`` (``v`` from :meth:`violation` at ``x``, most
        violated first) into slots whose rows are inactive at ``x`` (``H_j p_N - h_j - s <
        -tol``, the oldest first); none inactive: the slot of the smallest dual ``y_slots
        (m,)`` (the oldest of equals) takes the most violated row. Returns ``[(slot, row),
        ...]`` in the order made."""
        cand = [int(i) for i in np.argsort(-v, kind="stable") if v[i] > self.tol]
        inside = self.violation(x, True)[0][self.rows] < -self.tol
        idle = [j for j in np.argsort(self.stamp, kind="stable") if inside[j]]
        if not idle:
            key = np.lexsort((self.stamp, y_slots))  # smallest dual, then oldest
            idle, cand = [int(key[0])], cand[:1]
        out = []
        for j, i in zip(idle, cand, strict=False):
            self.clock += 1
            self.rows[j], self.stamp[j] = i, self.clock
            out.append((int(j), i))
        return out


def solve_with_cuts(qp, sol):
    """The cutting-plane rounds after the first solve ``sol`` of ``qp`` (a
    :class:`~qpmpc.mpc.qp.TrackingQP` in slot mode with a set of more rows than slots). Returns
    the last solution, with ``iterations`` summed over the rounds and ``cuts_exhausted``,
    ``terminal_violation`` set (the rounds are counted in ``qp.slots.rounds``)."""
    sl, lay = qp.slots, qp.layout
    cap = qp.schedule.max_iter
    iters, t, rounds = sol.iterations, sol.solve_time_s, 0
    while True:
        if sol.status_val not in CHECKED_STATUS or sol.x is None or sl.surely_inside(sol.x):
            break
        v, worst = sl.violation(sol.x)
        if not worst > sl.tol:
            break
        left = cap - iters
        if rounds >= sl.max_rounds or left < 1:
            _report_violation(qp, sol)
            break
        y = sol.y.copy()
        for j, i in sl.cut(v, sol.x, y[lay.rows_term]):
            qp.Ax[lay.idx_H[j]] = sl.H[i]
            qp.upper[lay.ir_term + j] = sl.h[i]
            y[lay.ir_term + j] = 0.0
        qp._dirty_A = qp._dirty_bounds = True
        qp._terminal_data.H_written = None
        qp.warm_start(sol.x, y)
        rounds += 1
        sl.rounds += 1
        qp.cap_solve(left)
        try:
            sol = qp.solve_once()
        finally:
            qp.cap_solve(cap)
        iters += sol.iterations
        t += sol.solve_time_s
    sol.iterations, sol.solve_time_s = iters, t
    return sol


def _report_violation(qp, sol) -> None:
    """A solution left with a set row violated: ``cuts_exhausted``, and as
    ``terminal_violation`` the set's largest violation ``max_i (H_i p_N - h_i)`` (what the
    slack means), counted in the slots' ``exhausted``."""
    sl = qp.slots
    sol.cuts_exhausted = True
    sol.terminal_violation = max(0.0, sl.violation(sol.x, True)[1] + qp.layout.slack_max(sol.x))
    sl.exhausted += 1


def write_slots(qp, H: np.ndarray, h: np.ndarray, rows: int, hint) -> bool:
    """The slot rows of the set of the first ``rows`` rows of ``H``, ``h`` (more than the QP's
    ``m``) into ``qp``'s data: kept when the slots already hold this set (the same ``H``
    array: a provider's sets never change), else filled by :meth:`TerminalSlots.enter` from
    ``hint``. Returns whether the constraint data changed."""
    sl = qp.slots
    if not sl.holds(H, rows):
        sl.enter(H, h, rows, hint)
    assert sl.H is not None and sl.h is not None
    new = sl.H.take(sl.rows, axis=0)
    Ax, idx = qp.Ax, sl.idx_H
    changed = not (Ax.take(idx) == new).all()  # (entries compared as the C compares them)
    if changed:
        Ax.put(idx, new)
        qp._terminal_data.H_written = None  # no set's filled rows
    upper = qp.upper
    upper[sl.term] = sl.h.take(sl.rows)
    upper[sl.slack_row] = 1e30
    return changed


def check_all_rows(qp, sol) -> None:
    """A solution found without the cut rounds (the rescue solver's, of the QP with the slot
    rows only): checked against every row of the set in the slots as after an OSQP solve; a
    violation beyond the tolerance is reported as when the rounds run out
    (``cuts_exhausted``, ``terminal_violation``: the set's largest violation)."""
    sl = qp.slots
    if sl is None or sl.H is None or sol.x is None:
        return
    if sl.violation(sol.x)[1] > sl.tol:
        _report_violation(qp, sol)

"""Soft terminal constraint: ONE slack shared by the terminal rows, an L-infinity penalty on
their violation. It is exact (slack zero and the hard problem's solution whenever the hard
problem is feasible, because the penalty exceeds the L1 norm of the hard problem's terminal
multipliers, the dual norm of L-infinity); where the set cannot be reached the slack is the
least violation of any plan (up to the cost the penalty trades against it), and an active slack
is reported.

Independent tools: hard feasibility by an LP (HiGHS) on the QP's rows; exact solutions and
multipliers of the soft and hard QPs by Clarabel (interior point), not OSQP. Data: the circle
reference (v_r = w_r = 0.3) at t = 0 with the robot displaced along ``(-0.3, -0.3, -0.5)`` (the
``circle`` scenario's start) by a factor, the certified set imposed.
"""

import numpy as np
import pytest
import qpsolvers
import scipy.sparse as sp
from scipy.optimize import linprog

from qpmpc import ConstantTwist, MPCConfig, SolverSettings, TrackingMPC
from qpmpc.terminal.providers import CertifiedTerminalProvider

DIRECTION = np.array([-0.3, -0.3, -0.5])


class ImposedProvider(CertifiedTerminalProvider):
    """The certified set imposed on every step (no activation rule)."""

    def ingredients(self, v_r, w_r, p_hint=None):
        ing = super().ingredients(v_r, w_r, None)
        return self._padded[id(ing.source)][1]


def _controller(penalty=1e3, solver=None, slots=0, linearization=None):
    """The controller with the set imposed; ``slots=0``: every row of the set in the QP (the
    QP these tests analyse), else that many slot rows (:mod:`qpmpc.mpc.terminal_slots`)."""
    cfg = MPCConfig(
        terminal_penalty=penalty, solver=solver or SolverSettings(), terminal_slots=slots
    )
    if linearization is not None:
        cfg = cfg.replace(linearization=linearization)
    ctl = TrackingMPC(cfg, ConstantTwist(0.3, 0.3))
    ctl.terminal = ImposedProvider(cfg)
    return ctl


def _loaded_qp(scale, penalty=1e3):
    """The controller's QP for the displaced start, loaded by one (1-iteration) step."""
    ctl = _controller(penalty, SolverSettings(max_iter=1))
    ctl.step(scale * DIRECTION, 0.0)
    return ctl.qp


def _split(qp, hard):
    P, q, A, lo, u = qp.matrices()
    n, r = (qp.ix_s, qp.ir_slack) if hard else (qp.n, qp.n_con)
    A = sp.csr_matrix(A)[:r, :n]
    lo, u, q = lo[:r], u[:r], q[:n]
    P = sp.csc_matrix(P)[:n, :n]
    P = (P + P.T - sp.diags(P.diagonal())).tocsc()  # OSQP stores the upper triangle
    eq = lo == u
    ub = ~eq & np.isfinite(u)
    lb = ~eq & np.isfinite(lo)
    return P, q, A, lo, u, eq, ub, lb


def _hard_feasible_lp(qp) -> bool:
    """Is there a plan with zero slack? One HiGHS LP on the QP's rows."""
    _, _, A, lo, u, eq, ub, lb = _split(qp, hard=True)
    r = linprog(
        np.zeros(A.shape[1]),
        A_ub=sp.vstack([A[ub], -A[lb]]),
        b_ub=np.concatenate([u[ub], -lo[lb]]),
        A_eq=A[eq],
        b_eq=lo[eq],
        bounds=[(None, None)] * A.shape[1],
        method="highs",
    )
    assert r.status in (0, 2), r.message
    return r.status == 0


def _clarabel(qp, hard):
    """Exact solution of the hard or soft QP: ``(x, L1 norm of the terminal-row multipliers)``
    (the exact-penalty threshold of the shared slack's L-infinity penalty)."""
    P, q, A, lo, u, eq, ub, lb = _split(qp, hard)
    G = sp.vstack([A[ub], -A[lb]]).tocsc()
    h = np.concatenate([u[ub], -lo[lb]])
    sol = qpsolvers.solve_problem(
        qpsolvers.Problem(P, q, G, h, A[eq].tocsc(), lo[eq]), solver="clarabel"
    )
    if not sol.found:
        return None, np.nan
    rows = np.flatnonzero(ub)
    term = (rows >= qp.ir_term) & (rows < qp.ir_slack)
    return sol.x, float(np.abs(sol.z[: ub.sum()][term]).sum())


@pytest.fixture(scope="module")
def boundary_scale():
    """The displacement factor beyond which the set cannot be reached (LP bisection)."""
    lo, hi = 0.1, 2.0
    assert _hard_feasible_lp(_loaded_qp(lo)) and not _hard_feasible_lp(_loaded_qp(hi))
    for _ in range(25):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _hard_feasible_lp(_loaded_qp(mid)) else (lo, mid)
    return lo


@pytest.mark.parametrize("frac", [0.1, 0.5, 0.9, 0.999, 1.001, 1.5, 3.0])
def test_slack_is_zero_exactly_when_the_hard_problem_is_feasible(boundary_scale, frac):
    qp = _loaded_qp(frac * boundary_scale)
    feasible = _hard_feasible_lp(qp)
    assert feasible == (frac < 1)
    x_soft, _ = _clarabel(qp, hard=False)
    slack = qp.slacks(x_soft).max()
    if feasible:
        x_hard, y = _clarabel(qp, hard=True)
        # The multipliers' L1 norm grows towards the feasibility boundary (measured: 0.19, 3.4,
        # 27 at 0.5, 0.9, 0.999; 34 at 0.9999) but stays far below the penalty 1e3: the shared
        # slack's L-infinity penalty is exact there.
        assert y < 1e3 / 10, y
        assert slack < 1e-7
        # Same minimizer (to Clarabel's accuracy, ~1e-6 on the weakly determined last inputs).
        np.testing.assert_allclose(x_soft[: qp.ix_s], x_hard, atol=1e-5)
    else:
        assert slack > 1e-6


def test_a_penalty_below_the_multipliers_is_not_exact(boundary_scale):
    """The test above can fail: below the multipliers' L1 norm the slack opens on a feasible
    problem."""
    qp = _loaded_qp(0.9 * boundary_scale)
    assert _hard_feasible_lp(qp)
    _, y = _clarabel(qp, hard=True)
    weak = _loaded_qp(0.9 * boundary_scale, penalty=0.3 * y)
    x, _ = _clarabel(weak, hard=False)
    assert weak.slacks(x).max() > 1e-4


def _least_violation(qp):
    """``(s*, x*)``: the least largest terminal-row violation of any plan (one HiGHS LP on the
    QP's rows with a violation variable ``s``) and a plan that has it."""
    _, _, A, lo, u, eq, ub, lb = _split(qp, hard=True)
    n = A.shape[1]
    rows = np.arange(A.shape[0])
    is_term = (rows >= qp.ir_term) & (rows < qp.ir_slack)
    # Upper rows: A x - s [terminal] <= u; lower rows: -A x <= -lo (no terminal lower bounds).
    s_col = -np.concatenate([is_term[ub], np.zeros(lb.sum())]).astype(float)[:, None]
    r = linprog(
        np.r_[np.zeros(n), 1.0],
        A_ub=sp.hstack([sp.vstack([A[ub], -A[lb]]), sp.csr_matrix(s_col)]),
        b_ub=np.concatenate([u[ub], -lo[lb]]),
        A_eq=sp.hstack([A[eq], sp.csr_matrix((int(eq.sum()), 1))]),
        b_eq=lo[eq],
        bounds=[(None, None)] * n + [(0, None)],
        method="highs",
    )
    assert r.status == 0, r.message
    return float(r.x[-1]), r.x[:n]


@pytest.mark.parametrize("frac", [1.5, 3.0])
def test_an_unreachable_set_gets_the_least_violation_the_penalty_allows(boundary_scale, frac):
    """Where the set cannot be reached the soft QP minimizes ``J + penalty * s``, so its slack
    lies between the least violation ``s*`` of any plan and ``s* + (J(x*) - J(x)) / penalty``
    (``x*`` a plan with violation ``s*``, ``x`` the soft optimum): the terminal state ends as
    close to the set as the horizon allows, in the rows' own measure."""
    qp = _loaded_qp(frac * boundary_scale)
    s_min, x_lp = _least_violation(qp)
    assert s_min > 1e-3
    x_soft, _ = _clarabel(qp, hard=False)
    P, q, *_ = _split(qp, hard=True)
    x = x_soft[: qp.ix_s]
    gap = (0.5 * x_lp @ (P @ x_lp) + q @ x_lp - 0.5 * x @ (P @ x) - q @ x) / qp.penalty
    slack = float(qp.slacks(x_soft)[0])
    # Measured (one set): s* = 0.19 / 0.97 at 1.5 / 3 times the boundary, the slack equal to it
    # within 1e-9 (the gap is below 1e-11: the penalty dominates J).
    assert s_min - 1e-6 <= slack <= s_min + max(gap, 0.0) + 1e-6, (s_min, slack, gap)


def test_controller_reports_the_slack(boundary_scale):
    """OSQP in the controller: zero slack (within its resolution) when feasible, an active slack
    reported otherwise. OSQP is slow whenever the terminal rows are active (hundreds to thousands
    of iterations, hence the generous ``max_iter`` here and the provider's activation rule), and
    at penalty 1e3 it does not converge at all on slack-active problems (the dual residual
    cycles; 200 000 iterations are not enough where Clarabel needs ~20); at penalty 10 it does,
    which is what the slack-active case uses."""
    ok = _controller(solver=SolverSettings(max_iter=20_000))
    res = ok.step(0.5 * boundary_scale * DIRECTION, 0.0)
    tol = 10 * (ok.config.solver.eps_abs + ok.config.solver.eps_rel)
    assert not res.fallback and not res.slack_active and res.slack_max <= tol
    far = _controller(penalty=10.0, solver=SolverSettings(max_iter=20_000))
    res = far.step(1.5 * boundary_scale * DIRECTION, 0.0)
    assert not res.fallback and res.slack_active and res.slack_max > 0.01
    x, _ = _clarabel(far.qp, hard=False)
    assert res.slack_max == pytest.approx(far.qp.slacks(x).max(), rel=1e-3, abs=1e-4)


@pytest.mark.parametrize("frac", [0.5, 1.5])
def test_a_set_repeated_to_more_rows_is_the_same_constraint(boundary_scale, frac):
    """A QP with more terminal rows than the set has fills them with the set's own rows again:
    the same solution and slack as a QP with exactly the set's rows, for a reachable and an
    unreachable set (Clarabel on both; OSQP too where it converges, i.e. reachable)."""
    base = _loaded_qp(frac * boundary_scale)
    cs = _controller().terminal.cache.lookup(0.3, 0.3)
    r = len(cs.h)
    exact, osqp = [], []
    for m in (r, 2 * r + 3):
        qp = base.with_terminal_rows(m)  # the loaded model, m terminal rows
        qp.set_terminal(cs.P_f, cs.H, cs.h)
        x, _ = _clarabel(qp, hard=False)
        exact.append((qp.inputs(x).copy(), float(qp.slacks(x)[0])))
        if frac < 1:
            qp.solver.update_settings(eps_abs=1e-10, eps_rel=1e-10)
            qp.set_max_iter(200_000)  # the QP's termination schedule owns the cap
            sol = qp.solve()
            assert sol.status == "solved"
            osqp.append(qp.inputs(sol.x).copy())
    np.testing.assert_allclose(exact[1][0], exact[0][0], atol=1e-6)
    assert exact[1][1] == pytest.approx(exact[0][1], abs=1e-7)
    assert (exact[0][1] > 1e-4) is (frac > 1)
    if osqp:
        np.testing.assert_allclose(osqp[1], osqp[0], atol=1e-6)
        np.testing.assert_allclose(osqp[0], exact[0][0], atol=1e-5)


@pytest.mark.parametrize(
    "frac, penalty, lin",
    [(0.5, 1e3, None), (0.9, 1e3, None), (0.999, 1e3, None), (3.0, 10.0, "reference")],
)
def test_slot_rows_solve_the_problem_with_every_row(boundary_scale, frac, penalty, lin):
    """Four slot rows made exact by cutting planes (the default QP) reach the optimum of the QP
    with all the set's rows (Clarabel on the controller's last QP with every row): where the set
    binds (multipliers' L1 norm 0.19 to 27) and where it cannot be reached (slack > 0). The
    slots start with the set's first rows (no plan yet), so the active rows come in by cuts.
    OSQP at eps 1e-9 where the set is reachable: its residuals are then ~1e-9 against Hessian
    eigenvalues >= 2 dt min(Q, P) = 0.04, so 1e-5 on the inputs (the all-rows comparison's
    tolerance above) is wide. Unreachable, OSQP converges only at its default eps and
    erratically whatever the rows (test_controller_reports_the_slack; measured with every row:
    2 268 to 25 068 iterations per step, and 8 slots at 3x hit the cap without any cut), hence
    that test's tolerances and one solve per step (the reference linearization) there."""
    reach = frac < 1
    eps = dict(eps_abs=1e-9, eps_rel=1e-9) if reach else {}
    solver = SolverSettings(max_iter=200_000 if reach else 20_000, **eps)
    ctl = _controller(penalty, solver, slots=4, linearization=lin)
    res = ctl.step(frac * boundary_scale * DIRECTION, 0.0)
    cs = ctl.terminal.cache.lookup(0.3, 0.3)
    assert ctl.qp.m == 4 < len(cs.h) and not res.fallback and not res.terminal_cuts_exhausted
    assert res.terminal_cut_rounds >= 1
    full = ctl.qp.with_terminal_rows(len(cs.h))  # the last QP's data, every row of the set
    full.set_terminal(cs.P_f, cs.H, cs.h)
    x_ref, _ = _clarabel(full, hard=False)
    x = ctl.plan.warm[0]  # the step's solution (original units)
    P, q, A, lo, u, *_ = _split(full, hard=False)
    f = lambda z: 0.5 * z @ (P @ z) + q @ z  # noqa: E731
    # Optimal and feasible for every row (with the slack), to OSQP's resolution.
    assert abs(f(x) - f(x_ref)) <= (1e-6 if reach else 1e-3) * abs(f(x_ref))
    assert np.max(A @ x - u) <= 10 * ctl.config.solver.terminal_cut_tolerance
    s_ref = float(full.slacks(x_ref)[0])
    tol = dict(abs=1e-6, rel=0) if reach else dict(abs=1e-4, rel=1e-3)
    assert res.slack_max == pytest.approx(s_ref, **tol)
    assert (res.slack_max > 1e-4) is (frac > 1)
    if reach:
        du = full.inputs(x_ref)
        np.testing.assert_allclose(res.predicted_inputs, ctl.stage.held + du, atol=1e-5)

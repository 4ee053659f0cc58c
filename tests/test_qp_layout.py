"""QPLayout against hand-built dense data, shift maps against hand-shifted vectors, and the
problem OSQP actually holds against an independent solver (clarabel)."""

import numpy as np
import pytest
import qpsolvers
import scipy.sparse as sp

from qpmpc import ConstantTwist, MPCConfig, SolverSettings, TrackingMPC
from qpmpc.model.discretization import discretize_reference
from qpmpc.mpc.layout import INFTY, QPLayout

N, DT = 5, 0.1
Q = np.array([[0.5, 0.1, 0.0], [0.1, 0.7, 0.05], [0.0, 0.05, 0.3]])
R = np.array([[0.2, 0.03], [0.03, 0.3]])
M = 4


def _dense_constraints(A, B, H, penalty):
    """Constraint matrix built by loops, independently of qp_layout: the terminal rows share
    one slack (an L-infinity penalty), with one row ``sigma >= 0``."""
    nx, nu, ns = 3 * (N + 1), 2 * N, 1
    n, ncon = nx + nu + ns, nx + nu + M + 1
    D = np.zeros((ncon, n))
    for i in range(3):
        D[i, i] = 1.0
    for k in range(N):
        for i in range(3):
            for j in range(3):
                if (i, j) in ((0, 0), (0, 1), (0, 2), (1, 0), (1, 1), (1, 2), (2, 2)):
                    D[3 * (k + 1) + i, 3 * k + j] = A[k, i, j]
            D[3 * (k + 1) + i, 3 * (k + 1) + i] = -1.0
            for j in range(2):
                if (i, j) != (2, 0):
                    D[3 * (k + 1) + i, nx + 2 * k + j] = B[k, i, j]
    for r in range(nu):
        D[nx + r, nx + r] = 1.0
    for r in range(M):
        for j in range(3):
            D[nx + nu + r, 3 * N + j] = H[r, j]
        D[nx + nu + r, nx + nu] = -1.0 / penalty
    D[nx + nu + M, nx + nu] = 1.0
    return D


def _dense_hessian(Pf):
    nx, nu = 3 * (N + 1), 2 * N
    Hs = np.zeros((nx + nu + 1, nx + nu + 1))
    for k in range(N):
        Hs[3 * k : 3 * k + 3, 3 * k : 3 * k + 3] = 2 * DT * Q
        Hs[nx + 2 * k : nx + 2 * k + 2, nx + 2 * k : nx + 2 * k + 2] = 2 * DT * R
    Hs[3 * N : nx, 3 * N : nx] = 2 * Pf
    return Hs


def _stage_models(rng):
    v = rng.uniform(0.05, 0.45, N)
    w = rng.uniform(-0.9, 0.9, N)
    return discretize_reference(v, w, DT)


def test_layout_data_equal_dense_build_by_hand():
    rng = np.random.default_rng(0)
    lay = QPLayout(N, DT, Q, R, n_terminal_rows=M, soft_terminal=True, terminal_penalty=50.0)
    A, B = _stage_models(rng)
    H = rng.normal(size=(M, 3))
    Pf = np.array([[2.0, 0.1, 0.0], [0.1, 1.5, 0.2], [0.0, 0.2, 1.0]])
    Ax = lay.Ax0.copy()
    lay.write_dynamics(Ax, A, B)
    Ax[lay.idx_H] = H
    hx = lay.hess_x0.copy()
    hx[lay.idx_Pf] = lay.terminal_cost_data(Pf)
    np.testing.assert_array_equal(
        lay.constraint_matrix(Ax).toarray(), _dense_constraints(A, B, H, 50.0)
    )
    np.testing.assert_allclose(lay.hessian(hx).toarray(), np.triu(_dense_hessian(Pf)), rtol=1e-15)
    # Bounds: p0 rows 0, box rows +-1 placeholders, terminal rows free, slack >= 0.
    nx, nu = 3 * (N + 1), 2 * N
    assert np.all(lay.lower0[:nx] == 0) and np.all(lay.upper0[:nx] == 0)
    assert np.all(lay.lower0[nx + nu : nx + nu + M] == -INFTY)
    assert np.all(lay.lower0[nx + nu + M :] == 0) and np.all(lay.upper0[nx + nu + M :] == INFTY)
    np.testing.assert_array_equal(lay.qvec0[nx + nu :], 1.0)


def _shift_by_hand(x, y, lay):
    """One stage forward, last stage repeated; slacks and terminal rows kept."""
    xs, ys = x.copy(), y.copy()
    n = lay.N
    p = x[: lay.nx].reshape(n + 1, 3)
    du = x[lay.ix_u : lay.ix_s].reshape(n, 2)
    xs[: lay.nx] = np.vstack([p[1:], p[-1:]]).ravel()
    xs[lay.ix_u : lay.ix_s] = np.vstack([du[1:], du[-1:]]).ravel()
    yd = y[: lay.nx].reshape(n + 1, 3)
    yb = y[lay.ir_box : lay.ir_term].reshape(n, 2)
    ys[: lay.nx] = np.vstack([yd[1:], yd[-1:]]).ravel()
    ys[lay.ir_box : lay.ir_term] = np.vstack([yb[1:], yb[-1:]]).ravel()
    tiny = np.finfo(float).tiny  # subnormals are flushed to zero
    xs[np.abs(xs) < tiny] = 0.0
    ys[np.abs(ys) < tiny] = 0.0
    return xs, ys


def test_shift_maps_equal_hand_shift():
    lay = QPLayout(N, DT, Q, R, n_terminal_rows=M)
    x = np.arange(lay.n, dtype=float)
    y = 1000.0 + np.arange(lay.n_con, dtype=float)
    xs, ys = _shift_by_hand(x, y, lay)
    np.testing.assert_array_equal(x[lay.shift_x], xs)
    np.testing.assert_array_equal(y[lay.shift_y], ys)


def test_warm_start_is_shifted_one_stage(monkeypatch):
    """The planted bug "warm start without its one-stage shift" fails here: the point handed
    to OSQP must be the hand-shifted previous solution with the last state re-predicted, in
    the solver's scaled units (``x / D``, ``c y / E``: :mod:`qpmpc.mpc.scaling`)."""
    ctl = TrackingMPC(MPCConfig.from_terminal("lqr"), ConstantTwist(0.3, 0.3))
    seen = []
    real = ctl.qp.direct.warm_start
    monkeypatch.setattr(ctl.qp.direct, "warm_start", lambda x, y: (seen.append((x, y)), real(x, y)))
    ctl.step((-0.2, 0.2, 0.3), 0.0)
    x0, y0 = ctl.plan.warm
    ctl.step((-0.19, 0.2, 0.3), 0.1)
    lay = ctl.qp.layout
    xs, ys = _shift_by_hand(x0, y0, lay)
    # ... with its last state the one the new last stage predicts (the dynamics row of p_N,
    # taken from the QP's constraint matrix: A_{N-1} p_{N-1} + B_{N-1} du_{N-1} - p_N = -c).
    _, _, A, lo, _ = ctl.qp.matrices()
    rows = slice(3 * lay.N, 3 * lay.N + 3)
    xs[rows] = 0.0
    xs[rows] = A[rows] @ xs - lo[rows]
    assert not np.allclose(xs[rows], x0[rows], atol=1e-6)  # the plain shift would repeat it
    assert len(seen) == 1
    np.testing.assert_allclose(seen[0][0], xs * lay.scale_x, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(seen[0][1], ys * lay.scale_y)
    assert not np.array_equal(xs, x0)


def test_box_bounds_and_violation():
    lay = QPLayout(N, DT, Q, R)
    held = np.column_stack([np.linspace(0.0, 0.5, N), np.linspace(-1.0, 1.0, N)])
    lo, hi = np.empty((N, 2)), np.empty((N, 2))
    lay.box_bounds(held, 0.5, 1.0, (lo, hi))
    # u = held + du in U  <=>  lo <= du <= hi, checked on the corners of U.
    np.testing.assert_allclose(held + lo, np.tile([0.0, -1.0], (N, 1)), atol=1e-15)
    np.testing.assert_allclose(held + hi, np.tile([0.5, 1.0], (N, 1)), atol=1e-15)
    du = 0.5 * (lo + hi)
    assert lay.box_violation(du, lo, hi) == 0.0
    du[2, 1] = hi[2, 1] + 0.25
    assert lay.box_violation(du, lo, hi) == pytest.approx(0.25)
    # The bounds' arrays are made per U and shape of held: another U and fewer stages follow.
    short = held[:3]
    lo3, hi3 = np.empty((3, 2)), np.empty((3, 2))
    lay.box_bounds(short, 0.4, 0.8, (lo3, hi3))
    np.testing.assert_allclose(short + lo3, np.tile([0.0, -0.8], (3, 1)), atol=1e-15)
    np.testing.assert_allclose(short + hi3, np.tile([0.4, 0.8], (3, 1)), atol=1e-15)


@pytest.mark.skipif("clarabel" not in qpsolvers.available_solvers, reason="clarabel missing")
def test_problem_osqp_holds_matches_clarabel_after_ingredients_change():
    """Default configuration with certified-set rows imposed and an LQR P_f != I/2: OSQP's
    solution (at tight tolerance) equals clarabel's on the Python copy of the data. If an
    update did not reach OSQP (planted bug: "P_f update flag dropped"), OSQP solves another
    problem and the solutions differ."""
    cfg = MPCConfig(solver=SolverSettings(eps_abs=1e-9, eps_rel=1e-9, max_iter=50000))
    ctl = TrackingMPC(cfg, ConstantTwist(0.3, 0.3))
    qp = ctl.qp
    # A first solve with the placeholder terminal data, then new ingredients.
    ctl.step((-0.05, 0.05, 0.1), 0.0)
    cs = ctl.terminal.cache.lookup(*ctl._ref[cfg.horizon, 3:5])
    assert cs is not None and not np.allclose(cs.P_f, 0.5 * np.eye(3))
    # A cost and rows OSQP never saw (the set's rows repeated to the QP's m).
    qp.set_terminal(5.0 * cs.P_f, cs.H, 0.2 * cs.h, imposed=True)
    sol = qp.solve()
    assert sol.status == "solved"
    hess, qvec, A, lo, hi = qp.matrices()
    full = hess + sp.triu(hess, 1).T
    eq = np.isclose(lo, hi)
    x = qpsolvers.solve_qp(
        sp.csc_matrix(full),
        qvec,
        G=sp.vstack([A[~eq], -A[~eq]]).tocsc(),
        h=np.concatenate([hi[~eq], -lo[~eq]]),
        A=A[eq],
        b=lo[eq],
        solver="clarabel",
    )
    assert x is not None
    # Objective at tight tolerances agrees to 1e-8 relative; du is unique (cost strongly
    # convex in du), |du - du*| <= sqrt(2 gap / mu) with mu = 2 dt min eig(P) = 0.04.
    f = lambda z: 0.5 * z @ full @ z + qvec @ z  # noqa: E731
    assert f(sol.x) == pytest.approx(f(x), rel=1e-7, abs=1e-10)
    np.testing.assert_allclose(qp.inputs(sol.x), qp.inputs(x), atol=1e-4)


def test_views_dimensions_and_the_lower_side_of_the_box():
    """The variable views against a vector assembled by hand, the dimensions with a hard, a
    soft and no terminal set, and the box violation below ``lo``."""
    nx, nu = 3 * (N + 1), 2 * N
    soft = QPLayout(N, DT, Q, R, n_terminal_rows=M, soft_terminal=True, terminal_penalty=50.0)
    p, u, s = np.arange(nx) + 0.5, -np.arange(nu) - 0.25, np.array([0.7])
    x = np.concatenate([p, u, 50.0 * s])  # the QP's slack variable is penalty * slack
    np.testing.assert_array_equal(soft.states(x), p.reshape(N + 1, 3))
    np.testing.assert_array_equal(soft.inputs(x), u.reshape(N, 2))
    np.testing.assert_array_equal(soft.slacks(x), s)
    assert soft.slack_max(x) == 0.7  # 50 * 0.7 / 50, the hand-built slack
    # One slack shared by the M rows, one row sigma >= 0.
    assert (soft.n, soft.n_con, soft.ns) == (nx + nu + 1, nx + nu + M + 1, 1)
    hard = QPLayout(N, DT, Q, R, n_terminal_rows=M, soft_terminal=False)
    assert (hard.n, hard.n_con, hard.ns, hard.soft) == (nx + nu, nx + nu + M, 0, False)
    assert hard.slacks(np.zeros(hard.n)).size == 0
    assert hard.slack_max(np.ones(hard.n)) == 0.0
    one = QPLayout(N, DT, Q, R, n_terminal_rows=1, soft_terminal=True)
    assert (one.n, one.ns, one.soft) == (nx + nu + 1, 1, True)
    assert hard.constraint_matrix(hard.Ax0).shape == (nx + nu + M, nx + nu)
    none = QPLayout(N, DT, Q, R)
    assert (none.n, none.n_con, none.ns, none.soft) == (nx + nu, nx + nu, 0, False)
    assert (none.rows_dyn.start, none.rows_box.start) == (3, nx)
    lo, hi = np.full((N, 2), -1.0), np.full((N, 2), 1.0)
    du = np.zeros((N, 2))
    du[3, 0] = -1.3
    assert none.box_violation(du, lo, hi) == pytest.approx(0.3)


def test_write_dynamics_reads_any_memory_layout_and_dtype_as_the_contiguous_array():
    """write_dynamics gathers by flat C-order positions: a Fortran-ordered copy, a strided
    view, float32 and nested lists give the entries of the contiguous float64 array (whose
    entries the dense build-by-hand test checks)."""
    rng = np.random.default_rng(3)
    lay = QPLayout(N, DT, Q, R)
    A, B = _stage_models(rng)
    want = lay.Ax0.copy()
    lay.write_dynamics(want, A, B)
    big_A = np.zeros((N, 3, 6))
    big_A[:, :, ::2] = A
    for a, b, exact in (
        (np.asfortranarray(A), np.asfortranarray(B), True),
        (big_A[:, :, ::2], B[::-1][::-1], True),
        (A.tolist(), B.tolist(), True),
        (A.astype(np.float32), B.astype(np.float32), False),
    ):
        got = lay.Ax0.copy()
        lay.write_dynamics(got, a, b)
        if exact:
            np.testing.assert_array_equal(got, want)
        else:
            np.testing.assert_allclose(got, want, rtol=1e-7, atol=1e-7)

"""The sparse QP: assembled matrices vs an independent dense build, OSQP vs another solver."""

import numpy as np
import pytest
import qpsolvers
import scipy.sparse as sp

from qpmpc import ConstantTwist, Lemniscate, MPCConfig, SolverSettings, TrackingMPC
from qpmpc.model.discretization import discretize_reference
from qpmpc.mpc.qp import TrackingQP

OTHER = [
    s
    for s in ("clarabel", "highs", "piqp", "proxqp", "daqp", "quadprog")
    if s in qpsolvers.available_solvers
]


def _dense_qp(N, dt, Q, R, Pf, A, B, p0, lo, hi):
    """Condensed-free dense reference build of the same QP, written independently of qp.py."""
    nx, nu = 3 * (N + 1), 2 * N
    n = nx + nu
    H = np.zeros((n, n))
    for k in range(N):
        H[3 * k : 3 * k + 3, 3 * k : 3 * k + 3] = 2 * dt * Q
        H[nx + 2 * k : nx + 2 * k + 2, nx + 2 * k : nx + 2 * k + 2] = 2 * dt * R
    H[3 * N : nx, 3 * N : nx] = 2 * Pf
    Aeq = np.zeros((nx, n))
    beq = np.zeros(nx)
    Aeq[:3, :3] = np.eye(3)
    beq[:3] = p0
    for k in range(N):
        r = 3 * (k + 1)
        Aeq[r : r + 3, 3 * k : 3 * k + 3] = A[k]
        Aeq[r : r + 3, r : r + 3] = -np.eye(3)
        Aeq[r : r + 3, nx + 2 * k : nx + 2 * k + 2] = B[k]
    lb = np.full(n, -np.inf)
    ub = np.full(n, np.inf)
    lb[nx:], ub[nx:] = lo.ravel(), hi.ravel()
    return H, Aeq, beq, lb, ub


def _random_problem(rng, N):
    vr = rng.uniform(0.05, 0.45, N)
    wr = rng.uniform(-0.9, 0.9, N)
    A, B = discretize_reference(vr, wr, 0.1)
    lo = np.stack([-vr, -1.0 - wr], axis=-1)
    hi = np.stack([0.5 - vr, 1.0 - wr], axis=-1)
    p0 = rng.normal(size=3) * np.array([0.3, 0.3, 0.6])
    return A, B, lo, hi, p0


def test_assembled_qp_equals_independent_dense_build():
    rng = np.random.default_rng(3)
    N, dt = 6, 0.1
    Q, R = np.diag([0.5, 0.7, 0.3]), np.array([[0.2, 0.05], [0.05, 0.3]])
    qp = TrackingQP(N, dt, Q, R)
    A, B, lo, hi, p0 = _random_problem(rng, N)
    Pf = np.array([[2.0, 0.1, 0.0], [0.1, 1.5, 0.2], [0.0, 0.2, 1.0]])
    qp.set_dynamics(A, B)
    qp.set_initial_error(p0)
    qp.set_input_box(lo, hi)
    qp.set_terminal(Pf)
    P, q, Acon, lower, upper = qp.matrices()
    H, Aeq, beq, lb, ub = _dense_qp(N, dt, Q, R, Pf, A, B, p0, lo, hi)
    np.testing.assert_allclose(sp.triu(P).toarray(), np.triu(H))
    dense_A = Acon.toarray()
    np.testing.assert_allclose(dense_A[: 3 * (N + 1)], Aeq)
    np.testing.assert_allclose(lower[: 3 * (N + 1)], beq)
    np.testing.assert_allclose(upper[: 3 * (N + 1)], beq)
    box = dense_A[3 * (N + 1) :]
    np.testing.assert_array_equal(box[:, 3 * (N + 1) :], np.eye(2 * N))
    np.testing.assert_allclose(lower[3 * (N + 1) :], lo.ravel())
    np.testing.assert_allclose(upper[3 * (N + 1) :], hi.ravel())


@pytest.mark.skipif(not OTHER, reason="no second QP solver installed (pip install clarabel)")
def test_osqp_matches_second_solver_on_random_states():
    rng = np.random.default_rng(7)
    N, dt = 15, 0.1
    Q, R = np.diag([0.5, 0.5, 0.5]), np.diag([0.2, 0.2])
    qp = TrackingQP(
        N,
        dt,
        Q,
        R,
        settings=SolverSettings(eps_abs=1e-9, eps_rel=1e-9, max_iter=20000, polish=True),
    )
    for _ in range(12):
        A, B, lo, hi, p0 = _random_problem(rng, N)
        qp.set_dynamics(A, B)
        qp.set_initial_error(p0)
        qp.set_input_box(lo, hi)
        qp.set_terminal(0.5 * np.eye(3))
        sol = qp.solve()
        assert sol.status == "solved"
        H, Aeq, beq, lb, ub = _dense_qp(N, dt, Q, R, 0.5 * np.eye(3), A, B, p0, lo, hi)
        x = qpsolvers.solve_qp(
            sp.csc_matrix(H),
            np.zeros(H.shape[0]),
            A=sp.csc_matrix(Aeq),
            b=beq,
            lb=lb,
            ub=ub,
            solver=OTHER[0],
        )
        assert x is not None
        # Both at tight tolerances: same optimal value. The optimum is unique (the states are
        # determined by du and the cost is strongly convex in du with modulus mu = 2 dt
        # lambda_min(P) = 0.04), so |du - du*| <= sqrt(2 (f - f*) / mu): an objective gap of
        # 1e-10 allows 7e-5 in du.
        assert 0.5 * sol.x @ H @ sol.x == pytest.approx(0.5 * x @ H @ x, rel=1e-7, abs=1e-10)
        np.testing.assert_allclose(qp.inputs(sol.x), x[3 * (N + 1) :].reshape(N, 2), atol=1e-4)


def test_box_is_active_on_some_random_states():
    """Sanity of the previous test's coverage: with these states the input box binds."""
    rng = np.random.default_rng(7)
    N = 15
    qp = TrackingQP(N, 0.1, np.diag([0.5] * 3), np.diag([0.2] * 2))
    active = 0
    for _ in range(12):
        A, B, lo, hi, p0 = _random_problem(rng, N)
        qp.set_dynamics(A, B)
        qp.set_initial_error(p0)
        qp.set_input_box(lo, hi)
        qp.set_terminal(0.5 * np.eye(3))
        du = qp.inputs(qp.solve().x)
        active += np.any(np.isclose(du, lo, atol=1e-4) | np.isclose(du, hi, atol=1e-4))
    assert active >= 3


def _count_calls(obj, name):
    calls = []
    real = getattr(obj, name)

    def wrapper(*a, **k):
        calls.append(1)
        return real(*a, **k)

    setattr(obj, name, wrapper)
    return calls


def test_dynamics_sent_only_when_the_twists_change():
    cfg = MPCConfig()
    ctl = TrackingMPC(cfg, ConstantTwist(0.3, 0.3))
    calls = _count_calls(ctl.qp, "set_dynamics")
    for k in range(10):
        ctl.step((0.05 * k, -0.1, 0.1), 0.1 * k)
    assert len(calls) == 1  # constant twist: A_k, B_k fixed after the first step
    ctl = TrackingMPC(cfg, Lemniscate())
    calls = _count_calls(ctl.qp, "set_dynamics")
    for k in range(10):
        ctl.step((0.0, 0.0, 0.8), 0.1 * k)
    assert len(calls) == 10


def test_shifted_warm_start_saves_iterations():
    """Deterministic: OSQP from the same data gives the same iterations, so compare totals."""
    from qpmpc import simulate

    totals = {}
    for ws in (True, False):
        cfg = MPCConfig(solver=SolverSettings(warm_start=ws))
        ctl = TrackingMPC(cfg, Lemniscate())
        totals[ws] = simulate(ctl, pose0=(-0.2, 0.2, 0.3), duration=8.0).iterations.sum()
    assert totals[True] < 0.8 * totals[False]


def test_direct_call_path_equals_public_wrapper_on_a_qp_sequence():
    """The direct extension calls and the osqp.OSQP wrapper give the same solutions and the same
    iterations on a sequence of QPs (new dynamics, bounds, terminal data, warm starts)."""
    rng = np.random.default_rng(11)
    N = 10
    Q, R = np.diag([0.5, 0.5, 0.5]), np.diag([0.2, 0.2])
    qps = [TrackingQP(N, 0.1, Q, R, n_terminal_rows=4, direct=d) for d in (True, False)]
    assert qps[0].direct is not None and qps[1].direct is None
    prev = [None, None]
    for step in range(15):
        A, B, lo, hi, p0 = _random_problem(rng, N)
        H = rng.normal(size=(4, 3))
        Pf = np.diag(rng.uniform(0.5, 2.0, 3))
        c = rng.normal(size=(N, 3)) * 1e-3
        q_du = rng.normal(size=(N, 2)) * 1e-2
        sols = []
        for i, qp in enumerate(qps):
            if step % 3 == 0:
                qp.set_dynamics(A, B)
            qp.set_affine(c)
            qp.set_initial_error(p0)
            qp.set_input_box(lo, hi)
            qp.set_linear_cost(None, q_du)
            qp.set_terminal(Pf, H, np.full(4, 0.5), imposed=step % 2 == 0)
            if prev[i] is not None:
                qp.warm_start_shifted(*prev[i])
            sol = qp.solve()
            prev[i] = (sol.x.copy(), sol.y.copy())
            sols.append(sol)
        a, b = sols
        assert a.status_val == b.status_val and a.status == b.status
        assert a.iterations == b.iterations
        np.testing.assert_array_equal(a.x, b.x)
        np.testing.assert_array_equal(a.y, b.y)
        assert a.objective == b.objective and a.primal_residual == b.primal_residual

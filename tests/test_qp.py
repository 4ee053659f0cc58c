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
    cfg = MPCConfig(linearization="reference")  # RTI relinearizes about its plan every step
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


# ------------------------------------------------------------------ dirty flags
# TrackingQP pushes to OSQP only what a setter marked as changed. Changing ONE term between two
# solves must reach OSQP: the solution of the updated QP must equal that of a QP set up afresh
# with the same data (whose OSQP received everything at set-up). A setter that forgets its flag
# leaves OSQP solving the previous data while the Python copy looks right, so both are checked.

TIGHT = SolverSettings(eps_abs=1e-10, eps_rel=1e-10, max_iter=50_000, polish=True)
N_DF, M_DF = 8, 3


def _df_data(seed):
    rng = np.random.default_rng(seed)
    A, B, lo, hi, p0 = _random_problem(rng, N_DF)
    return {
        "A": A,
        "B": B,
        "lo": lo,
        "hi": hi,
        "p0": p0,
        "c": rng.normal(size=(N_DF, 3)) * 0.02,
        "q_p": rng.normal(size=(N_DF + 1, 3)) * 0.05,
        "q_du": rng.normal(size=(N_DF, 2)) * 0.05,
        "Pf": np.diag(rng.uniform(0.5, 2.0, 3)),
        "H": rng.normal(size=(M_DF, 3)),
        "h": np.full(M_DF, 0.3),
    }


def _df_qp():
    Q, R = np.diag([0.5, 0.7, 0.3]), np.diag([0.2, 0.3])
    return TrackingQP(N_DF, 0.1, Q, R, n_terminal_rows=M_DF, soft_terminal=True, settings=TIGHT)


def _df_load(qp, d):
    qp.set_dynamics(d["A"], d["B"], d["c"])
    qp.set_initial_error(d["p0"])
    qp.set_input_box(d["lo"], d["hi"])
    qp.set_linear_cost(d["q_p"], d["q_du"])
    qp.set_terminal(d["Pf"], d["H"], d["h"])


def _df_change(qp, d, what, rng):
    """Change only ``what`` in ``d`` and in ``qp`` (through its one setter)."""
    if what == "affine":
        d["c"] = d["c"] + rng.normal(size=d["c"].shape) * 0.05
        qp.set_affine(d["c"])
    elif what == "initial error":
        d["p0"] = rng.normal(size=3) * np.array([0.2, 0.2, 0.3])
        qp.set_initial_error(d["p0"])
    elif what == "linear cost":
        d["q_p"] = rng.normal(size=d["q_p"].shape) * 0.2
        d["q_du"] = rng.normal(size=d["q_du"].shape) * 0.2
        qp.set_linear_cost(d["q_p"], d["q_du"])
    elif what == "state linear cost":
        d["q_p"] = rng.normal(size=d["q_p"].shape) * 0.2
        qp.set_linear_cost(d["q_p"], d["q_du"])
    elif what == "input linear cost":
        d["q_du"] = rng.normal(size=d["q_du"].shape) * 0.2
        qp.set_linear_cost(d["q_p"], d["q_du"])
    else:
        raise AssertionError(what)


def _assert_same_qp_and_solution(qp, sol, d):
    fresh = _df_qp()
    _df_load(fresh, d)
    for held, want in zip(qp.matrices(), fresh.matrices(), strict=True):  # the Python copies
        if sp.issparse(want):
            held, want = held.toarray(), want.toarray()
        np.testing.assert_array_equal(held, want)
    ref = fresh.solve()
    assert sol.status == ref.status == "solved"
    # Both polished at 1e-10 on a strongly convex QP: the solutions agree to ~1e-9 (measured
    # up to 3e-10); the one-term changes below move the solution by more than 1e-2.
    np.testing.assert_allclose(sol.x, ref.x, atol=1e-7)
    return ref


@pytest.mark.parametrize(
    "what",
    ["affine", "initial error", "linear cost", "state linear cost", "input linear cost"],
)
@pytest.mark.parametrize("direct", [True, False])
def test_changing_only_one_term_between_solves_reaches_osqp(what, direct):
    rng = np.random.default_rng(5)
    d = _df_data(21)
    qp = TrackingQP(
        N_DF,
        0.1,
        np.diag([0.5, 0.7, 0.3]),
        np.diag([0.2, 0.3]),
        n_terminal_rows=M_DF,
        soft_terminal=True,
        settings=TIGHT,
        direct=direct,
    )
    _df_load(qp, d)
    first = qp.solve()
    _assert_same_qp_and_solution(qp, first, d)
    for _ in range(2):  # twice: the second change follows a solve that cleared the flags
        _df_change(qp, d, what, rng)
        sol = qp.solve()
        _assert_same_qp_and_solution(qp, sol, d)
        assert np.max(np.abs(sol.x - first.x)) > 1e-2  # the change does move the optimum
        first = sol


def _dense_solution(qp, d, imposed=True):
    """The QP with data ``d`` built densely here (affine term, linear cost, soft terminal rows
    sharing one slack ``sigma = penalty * s`` at cost 1: an L-infinity penalty) and solved by a
    second solver: ``(states (N+1, 3), inputs (N, 2), slack (1,))``."""
    N, nx = N_DF, 3 * (N_DF + 1)
    H, Aeq, beq, lb, ub = _dense_qp(
        N,
        0.1,
        np.diag([0.5, 0.7, 0.3]),
        np.diag([0.2, 0.3]),
        d["Pf"],
        d["A"],
        d["B"],
        d["p0"],
        d["lo"],
        d["hi"],
    )
    n0 = H.shape[0]
    Hs = np.zeros((qp.n, qp.n))
    Hs[:n0, :n0] = H
    beq = beq.copy()
    beq[3:nx] = -d["c"].ravel()  # A_k p_k + B_k du_k - p_{k+1} = -c_k
    q = np.concatenate([d["q_p"].ravel(), d["q_du"].ravel(), np.ones(1)])
    Aeq = np.hstack([Aeq, np.zeros((nx, 1))])
    G = np.zeros((M_DF, qp.n))
    G[:, 3 * N : nx] = d["H"]
    G[:, n0:] = -1.0 / qp.penalty
    lb = np.concatenate([lb, np.zeros(1)])
    ub = np.concatenate([ub, np.full(1, np.inf if imposed else 0.0)])
    h = d["h"] if imposed else np.full(M_DF, 1e30)
    x = qpsolvers.solve_qp(
        sp.csc_matrix(Hs),
        q,
        G=sp.csc_matrix(G),
        h=h,
        A=sp.csc_matrix(Aeq),
        b=beq,
        lb=lb,
        ub=ub,
        solver=OTHER[0],
    )
    assert x is not None
    return x[:nx].reshape(N + 1, 3), x[nx:n0].reshape(N, 2), x[n0:] / qp.penalty


def _assert_matches_dense(qp, sol, d, imposed=True):
    states, inputs, slacks = _dense_solution(qp, d, imposed)
    assert sol.status == "solved"
    # Strongly convex in du (modulus 2 dt lambda_min(R) = 0.04); both solvers at ~1e-9.
    np.testing.assert_allclose(qp.inputs(sol.x), inputs, atol=1e-5)
    np.testing.assert_allclose(qp.states(sol.x), states, atol=1e-5)
    np.testing.assert_allclose(qp.slacks(sol.x), slacks, atol=1e-5)
    return slacks


@pytest.mark.skipif(not OTHER, reason="no second QP solver installed (pip install clarabel)")
def test_osqp_after_one_term_changes_matches_an_independent_dense_build():
    """What OSQP holds after single-term updates (affine term, initial error, linear cost, LQR
    P_f, terminal rows) solved by a second solver from the independent dense build."""
    rng = np.random.default_rng(8)
    d = _df_data(4)
    qp = _df_qp()
    _df_load(qp, d)
    qp.solve()
    for what in ("affine", "initial error", "linear cost"):
        _df_change(qp, d, what, rng)
        qp.solve()
    d["Pf"] = np.array([[3.0, 0.4, 0.0], [0.4, 2.0, 0.3], [0.0, 0.3, 1.5]])
    qp.set_terminal(d["Pf"], d["H"], d["h"])
    _assert_matches_dense(qp, qp.solve(), d)


@pytest.mark.skipif(not OTHER, reason="no second QP solver installed (pip install clarabel)")
def test_set_up_data_reaches_osqp_without_the_optional_setters():
    """Nothing but the dynamics, the initial error and the terminal data set: the constant
    bounds and the slack penalty OSQP was set up with are the ones of the layout. The terminal
    rows exclude the origin (h < 0 with p_0 = 0 and no affine term): the inputs must steer p_N
    into them, which only the slack penalty makes cheaper than a slack."""
    d = _df_data(9)
    d.update(
        p0=np.zeros(3),
        c=np.zeros((N_DF, 3)),
        q_p=np.zeros((N_DF + 1, 3)),
        q_du=np.zeros((N_DF, 2)),
        h=np.full(M_DF, -0.05),
        lo=np.full((N_DF, 2), -1.0),
        hi=np.full((N_DF, 2), 1.0),  # the layout's placeholder box
    )
    qp = _df_qp()
    qp.set_dynamics(d["A"], d["B"])  # bounds not touched: the set-up ones
    sol = qp.solve()
    assert sol.status == "solved"
    np.testing.assert_allclose(sol.x, 0.0, atol=1e-8)  # p_0 = 0, no cost: the origin
    qp.set_terminal(d["Pf"], d["H"], d["h"])  # rows imposed, away from the origin
    sol = qp.solve()
    slacks = _assert_matches_dense(qp, sol, d)
    np.testing.assert_allclose(slacks, 0.0, atol=1e-8)  # met by steering, not by slack
    assert np.all(d["H"] @ qp.states(sol.x)[-1] <= d["h"] + 1e-7)
    qp.set_terminal(d["Pf"], d["H"], d["h"], imposed=False)  # rows off: slacks fixed at 0
    slacks = _assert_matches_dense(qp, qp.solve(), d, imposed=False)
    np.testing.assert_allclose(slacks, 0.0, atol=1e-9)


def test_only_what_changed_is_pushed_to_osqp():
    """The direct path sends OSQP the vectors and matrices a setter changed since the last
    solve, nothing else (a matrix update makes OSQP refactorize)."""
    d = _df_data(3)
    qp = _df_qp()
    calls = {"vec": [], "mat": []}
    real_vec, real_mat = qp.direct.update_vectors, qp.direct.update_matrices
    qp.direct.update_vectors = lambda q, lo, hi: (
        calls["vec"].append((q is not None, lo is not None, hi is not None)),
        real_vec(q, lo, hi),
    )
    qp.direct.update_matrices = lambda P, A: (
        calls["mat"].append((P is not None, A is not None)),
        real_mat(P, A),
    )

    def pushed(**set_calls):
        calls["vec"].clear()
        calls["mat"].clear()
        for name, args in set_calls.items():
            getattr(qp, name)(*args)
        sol = qp.solve()
        assert sol.status == "solved" and isinstance(sol.solve_time_s, float)
        assert sol.solve_time_s >= 0.0
        return calls["vec"][:], calls["mat"][:]

    assert pushed() == ([], [])  # right after set-up: OSQP holds the set-up data
    _df_load(qp, d)
    assert pushed() == ([(True, True, True)], [(True, True)])
    assert pushed() == ([], [])  # nothing changed
    assert pushed(set_affine=(d["c"],)) == ([(False, True, True)], [])
    assert pushed(set_initial_error=(d["p0"],)) == ([(False, True, True)], [])
    assert pushed(set_linear_cost=(d["q_p"], d["q_du"])) == ([(True, False, False)], [])
    assert pushed(set_dynamics=(d["A"], d["B"])) == ([], [(False, True)])
    # The same terminal data again: only the bounds (h) are rewritten, no refactorization.
    assert pushed(set_terminal=(d["Pf"], d["H"], d["h"])) == ([(False, True, True)], [])
    assert pushed(set_terminal=(2.0 * d["Pf"], d["H"], d["h"])) == (
        [(False, True, True)],
        [(True, False)],
    )
    assert pushed(set_terminal=(2.0 * d["Pf"], 1.5 * d["H"], d["h"])) == (
        [(False, True, True)],
        [(False, True)],
    )


def test_matrices_report_absent_bounds_as_infinite():
    qp = _df_qp()
    d = _df_data(1)
    _df_load(qp, d)
    lay = qp.layout
    _, _, _, lo, hi = qp.matrices()
    assert np.all(lo[lay.rows_term] == -np.inf)  # H p_N - sigma / penalty <= h: no lower side
    assert np.all(hi[lay.rows_slack] == np.inf)  # sigma >= 0: no upper side
    finite = np.r_[0 : lay.ir_term]
    assert np.all(np.isfinite(lo[finite])) and np.all(np.isfinite(hi[finite]))
    np.testing.assert_array_equal(hi[lay.rows_term], d["h"])
    assert np.all(qp.lower[lay.rows_term] == -1e30)  # OSQP's infinity on the solver side


@pytest.mark.parametrize(
    "code,status,name",
    [
        (1, "SOLVED", "solved"),
        (2, "SOLVED_INACCURATE", "solved inaccurate"),
        (7, "MAX_ITER", "maximum iterations reached"),
        (-3, "FAILED", "osqp status -3"),
        (3, "FAILED", "osqp status 3"),
    ],
)
def test_osqp_status_codes_map_to_outcomes_and_names(code, status, name):
    from qpmpc.core.result import SolverStatus
    from qpmpc.mpc.qp import osqp_outcome, osqp_status_name

    assert osqp_outcome(code) is SolverStatus[status]
    assert osqp_outcome(np.int64(code)) is SolverStatus[status]
    assert osqp_status_name(code) == name


def test_set_linear_cost_none_zeroes_a_block_and_keeps_the_slack_penalty():
    """``set_linear_cost(None, ...)``: that block's linear cost is zero (not left at its old
    value); the slack penalty (1 per unit of ``sigma``) is untouched."""
    d = _df_data(13)
    qp = _df_qp()
    _df_load(qp, d)
    qp.solve()
    lay = qp.layout
    penalty = qp.qvec[lay.ix_s :].copy()
    np.testing.assert_array_equal(penalty, np.ones(1))  # one slack shared by the rows
    for q_p, q_du in (("keep", None), (None, "keep"), (None, None)):
        d2 = dict(d)
        d2["q_p"] = d["q_p"] if q_p == "keep" else np.zeros_like(d["q_p"])
        d2["q_du"] = d["q_du"] if q_du == "keep" else np.zeros_like(d["q_du"])
        qp.set_linear_cost(d["q_p"], d["q_du"])  # both non-zero again first
        qp.solve()
        qp.set_linear_cost(d["q_p"] if q_p else None, d["q_du"] if q_du else None)
        np.testing.assert_array_equal(qp.qvec[: lay.nx], d2["q_p"].ravel())
        np.testing.assert_array_equal(qp.qvec[lay.ix_u : lay.ix_s], d2["q_du"].ravel())
        np.testing.assert_array_equal(qp.qvec[lay.ix_s :], penalty)
        _assert_same_qp_and_solution(qp, qp.solve(), d2)
    # With no linear cost at all and p0 = 0, c = 0 the optimum is the origin (slacks at 0).
    d3 = dict(d, p0=np.zeros(3), c=np.zeros((N_DF, 3)))
    qp.set_affine(d3["c"])
    qp.set_initial_error(d3["p0"])
    sol = qp.solve()
    assert sol.status == "solved"
    np.testing.assert_allclose(sol.x, 0.0, atol=1e-8)


def test_direct_vector_updates_and_the_iteration_cap():
    """``OSQPDirect.update_bounds`` / ``update_qvec`` (bounds only, cost only) reach OSQP, and
    ``set_max_iter`` caps the iterations and can be lifted again."""
    from qpmpc.mpc.qp import OSQP_MAX_ITER, OSQP_SOLVED

    d = _df_data(17)
    qp = _df_qp()
    _df_load(qp, d)
    qp.solve()
    rng = np.random.default_rng(2)
    _df_change(qp, d, "initial error", rng)
    qp.direct.update_bounds(qp.lower, qp.upper)
    _df_change(qp, d, "linear cost", rng)
    qp.direct.update_qvec(qp.qvec)
    qp._dirty_bounds = qp._dirty_q = False  # pushed by hand above: solve must not resend
    _assert_same_qp_and_solution(qp, qp.direct.solve(), d)
    _df_change(qp, d, "affine", rng)
    qp.set_max_iter(1)
    capped = qp.solve()
    assert capped.status_val == OSQP_MAX_ITER and capped.iterations == 1
    qp.set_max_iter(50_000)
    sol = qp.solve()
    assert sol.status_val == OSQP_SOLVED and sol.iterations > 1
    _assert_same_qp_and_solution(qp, sol, d)

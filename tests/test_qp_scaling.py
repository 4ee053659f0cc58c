"""The fixed scaling of the QP (qpmpc.mpc.scaling): our Ruiz passes are OSQP's own (checked by
running OSQP with its scaling on the original problem against OSQP without scaling on ours,
iteration for iteration), the layout's per-entry factors scale the problem OSQP holds exactly as
``diag(E) A diag(D)``, and a scaled TrackingQP returns the unscaled problem's solution (against
Clarabel). Bad settings are refused."""

import numpy as np
import pytest
import qpsolvers
import scipy.sparse as sp

from qpmpc import ConstantTwist, MPCConfig, SolverSettings, TrackingMPC
from qpmpc.core.errors import ConfigError
from qpmpc.model.discretization import discretize_reference
from qpmpc.mpc.layout import INFTY
from qpmpc.mpc.qp import TrackingQP
from qpmpc.mpc.scaling import QPScaling, controller_scaling, ruiz

N, DT = 6, 0.1
Q, R = np.diag([0.5, 0.7, 0.3]), np.array([[0.2, 0.05], [0.05, 0.3]])


def _loaded(qp, rng):
    """Random stage models, box, initial error, linear cost and a 5-row terminal set."""
    v, w = rng.uniform(0.05, 0.45, N), rng.uniform(-0.9, 0.9, N)
    A, B = discretize_reference(v, w, DT)
    qp.set_dynamics(A, B, rng.normal(size=(N, 3)) * 0.01)
    qp.set_input_box(np.stack([-v, -1.0 - w], -1), np.stack([0.5 - v, 1.0 - w], -1))
    qp.set_initial_error(rng.normal(size=3) * np.array([0.2, 0.2, 0.4]))
    qp.set_linear_cost(rng.normal(size=(N + 1, 3)) * 0.02, rng.normal(size=(N, 2)) * 0.02)
    H = rng.normal(size=(5, 3))
    H /= np.abs(H).max(axis=1, keepdims=True)
    qp.set_terminal(np.diag([3.0, 1.5, 2.0]), H, np.full(5, 0.15))
    return qp


def _osqp(P, q, A, lo, hi, scaling, iters):
    import osqp

    s = osqp.OSQP()
    s.setup(
        P=P,
        q=q,
        A=A,
        l=np.clip(lo, -INFTY, INFTY),
        u=np.clip(hi, -INFTY, INFTY),
        scaling=scaling,
        max_iter=iters,
        check_termination=0,
        adaptive_rho=False,
        polishing=False,
        verbose=False,
        rho=0.1,
    )
    return s.solve(raise_error=False)


def _badly_scaled_qp(rng, n=30, m=40):
    """A random convex QP whose rows and columns span four orders of magnitude."""
    col, row = 10.0 ** rng.uniform(-2, 2, n), 10.0 ** rng.uniform(-2, 2, m)
    M = rng.normal(size=(n, n))
    P = sp.diags(col) @ sp.csc_matrix(M @ M.T / n + np.eye(n)) @ sp.diags(col)
    A = sp.diags(row) @ sp.random(m, n, density=0.2, random_state=rng, format="csc") @ sp.diags(col)
    A = sp.csc_matrix(A + sp.diags(row[:n], shape=(m, n)))  # no empty rows
    hi = row * rng.uniform(0.1, 1.0, m)
    lo = np.where(rng.random(m) < 0.3, hi, -INFTY)  # some equalities
    return sp.triu(P).tocsc(), rng.normal(size=n) * col, A, lo, hi


@pytest.mark.parametrize("passes", [1, 10])
def test_ruiz_is_osqps_own_equilibration(passes):
    """ADMM is invariant under the scaling only if it is the same one: OSQP with ``scaling =
    passes`` on a badly scaled QP and OSQP without scaling on the problem scaled by our
    ``ruiz`` (then unscaled) take identical iterates: 25 iterations without termination
    checks, so both stop at the same iterate. A wrong factor changes them by far more (the
    control: the unscaled problem's iterate is elsewhere by > 1e-3)."""
    P, q, A, lo, hi = _badly_scaled_qp(np.random.default_rng(1))
    D, E, c = ruiz(P, q, A, passes)
    own = _osqp(P, q, A, lo, hi, passes, 25)
    Ps = sp.triu(sp.diags(c * D) @ P @ sp.diags(D)).tocsc()
    As = sp.csc_matrix(sp.diags(E) @ A @ sp.diags(D))
    ours = _osqp(Ps, c * D * q, As, E * lo, E * hi, 0, 25)
    scale = np.max(np.abs(own.x))
    np.testing.assert_allclose(D * ours.x, own.x, rtol=0, atol=1e-10 * scale)
    np.testing.assert_allclose(E * ours.y / c, own.y, rtol=0, atol=1e-10 * np.max(np.abs(own.y)))
    plain = _osqp(P, q, A, lo, hi, 0, 25)
    assert np.max(np.abs(plain.x - own.x)) > 1e-3 * scale


def test_layout_factors_scale_the_problem_osqp_holds_entry_by_entry():
    """``scale_Ax``, ``scale_hess``, ``scale_q``, ``scale_bounds`` against ``diag(E) A
    diag(D)``, ``c diag(D) P diag(D)``, ``c D q``, ``E l`` built by scipy; infinite bounds stay
    infinite; solution factors are the inverses."""
    sc = QPScaling(
        p=(0.5, 2.0, 1.5),
        p_N=(0.3, 0.7, 1.1),
        du=(1.7, 0.6),
        sigma=2.5,
        init=(1.2, 0.8, 0.9),
        dyn=(1.3, 0.4, 2.2),
        box=(0.5, 3.0),
        term=1.8,
        slack=0.7,
        cost=4.0,
        passes=1,
    )
    qp = _loaded(TrackingQP(N, DT, Q, R, n_terminal_rows=5, scaling=sc), np.random.default_rng(2))
    qp.push()
    lay = qp.layout
    D, E, c = sc.expand(lay)
    assert lay.scaled and D.shape == (lay.n,) and E.shape == (lay.n_con,)
    P, q, A, lo, hi = qp.matrices()
    held_A = lay.constraint_matrix(qp._Ax_s).toarray()
    np.testing.assert_allclose(held_A, (sp.diags(E) @ A @ sp.diags(D)).toarray(), rtol=1e-15)
    held_P = lay.hessian(qp._hess_s).toarray()
    np.testing.assert_allclose(held_P, (sp.diags(c * D) @ P @ sp.diags(D)).toarray(), rtol=1e-15)
    np.testing.assert_allclose(qp._q_s, c * D * q, rtol=1e-15)
    fin = np.isfinite(hi)
    np.testing.assert_allclose(qp._hi_s[fin], E[fin] * hi[fin], rtol=1e-15)
    assert np.all(qp._hi_s[~fin] == INFTY) and np.all(qp._lo_s[~np.isfinite(lo)] == -INFTY)
    np.testing.assert_allclose(lay.scale_x * lay.unscale_x, 1.0, rtol=1e-15)
    np.testing.assert_allclose(lay.scale_y * lay.unscale_y, 1.0, rtol=1e-15)
    assert lay.unscale_obj == 1.0 / c


@pytest.mark.skipif("clarabel" not in qpsolvers.available_solvers, reason="clarabel missing")
@pytest.mark.parametrize("passes", [0, 10])
def test_a_scaled_qp_returns_the_original_problems_solution(passes):
    """Solutions, objective and slack come back in original units: against Clarabel on the
    unscaled problem (the Python copy, ``matrices()``), at tight tolerances; the same with a
    deliberately uneven scaling."""
    tight = SolverSettings(eps_abs=1e-10, eps_rel=1e-10, max_iter=100_000, scaling=passes)
    uneven = QPScaling(p=(0.5, 2.0, 1.5), p_N=(0.3, 0.7, 1.1), du=(1.7, 0.6), term=1.8, cost=4.0)
    for scaling in (None, uneven):
        qp = _loaded(
            TrackingQP(N, DT, Q, R, n_terminal_rows=5, settings=tight, scaling=scaling),
            np.random.default_rng(3),
        )
        sol = qp.solve()
        assert sol.status == "solved"
        P, q, A, lo, hi = qp.matrices()
        full = (P + sp.triu(P, 1).T).tocsc()
        eq = lo == hi
        up, dn = ~eq & np.isfinite(hi), ~eq & np.isfinite(lo)
        x = qpsolvers.solve_qp(
            full,
            q,
            G=sp.vstack([A[up], -A[dn]]).tocsc(),
            h=np.r_[hi[up], -lo[dn]],
            A=A[eq].tocsc(),
            b=lo[eq],
            solver="clarabel",
        )

        def f(z, full=full, q=q):
            return 0.5 * z @ full @ z + q @ z

        # Strongly convex in du (modulus 2 dt min eig(R) = 0.036): |du - du*| <= 1e-5 at these
        # tolerances; objective to 1e-8 relative.
        np.testing.assert_allclose(qp.inputs(sol.x), qp.inputs(x), atol=1e-5)
        assert sol.objective == pytest.approx(f(x), rel=1e-7, abs=1e-10)
        assert f(sol.x) == pytest.approx(f(x), rel=1e-7, abs=1e-10)
        # Dual feasibility of the returned y in original units: P x + q + A' y = 0.
        assert np.max(np.abs(full @ sol.x + q + A.T @ sol.y)) < 1e-6


def test_the_default_problem_is_near_identity_and_periodic():
    """On the default configuration the equilibration is close to the identity: every column
    of the QP holds a unit entry (the -I of p_{k+1}, the box rows, the slack row), so Ruiz can
    only shrink p_N (the LQR cost 2 P_f exceeds 1) and stretch the terminal rows. The factors
    are one per block, whatever the number of terminal rows."""
    cfg = MPCConfig(solver=SolverSettings(scaling=10))
    sc = controller_scaling(cfg)
    f = sc.factors()
    assert 0.3 < f.min() <= 1.0 <= f.max() < 3.0
    assert sc.p == pytest.approx((1.0, 1.0, 1.0)) and sc.du == pytest.approx((1.0, 1.0))
    assert min(sc.p_N) < 0.9 and sc.term > 1.0
    a, b = (TrackingQP(20, 0.1, cfg.Q, cfg.P, n_terminal_rows=m, scaling=sc) for m in (7, 40))
    for lay in (a.layout, b.layout):
        D, E, _ = sc.expand(lay)
        np.testing.assert_array_equal(D[: 3 * 20].reshape(20, 3), np.tile(sc.p, (20, 1)))
        np.testing.assert_array_equal(E[lay.rows_term], sc.term)
    assert controller_scaling(MPCConfig(solver=SolverSettings(scaling=0))).is_identity


def test_bad_solver_settings_are_refused_with_a_reason():
    with pytest.raises(ConfigError, match="check_termination must be >= 1: 0"):
        SolverSettings(check_termination=0)
    with pytest.raises(ConfigError, match="at most 100 equilibration passes"):
        SolverSettings(scaling=101)
    with pytest.raises(ConfigError, match="adaptive_rho_interval must be an integer >= 0"):
        SolverSettings(adaptive_rho_interval=-5)
    # Weights 100x the default: the equilibration would spread its factors over 249x, so the
    # tolerances would not mean what they say in original units; without scaling it runs.
    heavy = dict(Q=np.array([50.0, 50.0, 50.0]), P=np.array([20.0, 20.0]))
    with pytest.raises(ConfigError, match=r"spans a factor .* use scaling=0"):
        controller_scaling(MPCConfig(solver=SolverSettings(scaling=10), **heavy))
    cfg = MPCConfig(solver=SolverSettings(scaling=0), **heavy)
    assert not TrackingMPC(cfg, ConstantTwist(0.3, 0.3)).step((0.1, 0.0, 0.0), 0.0).fallback

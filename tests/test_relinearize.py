"""Re-linearization (RTI / SQP) of the tracking problem: closed-form Jacobians of the exact
sampled-data error map, the QP data built from them, and the SQP fixed point = NMPC optimum."""

import re

import numpy as np
import pytest
import scipy.integrate

from qpmpc import (
    ConfigError,
    ConstantTwist,
    Lemniscate,
    MPCConfig,
    NonlinearMPC,
    SolverSettings,
    TrackingMPC,
)
from qpmpc.model.discretization import discretize_reference
from qpmpc.model.models import (
    arc_displacement,
    error_jacobians,
    error_map,
    error_map_jacobians,
    error_rhs,
    error_step,
    rollout,
    wrap_angle,
)
from qpmpc.model.stage import StageData
from qpmpc.mpc.nmpc import trajectory_cost
from qpmpc.mpc.qp import A_PATTERN, B_PATTERN, TrackingQP
from qpmpc.mpc.relinearize import Relinearizer, zoh_linearization

DT = 0.1
rng = np.random.default_rng(5)


def _random_points(n=40):
    """Errors far from the reference, commands in U and outside, twists incl. w = 0 and tiny w."""
    p = rng.normal(size=(n, 3)) * np.array([0.5, 0.5, 1.5])
    u = np.column_stack([rng.uniform(-0.2, 0.7, n), rng.uniform(-1.5, 1.5, n)])
    v_r = rng.uniform(0.0, 0.5, n)
    w_r = rng.uniform(-1.0, 1.0, n)
    m = min(n // 2, 4)
    u[:m, 1] = [0.0, 1e-4, -3e-3, 0.09][:m]  # |w dt| = 0 and in the series branch (< 1e-2)
    w_r[m : 2 * m] = [0.0, -2e-4, 5e-3, 0.099][:m]
    return p, u, v_r, w_r


def _motion(v_r, w_r):
    """Reference motions over a sample: the arcs of ``(v_r, w_r)`` perturbed (a lateral part and
    another turn), so that the map is exercised off the constant-twist case too."""
    m = arc_displacement(v_r, w_r, DT)
    return m + rng.normal(size=m.shape) * np.array([2e-3, 2e-3, 1e-2])


def _se2(x):
    """Homogeneous 3x3 matrices of poses ``x (..., 3)`` (independent of qpmpc's SE(2) code)."""
    x = np.atleast_2d(x)
    T = np.zeros(x.shape[:-1] + (3, 3))
    c, s = np.cos(x[..., 2]), np.sin(x[..., 2])
    T[..., 0, 0], T[..., 0, 1], T[..., 0, 2] = c, -s, x[..., 0]
    T[..., 1, 0], T[..., 1, 1], T[..., 1, 2] = s, c, x[..., 1]
    T[..., 2, 2] = 1.0
    return T


def pose_from_error(ref_sample, p_e):
    """The pose whose robot-frame error to ``ref_sample`` is ``p_e`` (inverse of eq. 6)."""
    th = ref_sample[2] - p_e[2]
    c, s = np.cos(th), np.sin(th)
    return np.array(
        [ref_sample[0] - (c * p_e[0] - s * p_e[1]), ref_sample[1] - (s * p_e[0] + c * p_e[1]), th]
    )


BEHIND_LEFT = np.deg2rad(135.0)  # offset direction from the reference heading


def hard_pose(ref_sample, dist=0.5, direction=BEHIND_LEFT, dtheta=1.2):
    """``dist`` m off the reference (``direction`` from its heading) and turned ``dtheta`` rad."""
    a = ref_sample[2] + direction
    return np.array(
        [
            ref_sample[0] + dist * np.cos(a),
            ref_sample[1] + dist * np.sin(a),
            ref_sample[2] + dtheta,
        ]
    )


def tight_config(terminal="none"):
    """OSQP at eps 1e-10 (the QP solutions are then exact for these comparisons)."""
    return MPCConfig.from_terminal(
        terminal, solver=SolverSettings(eps_abs=1e-10, eps_rel=1e-10, max_iter=50000)
    )


# ---------------------------------------------------------------------- the map and its Jacobians
def test_error_map_is_the_se2_composition():
    """``p+ = (robot arc)^-1 p D`` with homogeneous matrices; ``error_step`` is the same map with
    the reference on its own arc, heading wrapped."""
    p, u, v_r, w_r = _random_points()
    m = _motion(v_r, w_r)
    F = error_map(p, u, m, DT)
    T = np.linalg.inv(_se2(arc_displacement(u[:, 0], u[:, 1], DT))) @ _se2(p) @ _se2(m)
    np.testing.assert_allclose(F[:, :2], T[:, :2, 2], rtol=0, atol=1e-14)
    np.testing.assert_allclose(np.cos(F[:, 2]), T[:, 0, 0], atol=1e-14)
    np.testing.assert_allclose(np.sin(F[:, 2]), T[:, 1, 0], atol=1e-14)
    np.testing.assert_allclose(F[:, 2], p[:, 2] + m[:, 2] - u[:, 1] * DT, atol=1e-14)  # unwrapped
    E = error_step(p, u, v_r, w_r, DT)
    G = error_map(p, u, arc_displacement(v_r, w_r, DT), DT)
    np.testing.assert_allclose(E[:, :2], G[:, :2], rtol=0, atol=1e-15)
    np.testing.assert_allclose(E[:, 2], wrap_angle(G[:, 2]), atol=1e-15)


def test_rollout_matches_vectorized_map():
    N = 15
    p0 = np.array([0.3, -0.2, 2.9])
    u = np.column_stack([rng.uniform(0, 0.5, N), rng.uniform(-1, 1, N)])
    u[3, 1] = 0.0
    m = _motion(rng.uniform(0, 0.5, N), rng.uniform(-1, 1, N))
    X = rollout(p0, u, m, DT)
    for k in range(N):
        np.testing.assert_allclose(X[k + 1], error_map(X[k], u[k], m[k], DT), atol=1e-15)


def test_jacobians_match_central_finite_differences():
    """Central differences with h = 1e-6: truncation ~h^2 |F'''| ~ 1e-12, rounding ~1e-16/h, so
    1e-8 leaves two orders of margin; includes w = 0 and the series branch."""
    p, u, v_r, w_r = _random_points()
    m = _motion(v_r, w_r)
    F, A, B = error_map_jacobians(p, u, m, DT)
    h = 1e-6
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        fd = (error_map(p + e, u, m, DT) - error_map(p - e, u, m, DT)) / (2 * h)
        np.testing.assert_allclose(A[:, :, j], fd, rtol=0, atol=1e-8)
    for j in range(2):
        e = np.zeros(2)
        e[j] = h
        fd = (error_map(p, u + e, m, DT) - error_map(p, u - e, m, DT)) / (2 * h)
        np.testing.assert_allclose(B[:, :, j], fd, rtol=0, atol=1e-8)


def test_at_the_reference_all_linearizations_coincide():
    """On the reference (p = 0, u = u_r) the error stays 0 over the sample, so the Jacobian of the
    exact map, the closed-form ZOH of docs/design.md §3 and the expm ZOH are the same matrices."""
    n = 30
    v_r = rng.uniform(0, 0.5, n)
    w_r = rng.uniform(-1, 1, n)
    w_r[:3] = [0.0, 1e-5, -4e-3]
    z = np.zeros((n, 3))
    u_r = np.column_stack([v_r, w_r])
    F, A, B = error_map_jacobians(z, u_r, arc_displacement(v_r, w_r, DT), DT)
    A_ref, B_ref = discretize_reference(v_r, w_r, DT)
    Az, Bz, cz = zoh_linearization(z, u_r, v_r, w_r, DT)
    np.testing.assert_allclose(F, 0.0, atol=1e-16)
    np.testing.assert_allclose(A, A_ref, atol=1e-14)
    np.testing.assert_allclose(B, B_ref, atol=1e-14)
    np.testing.assert_allclose(Az, A_ref, atol=1e-13)
    np.testing.assert_allclose(Bz, B_ref, atol=1e-13)
    # the affine term cancels B u_r on the reference: p+ = A 0 + B u_r + c = 0
    np.testing.assert_allclose(np.einsum("nij,nj->ni", Bz, u_r) + cz, 0.0, atol=1e-14)


def test_zoh_linearization_is_the_flow_of_the_frozen_linear_ode():
    """Independent of expm: integrate ``x' = A_c x + B_c u + c_c`` (frozen at the point)."""
    p, u, v_r, w_r = _random_points(6)
    Ad, Bd, cd = zoh_linearization(p, u, v_r, w_r, DT)
    A_c, B_c = error_jacobians(p, u, v_r, w_r)
    f = error_rhs(p, u, v_r, w_r)
    for i in range(p.shape[0]):
        c_c = f[i] - A_c[i] @ p[i] - B_c[i] @ u[i]
        x0 = p[i] + rng.normal(size=3) * 0.1
        ui = u[i] + rng.normal(size=2) * 0.1
        sol = scipy.integrate.solve_ivp(
            lambda t, x, i=i, ui=ui, c_c=c_c: A_c[i] @ x + B_c[i] @ ui + c_c,
            (0.0, DT),
            x0,
            rtol=1e-12,
            atol=1e-14,
        )
        np.testing.assert_allclose(Ad[i] @ x0 + Bd[i] @ ui + cd[i], sol.y[:, -1], atol=1e-11)


@pytest.mark.parametrize("method", ["exact", "zoh"])
def test_state_dependent_jacobians_fit_the_qp_sparsity(method):
    """The claim of qp.py: A_PATTERN / B_PATTERN also cover the state-dependent Jacobians (row 2
    of A is (0, 0, 1), B[2, 0] = 0), so re-linearizing never changes the QP's sparsity."""
    p, u, v_r, w_r = _random_points()
    if method == "exact":
        _, A, B = error_map_jacobians(p, u, _motion(v_r, w_r), DT)
    else:
        A, B, _ = zoh_linearization(p, u, v_r, w_r, DT)
    maskA = np.zeros((3, 3), bool)
    maskA[tuple(zip(*A_PATTERN, strict=True))] = True
    maskB = np.zeros((3, 2), bool)
    maskB[tuple(zip(*B_PATTERN, strict=True))] = True
    assert np.max(np.abs(A[:, ~maskA])) <= 1e-15
    assert np.max(np.abs(B[:, ~maskB])) <= 1e-15
    np.testing.assert_allclose(A[:, 2, 2], 1.0, atol=1e-15)
    np.testing.assert_allclose(B[:, 2, 1], -DT, atol=1e-15)


# ---------------------------------------------------------------------- QP data
def _exact_cost_of_z(z, N, st, Q, P, Pf):
    """J of docs/design.md §2 as a function of the QP variables (p_0..p_N, du) taken as independent:
    inputs ``held + du``, stage cost at the cost twist."""
    p = z[: 3 * (N + 1)].reshape(N + 1, 3)
    du = z[3 * (N + 1) :].reshape(N, 2)
    return trajectory_cost(p, st.held + du, st.cost_twist, Q, P, DT, Pf)


def test_relinearized_qp_is_the_local_model_of_the_nlp():
    """At the linearization point the QP's dynamics rows hold exactly, its objective + const is
    J, and its gradient is J's gradient (checked by central differences, all variables)."""
    N = 8
    Q = np.array([[0.5, 0.1, 0.0], [0.1, 0.7, 0.05], [0.0, 0.05, 0.4]])  # full weights too
    P = np.array([[0.2, 0.03], [0.03, 0.3]])
    Pf = np.diag([0.6, 0.5, 0.4])
    st = StageData(N, DT, 0.5, 1.0)
    st.held[...] = np.column_stack([rng.uniform(0.1, 0.4, N), rng.uniform(-0.8, 0.8, N)])
    st.cost_twist[...] = st.held + rng.normal(size=(N, 2)) * 0.05  # a stage cost off the held twist
    st.motion[...] = _motion(st.held[:, 0], st.held[:, 1])
    u = st.held + rng.normal(size=(N, 2)) * 0.2
    p0 = np.array([0.3, -0.4, 1.1])
    X = rollout(p0, u, st.motion, DT)
    relin = Relinearizer(N, DT, Q, P)
    relin.set_trajectory(X, u)
    model = relin.linearize(st)
    np.testing.assert_allclose(relin.F, X[1:], atol=1e-15)
    qp = TrackingQP(N, DT, Q, P)
    qp.set_terminal(Pf)
    qp.set_dynamics(model.A, model.B)
    qp.set_affine(model.c)
    qp.set_linear_cost(model.q_p, model.q_du)
    Pm, q, Am, lo, hi = qp.matrices()
    z = np.concatenate([X.ravel(), (u - st.held).ravel()])
    dyn = slice(3, 3 * (N + 1))
    np.testing.assert_allclose((Am @ z)[dyn], lo[dyn], atol=1e-14)
    np.testing.assert_allclose(lo[dyn], hi[dyn], atol=0)
    Pd = Pm.toarray()
    H = Pd + Pd.T - np.diag(Pd.diagonal())  # P is stored upper-triangular
    obj = 0.5 * z @ H @ z + q @ z
    J = _exact_cost_of_z(z, N, st, Q, P, Pf)
    np.testing.assert_allclose(obj + model.const, J, rtol=1e-13)
    grad = H @ z + q
    h = 1e-6
    fd = np.empty_like(z)
    for i in range(z.size):
        e = np.zeros_like(z)
        e[i] = h
        fd[i] = (
            _exact_cost_of_z(z + e, N, st, Q, P, Pf) - _exact_cost_of_z(z - e, N, st, Q, P, Pf)
        ) / (2 * h)
    np.testing.assert_allclose(grad, fd, rtol=0, atol=1e-9)


@pytest.mark.parametrize("ref", [ConstantTwist(0.3, 0.3), Lemniscate(30.0, 0.4)])
def test_converged_sqp_reaches_the_nmpc_optimum_and_zoh_does_not(ref):
    """SQP with the exact-map linearization and the exact cost gradient has the NMPC's KKT point
    as fixed point: from a hard start (0.5 m, 1.2 rad) the converged plan equals the NMPC's
    (SciPy backend, SLSQP ftol 1e-15) to the solvers' accuracy. The ZOH of the frozen continuous
    linearization (docs/design.md §3's "exact ZOH computed numerically") converges elsewhere."""
    cfg = tight_config()
    t = 3.0
    pose = hard_pose(ref.at([t])[0])
    nl = NonlinearMPC(cfg, ref, backend="scipy", tol=1e-15).step(pose, t)
    assert not nl.fallback
    errs = {}
    for method in ("exact", "zoh"):
        ctl = TrackingMPC(
            cfg.replace(linearization="previous", relinearization=method, cold_start_iterations=40),
            ref,
        )
        r = ctl.step(pose, t)
        assert not r.fallback
        errs[method] = (
            np.abs(r.predicted_inputs - nl.predicted_inputs).max(),
            np.abs(r.predicted_states - nl.predicted_states).max(),
            abs(r.cost - nl.cost) / nl.cost,
        )
    du, dp, dJ = errs["exact"]
    # SLSQP's |df| ~ 1e-15 and a reduced Hessian >= 2 dt P ~ 0.04 bound the NMPC's input error by
    # ~sqrt(2e-15/0.04) ~ 2e-7; OSQP at eps 1e-10 is far tighter.
    assert du < 1e-5 and dp < 1e-6 and dJ < 1e-8, errs
    assert errs["zoh"][1] > 100 * dp, errs  # ~1e-4 .. 1e-2 m measured


# ---------------------------------------------------------------------- controller wiring
def test_previous_mode_falls_back_to_the_reference_model_and_restores_it():
    ref = Lemniscate(30.0, 0.4)
    cfg = MPCConfig.from_terminal("none")  # wiring only; no terminal rows
    ctl = TrackingMPC(cfg.replace(linearization="previous", cold_start_iterations=1), ref)
    t = 2.0
    pose = hard_pose(ref.at([t])[0])
    ctl.step(pose, t)
    assert not ctl._relin_loaded  # first step: reference linearization
    ctl.step(pose, t + cfg.dt)
    assert ctl._relin_loaded
    _, q1, A1, lo1, _ = ctl.qp.matrices()
    t_jump = t + 7.0  # no plan for this time: back to the reference linearization
    r = ctl.step(pose, t_jump)
    assert not r.fallback and not ctl._relin_loaded
    _, q, A2, lo, hi = ctl.qp.matrices()
    # The QP holds exactly the reference model a fresh controller builds (dynamics, affine
    # residual, linear cost of the sample-time twist), none of the RTI model.
    fresh = TrackingMPC(cfg.replace(linearization="reference"), ref)
    fresh.step(pose, t_jump)
    _, q_f, A_f, lo_f, hi_f = fresh.qp.matrices()
    np.testing.assert_array_equal(A2.toarray(), A_f.toarray())
    np.testing.assert_array_equal(q, q_f)
    np.testing.assert_array_equal(lo[: ctl.qp.nx], lo_f[: ctl.qp.nx])
    np.testing.assert_array_equal(hi[: ctl.qp.nx], hi_f[: ctl.qp.nx])
    # and the RTI step had held a different model (state-dependent terms)
    assert np.abs(lo1[3 : ctl.qp.nx] - lo_f[3 : ctl.qp.nx]).max() > 1e-6
    assert np.abs(q1 - q_f).max() > 1e-6
    assert A1.nnz == A2.nnz  # same sparsity throughout


def test_reported_cost_is_the_quadratic_model_of_J():
    """With "previous" the reported cost includes the constant of the linear cost term, so that it
    approximates the NMPC's J (exactly at an SQP fixed point, see the test above)."""
    ref = ConstantTwist(0.3, 0.3)
    cfg = MPCConfig(terminal_cost="paper", terminal_set="none")  # V_f = 0.5 |p|^2
    t = 0.0
    pose = hard_pose(ref.at([t])[0])
    ctl = TrackingMPC(cfg.replace(linearization="previous", sqp_iterations=3), ref)
    r0 = ctl.step(pose, t)
    r1 = ctl.step(pose, t + cfg.dt)
    for r in (r0, r1):
        X, U = r.predicted_states, r.predicted_inputs
        tw = np.tile([0.3, 0.3], (cfg.horizon, 1))
        J = trajectory_cost(X, U, tw, cfg.Q, cfg.P, cfg.dt, 0.5 * np.eye(3))
        assert abs(r.cost - J) < 1e-3 * J


@pytest.mark.parametrize(
    "kw,message",
    [
        ({"linearization": "around-reference"}, "linearization must be one of reference, previous"),
        ({"linearization": None}, "linearization must be one of reference, previous, got None"),
        ({"sqp_iterations": 0}, "sqp_iterations must be an integer >= 1, got 0"),
        ({"sqp_iterations": 1.5}, "sqp_iterations must be an integer, got 1.5"),
        ({"sqp_iterations": True}, "sqp_iterations must be an integer, got True"),
        ({"cold_start_iterations": 0}, "cold_start_iterations must be an integer >= 1, got 0"),
        ({"relinearization": "rk4"}, "relinearization must be one of exact, zoh, got 'rk4'"),
    ],
)
def test_bad_relinearization_options_raise_config_error(kw, message):
    # The message names the option (the one the caller has to fix), in the config and through
    # the deprecated TrackingMPC keywords alike.
    with pytest.raises(ConfigError, match="^" + re.escape(message)):
        MPCConfig(**kw)
    with (
        pytest.warns(DeprecationWarning),
        pytest.raises(ConfigError, match="^" + re.escape(message)),
    ):
        TrackingMPC(MPCConfig(), ConstantTwist(0.3, 0.3), **kw)


def test_relinearizer_rejects_unknown_method():
    with pytest.raises(ConfigError, match="method"):
        Relinearizer(5, DT, np.eye(3), np.eye(2), method="euler")


# ---------------------------------------------------------------------- the warm RTI path
def test_shift_previous_shifts_the_plan_by_one_stage():
    """Against vectors shifted by hand: stage 0 at the measured error, stages 1..N-1 the old
    predictions 2..N, inputs 0..N-2 the old 1..N-1, the last input the law at the old p_N with
    the last stage's cost twist, saturated to U."""
    N = 6
    relin = Relinearizer(N, DT, np.eye(3), np.eye(2))
    states = rng.normal(size=(N + 1, 3))
    inputs = rng.uniform(0.0, 0.4, size=(N, 2))
    st = StageData(N, DT, 0.5, 1.0)
    st.cost_twist[...] = np.column_stack([np.linspace(0.1, 0.4, N), np.linspace(-0.5, 0.5, N)])
    p0 = np.array([0.01, -0.02, 0.03])
    K = rng.normal(size=(2, 3))
    relin.shift_previous(p0, states, inputs, st, 0.5, 1.0, K=K)
    np.testing.assert_array_equal(relin.p_bar[0], p0)
    np.testing.assert_array_equal(relin.p_bar[1:], states[2:])
    np.testing.assert_array_equal(relin.u_bar[:-1], inputs[1:])
    v_r, w_r = st.cost_twist[-1]
    ue = K @ states[N]
    last = [np.clip(v_r * np.cos(states[N, 2]) - ue[0], 0, 0.5), np.clip(w_r - ue[1], -1, 1)]
    np.testing.assert_allclose(relin.u_bar[-1], last, atol=1e-15)


def test_warm_rti_step_linearizes_around_the_shifted_plan():
    """The second step of ``linearization="previous"`` linearizes around the first step's plan
    shifted by one stage: its model equals the exact-map Jacobians there, recomputed here."""
    ref = Lemniscate(30.0, 0.4)
    cfg = MPCConfig.from_terminal("none")
    ctl = TrackingMPC(cfg.replace(linearization="previous", cold_start_iterations=1), ref)
    pose = hard_pose(ref.at([2.0])[0])
    first = ctl.step(pose, 2.0)
    second = ctl.step(pose, 2.0 + cfg.dt)
    assert not first.fallback and not second.fallback and ctl._relin_loaded
    N = cfg.horizon
    p_bar = np.vstack([second.error, first.predicted_states[2 : N + 1]])
    u_bar = np.vstack([first.predicted_inputs[1:], ctl._relin.u_bar[-1:]])
    np.testing.assert_allclose(ctl._relin.p_bar, p_bar, atol=1e-15)
    np.testing.assert_allclose(ctl._relin.u_bar, u_bar, atol=1e-15)
    st = StageData(N, cfg.dt, cfg.v_max, cfg.w_max).update(ref.horizon(2.0 + cfg.dt, cfg.dt, N))
    _, A, B = error_map_jacobians(p_bar, u_bar, st.motion, cfg.dt)
    np.testing.assert_allclose(ctl._relin.model.A, A, atol=1e-14)
    np.testing.assert_allclose(ctl._relin.model.B, B, atol=1e-14)


@pytest.mark.parametrize("diagonal", [True, False])
def test_relinearizer_model_is_the_array_formulas_to_the_bit(diagonal):
    """The RTI step's model (views and buffers made once, x/y rows as blocks, a diagonal P
    applied elementwise) is, number for number, ``error_map_jacobians`` with ``c = F - A p -
    B du`` by einsum and the cost gradient by matrix products, with turns below and above the
    series threshold of ``trig_factors`` in one horizon."""
    N = 12
    P = np.diag([0.2, 0.3]) if diagonal else np.array([[0.2, 0.03], [0.03, 0.3]])
    st = StageData(N, DT, 0.5, 1.0)
    r = np.random.default_rng(7)
    for _ in range(20):
        w = r.uniform(-0.8, 0.8, N)
        w[r.integers(N, size=3)] = r.normal(size=3) * 1e-3  # |w dt| < 1e-2: series
        st.held[...] = np.column_stack([r.uniform(0.0, 0.5, N), w])
        st.cost_twist[...] = st.held + r.normal(size=(N, 2)) * 0.05
        st.motion[...] = _motion(st.held[:, 0], st.held[:, 1]) + r.normal(size=(N, 3)) * 1e-3
        pb = r.normal(size=(N + 1, 3)) * 0.3
        ub = st.held + r.normal(size=(N, 2)) * 0.1
        relin = Relinearizer(N, DT, np.eye(3), P)
        relin.set_trajectory(pb, ub)
        model = relin.linearize(st)
        F, A, B = error_map_jacobians(pb[:N], ub, st.motion, DT)
        du = ub - st.held
        c = F - np.einsum("nij,nj->ni", A, pb[:N]) - np.einsum("nij,nj->ni", B, du)
        g = np.column_stack([st.cost_twist[:, 0] * np.cos(pb[:N, 2]) - st.held[:, 0],
                             st.cost_twist[:, 1] - st.held[:, 1]])  # fmt: skip
        Pue = (g - du) @ P
        for got, want in ((relin.F, F), (model.A, A), (model.B, B), (model.c, c)):
            np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(
            model.q_p[:-1, 2], -2.0 * DT * st.cost_twist[:, 0] * np.sin(pb[:N, 2]) * Pue[:, 0]
        )
        np.testing.assert_array_equal(model.q_du, (g @ P) * (-2.0 * DT))

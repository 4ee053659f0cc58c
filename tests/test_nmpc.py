"""NonlinearMPC: both backends reach the same optimum, the QP is its local model, step API,
terminal sets, fallbacks, bad input, the optional CasADi extra and the CLI/factory wiring."""

import sys

import numpy as np
import pytest

from qpmpc import (
    ConfigError,
    ConstantTwist,
    InputError,
    Lemniscate,
    MPCConfig,
    NonlinearMPC,
    ReferenceDataError,
    SolverSettings,
    TrackingMPC,
    tracking_error,
)
from qpmpc.cli.main import main
from qpmpc.model.models import arc_displacement, rollout, unicycle_step
from qpmpc.model.stage import StageData
from qpmpc.mpc.nmpc import NLP_FAILED, NLP_SOLVED, trajectory_cost
from qpmpc.run.factory import build_controller
from qpmpc.terminal.providers import TerminalIngredients, TerminalProvider

rng = np.random.default_rng(21)


BEHIND_LEFT = np.deg2rad(135.0)  # offset direction from the reference heading


def offset_pose(ref_sample, dist, dtheta, direction=BEHIND_LEFT):
    """``dist`` m off the reference (``direction`` from its heading), turned ``dtheta`` rad."""
    a = ref_sample[2] + direction
    return np.array(
        [ref_sample[0] + dist * np.cos(a), ref_sample[1] + dist * np.sin(a), ref_sample[2] + dtheta]
    )


STARTS = {"gentle": (0.1, 0.2), "hard": (0.5, 1.2)}


def _problem(ctl, pose, t):
    cfg = ctl.config
    ref = ctl.reference.horizon(t, cfg.dt, cfg.horizon)
    p0 = tracking_error(pose, ref[0])
    return p0, ctl.stage.update(ref), ctl.terminal.ingredients(ref[-1, 3], ref[-1, 4])


# ---------------------------------------------------------------------- backend agreement
def _assert_backends_agree(cfg, ref, starts, times, u_tol=1e-5):
    ca = NonlinearMPC(cfg, ref, backend="casadi", tol=1e-10)
    sp = NonlinearMPC(cfg, ref, backend="scipy", tol=1e-15)
    for start in starts:
        for t in times:
            pose = offset_pose(ref.at([t])[0], *STARTS[start])
            p0, tw, term = _problem(ca, pose, t)
            guess = ca.initial_guess(p0, tw)
            a = ca.solve(p0, tw, term, guess)
            b = sp.solve(p0, tw, term, guess)
            assert a.success and b.success, (a.status, b.status)
            np.testing.assert_allclose(a.inputs, b.inputs, rtol=0, atol=u_tol)
            np.testing.assert_allclose(a.states, b.states, rtol=0, atol=u_tol)
            # abs 1e-8: IPOPT's barrier leaves each slack at ~1e-13 (x penalty 1e3 x rows)
            assert abs(a.cost - b.cost) <= 1e-8 * a.cost + 1e-8, (a.cost, b.cost)
            np.testing.assert_allclose(a.slack, b.slack, atol=1e-7)
            s0 = np.maximum(term.H @ guess[0][-1] - term.h, 0.0) if a.slack.size else None
            J0 = trajectory_cost(
                guess[0],
                guess[1],
                tw.cost_twist,
                cfg.Q,
                cfg.P,
                cfg.dt,
                term.P_f,
                s0,
                cfg.terminal_penalty,
            )
            assert a.cost <= J0 + 1e-8  # beats the LQR-law guess it started from


@pytest.mark.parametrize("name", ["circle", "figure8", "csv"])
@pytest.mark.parametrize("start", ["gentle", "hard"])
def test_backends_reach_the_same_optimum(name, start, references):
    """IPOPT (tol 1e-10, multiple shooting) and SLSQP (ftol 1e-15, single shooting) from the same
    guess, at two sampled times. Tolerance: the condensed Hessian is >= 2 dt P ~ 0.04 in the
    inputs, so |df| ~ 1e-15 bounds SLSQP's input error by ~sqrt(2e-15/0.04) ~ 2e-7 and IPOPT's
    dual tolerance 1e-10 by ~1e-9; 1e-5 on inputs and states (the map is Lipschitz over 2 s)
    leaves margin (measured <= 3e-7)."""
    pytest.importorskip("casadi")
    cfg = MPCConfig.from_terminal("none")
    _assert_backends_agree(cfg, references[name], [start], (0.0, 7.3))


@pytest.mark.parametrize("terminal_set", ["lqr", "paper"])
def test_backends_agree_with_soft_terminal_sets(terminal_set):
    """The same with the soft polyhedral terminal sets (exact L1 penalty through slacks): IPOPT's
    interior point leaves the near-active rows ~1e-13 inside, which moves the inputs by up to
    ~3e-6 (measured) on the 64-row certified set, hence 2e-5."""
    pytest.importorskip("casadi")
    cfg = MPCConfig(
        terminal_cost="lqr" if terminal_set == "lqr" else "paper", terminal_set=terminal_set
    )
    _assert_backends_agree(cfg, Lemniscate(30.0, 0.4), ["gentle", "hard"], (0.0,), u_tol=2e-5)


def test_casadi_solution_is_dynamically_consistent_and_reports_its_cost():
    pytest.importorskip("casadi")
    ref = Lemniscate(30.0, 0.4)
    cfg = MPCConfig()
    ctl = NonlinearMPC(cfg, ref)
    pose = offset_pose(ref.at([4.0])[0], 0.5, 1.2)
    p0, tw, term = _problem(ctl, pose, 4.0)
    sol = ctl.solve(p0, tw, term)
    assert sol.success
    np.testing.assert_allclose(sol.states, rollout(p0, sol.inputs, tw.motion, cfg.dt), atol=1e-8)
    J = trajectory_cost(
        sol.states,
        sol.inputs,
        tw.cost_twist,
        cfg.Q,
        cfg.P,
        cfg.dt,
        term.P_f,
        sol.slack,
        cfg.terminal_penalty,
    )
    np.testing.assert_allclose(sol.cost, J, rtol=1e-12)
    if sol.slack.size:  # the slacks are the terminal-row violations
        viol = np.maximum(term.H @ sol.states[-1] - term.h, 0.0)
        np.testing.assert_allclose(sol.slack, viol, atol=1e-8)
    assert np.all(sol.inputs[:, 0] >= 0) and np.all(sol.inputs[:, 0] <= cfg.v_max)
    assert np.all(np.abs(sol.inputs[:, 1]) <= cfg.w_max)


def test_scipy_gradients_match_finite_differences():
    """The adjoint gradient of J and the Jacobian of the terminal rows (soft slack included)."""
    cfg = MPCConfig(horizon=6)
    nm = NonlinearMPC(cfg, ConstantTwist(0.3, 0.3), backend="scipy")
    back = nm._nlp
    back.m, back.ns = 2, 2  # pretend a soft two-row terminal set
    back.penalty = 5.0  # keeps J ~ 1 so that rounding (~1e-16 J / h) stays below 1e-9
    H = np.array([[1.0, 0.5, -0.2], [-0.3, 1.0, 0.8]])
    h = np.array([0.1, 0.05])
    Pf = np.diag([0.7, 0.6, 0.5])
    tw = np.column_stack([rng.uniform(0.1, 0.4, 6), rng.uniform(-0.8, 0.8, 6)])
    st = StageData(6, cfg.dt, cfg.v_max, cfg.w_max)
    st.cost_twist[...] = tw
    # A reference motion that is no unicycle arc of the cost twist (lateral part, other turn).
    st.motion[...] = arc_displacement(tw[:, 0], tw[:, 1], cfg.dt) + rng.normal(size=(6, 3)) * 1e-2
    p0 = np.array([0.2, -0.3, 1.0])
    z = np.concatenate([(tw + rng.normal(size=(6, 2)) * 0.2).ravel(), [0.02, 0.3]])
    _, J, g, c, jac = back._evaluate(z, p0, st, Pf, H, h)
    step = 1e-6
    for i in range(z.size):
        e = np.zeros_like(z)
        e[i] = step
        _, Jp, _, cp, _ = back._evaluate(z + e, p0, st, Pf, H, h)
        _, Jm, _, cm, _ = back._evaluate(z - e, p0, st, Pf, H, h)
        assert abs((Jp - Jm) / (2 * step) - g[i]) < 1e-8
        np.testing.assert_allclose((cp - cm) / (2 * step), jac[:, i], atol=1e-8)


# ---------------------------------------------------------------------- QP = local model
@pytest.mark.parametrize("ref", [ConstantTwist(0.3, 0.3), Lemniscate(30.0, 0.4)])
def test_near_the_reference_the_qp_and_nmpc_first_inputs_agree(ref):
    """The reference-linearized QP is the NMPC's first-order model at p = 0: the first inputs
    differ by O(|p|^2). At |p| ~ (2 cm, 2 cm, 0.04 rad) they agree to < 1e-3 (the feedback is
    ~2e-2) and halving the error divides the gap by ~4."""
    cfg = MPCConfig.from_terminal(
        "none",
        solver=SolverSettings(eps_abs=1e-10, eps_rel=1e-10, max_iter=50000),
        linearization="reference",  # the local model (RTI's cold start converges to the NMPC)
    )
    t = 3.0
    r = ref.at([t])[0]
    qp_ctl = TrackingMPC(cfg, ref)
    nl_ctl = NonlinearMPC(cfg, ref, backend="scipy", tol=1e-15)
    gaps = []
    for eps in (0.2, 0.1):
        p_e = eps * np.array([0.1, -0.1, 0.2])
        th = r[2] - p_e[2]
        c, s = np.cos(th), np.sin(th)
        pose = np.array([r[0] - (c * p_e[0] - s * p_e[1]), r[1] - (s * p_e[0] + c * p_e[1]), th])
        qp_ctl.reset()
        nl_ctl.reset()
        a, b = qp_ctl.step(pose, t), nl_ctl.step(pose, t)
        np.testing.assert_allclose(b.error, p_e, atol=1e-12)
        gaps.append(np.abs(a.u - b.u).max())
    assert gaps[0] < 1e-3, gaps
    assert 3.0 < gaps[0] / gaps[1] < 5.0, gaps


# ---------------------------------------------------------------------- step API
def test_step_api_shapes_bounds_and_warm_start():
    pytest.importorskip("casadi")
    ref = ConstantTwist(0.3, 0.3)
    cfg = MPCConfig()
    ctl = NonlinearMPC(cfg, ref)
    pose = offset_pose(ref.at([0.0])[0], 0.5, 1.2)
    r0 = ctl.step(pose, 0.0)
    assert r0.status_val == NLP_SOLVED and not r0.fallback
    assert r0.predicted_states.shape == (cfg.horizon + 1, 3)
    assert r0.predicted_inputs.shape == (cfg.horizon, 2)
    assert 0.0 <= r0.u[0] <= cfg.v_max and abs(r0.u[1]) <= cfg.w_max
    assert {"reference", "solve", "total"} <= set(r0.timings_us)
    # following the plan exactly: the warm-started solve needs fewer IPOPT iterations
    pose1 = unicycle_step(pose, r0.u, cfg.dt)
    r1 = ctl.step(pose1, cfg.dt)
    assert r1.iterations < r0.iterations, (r0.iterations, r1.iterations)
    np.testing.assert_allclose(r1.error, r0.predicted_states[1], atol=1e-9)
    ctl.reset()
    r2 = ctl.step(pose1, cfg.dt)  # cold again after reset: the same optimum
    np.testing.assert_allclose(r2.u, r1.u, atol=1e-6)


@pytest.mark.parametrize("backend", ["casadi", "scipy"])
def test_failed_solve_falls_back_to_a_command_in_U(backend):
    if backend == "casadi":
        pytest.importorskip("casadi")
    ref = ConstantTwist(0.3, 0.3)
    cfg = MPCConfig()
    ctl = NonlinearMPC(cfg, ref, backend=backend, max_iter=1)
    pose = offset_pose(ref.at([0.0])[0], 0.5, 1.2)
    r = ctl.step(pose, 0.0)
    assert r.fallback and r.status_val == NLP_FAILED
    assert r.fallback_source == "lqr_law"
    assert 0.0 <= r.u[0] <= cfg.v_max and abs(r.u[1]) <= cfg.w_max


class _BoxProvider(TerminalProvider):
    """A test provider: the box ``|p_i| <= b_i`` as six rows."""

    n_rows = 6

    def __init__(self, config, b):
        super().__init__(config)
        self.b = np.asarray(b, float)

    def ingredients(self, v_r, w_r, p_hint=None):
        H = np.vstack([np.eye(3), -np.eye(3)])
        return TerminalIngredients(0.5 * np.eye(3), H, np.concatenate([self.b, self.b]))


@pytest.mark.parametrize("soft", [True, False])
def test_terminal_set_rows_hard_and_soft(monkeypatch, soft):
    """Soft: a box too small to reach in 2 s activates the L1 slack, identically in both backends.
    Hard: a reachable box holds at the optimum."""
    pytest.importorskip("casadi")
    import qpmpc.mpc.nmpc as nmpc_mod

    b = (1e-3, 1e-3, 1e-3) if soft else (0.02, 0.02, 0.02)
    monkeypatch.setattr(nmpc_mod, "make_terminal_provider", lambda cfg: _BoxProvider(cfg, b))
    ref = ConstantTwist(0.3, 0.3)
    cfg = MPCConfig(terminal_soft=soft, terminal_penalty=10.0)
    ca = NonlinearMPC(cfg, ref, backend="casadi", tol=1e-10)
    sp = NonlinearMPC(cfg, ref, backend="scipy", tol=1e-15)
    pose = offset_pose(ref.at([0.0])[0], *(STARTS["hard"] if soft else STARTS["gentle"]))
    p0, tw, term = _problem(ca, pose, 0.0)
    a = ca.solve(p0, tw, term)
    c = sp.solve(p0, tw, term)
    assert a.success and c.success
    viol = term.H @ a.states[-1] - term.h
    if soft:
        assert a.slack.shape == (6,) and a.slack.max() > 1e-4
        np.testing.assert_allclose(np.maximum(viol, 0.0), a.slack, atol=1e-7)
        r = ca.step(pose, 0.0)
        assert r.slack_active and r.slack_max > 1e-4
    else:
        assert a.slack.size == 0 and viol.max() <= 1e-8
    np.testing.assert_allclose(a.inputs, c.inputs, atol=1e-5)
    assert abs(a.cost - c.cost) <= 1e-8 * a.cost


# ---------------------------------------------------------------------- bad input, extras, CLI
@pytest.mark.parametrize(
    "kw", [{"backend": "acados"}, {"max_iter": 0}, {"max_iter": 2.5}, {"tol": -1.0}, {"tol": "x"}]
)
def test_bad_options_raise_config_error(kw):
    with pytest.raises(ConfigError):
        NonlinearMPC(MPCConfig(), ConstantTwist(0.3, 0.3), **kw)


def test_bad_input():
    with pytest.raises(TypeError):
        NonlinearMPC({"horizon": 10}, ConstantTwist(0.3, 0.3), backend="scipy")
    with pytest.raises(ReferenceDataError):
        NonlinearMPC(MPCConfig(v_max=0.2), ConstantTwist(0.3, 0.3), backend="scipy")
    ctl = NonlinearMPC(MPCConfig(), ConstantTwist(0.3, 0.3), backend="scipy")
    with pytest.raises(InputError):
        ctl.step([0.0, np.nan, 0.0], 0.0)
    with pytest.raises(InputError):
        ctl.step([0.0, 0.0], 0.0)
    with pytest.raises(InputError):
        ctl.solve(np.zeros(3), np.zeros((3, 2)), ctl.terminal.ingredients(0.3, 0.3))
    u, src = ctl.fallback_command(0.0, pose=[np.inf, 0, 0])
    assert src == "feedforward" and np.allclose(u, [0.3, 0.3])


def test_without_casadi_the_error_says_how_to_install(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "casadi", None)  # makes `import casadi` raise ImportError
    with pytest.raises(ImportError, match=r"pip install"):
        NonlinearMPC(MPCConfig(), ConstantTwist(0.3, 0.3), backend="casadi")
    NonlinearMPC(MPCConfig(), ConstantTwist(0.3, 0.3), backend="scipy")  # still fine
    code = main(["simulate", "--scenario", "circle", "--controller", "nmpc", "--duration", "0.2"])
    assert code == 2  # one-line message, no traceback
    err = capsys.readouterr().err
    assert "pip install" in err and "Traceback" not in err


def test_factory_builds_the_nmpc():
    ctl = build_controller(
        "nmpc", MPCConfig(), ConstantTwist(0.3, 0.3), {"nmpc": {"backend": "scipy"}}
    )
    assert isinstance(ctl, NonlinearMPC) and ctl.backend == "scipy"


@pytest.mark.parametrize(
    "flags",
    [
        ["--controller", "nmpc", "--nmpc-backend", "scipy"],
        ["--controller", "mpc", "--linearization", "previous"],
    ],
)
def test_cli_runs_nmpc_and_previous_linearization(flags, capsys):
    code = main(["simulate", "--scenario", "circle", "--duration", "0.5", "--no-progress", *flags])
    assert code == 0
    assert "cost" in capsys.readouterr().out


def test_cli_rejects_unknown_nmpc_backend(capsys):
    code = main(
        [
            "simulate",
            "--scenario",
            "circle",
            "--controller",
            "nmpc",
            "--nmpc-backend",
            "ipopt",
            "--duration",
            "0.5",
        ]
    )
    assert code == 2
    assert "--nmpc-backend" in capsys.readouterr().err


def test_casadi_transcription_is_the_numpy_error_map():
    """The symbolic twin of :func:`qpmpc.model.models.error_map` (and of the series below
    ``SERIES_BELOW``) evaluates to the same numbers, incl. w = 0 and the series branch."""
    ca = pytest.importorskip("casadi")
    from qpmpc.model.models import error_map
    from qpmpc.mpc.nmpc_casadi import _ca_error_map

    p, u, m = ca.SX.sym("p", 3), ca.SX.sym("u", 2), ca.SX.sym("m", 3)
    f = ca.Function("f", [p, u, m], [_ca_error_map(ca, p, u, m, 0.1)])
    gen = np.random.default_rng(3)
    for w in (0.0, 1e-4, -0.05, 0.099, 0.7, -1.0):
        pk = gen.normal(size=3) * [0.3, 0.3, 1.0]
        uk = np.array([gen.uniform(0, 0.5), w])
        mk = gen.normal(size=3) * [0.03, 0.003, 0.05]
        np.testing.assert_allclose(
            np.asarray(f(pk, uk, mk)).ravel(), error_map(pk, uk, mk, 0.1), atol=1e-15
        )

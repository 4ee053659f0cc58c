"""The generated C step under faults, through its binding: poses that are not finite or jump, a
reference window with a NaN, a solver capped at one iteration. Every command is finite and in U,
the outcome fields match the Python controller's (stepped in lockstep at the same poses), and
the fixed-rate loop around the C step counts each outcome by kind and never dies. One project,
generated and compiled once for the module."""

from __future__ import annotations

import importlib.util
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from fault_references import NaNWindow

from qpmpc import (
    ConstantTwist,
    FallbackReason,
    FallbackSource,
    FixedRateLoop,
    InputError,
    MPCConfig,
    SolverStatus,
    TrackingMPC,
)
from qpmpc.codegen import build, generate, load
from qpmpc.model.metrics import input_violation

pytestmark = pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")

REF = ConstantTwist(0.3, 0.3)
POSE0 = (-0.3, -0.3, -0.5)
#: C follows the Python step's order of OSQP calls: the two agree to rounding (see
#: test_codegen.py), so commands are compared to the same tolerance.
ATOL = 1e-6


def _in_U(u, cfg) -> bool:
    return bool(np.all(np.isfinite(u)) and 0.0 <= u[0] <= cfg.v_max and abs(u[1]) <= cfg.w_max)


@pytest.fixture(scope="module")
def project(tmp_path_factory):
    """Circle, certified LQR terminal set, N = 8: generated and built once."""
    cfg = MPCConfig.from_terminal("lqr", horizon=8)
    mpc = TrackingMPC(cfg, REF, prepare_terminal=False)
    proj = generate(mpc, tmp_path_factory.mktemp("faults"), prefix="flt", duration=20.0)
    build(proj)
    return cfg, proj


def _pair(project, reference=REF):
    cfg, proj = project
    # The QP of the generated controller: as many terminal rows as its tables need; its cap
    # per solve, the build's (a fixed-rate loop caps each controller's whole step from its own
    # cap, and this build's RTI cold start takes more than 96 iterations).
    rows = proj.manifest["terminal_rows"]
    py_cfg = cfg.replace(solver=replace(cfg.solver, max_iter=proj.manifest["max_iter"]))
    py = TrackingMPC(py_cfg, reference, prepare_terminal=False, terminal_rows=rows)
    return py, load(proj, cfg, reference), cfg


def _same_outcome(a, b) -> None:
    """The C step's result ``b`` reports what the Python step's ``a`` does."""
    assert b.fallback == a.fallback
    assert b.fallback_reason == a.fallback_reason
    assert b.fallback_source == a.fallback_source
    np.testing.assert_allclose(b.u, a.u, rtol=0, atol=ATOL)


@pytest.mark.parametrize(
    "bad",
    [(np.nan, 0.0, 0.0), (0.0, np.inf, 0.0), (0.0, 0.0, -np.inf), [0.0, 0.0], "pose"],
    ids=["nan-x", "inf-y", "-inf-theta", "short", "text"],
)
def test_a_bad_pose_is_input_error_as_in_python_and_the_c_step_goes_on(project, bad):
    py, gen, cfg = _pair(project)
    a, b = py.step(POSE0, 0.0), gen.step(POSE0, 0.0)
    _same_outcome(a, b)
    with pytest.raises(InputError) as e_py:
        py.step(bad, 0.1)
    with pytest.raises(InputError) as e_gen:
        gen.step(bad, 0.1)
    assert str(e_gen.value) == str(e_py.value)
    # The safe command for the bad pose: the same as Python's, in U.
    if not isinstance(bad, str) and len(bad) == 3:
        u_py, src_py = py.fallback_command(0.1, bad)
        u, src = gen.fallback_command(0.1, bad)
        assert src == src_py and _in_U(u, cfg)
        np.testing.assert_allclose(u, u_py, rtol=0, atol=ATOL)
    # The refused call left no trace: the next step is the same in both and solved.
    a, b = py.step(POSE0, 0.1), gen.step(POSE0, 0.1)
    _same_outcome(a, b)
    assert not b.fallback and _in_U(b.u, cfg)


def test_teleport_and_heading_jump_match_python_in_lockstep(project):
    """A 2 m teleport and a 2 pi heading jump in a closed loop of the exact unicycle; both
    controllers see the same poses (the Python run's), every command in U."""
    py, gen, cfg = _pair(project)
    dt = cfg.dt
    q = np.array(POSE0, dtype=float)
    jumps = {20: np.array([2.0, 0.0, 0.0]), 40: np.array([0.0, 0.0, 2 * np.pi])}
    for k in range(60):
        if k in jumps:
            q = q + jumps[k]
        a, b = py.step(q, k * dt), gen.step(q, k * dt)
        _same_outcome(a, b)
        assert _in_U(b.u, cfg)
        v, w = a.u
        q = q + dt * np.array([v * np.cos(q[2]), v * np.sin(q[2]), w])
    # The heading jump of 2 pi is the same pose: the C step solved it without a fallback.
    a = TrackingMPC(
        cfg, REF, prepare_terminal=False, terminal_rows=project[1].manifest["terminal_rows"]
    )
    g = load(project[1], cfg, REF)
    r1, r2 = g.step(POSE0, 0.0), g.step(np.add(POSE0, (0, 0, 2 * np.pi)), 0.0)
    assert not r2.fallback
    np.testing.assert_allclose(r2.error, r1.error, atol=1e-12)
    np.testing.assert_allclose(r1.u, a.step(POSE0, 0.0).u, atol=ATOL)


def test_a_nan_in_the_reference_window_is_input_error_and_the_loop_goes_on(project):
    cfg = project[0]
    py, gen, _ = _pair(project, NaNWindow(REF, 3.0, 3.05))
    q = REF.at([2.5])[0, :3]  # its window (2.5 .. 3.3 s) holds the NaN at 3.0 s
    with pytest.raises(InputError, match="reference is not finite") as e_py:
        py.step(q, 2.5)
    with pytest.raises(InputError, match="reference is not finite") as e_gen:
        gen.step(q, 2.5)
    assert str(e_gen.value) == str(e_py.value)
    res_py = FixedRateLoop(py).run(POSE0, steps=40)
    res = FixedRateLoop(gen).run(POSE0, steps=40)
    # Steps whose window (t .. t + N dt) holds t = 3.0: 2.2 <= t <= 3.0, nine ticks.
    assert res.events["bad_measurement"] == res_py.events["bad_measurement"] == cfg.horizon + 1
    assert res.outcome_names() == res_py.outcome_names()
    assert input_violation(res.command, cfg.v_max, cfg.w_max) == 0.0
    assert np.all(np.isfinite(res.command))
    np.testing.assert_allclose(res.command, res_py.command, rtol=0, atol=ATOL)


def test_one_iteration_solver_falls_back_like_python(project):
    """``set_max_iter(1)``: OSQP stops at one ADMM iteration; the step falls back (SHIFTED plan
    while one is stored, else the LQR law) with reason SOLVER_STATUS, as the Python step does."""
    py, gen, cfg = _pair(project)
    py.set_max_iter(1)
    gen.set_max_iter(1)
    dt = cfg.dt
    q = np.array(POSE0, dtype=float)
    seen = set()
    for k in range(40):
        a, b = py.step(q, k * dt), gen.step(q, k * dt)
        _same_outcome(a, b)
        assert _in_U(b.u, cfg) and b.solver_status == a.solver_status
        if b.fallback:
            assert b.fallback_reason == FallbackReason.SOLVER_STATUS
            assert b.solver_status == SolverStatus.MAX_ITER
            seen.add(b.fallback_source)
        v, w = b.u
        q = q + dt * np.array([v * np.cos(q[2]), v * np.sin(q[2]), w])
    assert FallbackSource.LQR_LAW in seen  # the first step has no plan to shift
    with pytest.raises(InputError):
        gen.set_max_iter(0)


def test_fixed_rate_loop_around_the_c_step_counts_every_outcome_and_never_dies(project):
    py, gen, cfg = _pair(project)
    bad = {5: [np.nan, 0.0, 0.0], 9: [0.0, np.inf, 0.0], 13: [0.0, 0.0, np.nan]}
    jumps = {20: np.array([2.0, 0.0, 0.0]), 30: np.array([0.0, 0.0, 2 * np.pi])}

    def measurement(k, t, pose):
        if k in bad:
            return np.array(bad[k])
        return pose + jumps[k] if k in jumps else pose

    res = FixedRateLoop(gen, measurement=measurement).run(POSE0, steps=50)
    ref = FixedRateLoop(py, measurement=measurement).run(POSE0, steps=50)
    names = res.outcome_names()
    assert [names[k] for k in bad] == ["bad_measurement"] * 3
    assert res.events["bad_measurement"] == 3
    assert names[30] == "ok"  # the 2 pi heading jump is the same pose
    assert names == ref.outcome_names()
    assert res.events == ref.events
    assert input_violation(res.command, cfg.v_max, cfg.w_max) == 0.0
    assert np.all(np.isfinite(res.command))
    np.testing.assert_allclose(res.command, ref.command, rtol=0, atol=ATOL)
    # Capped at one iteration for the whole run (whatever cap the loop asks for): solver
    # failures, counted, never a crash, still in U.
    one = load(project[1], cfg, REF)
    real_cap = one.set_max_iter
    one.set_max_iter = lambda n: real_cap(1)
    out = FixedRateLoop(one, measurement=measurement).run(POSE0, steps=50)
    assert out.events["bad_measurement"] == 3
    assert out.events["ok"] + out.events["bad_measurement"] < 50
    assert sum(out.events.get(f"fallback_{s}", 0) for s in ("shifted", "lqr_law")) > 0
    assert input_violation(out.command, cfg.v_max, cfg.w_max) == 0.0
    assert np.all(np.isfinite(out.command))


# ---------------------------------------------------------------- the binding's own checks
def test_every_reported_field_of_the_c_step_equals_python_in_a_closed_loop(project):
    """Status, iterations, slack, terminal flags, cost, error and plan of every step (the
    certified set gets imposed in this run) are those of the Python step."""
    py, gen, cfg = _pair(project)
    q = np.array(POSE0, dtype=float)
    imposed = 0
    for k in range(60):
        a, b = py.step(q, k * cfg.dt), gen.step(q, k * cfg.dt)
        _same_outcome(a, b)
        assert (b.status, b.status_val, b.solver_status) == (
            a.status,
            a.status_val,
            a.solver_status,
        )
        assert b.iterations == a.iterations
        assert b.terminal_certified is a.terminal_certified
        assert b.terminal_imposed is a.terminal_imposed
        assert b.terminal == ("certified_set" if a.terminal_certified else "uncertified")
        assert b.slack_active is a.slack_active
        assert b.slack_max == pytest.approx(a.slack_max, abs=1e-9)
        assert b.cost == pytest.approx(a.cost, rel=1e-6, abs=1e-9)
        np.testing.assert_allclose(b.error, a.error, rtol=0, atol=1e-15)
        np.testing.assert_allclose(b.predicted_inputs, a.predicted_inputs, rtol=0, atol=ATOL)
        np.testing.assert_allclose(b.predicted_states, a.predicted_states, rtol=0, atol=ATOL)
        imposed += a.terminal_imposed
        v, w = b.u
        q = q + cfg.dt * np.array([v * np.cos(q[2]), v * np.sin(q[2]), w])
    assert imposed > 0


@pytest.mark.parametrize("bad", [0, -3, 2.0, "abc", None, True])
def test_set_max_iter_refuses_what_the_python_controller_refuses(project, bad):
    py, gen, _ = _pair(project)
    with pytest.raises(InputError) as e_py:
        py.set_max_iter(bad)
    with pytest.raises(InputError) as e_gen:
        gen.set_max_iter(bad)
    assert str(e_gen.value) == str(e_py.value)


@pytest.mark.parametrize(
    "bad",
    [np.zeros(2), np.zeros((1, 3)), np.zeros(4), np.array(["a", "b", "c"])],
    ids=["short", "2-d", "long", "text"],
)
def test_a_malformed_array_pose_is_refused_as_in_python(project, bad):
    py, gen, _ = _pair(project)
    with pytest.raises(InputError) as e_py:
        py.step(bad, 0.0)
    with pytest.raises(InputError) as e_gen:
        gen.step(bad, 0.0)
    assert str(e_gen.value) == str(e_py.value)


def test_fallback_command_without_a_pose_is_python_s(project):
    py, gen, _ = _pair(project)
    for t in (0.0, 1.3):
        (u_py, s_py), (u_c, s_c) = py.fallback_command(t), gen.fallback_command(t)
        assert s_c == s_py == FallbackSource.FEEDFORWARD
        np.testing.assert_allclose(u_c, u_py, rtol=0, atol=1e-15)


def test_a_library_that_is_missing_or_of_another_config_is_refused(project, tmp_path):
    from qpmpc.codegen import CodegenError

    cfg, proj = project
    other = MPCConfig.from_terminal("lqr", horizon=cfg.horizon + 1)
    with pytest.raises(CodegenError, match=r"does not match the config \(N 8 vs 9"):
        load(proj, other, REF)
    unbuilt = generate(TrackingMPC(cfg, REF, prepare_terminal=False), tmp_path, prefix="nb")
    with pytest.raises(CodegenError, match="not built"):
        load(unbuilt, cfg, REF)


# ---------------------------------------------------------------- RTI in C under faults
@pytest.fixture(scope="module", params=[1, 3], ids=["rti", "rti-sqp3"])
def rti_project(request, tmp_path_factory):
    """Circle, certified set, N = 8, ``linearization="previous"`` with 1 or 3 QPs per step."""
    kw = dict(linearization="previous", sqp_iterations=request.param)
    cfg = MPCConfig.from_terminal("lqr", horizon=8, **kw)
    mpc = TrackingMPC(cfg, REF, prepare_terminal=False)
    proj = generate(mpc, tmp_path_factory.mktemp("rti"), prefix="rti", duration=20.0)
    build(proj)
    return cfg, proj, kw


def test_rti_in_c_follows_python_through_failures_gaps_and_jumps(rti_project):
    """Lockstep with the Python RTI controller over every path of the RTI step: warm steps
    around the shifted plan, failed solves (capped at one iteration) and the cold start with
    SQP iterations after them, a skipped sample (bad pose: the plan is two samples old), a 2 m
    teleport. Same commands, outcomes and OSQP iterations every step; every command in U."""
    cfg, proj, kw = rti_project
    rows = proj.manifest["terminal_rows"]
    py = TrackingMPC(cfg, REF, prepare_terminal=False, terminal_rows=rows)
    gen = load(proj, cfg, REF)
    dt = cfg.dt
    q = np.array(POSE0, dtype=float)
    kinds = set()
    for k in range(130):
        # The default cap (400) elsewhere. The teleport makes the imposed set unreachable: a
        # slack-active QP that OSQP does not finish (docs/terminal.md), so it runs to the cap.
        # Over 4000 such iterations the two OSQP builds' rounding differences (1e-17) grow to
        # 1e-7 in the iterate the next solve starts from, enough to move a termination check.
        cap = 1 if 20 <= k < 24 else 400
        py.set_max_iter(cap)
        gen.set_max_iter(cap)
        if k == 60:
            q = q + np.array([2.0, 0.0, 0.0])
        if k == 45:
            for ctl in (py, gen):
                with pytest.raises(InputError):
                    ctl.step((np.nan, 0.0, 0.0), k * dt)
            continue
        a, b = py.step(q, k * dt), gen.step(q, k * dt)
        _same_outcome(a, b)
        assert b.status_val == a.status_val
        if k <= 60:
            assert b.iterations == a.iterations
        else:
            # After the teleport's 4000 capped iterations the builds' iterates differ by ~1e-17
            # (above), which can move a termination test by one interval (measured with 4 slot
            # rows: 66 vs 72 iterations at k = 81, no cut round, the commands within ATOL).
            assert abs(b.iterations - a.iterations) <= cfg.solver.check_termination
        assert _in_U(b.u, cfg)
        if not a.fallback:
            assert b.cost == pytest.approx(a.cost, rel=1e-6, abs=1e-9)
        kinds.add(a.fallback_reason)
        if k == 60:
            jumped = np.hypot(*a.error[:2])
        v, w = b.u
        q = q + dt * np.array([v * np.cos(q[2]), v * np.sin(q[2]), w])
    assert FallbackReason.SOLVER_STATUS in kinds and None in kinds
    assert np.hypot(*a.error[:2]) < 0.5 * jumped  # recovering from the teleport


def test_the_step_iteration_budget_in_c_is_python_s_where_it_binds(rti_project):
    """Lockstep with the Python RTI controller under a step budget that binds: cold starts
    (reset) whose several QP solves the budget cuts, among them budgets one iteration past the
    first solve (the cut second solve fails the gate and the step keeps the first solve's
    plan), warm steps with budgets below and above their solve, and no budget. Same commands,
    plans, costs, outcomes and OSQP iterations at every step, and the warm steps after a kept
    iterate agree too (the next warm start is that iterate's)."""
    cfg, proj, kw = rti_project
    rows = proj.manifest["terminal_rows"]
    py = TrackingMPC(cfg, REF, prepare_terminal=False, terminal_rows=rows)
    gen = load(proj, cfg, REF)
    one = TrackingMPC(cfg.replace(cold_start_iterations=1), REF, prepare_terminal=False,
                      terminal_rows=rows)  # fmt: skip
    dt = cfg.dt
    q = np.array(POSE0, dtype=float)
    kept = 0
    budgets = [None, 40, 13, 7, 60]
    for k in range(90):
        cold = k % 15 == 0
        if cold:
            for ctl in (py, gen, one):
                ctl.reset()
            first = one.step(q, k * dt)
            budget = (first.iterations + 1, first.iterations + 5, 40, 12, None, 1)[k // 15]
        else:
            budget = budgets[k % len(budgets)]
        for ctl in (py, gen):
            ctl.set_step_iteration_budget(budget)
        a, b = py.step(q, k * dt), gen.step(q, k * dt)
        _same_outcome(a, b)
        assert b.iterations == a.iterations and b.status_val == a.status_val  # (no teleport)
        if budget is not None:
            assert a.iterations <= budget
        assert _in_U(b.u, cfg)
        if not a.fallback:
            assert b.cost == pytest.approx(a.cost, rel=1e-6, abs=1e-9)
            np.testing.assert_allclose(b.predicted_inputs, a.predicted_inputs, atol=ATOL)
        if cold and budget == first.iterations + 1 and not a.fallback:
            # The cut second solve gave way to the first: the one-solve step's plan.
            kept += 1
            np.testing.assert_allclose(b.u, first.u, atol=ATOL)
        v, w = b.u
        q = q + dt * np.array([v * np.cos(q[2]), v * np.sin(q[2]), w])
    assert kept == 1
    gen.set_step_iteration_budget(None)


@pytest.mark.parametrize("bad", [0, -3, 2.5, "10", True])
def test_a_bad_step_budget_is_refused_in_c_as_in_python(project, bad):
    _, gen, _ = _pair(project)
    with pytest.raises(InputError):
        gen.set_step_iteration_budget(bad)


# ---------------------------------------------------------------- soak of the C step
_SOAK = Path(__file__).resolve().parents[1] / "bench" / "soak.py"
SOAK_STEPS = 50_000
# Bounds as in test_soak.py (measured figures in docs/reliability.md): a 500-step traced
# window leaves a small constant; 1 MiB of RSS over the last three quarters (37 500 steps) is
# under 28 B/step, and the RSS includes the C library's workspace (loaded in this process).
SOAK_HEAP_BOUND = 10 * 1024
SOAK_RSS_BOUND = 1024 * 1024
SOAK_TWIN_RATIO_BOUND = 1.25
SOAK_TIME_RATIO_BOUND = 3.0


def test_soak_of_the_c_step_memory_and_step_time_do_not_grow(project):
    spec = importlib.util.spec_from_file_location("qpmpc_bench_soak_c", _SOAK)
    soak = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(soak)
    cfg, proj = project
    ctl, twin = load(proj, cfg, REF), load(proj, cfg, REF)
    r = soak.soak(ctl, POSE0, SOAK_STEPS, cfg.dt, window=500, twin=twin)
    assert r["max_violation"] <= 0.0 and r["fallbacks"] == 0
    assert max(abs(e) for e in r["final_error"]) < 1e-6
    assert r["heap_first"] < SOAK_HEAP_BOUND and r["heap_last"] < SOAK_HEAP_BOUND
    if r["rss"][0] == 0:
        pytest.skip("no /proc/self/statm: RSS not measured on this platform")
    assert r["rss_growth"] < SOAK_RSS_BOUND
    assert r["twin_ratio"] < SOAK_TWIN_RATIO_BOUND
    assert r["time_ratio"] < SOAK_TIME_RATIO_BOUND

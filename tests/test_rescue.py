"""The rescue solver: the QP OSQP holds, solved by Clarabel through qpsolvers, equals OSQP's own
tight solution (primal and duals), and it removes the fallbacks of the paper's reproduction mode,
where OSQP cannot finish QPs with an active terminal slack."""

import numpy as np
import pytest

from qpmpc import ConfigError, MPCConfig, SolverSettings, TrackingMPC, get_scenario, simulate

pytest.importorskip("qpsolvers")
pytest.importorskip("clarabel")

from qpmpc.mpc.rescue import RescueSolver  # noqa: E402


def test_rescue_solves_the_problem_osqp_holds():
    tight = SolverSettings(eps_abs=1e-10, eps_rel=1e-10, max_iter=100_000, polish=True)
    sc = get_scenario("circle")  # input bounds active on the first steps
    # The QP of the reference linearization (the tolerances below were measured on it).
    cfg = MPCConfig(**sc.config, solver=tight, linearization="reference")
    ctl = TrackingMPC(cfg, sc.reference())
    pose = np.array(sc.pose0)
    for k in range(3):  # a few steps so that the QP holds a real warm model
        r = ctl.step(pose, 0.1 * k)
    sol = ctl.qp.solve()  # OSQP on the QP of the last step
    alt = RescueSolver("clarabel").solve(ctl.qp)
    assert alt is not None and r.status == "solved"
    # Both solve a strongly convex QP to ~1e-8: the primal solutions agree to that order, the
    # duals (KKT multipliers, unique here: the active rows are independent) too.
    np.testing.assert_allclose(alt.x, sol.x, atol=1e-6)
    np.testing.assert_allclose(alt.y, sol.y, atol=1e-5)
    assert abs(alt.objective - sol.objective) <= 1e-7 * (1 + abs(sol.objective))
    assert alt.primal_residual < 1e-7


def test_rescue_removes_the_fallbacks_of_the_paper_mode():
    sc = get_scenario("paper-line")
    kw = {k: v for k, v in sc.config.items() if k not in ("terminal_set", "terminal_cost")}
    out = {}
    for rescue in (None, "clarabel"):
        cfg = MPCConfig.from_terminal("paper", **kw, solver=SolverSettings(rescue=rescue))
        run = simulate(TrackingMPC(cfg, sc.reference()), pose0=sc.pose0, duration=15.0)
        out[rescue] = run
        assert run.metrics["max_input_violation"] == 0.0
    assert out[None].metrics["fallbacks"] > 100  # OSQP alone: max_iter on slack-active QPs
    assert out["clarabel"].metrics["fallbacks"] == 0


def test_bad_rescue_settings_are_refused():
    with pytest.raises(ConfigError, match="rescue"):
        SolverSettings(rescue="")
    with pytest.raises(ConfigError, match="not installed"):
        TrackingMPC(
            MPCConfig(solver=SolverSettings(rescue="no-such-solver")),
            get_scenario("circle").reference(),
        )


def test_cli_rescue_flag(tmp_path, capsys):
    from qpmpc.cli.main import main

    out = tmp_path / "r.json"
    argv = ["simulate", "--scenario", "paper-line", "--terminal", "paper", "--duration", "3"]
    assert main([*argv, "--rescue", "clarabel", "--no-progress", "--json", str(out)]) == 0
    import json

    assert json.loads(out.read_text())["metrics"]["fallbacks"] == 0
    assert main([*argv, "--rescue", "no-such-solver", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("qpmpc: error:") and "not installed" in err and "\n" not in err


def test_codegen_refuses_a_horizon_too_large(tmp_path, capsys):
    from qpmpc.cli.main import main

    assert (
        main(["codegen", "--scenario", "circle", "--horizon", "100000", "--out", str(tmp_path)])
        == 2
    )
    assert "--horizon" in capsys.readouterr().err


def _capped_with_rescue(rescue_solve=None):
    sc = get_scenario("circle")
    ctl = TrackingMPC(
        MPCConfig(**sc.config, solver=SolverSettings(rescue="clarabel")), sc.reference()
    )
    ctl.set_max_iter(1)  # OSQP gives up (max_iter): the rescue is asked
    if rescue_solve is not None:
        ctl.rescue.solve = rescue_solve
    return ctl, np.array(sc.pose0)


def test_a_rescued_step_reports_osqps_iterations_and_outcome():
    ctl, pose = _capped_with_rescue()
    r = ctl.step(pose, 0.0)
    assert not r.fallback and r.iterations == 1  # OSQP's count, not the rescue's
    assert r.status == "solved (rescue: clarabel)"


@pytest.mark.parametrize("fault", ["none", "raises", "unusable"])
def test_a_failed_rescue_keeps_osqps_outcome_and_falls_back(fault):
    def rescue_solve(qp):
        if fault == "raises":
            raise RuntimeError("rescue crashed")
        if fault == "unusable":
            sol = qp.solve()
            sol.x = np.full_like(sol.x, np.nan)
            return sol
        return None

    ctl, pose = _capped_with_rescue(rescue_solve)
    r = ctl.step(pose, 0.0)
    assert r.fallback and r.fallback_reason == "solver_status"  # OSQP's reason
    assert r.status == "maximum iterations reached" and r.iterations == 1

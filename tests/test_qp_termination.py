"""The termination schedule (qpmpc.mpc.osqp_calls.TerminationSchedule): a test after
``first_check`` iterations, then every ``check_termination``, continues ADMM exactly (the same
iterate as one uninterrupted solve of as many iterations), respects the iteration cap, and finds
the warm starts that are optimal already; bad settings are refused."""

import numpy as np
import pytest

from qpmpc import ConstantTwist, MPCConfig, SolverSettings, TrackingMPC, simulate
from qpmpc.core.errors import ConfigError
from qpmpc.mpc.osqp_calls import TerminationSchedule
from qpmpc.mpc.qp import TrackingQP


def test_phases_of_the_schedule():
    assert TerminationSchedule(5, 0, 400).phases() == ((0, 0), (400, 5))
    assert TerminationSchedule(5, 1, 400).phases() == ((1, 1), (399, 5))
    assert TerminationSchedule(6, 2, 400).phases() == ((2, 2), (398, 6))
    # A cap at or below the first test: one plain solve.
    assert not TerminationSchedule(5, 1, 1).phased
    assert TerminationSchedule(5, 1, 1).phases() == ((0, 0), (1, 5))


def _loaded_controller(solver: SolverSettings, steps: int = 8) -> TrackingMPC:
    """A controller on the circle after ``steps`` steps (plan warm), linearized about the
    reference (one QP solve per step: the phases below are of that one solve)."""
    cfg = MPCConfig(solver=solver, linearization="reference")
    ctl = TrackingMPC(cfg, ConstantTwist(0.3, 0.3))
    q = np.array([-0.1, 0.05, 0.1])
    for k in range(steps):
        r = ctl.step(q, 0.1 * k)
        v, w = r.u
        q = q + 0.1 * np.array([v * np.cos(q[2]), v * np.sin(q[2]), w])
    ctl._q_next = q
    return ctl


@pytest.mark.parametrize("direct", [True, False])
def test_a_phased_solve_continues_admm_exactly(direct):
    """Two phases (a test after 1 iteration, then every 5) end on the very iterate that one
    uninterrupted solve of as many iterations reaches: OSQP keeps ``x, z, y`` between its
    solves and a test does not change the iterates (rho fixed). Two identical controllers,
    the same 40 steps (set imposed, matrices settled: the early test applies); then one step
    phased, the other plain with its only test at that iteration count (tolerance 1e-7, so
    that the first phase does not finish)."""
    solver = SolverSettings(
        adaptive_rho=False,
        eps_abs=1e-7,
        eps_rel=1e-7,
        max_iter=4000,
        check_termination=5,
        first_check=0,
    )
    A, B = _loaded_controller(solver, 40), _loaded_controller(solver, 40)
    for ctl in (A, B):
        if not direct:
            ctl.qp.direct = None
    np.testing.assert_array_equal(A.plan.warm[0], B.plan.warm[0])
    A.qp.schedule.first_check = 1
    A.qp.set_max_iter(4000)
    q, t = A._q_next, 4.0
    a = A.step(q, t)
    n = a.iterations
    assert n > 1 and (n - 1) % 5 == 0  # both phases ran
    B.qp.schedule.check_termination = n  # one test, at the cap
    B.qp.set_max_iter(n)
    B.qp.solver.update_settings(check_termination=n)
    b = B.step(q, t)
    assert b.iterations == n
    np.testing.assert_array_equal(A.plan.warm[0], B.plan.warm[0])
    np.testing.assert_array_equal(A.plan.warm[1], B.plan.warm[1])


def test_the_cap_holds_for_both_phases_and_the_iterations_add_up():
    ctl = _loaded_controller(SolverSettings(first_check=1, eps_abs=1e-12, eps_rel=1e-12))
    ctl.set_max_iter(7)
    r = ctl.step(ctl._q_next, 0.8)
    assert r.iterations == 7 and r.status == "maximum iterations reached"
    ctl.set_max_iter(1)  # at the first test: one plain solve
    r = ctl.step(ctl._q_next, 0.9)
    assert r.iterations == 1


def test_steady_state_warm_starts_finish_at_the_first_test():
    """On the circle with the set imposed, once the transient is over the shifted plan is the
    optimum to OSQP's tolerance: with the default schedule (a test after 1 iteration, then every
    6) most steps take one iteration, where OSQP's own cadence of the former default (every 5)
    takes 5 (measured: 57 % of the 600 steps, all but one of the last 300, at 1 iteration;
    mean 6.5 against 8.6; closed-loop cost -5e-8 relative)."""
    runs = {}
    for fc, solver in (
        (0, SolverSettings(check_termination=5, first_check=0)),
        (1, SolverSettings()),
    ):
        cfg = MPCConfig(solver=solver, linearization="reference")  # the measured figures'
        runs[fc] = simulate(
            TrackingMPC(cfg, ConstantTwist(0.3, 0.3)), pose0=(-0.3, -0.3, -0.5), duration=60.0
        )
    it0, it1 = runs[0].iterations, runs[1].iterations
    assert np.mean(it1[300:] == 1) > 0.5 and not np.any(it0 == 1)
    assert it1.mean() < 0.85 * it0.mean()
    assert runs[1].metrics["cost"] == pytest.approx(runs[0].metrics["cost"], rel=1e-6)


def test_a_first_check_at_or_above_the_interval_is_refused():
    with pytest.raises(ConfigError, match="first_check .5. must be below check_termination"):
        SolverSettings(first_check=5, check_termination=5)
    with pytest.raises(ConfigError, match="first_check must be an integer >= 0"):
        SolverSettings(first_check=-1)
    assert TrackingQP(5, 0.1, np.eye(3), np.eye(2), settings=SolverSettings()).schedule


@pytest.fixture(scope="module")
def closed_loops(references):
    """Default settings, the former cadence (every 5, no early test) and a tight solve (eps
    1e-9) of the same controller: closed loops with the certified set on figure8 and circle
    (60 s: steady state dominates, as in a long run) and the CSV reference (its 25 s)."""
    starts = {"circle": (-0.3, -0.3, -0.5), "figure8": (-0.2, 0.2, 0.3), "csv": (0.4, -0.1, 0.2)}
    durations = {"circle": 60.0, "figure8": 60.0, "csv": 24.0}
    settings = {
        "default": SolverSettings(),
        "former": SolverSettings(check_termination=5, first_check=0),
        "tight": SolverSettings(eps_abs=1e-9, eps_rel=1e-9, max_iter=20_000),
    }
    out = {}
    for name, pose0 in starts.items():
        for tag, s in settings.items():
            # The reference linearization: the schedule was chosen (and measured) on it.
            ctl = TrackingMPC(MPCConfig(solver=s, linearization="reference"), references[name])
            out[name, tag] = simulate(ctl, pose0=pose0, duration=durations[name])
    return out


@pytest.mark.parametrize("name", ["circle", "figure8", "csv"])
def test_the_default_schedule_keeps_the_closed_loop_and_takes_fewer_iterations(closed_loops, name):
    """The defaults (chosen by instruction count) change the closed loop by no more than OSQP's
    tolerance does: the cost equals the former cadence's within 1e-6 relative (measured <= 2e-7
    over 60 s runs; against the code before issue 17, OSQP's own scaling included, the same)
    and the tight solve's within 2e-6 (measured <= 1.1e-6: both eps-1e-5 cadences sit there),
    with fewer OSQP iterations on average and no fallback."""
    d, f, t = (closed_loops[name, k] for k in ("default", "former", "tight"))
    assert not (d.fallback.any() or f.fallback.any() or t.fallback.any())
    cost = d.metrics["cost"]
    assert cost == pytest.approx(f.metrics["cost"], rel=1e-6)
    assert cost == pytest.approx(t.metrics["cost"], rel=2e-6)
    assert d.iterations.mean() < f.iterations.mean()

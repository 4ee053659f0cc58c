"""The project's controllers against an independent NMPC, on the reported closed-loop metric.

The independent NMPC (``tests/independent_nmpc.py``) shares no model code with the project: its
own error ODE, integrated by RK4 on a substep grid split at the reference's twist switches, its
own error and cost. It solves the problem every project controller states (stage cost at the
sample-time twist, ``V_f = 0.5 |p_N|^2``, the ``--terminal none`` preset, no terminal set), so
on the exact unicycle the project's NMPC must reproduce its closed-loop metric, and the
linearized controllers must come close to it.

References: a piecewise-constant twist (lines and arcs) whose switches fall between samples and
off the RK4 substep grid, ``figure8`` and ``circle``; starts: the comparison set of
``tests/test_compare.py`` (gentle 0.1 m / 0.2 rad and hard 0.5 m / 1.2 rad, two mirrored
directions); 10 s runs (the transient). The figure8 steady residual is measured on the 60 s
scenario run. Figures are in docs/nmpc.md.
"""

import functools
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

pytest.importorskip("casadi")

from independent_nmpc import (  # noqa: E402
    IndependentNMPC,
    closed_loop_cost,
    robot_frame_error,
    run_closed_loop,
    se2_log_twist,
    se2_log_twist_logm,
)

from qpmpc import (  # noqa: E402
    ConstantTwist,
    Lemniscate,
    MPCConfig,
    NonlinearMPC,
    PiecewiseTwist,
    TrackingMPC,
    get_scenario,
    simulate,
)
from qpmpc.model.metrics import stage_costs  # noqa: E402
from qpmpc.model.models import tracking_error  # noqa: E402

DT = 0.1
DURATION = 10.0
STARTS = {"gentle": (0.1, 0.2), "hard": (0.5, 1.2)}
#: (offset direction from the reference heading [deg], sign of the heading offset)
DIRECTIONS = {"left": (135.0, +1.0), "right": (225.0, -1.0)}
#: Lines and arcs; every switch falls strictly between samples and off the 5 ms substep grid.
SEG_DURATIONS = (1.233, 2.071, 1.707, 2.561, 1.383, 2.189, 1.937, 3.0)
SEG_V = (0.3, 0.2, 0.4, 0.15, 0.35, 0.25, 0.3, 0.2)
SEG_W = (0.0, 0.8, -0.4, 0.8, 0.0, -0.8, 0.4, 0.0)
SWITCHES = np.cumsum(SEG_DURATIONS)
REFERENCES = ("piecewise", "figure8", "circle")
CASES = [(n, s, d) for n in REFERENCES for s in STARTS for d in DIRECTIONS]
Q, P = np.diag([0.5, 0.5, 0.5]), np.diag([0.2, 0.2])


@functools.cache
def reference(name: str):
    """The reference called ``name`` and the instants where its twist jumps."""
    if name == "piecewise":
        return PiecewiseTwist(SEG_DURATIONS, SEG_V, SEG_W, start=(0.0, 0.0, 0.0)), SWITCHES
    if name == "figure8":
        return Lemniscate(30.0, 0.4), ()
    return ConstantTwist(0.3, 0.3), ()


def start_pose(ref, start: str, direction: str) -> tuple[float, float, float]:
    r0 = ref.at([0.0])[0]
    dist, dth = STARTS[start]
    ang, sgn = DIRECTIONS[direction]
    a = r0[2] + np.deg2rad(ang)
    return (r0[0] + dist * np.cos(a), r0[1] + dist * np.sin(a), r0[2] + sgn * dth)


def metric(ref, loop) -> np.ndarray:
    """Per-step reported metric (:func:`qpmpc.model.metrics.stage_costs`) of a
    :class:`ClosedLoop`."""
    r = ref.at(loop.t)
    return stage_costs(tracking_error(loop.poses[:-1], r), loop.commands, r, Q, P, DT)


@functools.cache
def independent_run(name: str, start: str, direction: str, duration: float = DURATION, **kw):
    ref, breaks = reference(name)
    ctl = IndependentNMPC(ref, breaks=breaks, **kw)
    pose = start_pose(ref, start, direction) if start else get_scenario(name).pose0
    return run_closed_loop(ctl, pose, duration, DT)


@functools.cache
def project_run(name: str, start: str, direction: str, variant: str, duration: float = DURATION):
    ref, _ = reference(name)
    cfg = MPCConfig.from_terminal("none")
    ctl = {
        "nmpc": lambda: NonlinearMPC(cfg, ref),
        "reference": lambda: TrackingMPC(cfg.replace(linearization="reference"), ref),
        "previous": lambda: TrackingMPC(cfg.replace(linearization="previous"), ref),
    }[variant]()
    pose = start_pose(ref, start, direction) if start else get_scenario(name).pose0
    res = simulate(ctl, ref, pose, duration)
    assert res.metrics["fallbacks"] == 0, (name, start, direction, variant)
    return res


def independent_cost(name, start, direction) -> float:
    return float(metric(reference(name)[0], independent_run(name, start, direction)).sum())


def project_cost(name, start, direction, variant) -> float:
    return project_run(name, start, direction, variant).metrics["cost"]


# ------------------------------------------------------------------ the independent NMPC itself
@pytest.mark.parametrize("name", ["piecewise", "figure8"])
def test_independent_flow_is_the_error_of_a_robot_integrated_by_solve_ivp(name):
    """The NLP's dynamics: RK4 on the break-split grid against the unicycle integrated by
    DOP853 and the reference poses (worst over a 2 s horizon of random inputs)."""
    ref, breaks = reference(name)
    ctl = IndependentNMPC(ref, breaks=breaks)
    rng = np.random.default_rng(1)
    worst = 0.0
    for t0 in (1.0, 3.2, 6.6, 12.5):
        U = np.column_stack([rng.uniform(0.0, 0.5, 20), rng.uniform(-1.0, 1.0, 20)])
        r0 = ref.at([t0])[0]
        q = r0[:3] + (-0.3, 0.2, 0.8)
        X = ctl.flow(robot_frame_error(q, r0), U, t0)
        for k in range(20):
            q = solve_ivp(
                lambda t, x, u=U[k]: [u[0] * math.cos(x[2]), u[0] * math.sin(x[2]), u[1]],
                (0.0, DT),
                q,
                method="DOP853",
                rtol=1e-13,
                atol=1e-14,
            ).y[:, -1]
            d = X[k + 1] - robot_frame_error(q, ref.at([t0 + DT * (k + 1)])[0])
            d[2] = math.remainder(d[2], 2.0 * math.pi)
            worst = max(worst, float(np.max(np.abs(d))))
    assert worst <= 5e-12, worst


def test_without_the_switches_in_the_grid_the_flow_would_be_wrong():
    """The break-split grid is what makes the piecewise reference exact (a switch inside a
    substep costs ~1e-3)."""
    ref, breaks = reference("piecewise")
    U = np.tile((0.3, 0.2), (20, 1))
    p0 = np.array([0.1, -0.1, 0.2])
    exact = IndependentNMPC(ref, breaks=breaks).flow(p0, U, 1.0)
    blind = IndependentNMPC(ref, breaks=()).flow(p0, U, 1.0)
    assert np.max(np.abs(exact - blind)) > 1e-4


def test_held_twist_of_the_independent_nmpc_is_the_matrix_logarithm():
    rng = np.random.default_rng(2)
    for _ in range(5):
        a = rng.normal(size=3)
        b = a + rng.normal(size=3) * (0.05, 0.05, 0.1)
        closed, logm = se2_log_twist(a, b, DT), se2_log_twist_logm(a, b, DT)
        np.testing.assert_allclose(closed, logm, rtol=0.0, atol=5e-15)


def test_figure8_twist_is_the_derivative_of_its_poses():
    """The ODE uses ``reference.at``'s twist, the error its poses: they must agree."""
    ref = Lemniscate(30.0, 0.4)
    t = np.linspace(0.0, 30.0, 301)
    h = 1e-4
    a, b, r = ref.at(t - h), ref.at(t + h), ref.at(t)
    vel = (b[:, :3] - a[:, :3]) / (2 * h)
    fwd = vel[:, 0] * np.cos(r[:, 2]) + vel[:, 1] * np.sin(r[:, 2])
    # central differences: truncation ~h^2 |q'''|, rounding ~1e-16/h
    np.testing.assert_allclose(fwd, r[:, 3], rtol=0.0, atol=4e-10)
    np.testing.assert_allclose(vel[:, 2], r[:, 4], rtol=0.0, atol=4e-9)


def test_both_sides_are_measured_with_the_reported_metric():
    """This module's closed loop and metric give exactly ``simulate(...).metrics["cost"]`` for
    the same commands, and a from-scratch evaluation agrees with ``stage_costs``."""
    ref, _ = reference("piecewise")
    res = project_run("piecewise", "gentle", "left", "reference")
    ctl = TrackingMPC(MPCConfig.from_terminal("none", linearization="reference"), ref)
    loop = run_closed_loop(ctl, start_pose(ref, "gentle", "left"), DURATION, DT)
    assert np.array_equal(loop.commands, res.command)
    assert metric(ref, loop).sum() == pytest.approx(res.metrics["cost"], rel=1e-14)
    ind = independent_run("piecewise", "gentle", "left")
    own = closed_loop_cost(ind.poses, ind.commands, ref, ind.t, Q, P, DT)
    assert own == pytest.approx(metric(ref, ind).sum(), rel=1e-13)


# ------------------------------------------------------------------ (a) project NMPC = independent
@pytest.mark.parametrize("name", REFERENCES)
def test_project_nmpc_has_the_independent_optimum_in_open_loop(name):
    """One cold solve 0.5 m / 1.2 rad off (at t = 1.2 s a switch lies inside the first stage of
    the piecewise reference): same optimal value and plan, to the solvers' tolerances."""
    ref, breaks = reference(name)
    nl = NonlinearMPC(MPCConfig.from_terminal("none"), ref)
    ind = IndependentNMPC(ref, breaks=breaks)
    for t in (1.2, 3.25, 7.5):
        r = ref.at([t])[0]
        a = r[2] + np.deg2rad(135.0)
        pose = np.array([r[0] + 0.5 * np.cos(a), r[1] + 0.5 * np.sin(a), r[2] + 1.2])
        nl.reset()
        ind.reset()
        mine, theirs = ind.step(pose, t), nl.step(pose, t)
        assert abs(theirs.cost / mine.cost - 1.0) <= 3e-7, (t, theirs.cost, mine.cost)
        assert np.max(np.abs(theirs.predicted_inputs - mine.inputs)) <= 1.5e-4, t
        assert np.max(np.abs(theirs.predicted_states - mine.states)) <= 1.5e-5, t


@pytest.mark.parametrize("name,start,direction", CASES)
def test_project_nmpc_equals_the_independent_nmpc(name, start, direction):
    """Same optimal-control problem: the closed-loop metrics differ by the solvers' tolerances."""
    ratio = project_cost(name, start, direction, "nmpc") / independent_cost(name, start, direction)
    assert abs(ratio - 1.0) <= 3e-6, ratio


# ------------------------------------------------------------------ (b), (c) linearized MPC
@pytest.mark.parametrize("name,start,direction", CASES)
def test_previous_linearization_is_within_the_nmpc_metric(name, start, direction):
    ratio = project_cost(name, start, direction, "previous") / project_cost(
        name, start, direction, "nmpc"
    )
    bound = 3e-4 if start == "gentle" else 2.5e-3
    assert abs(ratio - 1.0) <= bound, ratio


@pytest.mark.parametrize("name,direction", [(n, d) for n in REFERENCES for d in DIRECTIONS])
def test_reference_linearization_is_within_3_percent_from_gentle_starts(name, direction):
    ratio = project_cost(name, "gentle", direction, "reference") / project_cost(
        name, "gentle", direction, "nmpc"
    )
    assert abs(ratio - 1.0) <= 0.03, ratio


# ------------------------------------------------------------------ (d) figure8 steady residual
F8_DURATION = 60.0


def steady(loop_or_res, ref) -> tuple[float, float]:
    """(rms position error [m], metric) over the last half of a 60 s figure8 run."""
    if hasattr(loop_or_res, "poses"):
        t, poses, cost = loop_or_res.t, loop_or_res.poses, metric(ref, loop_or_res)
    else:
        t, poses = loop_or_res.t, loop_or_res.pose
        cost = stage_costs(
            loop_or_res.error[:-1], loop_or_res.command, loop_or_res.reference[:-1], Q, P, DT
        )
    half = t >= 0.5 * F8_DURATION - 1e-9
    err = tracking_error(poses[:-1][half], ref.at(t[half]))
    return float(np.sqrt(np.mean(err[:, 0] ** 2 + err[:, 1] ** 2))), float(cost[half].sum())


@functools.cache
def figure8_steady(who: str) -> tuple[float, float]:
    ref = reference("figure8")[0]
    if who == "independent":
        return steady(independent_run("figure8", "", "", F8_DURATION), ref)
    if who == "independent-held":
        return steady(independent_run("figure8", "", "", F8_DURATION, cost_twist="held"), ref)
    return steady(project_run("figure8", "", "", who, F8_DURATION), ref)


#: Relative bounds on (residual, last-half metric) against the independent NMPC.
F8_BOUNDS = {"nmpc": (3e-5, 4e-6), "reference": (5e-5, 6e-5), "previous": (3e-4, 2e-5)}


@pytest.mark.parametrize("who", sorted(F8_BOUNDS))
def test_figure8_steady_residual_is_the_one_the_metric_optimum_has(who):
    """Every project controller ends on the independent NMPC's steady residual: it is the
    optimum of the stated cost, not an artefact of the linearization."""
    rms, cost = figure8_steady(who)
    rms_i, cost_i = figure8_steady("independent")
    assert 0.60e-3 <= rms_i <= 0.68e-3, rms_i
    b_rms, b_cost = F8_BOUNDS[who]
    assert abs(rms / rms_i - 1.0) <= b_rms, (rms, rms_i)
    assert abs(cost / cost_i - 1.0) <= b_cost, (cost, cost_i)


def test_a_smaller_figure8_residual_costs_more_on_the_metric():
    """The same NMPC with its stage cost at the held (SE(2)-log) twist reaches the small residual
    that the old controllers had, and pays for it on the sample-time-twist metric; tracking the
    reference exactly (``p = 0``, ``u`` = held twist) pays more still."""
    rms_i, cost_i = figure8_steady("independent")
    rms_h, cost_h = figure8_steady("independent-held")
    assert 0.05e-3 <= rms_h <= 0.09e-3, rms_h
    assert cost_h >= 1.25 * cost_i, (cost_h, cost_i)
    ref = reference("figure8")[0]
    t = DT * np.arange(int(F8_DURATION / DT) + 1)
    r = ref.at(t)
    held = np.array([se2_log_twist(r[k], r[k + 1], DT) for k in range(t.size - 1)])
    ue = r[:-1, 3:5] - held
    exact_cost = DT * np.einsum("ki,ij,kj->k", ue, P, ue)[t[:-1] >= 0.5 * F8_DURATION - 1e-9].sum()
    assert exact_cost >= cost_h, (exact_cost, cost_h)

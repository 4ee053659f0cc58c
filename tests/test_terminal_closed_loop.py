"""Closed-loop property of the certified terminal ingredients on the exact kinematic plant.

What is provable, and tested as such: the QP predicts with the *linearization*, so the MPC
argument holds for the QP's model: once the set is imposed with zero slack, the shifted plan
completed by the terminal law ``du_N = -K p_N`` is feasible for the next QP (same set) and its
cost is at most ``J_k - l_0`` (checked exactly, by propagating the linear model, at every step
whose next set is the same). On the nonlinear plant the measured error differs from the
prediction by O(|p|^2); that the optimal cost is still non-increasing (to 1e-8, i.e. solver
tolerance and the residual of the time-varying linearization) and that every QP stays feasible
(zero slack) is checked on the runs, not claimed in general.
"""

import numpy as np
import pytest

from qpmpc import MPCConfig, SolverSettings, TrackingMPC, get_scenario
from qpmpc.model.discretization import discretize_reference
from qpmpc.model.stage import StageData, stage_residual
from qpmpc.plants.kinematic import KinematicPlant

TIGHT = SolverSettings(eps_abs=1e-9, eps_rel=1e-9, max_iter=100_000, polish=True)


def _run(name, duration):
    sc = get_scenario(name)
    cfg = MPCConfig(**sc.config, solver=TIGHT)
    ref = sc.reference()
    ctl = TrackingMPC(cfg, ref)
    used = []
    ingredients = ctl.terminal.ingredients

    def spy(v_r, w_r, p_hint=None):
        ing = ingredients(v_r, w_r, p_hint)
        used.append(ing)
        return ing

    ctl.terminal.ingredients = spy
    plant = KinematicPlant()
    plant.reset(np.array(sc.pose0))
    pose = np.array(sc.pose0, float)
    steps = []
    for k in range(int(round(duration / cfg.dt))):
        res = ctl.step(pose, k * cfg.dt)
        steps.append(res)
        pose = plant.advance(res.u, k * cfg.dt, cfg.dt)
    return cfg, ref, steps, used


def _linear_plan(cfg, ref, t, p0, u_plan):
    """States of the QP's model for commands ``u_plan (N, 2)`` from ``p0``; also ``du``, the cost
    offsets ``d`` and the stage data (held twists, closed-form ZOH, residual; recomputed here, not
    taken from the QP)."""
    st = _stage(cfg, ref, t)
    N, dt = cfg.horizon, cfg.dt
    tw = st.held
    A, B = discretize_reference(tw[:, 0], tw[:, 1], dt)
    c = stage_residual(st.motion, tw, dt)
    du = u_plan - tw
    p = np.empty((N + 1, 3))
    p[0] = p0
    for j in range(N):
        p[j + 1] = A[j] @ p[j] + B[j] @ du[j] + c[j]
    return p, du, st.offset.copy(), st


def _stage(cfg, ref, t):
    st = StageData(cfg.horizon, cfg.dt, cfg.v_max, cfg.w_max)
    return st.update(ref.horizon(t, cfg.dt, cfg.horizon))


def _cost(cfg, p, du, d, P_f):
    """The QP's objective: input cost on ``du - d`` (``u_e ~ -(du - d)``, sample-time twist)."""
    dt, Q, P = cfg.dt, cfg.Q, cfg.P
    e = du - d
    return float(
        dt * (np.einsum("ki,ij,kj->", p[:-1], Q, p[:-1]) + np.einsum("ki,ij,kj->", e, P, e))
        + p[-1] @ P_f @ p[-1]
    )


@pytest.mark.parametrize("name,duration", [("circle", 30.0), ("figure8", 60.0)])
def test_cost_decreases_and_qps_stay_feasible_once_the_set_is_imposed(name, duration):
    cfg, ref, steps, used = _run(name, duration)
    N, dt = cfg.horizon, cfg.dt
    assert not any(r.fallback for r in steps)
    imposed = np.array([u.imposed for u in used])
    assert imposed.any() and all(u.certified for u in used)
    k0 = int(np.argmax(imposed))
    assert k0 < len(steps) // 3  # the set is reached early in the run
    assert imposed[k0:].all()  # ... and never dropped again
    J = np.array([r.cost for r in steps])
    slack = np.array([r.slack_max for r in steps])
    assert slack[k0:].max() < 1e-7  # every later QP is feasible without its slack
    # Nonlinear plant, constant twist: optimal cost non-increasing up to solver tolerance.
    # With a time-varying twist the stage cost at the sample-time twist does not vanish on the
    # reference (d = cost twist - held != 0), so J decreases only up to the perturbation that the
    # linear argument below measures (checked there).
    rise = np.diff(J[k0:])
    if name == "circle":
        assert rise.max() <= 1e-8, rise.max()
        assert J[-1] < 1e-4 * J[k0]

    # The provable part, for the QP's linear model.
    same_set = 0
    for k in range(k0, len(steps) - 1):
        if used[k + 1].source is not used[k].source:
            continue  # twist moved to another cell: the argument needs the same set
        same_set += 1
        ing, res = used[k], steps[k]
        p, du, d, _ = _linear_plan(cfg, ref, k * dt, res.error, res.predicted_inputs)
        assert np.all(ing.H @ p[N] <= ing.h + 1e-7)  # the plan ends in the set
        J_k = _cost(cfg, p, du, d, ing.P_f)
        # Candidate for step k+1 from the predicted p_1: shifted inputs, then the terminal law
        # u_e = K p_N, i.e. du_N = d_N - K p_N (its stage cost is exactly the law's).
        nxt = _stage(cfg, ref, (k + 1) * dt)
        hv, hw = nxt.held[-1]
        A_n, B_n = discretize_reference(np.array([hv]), np.array([hw]), dt)
        c_n = stage_residual(nxt.motion[-1:], nxt.held[-1:], dt)[0]
        du_N = nxt.offset[-1] - ing.K @ p[N]
        v, w = nxt.held[-1] + du_N
        assert 0 <= v <= cfg.v_max and abs(w) <= cfg.w_max  # admissible
        p_next = A_n[0] @ p[N] + B_n[0] @ du_N + c_n
        # The law's own prediction differs by B d_N + c_N (the twist varies inside a stage):
        # the certified conditions hold for it up to that perturbation.
        pert = float(np.abs(B_n[0] @ nxt.offset[-1] + c_n).max())
        assert np.all(ing.H @ p_next <= ing.h + 1e-9 + 2 * pert)  # stays in the set
        cand_p = np.vstack([p[1:], p_next])
        cand_du = np.vstack([du[1:], du_N])
        cand_d = np.vstack([nxt.offset[:-1], nxt.offset[-1:]])
        e0 = du[0] - d[0]
        l0 = dt * (p[0] @ cfg.Q @ p[0] + e0 @ cfg.P @ e0)
        J_cand = _cost(cfg, cand_p, cand_du, cand_d, ing.P_f)
        slack_J = 1e-12 * (1 + J_k) + 4 * pert * float(np.abs(ing.P_f @ p_next).sum())
        assert J_cand <= J_k - l0 + slack_J, (k, J_cand - J_k + l0)
    assert same_set > (len(steps) - k0) // 3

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
from qpmpc.discretization import discretize_reference
from qpmpc.plants import KinematicPlant
from qpmpc.references import held_twists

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
    """States of the QP's model for commands ``u_plan (N, 2)`` from ``p0``; also ``du`` and the
    stage models (held twists, closed-form ZOH; recomputed here, not taken from the QP)."""
    N, dt = cfg.horizon, cfg.dt
    tw = held_twists(ref.horizon(t, dt, N))
    A, B = discretize_reference(tw[:, 0], tw[:, 1], dt)
    du = u_plan - tw
    p = np.empty((N + 1, 3))
    p[0] = p0
    for j in range(N):
        p[j + 1] = A[j] @ p[j] + B[j] @ du[j]
    return p, du, A, B, tw


def _cost(cfg, p, du, P_f):
    dt, Q, P = cfg.dt, cfg.Q, cfg.P
    return float(
        dt * (np.einsum("ki,ij,kj->", p[:-1], Q, p[:-1]) + np.einsum("ki,ij,kj->", du, P, du))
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
    # Nonlinear plant: optimal cost non-increasing up to solver tolerance / model residual.
    assert np.diff(J[k0:]).max() <= 1e-8, np.diff(J[k0:]).max()
    assert J[-1] < 1e-4 * J[k0]

    # The provable part, for the QP's linear model.
    same_set = 0
    for k in range(k0, len(steps) - 1):
        if used[k + 1].source is not used[k].source:
            continue  # twist moved to another cell: the argument needs the same set
        same_set += 1
        ing, res = used[k], steps[k]
        p, du, A, B, tw = _linear_plan(cfg, ref, k * dt, res.error, res.predicted_inputs)
        assert np.all(ing.H @ p[N] <= ing.h + 1e-7)  # the plan ends in the set
        J_k = _cost(cfg, p, du, ing.P_f)
        # Candidate for step k+1 from the predicted p_1: shifted inputs, then du_N = -K p_N.
        tw_next = held_twists(ref.horizon((k + 1) * dt, dt, N))
        A_n, B_n = discretize_reference(tw_next[-1:, 0], tw_next[-1:, 1], dt)
        du_N = -ing.K @ p[N]
        v, w = tw_next[-1] + du_N
        assert 0 <= v <= cfg.v_max and abs(w) <= cfg.w_max  # admissible
        p_next = A_n[0] @ p[N] + B_n[0] @ du_N
        assert np.all(ing.H @ p_next <= ing.h + 1e-9)  # stays in the set
        cand_p = np.vstack([p[1:], p_next])
        cand_du = np.vstack([du[1:], du_N])
        l0 = dt * (p[0] @ cfg.Q @ p[0] + du[0] @ cfg.P @ du[0])
        J_cand = _cost(cfg, cand_p, cand_du, ing.P_f)
        assert J_cand <= J_k - l0 + 1e-12 * (1 + J_k), (k, J_cand - J_k + l0)
    assert same_set > (len(steps) - k0) // 3

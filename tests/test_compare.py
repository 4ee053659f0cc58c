"""Closed-loop comparison of the linearized MPC with the full NMPC.

Closed-loop cost is ``metrics["cost"]`` of :func:`qpmpc.simulate` (docs/design.md §2: applied
commands, exact ``u_e``). Ratios are taken to the CasADi NMPC on ``circle``, ``figure8`` and a CSV
reference, from gentle (0.1 m off, 0.2 rad turned) and hard (0.5 m off, 1.2 rad turned) starts, each
from two mirrored directions (behind-left turned left, behind-right turned right). 10 s runs: the
transient, where the controllers differ, is over after ~6 s. ``bench/bench_nmpc.py`` sweeps eight
directions and prints the table of docs/nmpc.md, where the measured ratios are; the bounds here are
a few times those. ``tests/test_compare_exact.py`` checks the NMPC itself against an independent
one.

Terminal options are pinned (the ``--terminal`` presets ``none``: the paper's ``V_f = 0.5|p|^2``,
and ``lqr-cost``: the LQR ``V_f``, both without a terminal set) so that these figures do not move
with the project default; NMPC and TrackingMPC always get the same terminal provider.
"""

import functools

import numpy as np
import pytest

from qpmpc import (
    MPCConfig,
    NonlinearMPC,
    TrackingMPC,
    simulate,
)

pytest.importorskip("casadi")

DURATION = 10.0
STARTS = {"gentle": (0.1, 0.2), "hard": (0.5, 1.2)}
#: (offset direction from the reference heading [deg], sign of the heading offset)
DIRECTIONS = {"left": (135.0, +1.0), "right": (225.0, -1.0)}


@pytest.fixture(scope="module")
def costs(references):
    """``costs(preset, name, start, direction) -> {"nmpc", "reference", "previous"}`` costs,
    computed once per case."""

    @functools.cache
    def run(preset, name, start, direction):
        cfg = MPCConfig.from_terminal(preset)
        ref = references[name]
        r0 = ref.at([0.0])[0]
        dist, dth = STARTS[start]
        ang, sgn = DIRECTIONS[direction]
        a = r0[2] + np.deg2rad(ang)
        pose = (r0[0] + dist * np.cos(a), r0[1] + dist * np.sin(a), r0[2] + sgn * dth)
        ctls = {
            "nmpc": NonlinearMPC(cfg, ref),
            "reference": TrackingMPC(cfg.replace(linearization="reference"), ref),
            "previous": TrackingMPC(cfg.replace(linearization="previous"), ref),
        }
        out = {}
        for key, ctl in ctls.items():
            res = simulate(ctl, ref, pose, DURATION)
            assert res.metrics["fallbacks"] == 0, (key, preset, name, start, direction)
            out[key] = res.metrics["cost"]
        return out

    return run


PRESETS = ("none", "lqr-cost")
CASES = [(t, n, d) for t in PRESETS for n in ("circle", "figure8", "csv") for d in DIRECTIONS]


@pytest.mark.parametrize("preset,name,direction", CASES)
def test_previous_linearization_is_within_a_quarter_percent_on_hard_starts(
    costs, preset, name, direction
):
    c = costs(preset, name, "hard", direction)
    ratio = c["previous"] / c["nmpc"]
    assert abs(ratio - 1.0) <= 2.5e-3, ratio


@pytest.mark.parametrize("preset,name,direction", CASES)
def test_previous_linearization_is_within_3e_4_on_gentle_starts(costs, preset, name, direction):
    c = costs(preset, name, "gentle", direction)
    ratio = c["previous"] / c["nmpc"]
    assert abs(ratio - 1.0) <= 3e-4, ratio


@pytest.mark.parametrize("preset,name,direction", CASES)
def test_reference_linearization_is_within_3_percent_on_gentle_starts(
    costs, preset, name, direction
):
    c = costs(preset, name, "gentle", direction)
    ratio = c["reference"] / c["nmpc"]
    assert abs(ratio - 1.0) <= 0.03, ratio


@pytest.mark.parametrize("preset,name,direction", CASES)
def test_hard_start_figure_for_the_reference_linearization(costs, preset, name, direction, capsys):
    """Reported, not bounded (it depends strongly on the direction; docs/nmpc.md). What must
    hold: re-linearizing is never worse than the plain linearization by more than noise."""
    c = costs(preset, name, "hard", direction)
    r_ref, r_prev = c["reference"] / c["nmpc"], c["previous"] / c["nmpc"]
    with capsys.disabled():
        print(
            f"\n  {preset:8s} {name:8s} hard/{direction:5s}: reference {r_ref:.4f}, "
            f"previous {r_prev:.4f}"
        )
    assert r_prev <= r_ref + 1e-3, (r_ref, r_prev)


def test_nmpc_is_at_least_as_good_as_the_linearized_mpc_in_open_loop(references):
    """Sanity of the comparison: at every sampled state the NMPC's optimal value of the *same*
    finite-horizon problem is <= the exact cost of the QP's plan rolled out through the exact map
    (the closed-loop ratio may dip below 1, the open-loop one may not)."""
    from qpmpc.model.models import rollout, tracking_error
    from qpmpc.model.stage import StageData
    from qpmpc.mpc.nmpc import trajectory_cost

    cfg = MPCConfig(terminal_cost="paper", terminal_set="none")
    ref = references["figure8"]
    # The reference-linearized QP (RTI's cold start converges to the NMPC's optimum, equal to
    # it within OSQP's tolerance, measured 2e-8 relative, not below it).
    nl = NonlinearMPC(cfg, ref)
    qp = TrackingMPC(cfg.replace(linearization="reference"), ref)
    for t in (0.0, 5.0, 11.0):
        r = ref.horizon(t, cfg.dt, cfg.horizon)
        a = r[0, 2] + np.deg2rad(135.0)
        pose = np.array([r[0, 0] + 0.5 * np.cos(a), r[0, 1] + 0.5 * np.sin(a), r[0, 2] + 1.2])
        nl.reset()
        qp.reset()
        a_nl, a_qp = nl.step(pose, t), qp.step(pose, t)
        st = StageData(cfg.horizon, cfg.dt, cfg.v_max, cfg.w_max).update(r)
        X = rollout(tracking_error(pose, r[0]), a_qp.predicted_inputs, st.motion, cfg.dt)
        J_qp = trajectory_cost(
            X, a_qp.predicted_inputs, st.cost_twist, cfg.Q, cfg.P, cfg.dt, 0.5 * np.eye(3)
        )
        assert a_nl.cost <= J_qp * (1 + 1e-9), (a_nl.cost, J_qp)

"""Stage data of the horizon (qpmpc/stage.py) against independent computations: homogeneous 3x3
matrices, the matrix exponential of the twist, and the unicycle integrated by solve_ivp."""

import math

import numpy as np
import pytest
import scipy.linalg
from scipy.integrate import solve_ivp

from qpmpc import Lemniscate, PiecewiseTwist
from qpmpc.model.stage import StageData, held_twists, log_twist, reference_motion, stage_residual
from qpmpc.mpc.linearization import ReferenceLinearization

DT = 0.1


def hom(q) -> np.ndarray:
    """Homogeneous 3x3 matrix of the pose ``q = (x, y, theta)``."""
    c, s = math.cos(q[2]), math.sin(q[2])
    return np.array([[c, -s, q[0]], [s, c, q[1]], [0.0, 0.0, 1.0]])


def pose_of(H: np.ndarray) -> np.ndarray:
    """``(x, y, theta)`` of a homogeneous matrix (heading in ``(-pi, pi]``)."""
    return np.array([H[0, 2], H[1, 2], math.atan2(H[1, 0], H[0, 0])])


def arc(v: float, w: float, tau: float) -> np.ndarray:
    """Homogeneous motion of a unicycle holding ``(v, w)`` for ``tau`` s (expm of the twist)."""
    return scipy.linalg.expm(tau * np.array([[0.0, -w, v], [w, 0.0, 0.0], [0.0, 0.0, 0.0]]))


def relative(ref_a, ref_b) -> np.ndarray:
    """Pose of ``ref_b`` in the frame of ``ref_a``."""
    return pose_of(np.linalg.solve(hom(ref_a), hom(ref_b)))


def test_reference_motion_is_the_relative_pose_of_homogeneous_matrices():
    rng = np.random.default_rng(3)
    N = 40
    ref = np.zeros((N + 1, 5))
    ref[:, :2] = rng.uniform(-20.0, 20.0, (N + 1, 2))
    # headings winding through several turns, steps up to 3 rad (inside the wrap of a sample)
    ref[:, 2] = np.cumsum(rng.uniform(-3.0, 3.0, N + 1)) + 7.0
    D = reference_motion(ref)
    expect = np.array([relative(ref[k], ref[k + 1]) for k in range(N)])
    np.testing.assert_allclose(D, expect, rtol=0.0, atol=3e-14)  # positions up to 40 m apart


@pytest.mark.parametrize(
    "v,w", [(0.3, 0.0), (0.3, 1e-9), (0.3, -1e-7), (0.4, 0.05), (0.2, -0.8), (0.5, 1.0)]
)
def test_log_twist_returns_the_twist_of_a_constant_twist_arc(v, w):
    motion = pose_of(arc(v, w, DT))[None, :]
    np.testing.assert_allclose(log_twist(motion, DT)[0], (v, w), rtol=0.0, atol=1e-15)


def test_log_twist_is_the_forward_and_angular_part_of_the_matrix_logarithm():
    rng = np.random.default_rng(5)
    motion = np.column_stack(
        [rng.uniform(0.0, 0.05, 20), rng.uniform(-0.01, 0.01, 20), rng.uniform(-0.1, 0.1, 20)]
    )
    expect = []
    for m in motion:
        xi = np.real(scipy.linalg.logm(hom(m))) / DT
        expect.append((xi[0, 2], xi[1, 0]))
    np.testing.assert_allclose(log_twist(motion, DT), expect, rtol=0.0, atol=3e-15)


# A line then an arc, switching 0.03 s after the sample at t = 1.2 s.
SWITCH = PiecewiseTwist((1.23, 5.0), (0.3, 0.2), (0.0, 0.8), start=(0.4, -0.3, 0.7))
T_K, TAU1 = 1.2, 0.03


def _switch_stage():
    ref = SWITCH.horizon(T_K, DT, 1)
    return ref, reference_motion(ref)


def test_reference_motion_over_a_switch_is_the_composed_arcs():
    ref, D = _switch_stage()
    expect = pose_of(arc(0.3, 0.0, TAU1) @ arc(0.2, 0.8, DT - TAU1))
    np.testing.assert_allclose(D[0], expect, rtol=0.0, atol=5e-16)


def test_held_twist_reproduces_the_heading_change_over_a_switch_and_the_mean_twist_does_not():
    ref, D = _switch_stage()
    dtheta = 0.0 * TAU1 + 0.8 * (DT - TAU1)
    held = held_twists(D, DT, 0.5, 1.0)
    assert abs(held[0, 1] * DT - dtheta) <= 2e-16
    mean_w = 0.5 * (ref[0, 4] + ref[1, 4])
    assert abs(mean_w * DT - dtheta) > 1e-2  # the mean of the end twists misses it by 0.016 rad


def test_held_twist_plus_residual_lands_on_the_next_reference_pose():
    ref, D = _switch_stage()
    held = held_twists(D, DT, 0.5, 1.0)
    c = stage_residual(D, held, DT)[0]
    assert np.max(np.abs(c)) > 1e-5  # the switch leaves a residual that no unicycle arc covers
    robot = hom(ref[0]) @ arc(held[0, 0], held[0, 1], DT)
    landed = pose_of(robot @ hom(c))
    np.testing.assert_allclose(landed, ref[1, :3], rtol=0.0, atol=5e-16)


def _robot_error(ref_k, ref_k1, u) -> np.ndarray:
    """Error ``R(theta)(q_r - q)`` of a robot that drives ``u`` for ``DT`` from ``ref_k``,
    measured against ``ref_k1``, the robot integrated by solve_ivp."""
    sol = solve_ivp(
        lambda t, q: [u[0] * math.cos(q[2]), u[0] * math.sin(q[2]), u[1]],
        (0.0, DT),
        ref_k[:3],
        method="DOP853",
        rtol=1e-13,
        atol=1e-14,
    )
    return relative(sol.y[:, -1], ref_k1)


def test_at_the_edge_of_U_the_held_twist_is_projected_and_the_residual_keeps_the_model_exact():
    # v at v_max while w switches: the log twist's forward part exceeds v_max.
    ref = PiecewiseTwist((1.015, 5.0), (0.5, 0.5), (-1.0, -0.6)).horizon(1.0, DT, 1)
    D = reference_motion(ref)
    assert log_twist(D, DT)[0, 0] > 0.5 + 1e-6
    stage = StageData(1, DT, 0.5, 1.0).update(ref)
    assert 0.0 <= stage.held[0, 0] <= 0.5 and abs(stage.held[0, 1]) <= 1.0
    mdl = ReferenceLinearization(1, DT, np.diag([0.2, 0.2])).linearize(stage)
    expect = _robot_error(ref[0], ref[1], stage.held[0])
    np.testing.assert_allclose(mdl.c[0], expect, rtol=0.0, atol=1e-15)


def test_on_figure8_the_linear_model_at_zero_deviation_is_the_exact_error():
    ref8 = Lemniscate(30.0, 0.4)
    N = 20
    for t in (0.0, 6.35, 13.1):
        ref = ref8.horizon(t, DT, N)
        stage = StageData(N, DT, 0.5, 1.0).update(ref)
        mdl = ReferenceLinearization(N, DT, np.diag([0.2, 0.2])).linearize(stage)
        zero = np.zeros(3)
        pred = mdl.A @ zero + mdl.B @ np.zeros(2) + mdl.c
        expect = np.array([_robot_error(ref[k], ref[k + 1], stage.held[k]) for k in range(N)])
        np.testing.assert_allclose(pred, expect, rtol=0.0, atol=2e-15)
        assert np.max(np.abs(expect)) > 1e-7  # the curvature varies: not a trivially zero residual


def test_reference_motion_wraps_headings_given_in_minus_pi_to_pi():
    """Headings as a sensor or ``atan2`` gives them, wrapped to ``(-pi, pi]``: a turn across
    ``+-pi`` is a step of almost ``2 pi`` in the samples, and the motion is still the small
    relative pose of the homogeneous matrices."""
    rng = np.random.default_rng(8)
    N = 60
    ref = np.zeros((N + 1, 5))
    ref[:, :2] = rng.uniform(-5.0, 5.0, (N + 1, 2))
    th = np.cumsum(rng.uniform(-3.0, 3.0, N + 1))
    ref[:, 2] = np.remainder(th + np.pi, 2 * np.pi) - np.pi
    assert np.max(np.abs(np.diff(ref[:, 2]))) > 4.0  # the wrap is needed
    out = np.empty((N, 3))
    D = reference_motion(ref, out=out)
    assert D is out
    expect = np.array([relative(ref[k], ref[k + 1]) for k in range(N)])
    np.testing.assert_allclose(D, expect, rtol=0.0, atol=3e-14)


def test_held_twists_project_both_bounds_and_the_plain_functions_fill_out():
    """``held_twists`` is :func:`log_twist` clipped to ``U`` on every side (backwards, too fast,
    turning too fast either way); ``out=`` is filled and returned; ``stage_residual`` computes
    its own trig factors when not given them."""
    v_max, w_max = 0.5, 1.0
    twists = [(-0.2, 0.3), (0.8, -0.4), (0.3, 1.6), (0.3, -1.7), (0.2, 0.5), (-0.1, -1.3)]
    motion = np.array([pose_of(arc(v, w, DT)) for v, w in twists])
    log = log_twist(motion, DT)
    np.testing.assert_allclose(log, twists, rtol=0.0, atol=1e-15)
    want = np.column_stack([np.clip(log[:, 0], 0.0, v_max), np.clip(log[:, 1], -w_max, w_max)])
    out = np.full((len(twists), 2), np.nan)
    held = held_twists(motion, DT, v_max, w_max, out=out)
    assert held is out
    np.testing.assert_array_equal(held, want)
    np.testing.assert_array_equal(held_twists(motion, DT, v_max, w_max), want)
    out3 = np.full((len(twists), 3), np.nan)
    res = stage_residual(motion, held, DT, out=out3)
    assert res is out3
    trig = (
        np.sin(held[:, 1] * DT) / (held[:, 1] * DT),
        (1 - np.cos(held[:, 1] * DT)) / (held[:, 1] * DT),
    )
    np.testing.assert_allclose(res, stage_residual(motion, held, DT, trig=trig), atol=1e-15)
    # Independent: the residual is the reference's next pose seen from where the held twist
    # drives the robot (the matrices of the arc).
    for k, (v, w) in enumerate(held):
        np.testing.assert_allclose(
            res[k], pose_of(np.linalg.solve(arc(v, w, DT), hom(motion[k]))), atol=1e-15
        )


def test_reused_dynamics_still_get_the_residual_of_the_new_motion():
    """Two windows whose held twists are the same after projection onto ``U`` (both drive
    backwards: ``v`` clipped to 0) but whose motions differ: ``A, B`` are reused, the affine
    term must be the new window's residual, not the previous one's."""
    N = 4
    lin = ReferenceLinearization(N, DT, np.diag([0.2, 0.2]))
    stage = StageData(N, DT, 0.5, 1.0)
    k = np.arange(N + 1.0)
    models = []
    for back in (0.01, 0.03):  # metres per sample, backwards along x
        ref = np.column_stack([-back * k, 0 * k, 0 * k, 0.1 + 0 * k, 0 * k])
        stage.update(ref)
        np.testing.assert_array_equal(stage.held, 0.0)
        mdl = lin.linearize(stage)
        np.testing.assert_allclose(
            mdl.c, stage_residual(stage.motion, stage.held, DT), rtol=0.0, atol=1e-15
        )
        np.testing.assert_allclose(mdl.c[:, 0], -back, rtol=1e-12)  # the robot frame's xe
        models.append((mdl.dynamics_changed, mdl.c.copy()))
    assert models[0][0] and not models[1][0]  # second window: A, B reused

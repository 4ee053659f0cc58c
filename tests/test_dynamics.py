"""The reduced robot model against independent computations.

* The constrained Euler–Lagrange equations of the full system (pose + both wheel angles, mass
  matrix built from the bodies' Jacobians, Christoffel symbols by finite differences, rolling and
  no-slip constraints through Lagrange multipliers) must give the same ``(v', w')``.
* Energy: ``Cbar`` does no work, so ``dE/dt = sigma . (Bbar tau - F - tau_d)`` with
  ``E = 0.5 sigma' Mbar sigma``; without friction, input and disturbance E is conserved.
* The scalar RK4 fast path must agree with scipy's adaptive integrator on the numpy model.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from qpmpc.core.errors import ConfigError
from qpmpc.plants.dynamics import (
    ConstantDisturbance,
    DiffDriveDynamics,
    NoDisturbance,
    RandomBoundedDisturbance,
    RobotParameters,
    SinusoidalDisturbance,
    make_disturbance,
)

FRICTIONLESS = RobotParameters(viscous=0.0, coulomb=0.0)


# ------------------------------------------------------------------ full Lagrangian (independent)
def _full_mass_matrix(p: RobotParameters, th: float) -> np.ndarray:
    """Mass matrix of q = (x, y, theta, phi_R, phi_L) from the kinetic energy of every body."""
    s, c = math.sin(th), math.cos(th)
    M = np.zeros((5, 5))
    # chassis: COM at (x + d c, y + d s)
    Jc = np.array([[1, 0, -p.d * s, 0, 0], [0, 1, p.d * c, 0, 0]], dtype=float)
    M += p.m_r * Jc.T @ Jc
    M[2, 2] += p.I_rz
    # wheels: right at (x + b s, y - b c), left at (x - b s, y + b c)
    for sign in (+1.0, -1.0):
        Jw = np.array([[1, 0, sign * p.b * c, 0, 0], [0, 1, sign * p.b * s, 0, 0]], dtype=float)
        M += p.m_w * Jw.T @ Jw
        M[2, 2] += p.I_wz
    M[3, 3] += p.I_wy
    M[4, 4] += p.I_wy
    return M


def _constraints(p: RobotParameters, th: float) -> np.ndarray:
    """A(q) q' = 0: no side slip, and each wheel rolls without slipping."""
    s, c = math.sin(th), math.cos(th)
    return np.array(
        [
            [-s, c, 0, 0, 0],
            [c, s, p.b, -p.r, 0],
            [c, s, -p.b, 0, -p.r],
        ]
    )


def _constrained_accel(p: RobotParameters, q: np.ndarray, qd: np.ndarray, tau: np.ndarray):
    """q'' of the constrained Euler–Lagrange system (multipliers solved for)."""
    th = q[2]
    h = 1e-6
    dM = (_full_mass_matrix(p, th + h) - _full_mass_matrix(p, th - h)) / (2 * h)  # dM/dtheta
    dMdq = np.zeros((5, 5, 5))
    dMdq[:, :, 2] = dM
    # c_i = sum_jk Gamma_ijk qd_j qd_k, Gamma_ijk = 0.5 (dM_ij/dq_k + dM_ik/dq_j - dM_jk/dq_i)
    gamma = 0.5 * (dMdq + dMdq.transpose(0, 2, 1) - dMdq.transpose(2, 0, 1))
    cvec = np.einsum("ijk,j,k->i", gamma, qd, qd)
    M = _full_mass_matrix(p, th)
    A = _constraints(p, th)
    dA = (_constraints(p, th + h) - _constraints(p, th - h)) / (2 * h) * qd[2]
    gen = np.zeros(5)
    gen[3], gen[4] = tau  # wheel torques act on the wheel angles
    K = np.block([[M, -A.T], [A, np.zeros((3, 3))]])
    sol = np.linalg.solve(K, np.concatenate([gen - cvec, -dA @ qd]))
    return sol[:5]


@pytest.mark.parametrize("seed", range(5))
def test_reduced_model_matches_constrained_lagrangian(seed):
    rng = np.random.default_rng(seed)
    p = FRICTIONLESS.with_changes(d=float(rng.uniform(0.0, 0.1)))
    dyn = DiffDriveDynamics(p)
    th = float(rng.uniform(-np.pi, np.pi))
    v, w = rng.uniform(-1, 1, 2)
    tau = rng.uniform(-1, 1, 2)
    qd = np.array([v * math.cos(th), v * math.sin(th), w, (v + p.b * w) / p.r, (v - p.b * w) / p.r])
    qdd = _constrained_accel(p, np.array([0.3, -0.2, th, 0.0, 0.0]), qd, tau)
    # v = x' cos(th) + y' sin(th) => v' = x'' c + y'' s + th' (-x' s + y' c); last term is 0.
    v_dot = qdd[0] * math.cos(th) + qdd[1] * math.sin(th)
    w_dot = qdd[2]
    expect = dyn.sigma_dot(np.array([v, w]), tau, 0.0)
    np.testing.assert_allclose([v_dot, w_dot], expect, rtol=1e-6, atol=1e-8)


def test_mass_matrix_is_the_projection_of_the_full_one():
    p = RobotParameters()
    S = np.array(
        [[1, 0], [0, 0], [0, 1], [1 / p.r, p.b / p.r], [1 / p.r, -p.b / p.r]], dtype=float
    )  # sigma -> q' at theta = 0
    np.testing.assert_allclose(
        S.T @ _full_mass_matrix(p, 0.0) @ S, p.mass_matrix(), rtol=1e-12, atol=1e-12
    )


# ------------------------------------------------------------------ energy
def _work_rhs(dyn: DiffDriveDynamics, torque):
    """Augmented ODE: state (5,), then the work of input, friction and disturbance."""

    def f(t, z):
        tau = torque(t)
        dz = dyn.rhs(z[:5], tau, t)
        sigma = z[3:5]
        power = (
            sigma @ (dyn.B @ tau) - sigma @ dyn.friction(sigma) - sigma @ dyn.disturbance.value(t)
        )
        return np.append(dz, power)

    return f


def test_energy_balance_with_friction_input_and_disturbance():
    dyn = DiffDriveDynamics(RobotParameters(), SinusoidalDisturbance((2.0, 0.5), omega=1.3))

    def torque(t):
        return np.array([0.3 * math.sin(2 * t), 0.2 * math.cos(3 * t) - 0.1])

    z0 = np.array([0, 0, 0.4, 0.2, -0.3, 0.0])
    sol = solve_ivp(_work_rhs(dyn, torque), (0, 5), z0, rtol=1e-10, atol=1e-12)
    zT = sol.y[:, -1]
    dE = dyn.kinetic_energy(zT[3:5]) - dyn.kinetic_energy(z0[3:5])
    # The change of kinetic energy equals the net work: the Coriolis term does none.
    assert dE == pytest.approx(zT[5], rel=1e-7, abs=1e-10)
    assert abs(zT[5]) > 1e-3  # the check is not vacuous


def test_friction_dissipates():
    dyn = DiffDriveDynamics(RobotParameters())
    sig = np.random.default_rng(3).uniform(-1, 1, (200, 2))
    assert np.all(np.einsum("ki,ki->k", sig, dyn.friction(sig)) >= 0)


def test_energy_conserved_without_friction_input_or_disturbance():
    dyn = DiffDriveDynamics(FRICTIONLESS.with_changes(d=0.08))
    z = [0.0, 0.0, 0.0, 0.3, 0.8]
    E0 = dyn.kinetic_energy(np.array(z[3:5]))
    h = 1e-3
    for k in range(10000):  # 10 s; the offset d keeps exchanging energy between v and w
        dyn.rk4_step(z, 0.0, 0.0, k * h, h)
    E1 = dyn.kinetic_energy(np.array(z[3:5]))
    assert abs(z[3] - 0.3) > 1e-3  # v did change
    assert E1 == pytest.approx(E0, rel=1e-9)


# ------------------------------------------------------------------ fast path
def test_scalar_rk4_matches_scipy_on_the_numpy_model():
    dyn = DiffDriveDynamics(RobotParameters(), SinusoidalDisturbance((2.0, 0.5), omega=0.7))
    h, n = 1e-3, 3000
    rng = np.random.default_rng(0)
    taus = rng.uniform(-0.5, 0.5, (n // 100, 2))  # torque held for 0.1 s blocks

    def tau_at(t):
        return taus[min(int(t / (100 * h)), len(taus) - 1)]

    z = [0.1, -0.2, 0.3, 0.05, -0.1]
    for k in range(n):
        tR, tL = tau_at(k * h + 1e-12)
        dyn.rk4_step(z, tR, tL, k * h, h)
    # scipy piecewise over the same blocks (no discontinuity inside an integration)
    y = np.array([0.1, -0.2, 0.3, 0.05, -0.1])
    for b in range(len(taus)):
        t0, t1 = b * 100 * h, (b + 1) * 100 * h
        sol = solve_ivp(
            lambda t, s, tb=taus[b]: dyn.rhs(s, tb, t), (t0, t1), y, rtol=1e-11, atol=1e-13
        )
        y = sol.y[:, -1]
    # RK4 at 1 ms has a local error ~h^5 * |f^(5)|; over 3 s the difference stays far below 1e-9.
    np.testing.assert_allclose(z, y, atol=1e-9)


def test_scalar_accel_equals_vectorized():
    dyn = DiffDriveDynamics(RobotParameters(), RandomBoundedDisturbance(seed=4))
    rng = np.random.default_rng(1)
    for _ in range(20):
        v, w = rng.uniform(-1, 1, 2)
        tR, tL = rng.uniform(-1, 1, 2)
        t = float(rng.uniform(0, 20))
        np.testing.assert_allclose(
            dyn._accel(v, w, tR, tL, t),
            dyn.sigma_dot([v, w], [tR, tL], t),
            rtol=1e-12,
            atol=1e-14,
        )


# ------------------------------------------------------------------ disturbances
def test_sinusoid_is_the_papers_signal():
    d = SinusoidalDisturbance((2.0, 0.5))
    t = np.linspace(0, 100, 11)
    np.testing.assert_allclose(d.value(t), np.outer(np.sin(0.1 * t), [2.0, 0.5]))
    assert d.pair(7.0) == pytest.approx((2 * math.sin(0.7), 0.5 * math.sin(0.7)))


def test_constant_and_none():
    assert ConstantDisturbance((1.0, -0.5)).value(np.zeros(3)).tolist() == [[1.0, -0.5]] * 3
    assert NoDisturbance().pair(3.0) == (0.0, 0.0)


def test_random_disturbance_is_bounded_continuous_and_seeded():
    d = RandomBoundedDisturbance((2.0, 0.5), interval=0.5, seed=7)
    t = np.linspace(0, 200, 200001)
    val = d.value(t)
    assert np.all(np.abs(val) <= np.array([2.0, 0.5]) + 1e-12)
    # Continuity: piecewise linear between knots in [-bound, bound]: |slope| <= 2 bound / interval.
    slope = np.max(np.abs(np.diff(val, axis=0)) / np.diff(t)[:, None], axis=0)
    assert np.all(slope <= 2 * np.array([2.0, 0.5]) / 0.5 + 1e-9)
    same = RandomBoundedDisturbance((2.0, 0.5), interval=0.5, seed=7)
    np.testing.assert_array_equal(same.value(t[::1000]), val[::1000])
    other = RandomBoundedDisturbance((2.0, 0.5), interval=0.5, seed=8)
    assert not np.allclose(other.value(t[::1000]), val[::1000])
    assert d.pair(123.45) == pytest.approx(tuple(d.value(123.45)))
    assert np.std(val[:, 0]) > 0.3  # it does move


def test_bad_parameters_raise():
    with pytest.raises(ConfigError, match="m_r"):
        RobotParameters(m_r=-1.0)
    with pytest.raises(ConfigError, match="r must"):
        RobotParameters(r=0.0)
    with pytest.raises(ConfigError, match="amplitude"):
        SinusoidalDisturbance((1.0, float("nan")))
    with pytest.raises(ConfigError, match="unknown disturbance"):
        make_disturbance("gust")
    with pytest.raises(ConfigError, match="bound"):
        RandomBoundedDisturbance((-1.0, 0.0))

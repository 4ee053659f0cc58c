"""Inner velocity loops alone, against the true dynamics, at 1 kHz (docs/design.md §6).

The command is a smooth velocity profile with a known derivative (the MPC's held commands are
tested through the cascade in ``test_cascade.py``); the robot starts at the first command, so
the "transient" is the integral of the sliding surface catching up with the unmodelled forces.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from qpmpc.core.errors import ConfigError
from qpmpc.plants.dynamics import (
    ConstantDisturbance,
    DiffDriveDynamics,
    NoDisturbance,
    RandomBoundedDisturbance,
    RobotParameters,
    SinusoidalDisturbance,
)
from qpmpc.plants.inner import ComputedTorquePD, NominalModel, SlidingModeInner, make_inner

PARAMS = RobotParameters()


def smooth_command(t: float) -> tuple[float, float, float, float]:
    """(v_c, w_c, v_c', w_c'): a slalom at 0.1-0.4 m/s, |w| <= 0.5 rad/s."""
    return (
        0.25 + 0.15 * math.sin(0.8 * t),
        0.5 * math.sin(0.6 * t),
        0.12 * math.cos(0.8 * t),
        0.3 * math.cos(0.6 * t),
    )


def run_inner(inner, dyn, duration, rate=1000.0, command=smooth_command, sigma0=None):
    """Run ``inner`` on ``dyn`` for ``duration`` s; returns errors ``(n, 2)`` and torques."""
    h = 1.0 / rate
    n = int(round(duration * rate))
    c0 = command(0.0)
    z = [0.0, 0.0, 0.0, *(c0[:2] if sigma0 is None else sigma0)]
    err = np.empty((n, 2))
    tau = np.empty((n, 2))
    inner.reset()
    for k in range(n):
        t = k * h
        vc, wc, dvc, dwc = command(t)
        err[k] = (z[3] - vc, z[4] - wc)
        tau[k] = inner.torque(z[3], z[4], vc, wc, dvc, dwc, h)
        dyn.rk4_step(z, tau[k, 0], tau[k, 1], t, h)
    return err, tau


MODEL_ERRORS = [(0.8, 1.2), (1.2, 0.8)]  # +-20 % on mass and inertia, opposite signs


@pytest.mark.parametrize("scales", MODEL_ERRORS)
@pytest.mark.parametrize(
    "disturbance",
    [
        SinusoidalDisturbance((2.0, 0.5)),
        SinusoidalDisturbance((2.0, 0.5), phase=math.pi / 2),
        ConstantDisturbance((2.0, 0.5)),
    ],
    ids=["paper-sin", "paper-cos", "constant"],
)
def test_sliding_mode_keeps_velocity_error_small_and_beats_pd(disturbance, scales):
    dyn = DiffDriveDynamics(PARAMS, disturbance)
    e_smc, tau = run_inner(make_inner("smc", PARAMS, *scales), dyn, 8.0)
    e_pd, _ = run_inner(make_inner("pd", PARAMS, *scales), dyn, 8.0)
    after = slice(2000, None)  # after the first 2 s
    smc = np.hypot(*e_smc[after].T).max()
    pd = np.hypot(*e_pd[after].T).max()
    # The boundary layer alone keeps |s| <= phi = 0.01; the integral of the sliding surface
    # removes the slowly varying lumped forces, measured 2.9-4.5e-4. Bound: phi / 10.
    assert smc <= 1e-3
    # Same linear part without the switching term: measured 59-118x larger. Require 20x.
    assert pd >= 20 * smc
    assert np.abs(tau).max() <= 1.5


@pytest.mark.parametrize("scales", MODEL_ERRORS)
def test_random_disturbance_bounded_error(scales):
    dyn = DiffDriveDynamics(PARAMS, RandomBoundedDisturbance((2.0, 0.5), interval=0.5, seed=1))
    e_smc, _ = run_inner(make_inner("smc", PARAMS, *scales), dyn, 6.0)
    e_pd, _ = run_inner(make_inner("pd", PARAMS, *scales), dyn, 6.0)
    smc = np.hypot(*e_smc[2000:].T).max()
    pd = np.hypot(*e_pd[2000:].T).max()
    # Knots every 0.5 s make the force change at up to 8 N/s, which the integral cannot follow;
    # the error stays inside the boundary layer (|s| <= phi = 0.01). Measured ~3e-3.
    assert smc <= 1e-2
    assert pd >= 10 * smc  # measured 36-41x


def test_perfect_model_follows_linear_theory():
    """With the exact model and no uncertainty, inside the boundary layer the closed loop is
    linear, and the integral, which integrates the error's deviation from the law's nominal
    response, stays at zero: a small command step ``Delta`` gives ``e(t) = -Delta
    e^{-(Lambda + k) t}``, ``k = (K_D + K_S/phi) / Mbar`` (no slow tail paying an integral back)."""
    p = RobotParameters(d=0.0, viscous=0.0, coulomb=0.0)
    dyn = DiffDriveDynamics(p, NoDisturbance())
    inner = SlidingModeInner(NominalModel.from_parameters(p, 1.0, 1.0, include_offset=True))
    delta = np.array([0.002, 0.003])  # below phi: stays in the boundary layer
    rate = 10000.0

    def step_cmd(t):
        return (0.2 + delta[0], 0.1 + delta[1], 0.0, 0.0)

    err, _ = run_inner(inner, dyn, 0.3, rate=rate, command=step_cmd, sigma0=(0.2, 0.1))
    t = np.arange(err.shape[0]) / rate
    M = np.diag(p.mass_matrix())
    for i in range(2):
        k = (inner.kd[i] + inner.ks[i] / inner.phi) / M[i]
        theory = -delta[i] * np.exp(-(inner.lam[i] + k) * t)
        # Sampling at 10 kHz (ZOH torque, Euler integral) perturbs the solution by O(k h) ~ 2 %.
        np.testing.assert_allclose(err[:, i], theory, atol=0.03 * delta[i])
    assert abs(inner.int_v) < 1e-3 * delta[0] * 0.3 and abs(inner.int_w) < 1e-3 * delta[1] * 0.3


def test_the_integral_cancels_a_constant_disturbance_at_the_predicted_value():
    """In steady state under a constant disturbance ``d`` (exact model, inside the boundary
    layer) ``e = 0`` and ``0 = -(K_D + K_S/phi) s - d``, so the integral settles at ``z = s /
    Lambda = -d / (Lambda (K_D + K_S/phi))`` (independent of how the transient went)."""
    p = RobotParameters(d=0.0, viscous=0.0, coulomb=0.0)
    d = np.array([0.3, 0.02])  # N, N m: small enough for the boundary layer
    dyn = DiffDriveDynamics(p, ConstantDisturbance(tuple(d)))
    inner = SlidingModeInner(NominalModel.from_parameters(p, 1.0, 1.0, include_offset=True))

    def hold(t):
        return (0.3, 0.2, 0.0, 0.0)

    err, _ = run_inner(inner, dyn, 6.0, command=hold, sigma0=(0.3, 0.2))
    assert np.hypot(*err[-100:].T).max() < 1e-6
    for i, z in enumerate((inner.int_v, inner.int_w)):
        gain = inner.kd[i] + inner.ks[i] / inner.phi
        assert z == pytest.approx(-d[i] / (inner.lam[i] * gain), rel=1e-3)


def test_pd_defaults_equal_the_linear_part_of_the_sliding_mode_law():
    nominal = NominalModel.from_parameters(PARAMS)
    pd = ComputedTorquePD(nominal)
    smc = SlidingModeInner(nominal)
    assert pd.kd == pytest.approx(
        (nominal.m_v * smc.lam[0] + smc.kd[0], nominal.m_w * smc.lam[1] + smc.kd[1])
    )
    assert pd.kp == pytest.approx((smc.kd[0] * smc.lam[0], smc.kd[1] * smc.lam[1]))
    # With K_S = 0 the two laws give the same torque at the same state.
    lin = SlidingModeInner(nominal, K_S=(0.0, 0.0))
    for law in (pd, lin):
        law.reset()
        law.int_v, law.int_w = 0.01, -0.02
    assert pd.torque(0.3, 0.1, 0.32, 0.05, 0.0, 0.0, 1e-3) == pytest.approx(
        lin.torque(0.3, 0.1, 0.32, 0.05, 0.0, 0.0, 1e-3)
    )


def test_torque_limit_and_recovery_after_saturation():
    dyn = DiffDriveDynamics(PARAMS, SinusoidalDisturbance((2.0, 0.5)))
    inner = make_inner("smc", PARAMS, tau_max=0.3)

    def big_step(t):
        return (0.5, 0.8, 0.0, 0.0)

    err, tau = run_inner(inner, dyn, 8.0, command=big_step, sigma0=(0.0, 0.0))
    assert np.abs(tau).max() <= 0.3 + 1e-12
    assert np.isclose(np.abs(tau[:200]).max(), 0.3)  # it did saturate
    # Clamping anti-windup: once the limit releases, the error still converges.
    assert np.hypot(*err[-1000:].T).max() <= 1e-3


def test_nominal_model_and_validation():
    nm = NominalModel.from_parameters(PARAMS, 0.8, 1.2)
    M = PARAMS.mass_matrix()
    assert nm.m_v == pytest.approx(0.8 * M[0, 0])
    assert nm.m_w == pytest.approx(1.2 * M[1, 1])
    assert nm.c == 0.0
    with pytest.raises(ConfigError, match=r"^phi "):
        SlidingModeInner(nm, phi=0.0)
    with pytest.raises(ConfigError, match="tau_max"):
        SlidingModeInner(nm, tau_max=-1.0)
    with pytest.raises(ConfigError, match=r"^unknown inner controller 'pid'; choose from smc, pd$"):
        make_inner("pid")
    with pytest.raises(ConfigError, match="mass_scale"):
        NominalModel.from_parameters(PARAMS, mass_scale=0.0)


@pytest.mark.parametrize("inner", ["smc", "pd"])
def test_a_start_from_rest_does_not_overshoot_the_command(inner):
    """From rest under a 0.5 m/s, 1 rad/s step (the bounds of U) the integral does not wind up:
    the speed stays within 5 % of the command at every inner step (exact model, no disturbance;
    before the integral worked on the deviation from the nominal response SMC reached 0.60 m/s)."""
    p = RobotParameters()
    dyn = DiffDriveDynamics(p, NoDisturbance())
    law = make_inner(inner, p, 1.0, 1.0)

    def step(t):
        return (0.5, 1.0, 0.0, 0.0)

    err, _ = run_inner(law, dyn, 6.0, command=step, sigma0=(0.0, 0.0))
    assert err[:, 0].max() <= 0.05 * 0.5
    assert err[:, 1].max() <= 0.05 * 1.0
    assert np.hypot(*err[-500:].T).max() < 1e-3  # and it still converges (PD: 1.2e-4)


@pytest.mark.parametrize(
    ("q_v", "q_w"),
    [
        (3.0, -2.5),
        (-4.0, 0.5),
        (0.4, 6.0),
        (-0.7, -0.3),
        (1.5, 1.0 - 1e-9),
        (-1.5, 1.5),
        (1.2, -1.7),
    ],
)
def test_sliding_mode_torque_is_the_formula_inside_and_outside_the_boundary_layer(q_v, q_w):
    """``Bbar tau = Mhat (sigma_c' - Lambda e) + Chat sigma - K_D s - K_S sat(s / phi)`` with
    ``s = e + Lambda int(e)``, computed here from the module docstring's formula and mapped
    through the plant's own ``Bbar``, at surfaces ``s = q phi`` on both sides of the layer
    (``|q| > 1``: the switching term is ``K_S sign(s)``), with a COM offset (``Chat != 0``)."""
    nominal = NominalModel.from_parameters(PARAMS, 0.8, 1.2, include_offset=True)
    assert nominal.c != 0.0
    law = SlidingModeInner(
        nominal, Lambda=(2.0, 3.0), K_D=(20.0, 2.0), K_S=(6.0, 1.5), phi=0.02, tau_max=1e3
    )
    v, w, vc, wc, dvc, dwc, h = 0.31, -0.42, 0.28, -0.40, 0.12, -0.3, 1e-3
    e = np.array([v - vc, w - wc])
    lam, kd, ks = np.array(law.lam), np.array(law.kd), np.array(law.ks)
    s = np.array([q_v, q_w]) * law.phi
    law.reset()
    law.int_v, law.int_w = (s - e) / lam  # the integral that puts the surface at s
    tau = np.array(law.torque(v, w, vc, wc, dvc, dwc, h))
    M_hat = np.diag([nominal.m_v, nominal.m_w])
    C_hat_sigma = np.array([-nominal.c * w * w, nominal.c * w * v])
    f = M_hat @ (np.array([dvc, dwc]) - lam * e) + C_hat_sigma - kd * s
    f -= ks * np.clip(s / law.phi, -1.0, 1.0)
    np.testing.assert_allclose(PARAMS.input_matrix() @ tau, f, rtol=1e-12, atol=1e-12)
    # unsaturated, first step after reset: the nominal response starts at this error, so the
    # integral (of e - e_n) has not moved
    np.testing.assert_allclose([law.int_v, law.int_w], (s - e) / lam, rtol=0, atol=1e-15)


@pytest.mark.parametrize("int_vw", [(0.0, 0.0), (0.013, -0.021), (-0.04, 0.006)])
def test_pd_torque_is_the_formula_with_a_com_offset(int_vw):
    """``Bbar tau = Mhat sigma_c' + Chat sigma - K_d e - K_p int(e)`` from the class docstring,
    mapped through the plant's own ``Bbar``, with ``Chat != 0`` (a COM offset) and unequal
    gains on the two channels."""
    nominal = NominalModel.from_parameters(PARAMS, 0.8, 1.2, include_offset=True)
    assert nominal.c != 0.0
    law = ComputedTorquePD(nominal, K_d=(30.0, 4.0), K_p=(50.0, 7.0), tau_max=1e3)
    v, w, vc, wc, dvc, dwc, h = 0.31, -0.42, 0.28, -0.40, 0.12, -0.3, 1e-3
    law.reset()
    law.int_v, law.int_w = int_vw
    tau = np.array(law.torque(v, w, vc, wc, dvc, dwc, h))
    e = np.array([v - vc, w - wc])
    f = np.diag([nominal.m_v, nominal.m_w]) @ np.array([dvc, dwc])
    f += np.array([-nominal.c * w * w, nominal.c * w * v])
    f -= np.array([30.0, 4.0]) * e + np.array([50.0, 7.0]) * np.array(int_vw)
    np.testing.assert_allclose(PARAMS.input_matrix() @ tau, f, rtol=1e-12, atol=1e-12)


def test_pd_gains_and_limit_are_validated_and_reach_the_law():
    nominal = NominalModel.from_parameters(PARAMS)
    zero = ComputedTorquePD(nominal, K_d=(0.0, 0.0), K_p=0.0)  # >= 0: zero gains are allowed
    assert zero.kd == (0.0, 0.0) and zero.kp == (0.0, 0.0)
    for kw in ({"K_d": (-1e-9, 1.0)}, {"K_p": (1.0, -2.0)}):
        with pytest.raises(ConfigError, match=r"^K_d and K_p must be >= 0$"):
            ComputedTorquePD(nominal, **kw)
    with pytest.raises(ConfigError, match=r"^K_d must be two numbers"):
        ComputedTorquePD(nominal, K_d="ab")
    with pytest.raises(ConfigError, match=r"^K_p must be two finite numbers"):
        ComputedTorquePD(nominal, K_p=(1.0, 2.0, 3.0))
    with pytest.raises(ConfigError, match=r"^Lambda, K_D and K_S must be >= 0$"):
        SlidingModeInner(nominal, K_S=(1.0, -1.0))
    for name in ("Lambda", "K_D", "K_S"):
        with pytest.raises(ConfigError, match=rf"^{name} must be two numbers"):
            SlidingModeInner(nominal, **{name: "ab"})
    assert SlidingModeInner(nominal).tau_max == 1.5 and ComputedTorquePD(nominal).tau_max == 1.5
    law = ComputedTorquePD(nominal, tau_max=0.2)
    assert law.tau_max == 0.2
    law.reset()
    tau = law.torque(0.0, 0.0, 0.5, 1.0, 0.0, 0.0, 1e-3)  # a step at the bounds of U
    assert max(abs(t) for t in tau) == 0.2  # clipped to this law's limit, not the default


def test_make_inner_defaults_are_design_s_nominal_model_and_the_sliding_mode_law():
    assert NominalModel.from_parameters(PARAMS) == NominalModel.from_parameters(PARAMS, 0.8, 1.2)
    with pytest.raises(ConfigError, match=r"^nominal must be a NominalModel, got str$"):
        SlidingModeInner("smc")
    """No argument: the sliding-mode law on design.md §6's nominal model of the default robot
    (0.8 m, 1.2 I, d = 0) with a 1.5 N m limit; given parameters and scales reach the model."""
    law = make_inner()
    M = RobotParameters().mass_matrix()
    assert isinstance(law, SlidingModeInner) and law.tau_max == 1.5
    assert law.nominal == NominalModel(0.8 * M[0, 0], 1.2 * M[1, 1], 0.0, PARAMS.b, PARAMS.r)
    other = RobotParameters().with_changes(m_r=17.0, I_rz=0.9, b=0.3)
    pd = make_inner("pd", other, 0.7, 1.4, tau_max=2.0)
    Mo = other.mass_matrix()
    assert isinstance(pd, ComputedTorquePD) and pd.tau_max == 2.0
    assert pd.nominal == NominalModel(0.7 * Mo[0, 0], 1.4 * Mo[1, 1], 0.0, 0.3, other.r)


def test_describe_reports_the_law_s_own_settings():
    nominal = NominalModel.from_parameters(PARAMS)
    smc = SlidingModeInner(
        nominal, Lambda=(1.0, 3.0), K_D=(5.0, 6.0), K_S=(7.0, 8.0), phi=0.02, tau_max=2.5
    )
    assert smc.describe() == {
        "kind": "smc",
        "Lambda": [1.0, 3.0],
        "K_D": [5.0, 6.0],
        "K_S": [7.0, 8.0],
        "phi": 0.02,
        "tau_max": 2.5,
    }
    pd = ComputedTorquePD(nominal, K_d=(9.0, 1.0), K_p=(4.0, 2.0), tau_max=0.7)
    assert pd.describe() == {"kind": "pd", "K_d": [9.0, 1.0], "K_p": [4.0, 2.0], "tau_max": 0.7}


def _nominal_ode(e0: float, law, m: float, duration: float) -> float:
    """The nominal error of the v channel after ``duration`` s: ``m e' = -(m lam + k_D) e -
    k_S sat(e / phi)`` solved by scipy (the law's own closed loop without the integral)."""
    from scipy.integrate import solve_ivp

    lam, kd, ks, phi = law.lam[0], law.kd[0], law.ks[0], law.phi

    def rhs(t, e):
        return [-(lam + kd / m) * e[0] - ks / m * np.clip(e[0] / phi, -1.0, 1.0)]

    return float(solve_ivp(rhs, (0.0, duration), [e0], rtol=1e-10, atol=1e-13).y[0, -1])


@pytest.mark.parametrize("e0", [0.3, -0.05, 0.012, -0.008])
def test_sliding_mode_nominal_response_follows_its_ode(e0):
    """The nominal response (what the integral is measured against) is the law's own closed loop
    on its nominal model: stepped at 10 kHz for 0.2 s it ends where scipy's solution of the ODE
    does (first-order steps: measured error <= 1.1e-4 of ``e0``; bound 1e-3), starting outside and
    inside the boundary layer."""
    nominal = NominalModel.from_parameters(PARAMS)
    law = SlidingModeInner(nominal, Lambda=(2.0, 3.0), K_D=(20.0, 2.0), K_S=(6.0, 1.5), phi=0.01)
    e, h = e0, 1e-4
    for _ in range(2000):
        e = law._nominal(0, e, h)
    assert e == pytest.approx(_nominal_ode(e0, law, nominal.m_v, 0.2), abs=1e-3 * abs(e0))


def test_sliding_mode_nominal_step_is_semi_implicit_and_never_overshoots():
    """One step of ``m (e1 - e0) / h = -(m lam + k_D) e1 - k_S sat``: with ``sat = e1 / phi``
    (implicit) on the closed layer ``|e0| <= phi``, ``sign(e0)`` outside; a step that would
    jump past the layer's far side ends at 0 (any ``h``: the response never overshoots)."""
    nominal = NominalModel.from_parameters(PARAMS)
    law = SlidingModeInner(nominal, Lambda=(2.0, 3.0), K_D=(20.0, 2.0), K_S=(6.0, 1.5), phi=0.01)
    for i, m in ((0, nominal.m_v), (1, nominal.m_w)):
        lam, kd, ks, phi = law.lam[i], law.kd[i], law.ks[i], law.phi
        for e0 in (phi, -phi, 0.3 * phi, 0.0):
            e1 = law._nominal(i, e0, 1e-2)
            assert m * (e1 - e0) / 1e-2 + (m * lam + kd) * e1 + ks * e1 / phi == pytest.approx(
                0.0, abs=1e-12
            )
        for e0 in (1.01 * phi, -3 * phi, 0.4, -0.9):
            e1 = law._nominal(i, e0, 1e-3)
            assert m * (e1 - e0) / 1e-3 + (m * lam + kd) * e1 + ks * math.copysign(
                1.0, e0
            ) == pytest.approx(0.0, abs=1e-9)
            for h in (0.05, 0.5, 5.0):  # large steps: monotone, no overshoot past the layer
                e1 = law._nominal(i, e0, h)
                assert abs(e1) <= abs(e0) and (e1 * e0 > 0 or abs(e1) <= phi)


@pytest.mark.parametrize("law_kind", ["smc", "pd"])
def test_the_integral_measures_the_error_against_the_nominal_response_across_a_command_step(
    law_kind,
):
    """First call: the nominal response starts at the error (the integral does not move). Next
    call after a command step: the nominal response has advanced one step on its own and jumped
    by minus the unannounced part of the step (``Delta - h sigma_c'``), per channel, and the
    integral grows by ``h (e - e_n)``."""
    law = make_inner(law_kind, PARAMS, tau_max=1e3)
    h = 1e-3
    law.reset()
    v, w, vc, wc = 0.30, 0.10, 0.32, 0.05
    law.torque(v, w, vc, wc, 0.0, 0.0, h)
    assert (law.int_v, law.int_w) == (0.0, 0.0)
    e1 = (v - vc, w - wc)
    en = [law._nominal(0, e1[0], h), law._nominal(1, e1[1], h)]
    dv, dw, dvc, dwc = 0.04, -0.07, 1.5, -2.0  # the step; the derivative announces part of it
    v2, w2 = 0.31, 0.11
    law.torque(v2, w2, vc + dv, wc + dw, dvc, dwc, h)
    en[0] -= dv - h * dvc
    en[1] -= dw - h * dwc
    e2 = (v2 - vc - dv, w2 - wc - dw)
    assert law.int_v == pytest.approx(h * (e2[0] - en[0]), rel=1e-12)
    assert law.int_w == pytest.approx(h * (e2[1] - en[1]), rel=1e-12)


@pytest.mark.parametrize(
    ("fv", "fw"),
    [
        (50.0, 0.0),
        (-50.0, 0.0),
        (0.0, 20.0),
        (0.0, -20.0),
        (30.0, -9.0),
        (0.3, 0.1),
        (50.0, 50.0 * PARAMS.b),
        (-50.0, 50.0 * PARAMS.b),
        (30.0, 0.0),  # 0.75 N m: beyond the 0.5 limit, below 1
    ],
)
def test_wheel_torques_are_clipped_on_both_sides_and_freeze_the_integral(fv, fw):
    """``tau = Bbar^-1 (f_v, f_w)`` clipped to ``+-tau_max`` per wheel (each wheel, each side,
    and each wheel alone: the last two cases leave the other wheel at zero torque);
    while a wheel saturates the integral does not move and the nominal response restarts from
    the error; unsaturated, the integral advances by ``h (e - e_n)``."""
    law = make_inner("pd", PARAMS, tau_max=0.5)
    law.reset()
    law.int_v, law.int_w = 0.01, -0.02
    law._en[:] = [0.004, -0.003]
    ev, ew, h = 0.002, -0.001, 1e-3
    tau = np.array(law._wheels(fv, fw, ev, ew, h))
    raw = np.linalg.solve(PARAMS.input_matrix(), [fv, fw])
    np.testing.assert_allclose(tau, np.clip(raw, -0.5, 0.5), rtol=1e-12, atol=1e-15)
    if np.abs(raw).max() > 0.5:
        assert (law.int_v, law.int_w) == (0.01, -0.02)
        assert law._en == [law._nominal(0, ev, h), law._nominal(1, ew, h)]
    else:
        assert law.int_v == pytest.approx(0.01 + h * (ev - 0.004), rel=1e-12)
        assert law.int_w == pytest.approx(-0.02 + h * (ew + 0.003), rel=1e-12)

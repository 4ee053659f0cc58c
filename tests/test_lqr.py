"""The LQR ingredients (gain, DARE cost) against python-control, and the law's command."""

import numpy as np
import pytest

from qpmpc.core.errors import ConfigError
from qpmpc.model.discretization import discretize_reference
from qpmpc.model.lqr import LQRCache, lqr_command, lqr_for_twist

control = pytest.importorskip("control")

Q = np.diag([0.5, 0.5, 0.5])
P = np.diag([0.2, 0.2])


@pytest.mark.parametrize("v_r,w_r,dt", [(0.3, 0.3, 0.1), (0.05, -0.8, 0.02), (0.45, 0.0, 0.25)])
def test_gain_and_cost_match_python_control(v_r, w_r, dt):
    """``control.dlqr`` on the same (A, B, Q dt, P dt): an independent DARE solver."""
    sol = lqr_for_twist(v_r, w_r, dt, Q, P)
    A, B = discretize_reference(np.array([v_r]), np.array([w_r]), dt)
    K, S, _ = control.dlqr(A[0], B[0], Q * dt, P * dt)
    np.testing.assert_allclose(sol.K, K, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(sol.P_f, S, rtol=1e-8, atol=1e-12)


def test_law_command_and_cache():
    sol = lqr_for_twist(0.3, 0.3, 0.1, Q, P)
    p = np.array([0.05, -0.02, 0.1])
    u = lqr_command(p, sol.K, 0.3, 0.3)
    ue = sol.K @ p  # u_e = K p with u_e = (v_r cos(the) - v, w_r - w)
    np.testing.assert_allclose(u, [0.3 * np.cos(0.1) - ue[0], 0.3 - ue[1]], atol=1e-15)
    cache = LQRCache(0.1, Q, P, resolution=1e-3)
    assert cache.get(0.3, 0.3) is cache.get(0.3002, 0.2999) and cache.misses == 1


def test_stopped_reference_has_no_lqr():
    with pytest.raises(ConfigError):
        lqr_for_twist(0.0, 0.0, 0.1, Q, P)

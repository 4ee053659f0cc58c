"""Configuration validation: every bad value raises ConfigError naming the field."""

import numpy as np
import pytest

from qpmpc import ConfigError, MPCConfig, SolverSettings


def test_defaults_and_weights():
    cfg = MPCConfig()
    assert cfg.horizon == 20 and cfg.dt == 0.1
    np.testing.assert_array_equal(cfg.Q, np.diag([0.5, 0.5, 0.5]))
    np.testing.assert_array_equal(cfg.P, np.diag([0.2, 0.2]))
    full = MPCConfig(Q=np.diag([1.0, 2.0, 3.0]), P=[[1.0, 0.1], [0.1, 1.0]])
    assert full.Q[1, 1] == 2.0 and full.P[0, 1] == 0.1
    with pytest.raises(ValueError):
        cfg.Q[0, 0] = 5.0  # read-only: a config cannot be mutated behind the controller's back


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"horizon": 0}, "horizon"),
        ({"horizon": 2.5}, "horizon"),
        ({"horizon": True}, "horizon"),
        ({"dt": 0.0}, "dt"),
        ({"dt": float("nan")}, "dt"),
        ({"v_max": -1}, "v_max"),
        ({"w_max": float("inf")}, "w_max"),
        ({"Q": [1, 2]}, "Q must have shape"),
        ({"Q": [1, -2, 1]}, "Q must be positive semidefinite"),
        ({"Q": [[1, 2, 0], [0, 1, 0], [0, 0, 1]]}, "Q must be symmetric"),
        ({"P": [1.0, 0.0]}, "P must be positive definite"),
        ({"P": [1.0, float("nan")]}, "P must be finite"),
        ({"P": "ab"}, "P must"),
        ({"terminal_cost": "foo"}, "terminal_cost"),
        ({"terminal_set": "foo"}, "terminal_set"),
        ({"solver": {"eps_abs": 1}}, "solver must be a SolverSettings"),
    ],
)
def test_bad_config_values(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        MPCConfig(**kwargs)


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"eps_abs": 0}, "eps_abs"),
        ({"max_iter": 0}, "max_iter"),
        ({"check_termination": -1}, "check"),
    ],
)
def test_bad_solver_settings(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        SolverSettings(**kwargs)


def test_replace_revalidates_and_presets():
    with pytest.raises(ConfigError):
        MPCConfig().replace(dt=-0.1)
    cfg = MPCConfig.from_terminal("none")
    assert (cfg.terminal_cost, cfg.terminal_set) == ("paper", "none")
    with pytest.raises(ConfigError, match="unknown terminal option"):
        MPCConfig.from_terminal("bogus")
    assert MPCConfig().to_dict()["Q"][0][0] == 0.5

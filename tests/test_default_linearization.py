"""The linearization issue 17 item 6 asks for as the default: RTI (``"previous"``) is within 1 % of
the full NMPC's closed-loop cost from a large initial error, where the reference linearization
(still the default, :data:`~qpmpc.core.config.DEFAULT_LINEARIZATION`) is not."""

import numpy as np
import pytest

pytest.importorskip("casadi")

from qpmpc import (
    ConstantTwist,
    Lemniscate,
    LinearizationSettings,
    MPCConfig,
    NonlinearMPC,
    TrackingMPC,
    simulate,
)
from qpmpc.core.config import DEFAULT_LINEARIZATION


def test_the_default_is_stated_in_one_place():
    cfg = MPCConfig.from_terminal("none", horizon=5)
    ctl = TrackingMPC(cfg, Lemniscate(30.0, 0.4))
    assert cfg.linearization == LinearizationSettings().linearization == DEFAULT_LINEARIZATION
    assert ctl.linearization == DEFAULT_LINEARIZATION
    rti = TrackingMPC(cfg.replace(linearization="previous"), Lemniscate(30.0, 0.4))
    assert rti.linearization == "previous"


def test_rti_is_within_1_percent_of_the_nmpc_from_1_m_off_the_path():
    """circle, 1 m to the left of the reference (a start not used to tune anything), 10 s, the
    certified set for all: measured (20 s runs, bench/results/default_quality.txt) RTI/NMPC
    1.0002, reference linearization 1.060. The 1 % bound is the issue's target; the reference
    linearization must miss it here, or the test shows nothing. About 5 s."""
    ref = ConstantTwist(0.3, 0.3)
    x, y, th = ref.at([0.0])[0][:3]
    pose0 = (x - np.sin(th), y + np.cos(th), th)
    cfg = MPCConfig()
    cost = {
        name: simulate(make(), pose0=pose0, duration=10.0).metrics["cost"]
        for name, make in {
            "nmpc": lambda: NonlinearMPC(cfg, ref),
            "rti": lambda: TrackingMPC(cfg.replace(linearization="previous"), ref),
            "reference": lambda: TrackingMPC(cfg.replace(linearization="reference"), ref),
        }.items()
    }
    assert abs(cost["rti"] / cost["nmpc"] - 1.0) <= 0.01, cost
    assert cost["reference"] / cost["nmpc"] > 1.03, cost

"""The linearization options live in MPCConfig; TrackingMPC(config, reference) is the whole
constructor, and the former arguments still work for one release with a DeprecationWarning."""

import json
import warnings

import numpy as np
import pytest

from qpmpc import ConfigError, ConstantTwist, LinearizationSettings, MPCConfig, TrackingMPC
from qpmpc.core.config import LINEARIZATION_FIELDS
from qpmpc.run.factory import build_controller

REF = ConstantTwist(0.3, 0.2)
CFG = MPCConfig.from_terminal("none", horizon=8)
OPTIONS = {
    "linearization": "previous",
    "sqp_iterations": 2,
    "relinearization": "zoh",
    "cold_start_iterations": 3,
}


def test_config_defaults_are_the_settings_defaults_and_travel_through_json():
    assert MPCConfig().linearization_settings == LinearizationSettings()
    cfg = MPCConfig(**OPTIONS)
    assert cfg.linearization_settings == LinearizationSettings(**OPTIONS)
    doc = cfg.to_dict()
    assert {k: doc[k] for k in LINEARIZATION_FIELDS} == OPTIONS
    assert MPCConfig.from_json(cfg.to_json()).linearization_settings == cfg.linearization_settings
    with pytest.raises(ConfigError, match="^sqp_iterations must be an integer >= 1, got 0"):
        cfg.replace(sqp_iterations=0)


def test_new_constructor_takes_the_options_from_the_config_without_a_warning():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ctl = TrackingMPC(CFG.replace(**OPTIONS), REF, prepare_terminal=False)
    assert ctl.config.linearization_settings == LinearizationSettings(**OPTIONS)
    assert (ctl.linearization, ctl.sqp_iterations, ctl.cold_start_iterations) == ("previous", 2, 3)
    assert ctl.settings == LinearizationSettings(**OPTIONS)


def _commands(ctl, steps: int = 6) -> np.ndarray:
    q, out = np.array([-0.1, 0.05, 0.1]), []
    for k in range(steps):
        res = ctl.step(q, k * CFG.dt)
        out.append(res.u)
        q = q + CFG.dt * np.array([res.u[0] * np.cos(q[2]), res.u[0] * np.sin(q[2]), res.u[1]])
    return np.array(out)


@pytest.mark.parametrize(
    "old",
    [
        lambda: TrackingMPC(CFG, REF, "previous", 2, "zoh", 3, False),
        lambda: TrackingMPC(CFG, REF, prepare_terminal=False, **OPTIONS),
        lambda: TrackingMPC(
            CFG, REF, prepare_terminal=False, settings=LinearizationSettings(**OPTIONS)
        ),
    ],
    ids=["positional", "keywords", "settings"],
)
def test_old_arguments_warn_and_build_the_same_controller(old):
    with pytest.warns(DeprecationWarning, match="MPCConfig\\(linearization="):
        ctl = old()
    new = TrackingMPC(CFG.replace(**OPTIONS), REF, prepare_terminal=False)
    assert ctl.config.to_dict() == new.config.to_dict()
    np.testing.assert_array_equal(_commands(ctl), _commands(new))


def test_old_arguments_that_cannot_be_right_raise_type_error():
    with pytest.raises(TypeError, match="unexpected keyword argument.*: sqp_iteration$"):
        TrackingMPC(CFG, REF, sqp_iteration=2)
    with pytest.raises(TypeError, match="positional arguments"):
        TrackingMPC(CFG, REF, "previous", 2, "zoh", 3, False, None)
    with pytest.raises(TypeError, match="multiple values for argument 'linearization'"):
        TrackingMPC(CFG, REF, "previous", linearization="reference")


def test_builder_options_set_config_fields_and_reject_unknown_names():
    ctl = build_controller("mpc", CFG, REF, {"mpc": {"linearization": "previous"}})
    assert ctl.config.linearization == "previous"
    with pytest.raises(ConfigError, match="unknown controller option key"):
        build_controller("mpc", CFG, REF, {"mpc": {"linearisation": "previous"}})


def test_cli_linearization_flag_reaches_the_config_and_the_json(tmp_path):
    from qpmpc.cli.main import main

    out = tmp_path / "run.json"
    argv = [
        "simulate",
        "--scenario",
        "circle",
        "--duration",
        "1",
        "--terminal",
        "none",
        "--linearization",
        "previous",
        "--no-progress",
        "--json",
        str(out),
    ]
    assert main(argv) == 0
    doc = json.loads(out.read_text())
    assert {k: doc["config"][k] for k in LINEARIZATION_FIELDS} == {
        **LinearizationSettings().__dict__,
        "linearization": "previous",
    }

"""Help texts, with their defaults, of the controller flags that ``simulate`` and ``codegen``
share (``--horizon``, ``--dt``, ``--v-max``, ``--w-max``, ``--terminal``).

The defaults are read from :class:`~qpmpc.core.config.MPCConfig` and the scenario table, so the
help cannot drift from what a run uses. Imported only when a subcommand's parser is built.
"""

from __future__ import annotations

from dataclasses import fields

from ..core.config import TERMINAL_PRESETS, MPCConfig
from ..run.scenarios import SCENARIOS

#: Flag -> (``MPCConfig`` field, what it is, unit).
_CONFIG_FLAGS = {
    "--horizon": ("horizon", "prediction horizon N", "stages"),
    "--dt": ("dt", "sample time", "s"),
    "--v-max": ("v_max", "speed bound v_max of U", "m/s"),
    "--w-max": ("w_max", "turn-rate bound w_max of U", "rad/s"),
}

#: What each ``--terminal`` preset means.
TERMINAL_MEANINGS = {
    "lqr": "certified polytope + LQR cost",
    "paper": "the paper's region and law (not certified)",
    "none": "V_f = 0.5 |p_N|^2, no set",
    "lqr-cost": "LQR cost, no set",
}


def config_default(field_name: str):
    """The default of an ``MPCConfig`` field."""
    return next(f.default for f in fields(MPCConfig) if f.name == field_name)


def config_help(flag: str, extra: str = "") -> str:
    """``--horizon`` ...: what the flag sets, its unit and its default, naming the scenarios
    that set another value (``extra`` is appended inside the parentheses)."""
    name, what, unit = _CONFIG_FLAGS[flag]
    own = [f"{s.name} {s.config[name]:g}" for s in SCENARIOS.values() if name in s.config]
    default = f"default {config_default(name):g}"
    if own:
        default += f"; scenario {', '.join(own)}"
    return f"{what} [{unit}] ({default}{'; ' + extra if extra else ''})"


def terminal_help() -> str:
    """``--terminal``: every preset with its meaning, and the default."""
    cost, tset = config_default("terminal_cost"), config_default("terminal_set")
    default = next(k for k, v in TERMINAL_PRESETS.items() if v == (cost, tset))
    presets = "; ".join(f"{k}: {TERMINAL_MEANINGS.get(k, k)}" for k in TERMINAL_PRESETS)
    return f"terminal ingredients, one of {presets} (default {default})"


__all__ = ["TERMINAL_MEANINGS", "config_default", "config_help", "terminal_help"]

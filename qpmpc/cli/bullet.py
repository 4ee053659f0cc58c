"""The ``--bullet-*`` flags of ``simulate`` (the PyBullet Husky plant, :mod:`qpmpc.plants.bullet`;
pybullet itself is imported only when the plant is built)."""

from __future__ import annotations

import argparse
import math

from ..core.errors import ConfigError

_FLAGS = (
    "bullet_actuation",
    "bullet_rate",
    "bullet_inner",
    "bullet_tau_max",
    "bullet_noise",
    "bullet_push",
    "bullet_seed",
    "bullet_friction",
    "bullet_mass_scale",
    "bullet_recalibrate",
    "reference_point",
)


def _positive(name: str):
    def conv(s: str) -> float:
        try:
            v = float(s)
        except ValueError:
            v = math.nan
        if not (math.isfinite(v) and v > 0):
            raise argparse.ArgumentTypeError(f"{name} must be a finite number > 0, got {s!r}")
        return v

    return conv


def _floats(name: str, n: int):
    def conv(s: str) -> tuple[float, ...]:
        try:
            vals = tuple(float(x) for x in s.split(","))
        except ValueError:
            vals = ()
        if len(vals) != n or not all(math.isfinite(v) for v in vals):
            raise argparse.ArgumentTypeError(
                f"{name} must be {n} comma-separated numbers, got {s!r}"
            )
        return vals

    return conv


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Add the ``--bullet-*`` flags to ``simulate`` (valid only with ``--plant bullet``)."""
    from ..plants.bullet import ACTUATIONS
    from ..plants.bullet_log import REFERENCE_POINTS
    from ..plants.inner import INNER_CONTROLLERS

    g = p.add_argument_group("bullet plant (only with --plant bullet; needs qpmpc[bullet])")
    g.add_argument(
        "--bullet-actuation",
        choices=ACTUATIONS,
        help="velocity (wheel-speed targets; default) or torque",
    )
    g.add_argument(
        "--bullet-rate",
        type=float,
        metavar="HZ",
        help="physics rate (default 240; dt * rate must be an integer)",
    )
    g.add_argument(
        "--bullet-inner",
        choices=INNER_CONTROLLERS,
        help="alias of --inner for --plant bullet: the torque-mode inner law, smc (default) or pd",
    )
    g.add_argument(
        "--bullet-tau-max",
        type=float,
        metavar="NM",
        help="torque limit of each wheel motor (default 50 N m)",
    )
    g.add_argument(
        "--bullet-noise",
        type=_floats("--bullet-noise", 3),
        metavar="SX,SY,STH",
        help="pose measurement noise std [m, m, rad] (default none)",
    )
    g.add_argument(
        "--bullet-push",
        type=_floats("--bullet-push", 3),
        metavar="T0,DUR,F",
        help="lateral force F [N] on the body from T0 for DUR s (default: no push)",
    )
    g.add_argument("--bullet-seed", type=int, metavar="N", help="noise seed (default 0)")
    g.add_argument(
        "--bullet-friction",
        type=_positive("--bullet-friction"),
        metavar="MU",
        help="ground friction of the world the robot drives in (default 1.0); the "
        "drive keeps its nominal calibration",
    )
    g.add_argument(
        "--bullet-mass-scale",
        type=_positive("--bullet-mass-scale"),
        metavar="S",
        help="scale every link's mass and inertia (default 1); the drive keeps "
        "its nominal calibration",
    )
    g.add_argument(
        "--bullet-recalibrate",
        action="store_true",
        default=None,
        help="calibrate the drive in the changed world instead",
    )
    g.add_argument(
        "--reference-point",
        choices=REFERENCE_POINTS,
        help="the point the reference describes: base (the robot's centre, "
        "default) or tracked (the point the controller measures)",
    )


def resolve_inner_alias(args) -> None:
    """``--inner`` is the one flag for the inner velocity law of both the dynamic plant and the
    Husky's torque mode; ``--bullet-inner`` is its alias for ``--plant bullet``. With ``--plant
    bullet``, ``--inner`` is moved to ``bullet_inner``; both given with different laws is an
    error. Anything else is left for the plant's own flag checks."""
    inner, alias = getattr(args, "inner", None), getattr(args, "bullet_inner", None)
    if inner is not None and alias is not None and inner != alias:
        raise ConfigError(f"--inner {inner} and --bullet-inner {alias} disagree (one is enough)")
    if getattr(args, "plant", None) == "bullet" and inner is not None:
        args.bullet_inner, args.inner = inner, None


def bullet_options(args) -> dict:
    """``options["bullet"]`` for :func:`build_bullet_plant` from the ``--bullet-*`` flags,
    ``--reference-point`` and (torque actuation only) ``--model-error``."""
    given = {k: getattr(args, k, None) for k in _FLAGS}
    given = {k: v for k, v in given.items() if v is not None}
    if given and getattr(args, "plant", "bullet") != "bullet":
        flags = ", ".join("--" + k.replace("_", "-") for k in given)
        raise ConfigError(f"{flags}: only valid with --plant bullet")
    rename = {"bullet_rate": "physics_rate", "bullet_seed": "seed"}
    out = {rename.get(k, k.removeprefix("bullet_")): v for k, v in given.items()}
    model_error = getattr(args, "model_error", None)
    if model_error is not None and getattr(args, "plant", None) == "bullet":
        if out.get("actuation", "velocity") != "torque":
            raise ConfigError(
                "--model-error with --plant bullet needs --bullet-actuation torque: it scales the "
                "torque law's nominal mass and inertia; the velocity drive has no model (use "
                "--bullet-mass-scale to change the robot)"
            )
        out["model_error"] = tuple(model_error)
    return out

"""The ``simulate`` flags of the dynamic plant (``--disturbance``, ``--inner``, ...)."""

from __future__ import annotations

import argparse

from .common import CLIError, float_arg, pair_arg

_DYN_FLAGS = (
    "disturbance",
    "disturbance_amplitude",
    "disturbance_seed",
    "inner",
    "inner_rate",
    "model_error",
)
#: Inner-loop rate of the dynamic plant when ``--inner-rate`` is not given [Hz].
DEFAULT_INNER_RATE = 1000.0


def _seed(s: str) -> int:
    try:
        return int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--disturbance-seed must be an integer, got {s!r}"
        ) from None


def add_dynamic_arguments(p: argparse.ArgumentParser) -> None:
    """Add the dynamic-plant flags to ``simulate`` (used only with ``--plant dynamic``)."""
    from ..plants.dynamics import DISTURBANCES
    from ..plants.inner import INNER_CONTROLLERS

    g = p.add_argument_group("dynamic plant (only with --plant dynamic)")
    g.add_argument(
        "--disturbance",
        choices=DISTURBANCES,
        help="disturbance on (v, w): sin = A*sin(0.1 t) (default), constant = A, "
        "random = seeded, bounded by A, none",
    )
    g.add_argument(
        "--disturbance-amplitude",
        type=pair_arg("--disturbance-amplitude"),
        metavar="FV,FW",
        help="amplitude A [N, N m] (default 2,0.5)",
    )
    g.add_argument(
        "--disturbance-seed",
        type=_seed,
        metavar="N",
        help="seed of the random disturbance (default 0)",
    )
    g.add_argument(
        "--inner",
        choices=INNER_CONTROLLERS,
        help="inner velocity loop: smc (integral sliding mode, default) or pd; also the "
        "torque-mode law of --plant bullet (there --bullet-inner is an alias)",
    )
    g.add_argument(
        "--inner-rate",
        type=float_arg("--inner-rate"),
        metavar="HZ",
        help="inner-loop rate (default 1000; dt * rate must be an integer)",
    )
    g.add_argument(
        "--model-error",
        type=pair_arg("--model-error", positive=True),
        metavar="MASS,INERTIA",
        help="scales of the inner law's nominal mass and inertia (default 0.8,1.2; also with "
        "--plant bullet --bullet-actuation torque, default 1,1)",
    )


def dynamic_options(args) -> dict:
    """``options["dynamic"]`` for :func:`qpmpc.plants.cascade.build_dynamic_plant` from the
    flags."""
    given = {k: getattr(args, k, None) for k in _DYN_FLAGS}
    given = {k: v for k, v in given.items() if v is not None}
    if getattr(args, "plant", None) == "bullet":  # --model-error also means something there
        given.pop("model_error", None)
    if given and getattr(args, "plant", "dynamic") != "dynamic":
        flags = ", ".join("--" + k.replace("_", "-") for k in given)
        both = (("--inner", "inner"), ("--model-error", "model_error"))  # also the Husky's
        also = [f for f, k in both if k in given]
        note = f" ({' and '.join(also)} also with --plant bullet)" if also else ""
        raise CLIError(f"{flags}: only valid with --plant dynamic{note}")
    out: dict = {}
    rename = {"disturbance_amplitude": "amplitude", "disturbance_seed": "seed"}
    for k, v in given.items():
        out[rename.get(k, k)] = v
    return out


__all__ = ["DEFAULT_INNER_RATE", "add_dynamic_arguments", "dynamic_options"]

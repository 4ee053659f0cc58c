"""Registries of controllers and plants by name (used by the CLI; extensible by later modules).

A controller builder is ``f(config, reference, options) -> controller``; a plant builder is
``f(options) -> plant``. ``options`` is a plain dict of extra settings (e.g. CLI flags).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

from ..core.errors import QpmpcError

if TYPE_CHECKING:
    from ..core.config import MPCConfig
    from ..model.references import Reference
    from ..mpc.controller import TrackingMPC

# The builders import what they build when they run, so that reading the registries' names
# (e.g. for ``qpmpc simulate --help``) loads no solver.
ControllerBuilder = Callable[["MPCConfig", "Reference", dict], object]
PlantBuilder = Callable[[dict], object]


def _mpc(cfg: MPCConfig, ref: Reference, opts: dict) -> TrackingMPC:
    from ..mpc.controller import TrackingMPC

    prepare = bool(opts.pop("prepare_terminal", True))
    rows = opts.pop("terminal_rows", None)
    return TrackingMPC(cfg.with_options(opts), ref, prepare_terminal=prepare, terminal_rows=rows)


def _terminal_law(cfg: MPCConfig, ref: Reference, opts: dict):
    from ..mpc.baselines import PaperTerminalLaw

    return PaperTerminalLaw(cfg, ref)


def _lqr_law(cfg: MPCConfig, ref: Reference, opts: dict):
    from ..mpc.baselines import LQRLaw

    return LQRLaw(cfg, ref)


def _nmpc(cfg: MPCConfig, ref: Reference, opts: dict):
    from ..mpc.nmpc import NonlinearMPC

    return NonlinearMPC(cfg, ref, **opts.get("nmpc", {}))


def _generated(cfg: MPCConfig, ref: Reference, opts: dict):
    from ..codegen.cache import controller_for

    return controller_for(cfg, ref, opts)


CONTROLLERS: dict[str, ControllerBuilder] = {
    # options["mpc"]: MPCConfig fields to change (e.g. linearization), prepare_terminal and
    # terminal_rows (TrackingMPC keywords).
    "mpc": lambda cfg, ref, opts: _mpc(cfg, ref, dict(opts.get("mpc", {}))),
    "terminal-law": _terminal_law,
    "lqr-law": _lqr_law,
    # options["nmpc"]: NonlinearMPC kwargs (backend, tol, ...); CasADi is imported lazily.
    "nmpc": _nmpc,
    # The embedded-C controller: generated, built (cached) and loaded (qpmpc.codegen).
    "generated": _generated,
}


def _kinematic(opts: dict):
    from ..plants.kinematic import KinematicPlant

    return KinematicPlant()


def _dynamic(opts: dict):
    from ..plants.cascade import build_dynamic_plant

    return build_dynamic_plant(opts.get("dynamic", {}))


def _bullet(opts: dict):
    """The PyBullet Husky (:mod:`qpmpc.plants.bullet`; pybullet is imported only here)."""
    from ..plants.bullet import build_bullet_plant

    return build_bullet_plant(opts)


PLANTS: dict[str, PlantBuilder] = {
    "kinematic": _kinematic,
    "dynamic": _dynamic,
    "bullet": lambda opts: _bullet(opts.get("bullet", {})),
}


def build_controller(
    name: str, config: MPCConfig, reference: Reference, options: dict | None = None
):
    """Controller ``name`` (a key of :data:`CONTROLLERS`)."""
    if name not in CONTROLLERS:
        raise QpmpcError(f"unknown controller {name!r}; choose from {', '.join(CONTROLLERS)}")
    return CONTROLLERS[name](config, reference, options or {})


def build_plant(name: str, options: dict | None = None):
    """Plant ``name`` (a key of :data:`PLANTS`)."""
    if name not in PLANTS:
        raise QpmpcError(f"unknown plant {name!r}; choose from {', '.join(PLANTS)}")
    return PLANTS[name](options or {})

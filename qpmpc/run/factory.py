"""Registries of controllers and plants by name (used by the CLI; extensible by later modules).

A controller builder is ``f(config, reference, options) -> controller``; a plant builder is
``f(options) -> plant``. ``options`` is a plain dict of extra settings (e.g. CLI flags).
"""

from __future__ import annotations

from collections.abc import Callable

from ..core.config import MPCConfig
from ..core.errors import QpmpcError
from ..model.references import Reference
from ..mpc.baselines import LQRLaw, PaperTerminalLaw
from ..mpc.controller import TrackingMPC
from ..mpc.linearization import LinearizationSettings
from ..mpc.nmpc import NonlinearMPC
from ..plants.cascade import build_dynamic_plant
from ..plants.kinematic import KinematicPlant

ControllerBuilder = Callable[[MPCConfig, Reference, dict], object]
PlantBuilder = Callable[[dict], object]

CONTROLLERS: dict[str, ControllerBuilder] = {
    # options["mpc"]: LinearizationSettings fields (validated there) and prepare_terminal.
    "mpc": lambda cfg, ref, opts: _mpc(cfg, ref, dict(opts.get("mpc", {}))),
    "terminal-law": lambda cfg, ref, opts: PaperTerminalLaw(cfg, ref),
    "lqr-law": lambda cfg, ref, opts: LQRLaw(cfg, ref),
    # options["nmpc"]: NonlinearMPC kwargs (backend, tol, ...); CasADi is imported lazily.
    "nmpc": lambda cfg, ref, opts: NonlinearMPC(cfg, ref, **opts.get("nmpc", {})),
    # The embedded-C controller: generated, built (cached) and loaded (qpmpc.codegen).
    "generated": lambda cfg, ref, opts: _generated(cfg, ref, opts),
}


def _mpc(cfg: MPCConfig, ref: Reference, opts: dict) -> TrackingMPC:
    prepare = bool(opts.pop("prepare_terminal", True))
    return TrackingMPC(cfg, ref, prepare_terminal=prepare, settings=LinearizationSettings(**opts))


def _generated(cfg: MPCConfig, ref: Reference, opts: dict):
    from ..codegen.cache import controller_for

    return controller_for(cfg, ref, opts)


def _bullet(opts: dict):
    """The PyBullet Husky (:mod:`qpmpc.plants.bullet`; pybullet is imported only here)."""
    from ..plants.bullet import build_bullet_plant

    return build_bullet_plant(opts)


PLANTS: dict[str, PlantBuilder] = {
    "kinematic": lambda opts: KinematicPlant(),
    "dynamic": lambda opts: build_dynamic_plant(opts.get("dynamic", {})),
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

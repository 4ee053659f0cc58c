"""Registries of controllers and plants by name (used by the CLI; extensible by later modules).

A controller builder is ``f(config, reference, options) -> controller``; a plant builder is
``f(options) -> plant``. ``options`` is a plain dict of extra settings (e.g. CLI flags).
"""

from __future__ import annotations

from collections.abc import Callable

from .baselines import LQRLaw, PaperTerminalLaw
from .cascade import build_dynamic_plant
from .config import MPCConfig
from .controller import TrackingMPC
from .errors import QpmpcError
from .nmpc import NonlinearMPC
from .plants import KinematicPlant
from .references import Reference

ControllerBuilder = Callable[[MPCConfig, Reference, dict], object]
PlantBuilder = Callable[[dict], object]

CONTROLLERS: dict[str, ControllerBuilder] = {
    "mpc": lambda cfg, ref, opts: TrackingMPC(cfg, ref, **opts.get("mpc", {})),
    "terminal-law": lambda cfg, ref, opts: PaperTerminalLaw(cfg, ref),
    "lqr-law": lambda cfg, ref, opts: LQRLaw(cfg, ref),
    # options["nmpc"]: NonlinearMPC kwargs (backend, tol, ...); CasADi is imported lazily.
    "nmpc": lambda cfg, ref, opts: NonlinearMPC(cfg, ref, **opts.get("nmpc", {})),
}

PLANTS: dict[str, PlantBuilder] = {
    "kinematic": lambda opts: KinematicPlant(),
    "dynamic": lambda opts: build_dynamic_plant(opts.get("dynamic", {})),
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

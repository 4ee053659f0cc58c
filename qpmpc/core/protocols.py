"""What a controller and a plant must offer to be run by :func:`~qpmpc.simulate` and
:class:`~qpmpc.FixedRateLoop` (structural types: no base class needed)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

from .config import MPCConfig
from .errors import ConfigError
from .result import StepResult

if TYPE_CHECKING:  # types only: the core imports no other part at run time
    from ..model.references import Reference
    from ..terminal.providers import TerminalProvider


@runtime_checkable
class Controller(Protocol):
    """A tracking controller: ``step`` at a fixed rate, a safe command without solving.

    ``terminal`` is the terminal provider (``None`` for explicit laws); ``iteration_cap`` says
    whether :meth:`set_max_iter` bounds the solver's work (the fixed-rate loop sets it from its
    budget only then).
    """

    config: MPCConfig
    reference: Reference
    terminal: TerminalProvider | None
    iteration_cap: bool

    def step(self, pose, t: float) -> StepResult:
        """Command for the measured ``pose (3,)`` at time ``t`` [s]."""

    def reset(self) -> None:
        """Forget the warm start and the plan (a new run)."""

    def fallback_command(self, t: float, pose=None) -> tuple[np.ndarray, str]:
        """A safe command ``(u (2,), source)`` in ``U`` without solving."""

    def set_max_iter(self, max_iter: int) -> None:
        """Cap the solver's iterations (ignored where ``iteration_cap`` is False)."""


@runtime_checkable
class Plant(Protocol):
    """The true robot: holds its state and advances it under a held command."""

    name: str

    def reset(self, pose0: np.ndarray, t0: float = 0.0) -> None:
        """Start at ``pose0 (3,)`` at ``t0`` [s]."""

    def advance(self, u: np.ndarray, t: float, dt: float) -> np.ndarray:
        """Hold ``u = (v, w)`` over ``[t, t + dt)``; return the new pose ``(3,)``."""

    def metrics(self, t: np.ndarray, dt: float) -> dict:
        """Plant-specific metrics of the run (``{}`` if none)."""

    def log(self) -> dict:
        """Plant-specific per-step arrays of the run for the JSON (``{}`` if none)."""


def missing_members(obj, protocol: type) -> list[str]:
    """Members of ``protocol`` that ``obj`` lacks (empty if it conforms)."""
    names = [n for n in protocol.__annotations__] + [
        n for n, v in vars(protocol).items() if callable(v) and not n.startswith("_")
    ]
    return [n for n in names if not hasattr(obj, n)]


def require(obj, protocol: type, what: str) -> None:
    """Raise :class:`~qpmpc.core.errors.ConfigError` naming what ``obj`` lacks to be a
    ``protocol``."""
    missing = missing_members(obj, protocol)
    if missing:
        raise ConfigError(
            f"{what} ({type(obj).__name__}) is not a qpmpc {protocol.__name__}: it lacks "
            f"{', '.join(missing)}"
        )

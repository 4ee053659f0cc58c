"""Plants the closed-loop simulation drives. A plant holds the true pose and advances it."""

from __future__ import annotations

import numpy as np

from ..model.models import unicycle_step


class KinematicPlant:
    """The true unicycle, integrated exactly under a zero-order-hold command."""

    name = "kinematic"

    def reset(self, pose0: np.ndarray, t0: float = 0.0) -> None:
        """Start at ``pose0 (3,)`` at time ``t0`` [s]."""
        self.pose = np.array(pose0, dtype=float)

    def advance(self, u: np.ndarray, t: float, dt: float) -> np.ndarray:
        """Hold ``u = (v, w)`` over ``[t, t + dt)``; return the new pose ``(3,)``."""
        self.pose = unicycle_step(self.pose, u, dt)
        return self.pose

    def metrics(self, t: np.ndarray, dt: float) -> dict:
        """Plant-specific metrics (none for the kinematic plant)."""
        return {}

    def log(self) -> dict:
        """Extra per-step arrays this plant recorded (none for the kinematic plant)."""
        return {}

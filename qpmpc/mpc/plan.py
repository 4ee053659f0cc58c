"""The plan a controller keeps between steps: its last usable solution."""

from __future__ import annotations

from typing import Any

import numpy as np


class Plan:
    """The last usable solution of a controller with horizon ``N``.

    ``inputs (N, 2)``: planned commands ``(v, w)`` [m/s, rad/s]; ``states (N+1, 3)``: predicted
    errors; ``t`` [s]: the time it was computed for (``None`` before the first one);
    ``warm``: solver-specific warm-start data (``None`` once a solve failed: never warm start
    from garbage). The planned inputs outlive a failed solve: they are the first fallback.
    """

    def __init__(self, N: int) -> None:
        self.N = N
        self.inputs = np.full((N, 2), np.nan)
        self.states = np.full((N + 1, 3), np.nan)
        self.t: float | None = None
        self.warm: Any = None

    def clear(self) -> None:
        """Forget everything (a new run)."""
        self.inputs.fill(np.nan)
        self.states.fill(np.nan)
        self.t = None
        self.warm = None

    def store(self, t: float, inputs: np.ndarray, states: np.ndarray, warm: Any) -> None:
        """Keep a usable solution computed at ``t``."""
        self.inputs[...] = inputs
        self.states[...] = states
        self.t = float(t)
        self.warm = warm

    def drop_warm_start(self) -> None:
        """The last solve was unusable: keep the inputs for fallbacks, not the warm start."""
        self.warm = None

    def steps_since(self, t: float, dt: float) -> int | None:
        """Whole samples between the plan and ``t`` (``None`` without a plan)."""
        if self.t is None:
            return None
        return int(round((t - self.t) / dt))

    def follows(self, t: float, dt: float) -> bool:
        """Whether ``t`` is the sample right after the plan and a warm start is available."""
        return self.warm is not None and self.steps_since(t, dt) == 1

    def input_at(self, t: float, dt: float) -> np.ndarray | None:
        """The planned input for time ``t`` (a copy), while the plan lasts; else ``None``."""
        j = self.steps_since(t, dt)
        if j is None or not 1 <= j < self.N or not np.all(np.isfinite(self.inputs[j])):
            return None
        return self.inputs[j].copy()

    @property
    def terminal_state(self) -> np.ndarray | None:
        """The predicted terminal error ``p_N (3,)`` (``None`` without a plan)."""
        return None if self.t is None else self.states[self.N]

"""Result objects of the controllers (``OptimizeResult``-like: attributes and a dict view)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

#: Stage names reported in :attr:`StepResult.timings_us`, in execution order.
STAGES = ("reference", "linearize", "qp_update", "solve", "post")


@dataclass
class StepResult:
    """Outcome of one controller step.

    Attributes
    ----------
    u : ndarray (2,)
        Command ``(v, w)`` [m/s, rad/s]; always inside ``U``.
    status : str
        Solver status (``"solved"``, ...), ``"law"`` for the law baselines, or the failing status
        when ``fallback`` is set.
    status_val : int
        OSQP status code (0 where no QP was solved).
    iterations : int
        OSQP iterations.
    error : ndarray (3,)
        Tracking error ``p_e = (xe, ye, the)`` at the measured pose [m, m, rad].
    predicted_states : ndarray (N+1, 3)
        Predicted errors (NaN where unavailable).
    predicted_inputs : ndarray (N, 2)
        Predicted commands ``(v, w)`` (NaN where unavailable).
    cost : float
        Optimal value of the QP objective (``J`` of design.md §2 in the linear model); NaN if none.
    timings_us : dict
        Wall time per stage [µs] (keys from ``STAGES`` that were run) and ``"total"``.
    fallback : bool
        True when the command is not the fresh optimum (solve failed, was unusable or the input
        was bad); ``fallback_reason`` says why and ``fallback_source`` what was applied
        (``"shifted"``: next input of the previous plan, ``"terminal_law"``, ``"feedforward"``).
    slack_active : bool
        True when the soft terminal constraint needed its slack: max slack above
        ``10 * (eps_abs + eps_rel)``, the solver's resolution.
    """

    u: np.ndarray
    status: str
    status_val: int = 0
    iterations: int = 0
    error: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    predicted_states: np.ndarray | None = None
    predicted_inputs: np.ndarray | None = None
    cost: float = float("nan")
    timings_us: dict = field(default_factory=dict)
    fallback: bool = False
    fallback_reason: str | None = None
    fallback_source: str | None = None
    slack_active: bool = False
    slack_max: float = 0.0

    def __getitem__(self, key: str):
        return getattr(self, key)

    def keys(self):
        return asdict(self).keys()

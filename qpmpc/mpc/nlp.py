"""The nonlinear tracking problem shared by the NMPC backends: its objective and its solution."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.errors import QpmpcError


def trajectory_cost(
    states: np.ndarray,
    inputs: np.ndarray,
    twist: np.ndarray,
    Q: np.ndarray,
    P: np.ndarray,
    dt: float,
    P_f: np.ndarray,
    slack: np.ndarray | None = None,
    penalty: float = 0.0,
) -> float:
    """The NMPC objective of a predicted trajectory (independent of either backend).

    ``states (N+1, 3)`` errors, ``inputs (N, 2)`` commands ``(v, w)``, ``twist (N, 2)`` reference
    ``(v_r, w_r)`` sampled at the stage starts (the cost twist); ``P_f (3, 3)``; ``slack (m,)`` of
    a soft terminal set with L1 ``penalty``.
    """
    p = states[:-1]
    ue = np.stack(
        [twist[:, 0] * np.cos(p[:, 2]) - inputs[:, 0], twist[:, 1] - inputs[:, 1]], axis=-1
    )
    J = dt * (np.einsum("ki,ij,kj->", p, Q, p) + np.einsum("ki,ij,kj->", ue, P, ue))
    J += states[-1] @ P_f @ states[-1]
    if slack is not None and slack.size:
        J += penalty * float(np.sum(slack))
    return float(J)


@dataclass
class NLPSolution:
    """Outcome of one NLP solve.

    ``states (N+1, 3)``, ``inputs (N, 2)`` = (v, w), ``slack (m,)`` (empty without a soft terminal
    set), ``cost`` (objective value), ``success``, backend ``status`` message, ``iterations``,
    ``duals`` (backend-specific multipliers, for the warm start).
    """

    states: np.ndarray
    inputs: np.ndarray
    slack: np.ndarray
    cost: float
    success: bool
    status: str
    iterations: int
    duals: object = None


class MissingExtraError(QpmpcError, ImportError):
    """An optional dependency is not installed (an ``ImportError`` that the CLI reports in one
    line, exit code 2)."""

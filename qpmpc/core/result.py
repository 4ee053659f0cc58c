"""Result objects of the controllers (``OptimizeResult``-like: attributes and a dict view)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from enum import Enum, IntEnum

import numpy as np


def stage_timings(stages: tuple[str, ...], ticks_ns: tuple[int, ...]) -> dict:
    """``{stage: µs}`` from ``len(stages) + 1`` ``perf_counter_ns`` ticks, plus ``"total"``."""
    ticks = iter(ticks_ns)
    t0 = a = next(ticks)
    out = {}
    for s, b in zip(stages, ticks, strict=True):  # one pass, no slices (runs every step)
        out[s] = (b - a) * 1e-3
        a = b
    out["total"] = (a - t0) * 1e-3
    return out


class _StrEnum(str, Enum):
    """A string-valued enum that prints, compares and serializes (JSON) as its value."""

    def __str__(self) -> str:
        return str(self.value)

    __hash__ = str.__hash__  # a member and its value are the same dictionary key


class SolverStatus(IntEnum):
    """What the optimizer of a step reported, solver-independent."""

    NOT_RUN = 0
    SOLVED = 1
    SOLVED_INACCURATE = 2
    MAX_ITER = 3
    FAILED = 4


class FallbackReason(_StrEnum):
    """Why a step did not apply its fresh optimum."""

    SOLVER_STATUS = "solver_status"  # the solver returned a status the gate does not accept
    SOLVER_ERROR = "solver_error"  # the solver raised
    NON_FINITE = "non_finite_solution"
    INPUT_BOX = "input_box_violation"
    BAD_INPUT = "bad_input"


class FallbackSource(_StrEnum):
    """What a fallback applied instead: the next input of the previous plan, the LQR law at the
    current reference twist (saturated to ``U``), or the reference twist itself."""

    SHIFTED = "shifted"
    LQR_LAW = "lqr_law"
    FEEDFORWARD = "feedforward"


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
        The solver's own status code (OSQP's; 0 where nothing was solved).
    solver_status : SolverStatus
        The solver's outcome, solver-independent.
    iterations : int
        OSQP iterations.
    error : ndarray (3,)
        Tracking error ``p_e = (xe, ye, the)`` at the measured pose [m, m, rad].
    predicted_states : ndarray (N+1, 3)
        Predicted errors (NaN where unavailable).
    predicted_inputs : ndarray (N, 2)
        Predicted commands ``(v, w)`` (NaN where unavailable).
    cost : float
        Optimal value of the QP objective (``J`` of docs/design.md §2 in the linear model); NaN
        if none.
    timings_us : dict
        Wall time per stage [µs] (keys from ``STAGES`` that were run) and ``"total"``.
    fallback : bool
        True when the command is not the fresh optimum (solve failed, was unusable or the input
        was bad); ``fallback_reason`` (:class:`FallbackReason`) says why and ``fallback_source``
        (:class:`FallbackSource`) what was applied.
    slack_active : bool
        True when the soft terminal constraint needed its slack: max slack above
        ``10 * (eps_abs + eps_rel)``, the solver's resolution.
    slack_max : float
        Largest terminal slack of the solution (0 without a soft terminal set).
    terminal_certified : bool
        The horizon-end twist had a certified terminal set (whether imposed or not).
    terminal_imposed : bool
        The certified set's rows were imposed in this step's problem.
    terminal_cut_rounds : int
        Terminal slot rows (``MPCConfig.terminal_slots``): QP solves made again this step with
        violated set rows cut in (:mod:`qpmpc.mpc.terminal_slots`).
    terminal_cuts_exhausted : bool
        The cut rounds (or the iteration cap) ran out with a set row still violated; the plan
        stands (its input box holds) and ``slack_max`` is the set's largest violation.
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
    fallback_reason: FallbackReason | None = None
    fallback_source: FallbackSource | None = None
    slack_active: bool = False
    slack_max: float = 0.0
    terminal_certified: bool = False
    terminal_imposed: bool = False
    solver_status: SolverStatus = SolverStatus.NOT_RUN
    terminal_cut_rounds: int = 0
    terminal_cuts_exhausted: bool = False

    def __getitem__(self, key: str):
        return getattr(self, key)

    def keys(self):
        return asdict(self).keys()

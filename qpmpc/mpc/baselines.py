"""Explicit tracking laws with the same ``step`` API as :class:`~qpmpc.TrackingMPC` (baselines)."""

from __future__ import annotations

import time

import numpy as np

from ..core.config import MPCConfig
from ..core.result import FallbackSource, StepResult
from ..model.lqr import LQRCache, lqr_command
from ..model.measurement import reference_at, validate_pose, validate_time
from ..model.models import tracking_error
from ..model.references import Reference
from ..model.saturation import saturate
from ..terminal.paper_region import corrected_law


class _LawController:
    """Common part: sample the reference, form the error, apply a law, saturate to ``U``."""

    #: No terminal provider and no solver to cap: explicit laws.
    terminal = None
    iteration_cap = False

    def __init__(self, config: MPCConfig, reference: Reference) -> None:
        if not isinstance(config, MPCConfig):
            raise TypeError(f"config must be an MPCConfig, got {type(config).__name__}")
        reference.check_input_bounds(config.v_max, config.w_max)
        self.config = config
        self.reference = reference
        self._t = np.empty(1)

    def reset(self) -> None:
        """Laws are stateless; present for API symmetry."""

    def set_max_iter(self, max_iter: int) -> None:
        """Ignored: a law has no solver."""

    def _law(self, p: np.ndarray, v_r: float, w_r: float) -> np.ndarray:
        raise NotImplementedError

    def step(self, pose, t: float) -> StepResult:
        """Command ``(v, w)`` in ``U`` for ``pose (3,)`` at time ``t`` [s]."""
        t0 = time.perf_counter_ns()
        q = validate_pose(pose)
        self._t[0] = validate_time(t)
        ref = self.reference.at(self._t)[0]
        p = tracking_error(q, ref)
        u = saturate(self._law(p, ref[3], ref[4]), self.config.v_max, self.config.w_max)
        dt_us = (time.perf_counter_ns() - t0) * 1e-3
        return StepResult(u=u, status="law", error=p, timings_us={"total": dt_us})

    def fallback_command(self, t: float, pose=None) -> tuple[np.ndarray, str]:
        """The reference twist at ``t`` [s] (in ``U``)."""
        ref = reference_at(self.reference, t)
        u = saturate(ref[3:5].copy(), self.config.v_max, self.config.w_max)
        return u, FallbackSource.FEEDFORWARD


class PaperTerminalLaw(_LawController):
    """The paper's terminal controller, corrected (docs/design.md §5), saturated to ``U``:
    ``v = v_r cos(the) + k1 xe``, ``w = w_r + k2 the`` (gains ``config.k1``, ``config.k2``),
    tracking ``reference``."""

    def _law(self, p, v_r, w_r):
        return corrected_law(p, v_r, w_r, self.config.k1, self.config.k2)


class LQRLaw(_LawController):
    """LQR on the reference linearization at the current twist, saturated to ``U``:
    ``u_e = K p``, i.e. ``v = v_r cos(the) - (Kp)_1``, ``w = w_r - (Kp)_2``; weights, sample time
    and bounds from ``config``, tracking ``reference``."""

    def __init__(self, config: MPCConfig, reference: Reference) -> None:
        super().__init__(config, reference)
        self._lqr = LQRCache(config.dt, config.Q, config.P, v_floor=0.05 * config.v_max)

    def _law(self, p, v_r, w_r):
        return lqr_command(p, self._lqr.get(v_r, w_r).K, v_r, w_r)

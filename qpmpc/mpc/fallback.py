"""The safe command of a controller when its optimum is unusable (docs/design.md §7).

In order: the next input of the previous plan while it lasts (``shifted``), the LQR law at the
current reference twist on the measured error (``lqr_law``; needs a finite pose), the reference
twist (``feedforward``). Every command is saturated to ``U``.
"""

from __future__ import annotations

import numpy as np

from ..core.config import MPCConfig
from ..core.result import FallbackSource
from ..model.lqr import LQRCache, lqr_command
from ..model.models import tracking_error
from ..model.saturation import saturate
from .plan import Plan


class SafeCommand:
    """The fallback chain of one controller (its config and its :class:`~qpmpc.mpc.plan.Plan`)."""

    def __init__(self, config: MPCConfig, plan: Plan, lqr=None) -> None:
        """``lqr``: the gains' table (an object with ``get(v_r, w_r).K``), e.g. the
        :class:`~qpmpc.model.lqr.LQRGrid` of a grid terminal provider, so that the law is the one
        the generated C tabulates; default an :class:`LQRCache` at 1e-3 resolution."""
        self.config = config
        self.plan = plan
        self.lqr = lqr or LQRCache(
            config.dt, config.Q, config.P, resolution=1e-3, v_floor=0.05 * config.v_max
        )

    def law(self, p: np.ndarray, v_r: float, w_r: float) -> np.ndarray:
        """The LQR law ``u_e = K p`` at the twist ``(v_r, w_r)``, saturated to ``U``."""
        cfg = self.config
        u = lqr_command(p, self.lqr.get(v_r, w_r).K, v_r, w_r)
        return saturate(u, cfg.v_max, cfg.w_max)

    def __call__(
        self, t: float, q: np.ndarray | None, ref0: np.ndarray
    ) -> tuple[np.ndarray, FallbackSource]:
        """``(u (2,), source)`` at time ``t`` [s] for the pose ``q (3,)`` (``None`` if unknown or
        not finite) and the reference sample ``ref0 (5,)`` at ``t``."""
        cfg = self.config
        u = self.plan.input_at(t, cfg.dt)
        if u is not None:
            return saturate(u, cfg.v_max, cfg.w_max), FallbackSource.SHIFTED
        if q is not None and np.all(np.isfinite(q)) and np.all(np.isfinite(ref0)):
            return self.law(tracking_error(q, ref0), ref0[3], ref0[4]), FallbackSource.LQR_LAW
        u = np.nan_to_num(np.asarray(ref0[3:5], dtype=float).copy(), nan=0.0)
        return saturate(u, cfg.v_max, cfg.w_max), FallbackSource.FEEDFORWARD

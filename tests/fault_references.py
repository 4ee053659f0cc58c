"""References with injected faults, shared by the fault tests of the Python and the C step."""

from __future__ import annotations

import numpy as np

from qpmpc import Reference


class NaNWindow(Reference):
    """``base`` (a constant-twist reference) with NaN samples for ``lo <= t < hi``."""

    name = "nan-window"

    def __init__(self, base: Reference, lo: float, hi: float) -> None:
        self.base, self.lo, self.hi = base, lo, hi

    def at(self, t):
        out = self.base.at(t)
        t = np.atleast_1d(np.asarray(t, dtype=float))
        out[(t >= self.lo) & (t < self.hi)] = np.nan
        return out

    def check_input_bounds(self, v_max, w_max, t_end=None, tol=1e-9):
        return None  # the NaN window is the fault under test, not a configuration error

    def _twist_samples(self, t_end):
        return self.base._twist_samples(t_end)

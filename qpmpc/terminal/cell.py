"""The data of the certified terminal sets: twist cells, construction parameters, a certified set.

Owns three plain value types shared by the construction (:mod:`qpmpc.terminal.search`), the
in-memory cell cache (:mod:`qpmpc.terminal.cache`) and the on-disk store
(:mod:`qpmpc.terminal.store`): :class:`TwistCell` (a box of reference twists), :class:`SetParams`
(every tuning number of the construction; part of the disk cache key) and :class:`CertifiedSet`
(what the QP and the generated C code use: ``H``, ``h``, ``K``, ``P_f``, ``cell``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["CertifiedSet", "SetParams", "TwistCell"]


@dataclass(frozen=True)
class TwistCell:
    """A box of reference twists ``[v_lo, v_hi] x [w_lo, w_hi]`` [m/s, rad/s]."""

    v_lo: float
    v_hi: float
    w_lo: float
    w_hi: float

    @property
    def center(self) -> tuple[float, float]:
        """Geometric centre in ``v`` (the grid is logarithmic in ``v``), midpoint in ``w``."""
        return math.sqrt(self.v_lo * self.v_hi), 0.5 * (self.w_lo + self.w_hi)

    def contains(self, v: float, w: float) -> bool:
        """Whether the twist ``(v, w)`` lies in the closed cell."""
        return self.v_lo <= v <= self.v_hi and self.w_lo <= w <= self.w_hi

    def twists(self, dense: bool = False) -> np.ndarray:
        """Twists the checks are run for, ``(k, 2)``: centre and corners; with ``dense`` also
        the edge midpoints (a 3 x 3 grid)."""
        vc, wc = self.center
        if dense:
            vs, ws = (self.v_lo, vc, self.v_hi), (self.w_lo, wc, self.w_hi)
            return np.array([(v, w) for v in vs for w in ws])
        return np.array(
            [
                (vc, wc),
                (self.v_lo, self.w_lo),
                (self.v_lo, self.w_hi),
                (self.v_hi, self.w_lo),
                (self.v_hi, self.w_hi),
            ]
        )


@dataclass(frozen=True)
class SetParams:
    """Tuning of the construction (see :mod:`qpmpc.terminal.search`).

    ``alpha``: cost margin (> 1); ``lam_frac``: contraction of the shape map,
    ``lam_tau = rho_tau + lam_frac (1 - rho_tau)``; ``tau_min`` [s]: the shape polytope is built
    for the closed loop's Euler map over ``tau = max(dt, tau_min)`` (below ``tau_min`` the
    one-step contraction becomes ``1 - (dt / tau) (1 - lam_tau)``, a rate per unit time);
    ``axis_starts``: when the cold box search also starts from a cube stretched along each axis
    (``"small_dt"``: for ``dt < tau_min``; ``"always"``; ``"never"``);
    ``max_rows``: most rows a set may have; ``v_log_step``: cell width in ``ln v``;
    ``w_step_rel``: cell width in ``w`` as a multiple of the cell's lowest ``v`` [1/m];
    ``max_level``: how often a cell that cannot be certified is halved; ``v_min`` [m/s]: no set
    below this reference speed; sample counts and evaluation budgets of the box search
    (``search_interior``, ``search_boundary`` points; ``search_evals`` box evaluations from a cold
    start, ``warm_search_evals`` from a neighbour's box, ``polish_evals`` to polish) and of the
    final certification (``final_interior``, ``final_boundary`` points); ``safety``: the final
    scale is this fraction of the largest one that passed (then checked again); ``seed``: of the
    sampling.
    """

    alpha: float = 1.25
    lam_frac: float = 0.5
    max_rows: int = 64
    v_log_step: float = math.log(1.1)
    w_step_rel: float = 0.2
    max_level: int = 4
    v_min: float = 1e-3
    search_interior: int = 300
    search_boundary: int = 300
    search_evals: int = 60
    warm_search_evals: int = 6
    polish_evals: int = 30
    final_interior: int = 2000
    final_boundary: int = 1500
    safety: float = 0.97
    seed: int = 0
    tau_min: float = 0.1
    axis_starts: str = "small_dt"


@dataclass(frozen=True)
class CertifiedSet:
    """A certified terminal set for a twist cell.

    ``H (m, 3)`` unit-norm rows, ``h (m,)`` [m-ish]: the set ``{H p <= h}``; ``K (2, 3)``, ``P_f
    (3, 3)``; ``vertices (nv, 3)``; ``cell``; ``box (3,)`` and ``scale`` of the construction
    (the set is ``scale`` times the admissible polytope for ``box``); ``lam``: one-step
    contraction of the linear closed loop on the shape, ``rho``: its spectral radius;
    ``volume`` [m^2 rad]; ``extent (3,)``: largest ``|xe|, |ye|, |the|`` in the set;
    ``build_time_s`` (0 when loaded from disk); ``checked``: number of (point, twist) pairs
    checked; ``tau`` [s]: time step of the shape map.
    """

    H: np.ndarray
    h: np.ndarray
    K: np.ndarray
    P_f: np.ndarray
    vertices: np.ndarray
    cell: TwistCell
    scale: float
    box: np.ndarray
    lam: float
    rho: float
    volume: float
    extent: np.ndarray
    build_time_s: float
    checked: int
    tau: float = math.nan

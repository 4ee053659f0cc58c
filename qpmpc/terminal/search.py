"""Construction of one certified terminal set: LQR ingredients, shape polytope, box search.

Owns the optimizer that turns a cell of reference twists into a :class:`CertifiedSet`
(docs/design.md §5). The terminal law is ``u_e = K p`` and the terminal cost ``V_f(p) = p' P_f p``;
a set ``X = {p : H p <= h}`` is *certified* for a cell ``C = [v_lo, v_hi] x [w_lo, w_hi]`` when, for
every twist of the cell, every ``p`` in ``X`` satisfies, for the **nonlinear** sampled-data map,
``u in U``, ``p+ in X`` and ``V_f(p+) - V_f(p) + dt (p'Qp + u_e'P u_e) <= 0``, and the same three
hold for the QP's linear model (:mod:`qpmpc.terminal.certify`).

For one cell (numbers from the cell centre unless stated):

1. LQR on the discretized linearization (``Qd = Q dt``, ``Rd = P dt``): ``K``, ``A_cl = A - B K``.
2. ``P_f`` from ``A_cl' P_f A_cl - P_f = -alpha (Qd + K' Rd K)`` with ``alpha > 1``: the margin
   ``(alpha - 1) dt l(p)`` absorbs the cubic terms of the nonlinear map and the twist spread.
3. Shape: the maximal ``lam_tau``-contractive admissible polytope (Gilbert–Tan) of the input rows
   and a state box ``|p_i| <= b_i`` for the map ``M = I + tau G``, ``G = (A_cl - I) / dt``,
   ``tau = max(dt, tau_min)`` (``M = A_cl`` when ``dt >= tau_min``). By convexity,
   ``A_cl p = (1 - dt/tau) p + (dt/tau) M p``, so the polytope is contractive for ``A_cl`` with
   ``lam = 1 - (dt/tau)(1 - lam_tau)``: a contraction *rate* per unit time that, like the cost
   margin, converges to its continuous-time counterpart as ``dt -> 0``, while the number of rows
   stays bounded (Gilbert–Tan on ``A_cl`` itself needs rows ~ ``1/dt``).
4. The largest scale ``s <= 1`` (bisection) such that ``s X`` passes the nonlinear checks on its
   vertices and uniform interior and boundary samples, for the cell's corner and centre twists.
5. The box ``b`` maximises the certified volume (step 4 inside): compass searches in ``log b``
   from two starts (below ``tau_min``, by default, five: the optima there differ in shape for
   tiny changes of ``dt``), then Nelder-Mead; a cell next to a built one starts from its box
   and runs a short compass search only. A set is a local optimum, not the largest possible.
6. A final certification of ``safety * s`` with fresh, denser samples and nine twists per cell;
   the scale is halved and bisected again if anything fails. The returned scale was checked.

Soundness rests on sampling, not on a proof; :mod:`qpmpc.terminal.verify` repeats the checks
independently.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import scipy.linalg
from scipy.optimize import minimize

from ..core.errors import ConfigError
from ..model.lqr import lqr_for_twist
from .cell import CertifiedSet, SetParams, TwistCell
from .certify import law_checks, linear_checks
from .geometry import (
    maximal_admissible_set,
    polytope_volume,
    sample_boundary,
    sample_polytope,
)

__all__ = ["build_certified_set"]


@dataclass
class _Candidate:
    volume: float
    scale: float
    box: np.ndarray
    H: np.ndarray  # normalized, set {H p <= 1} before scaling
    V: np.ndarray


class _CellBuilder:
    """Everything fixed for one cell: LQR, ``P_f``, shape map, input rows; evaluates boxes."""

    def __init__(self, cell: TwistCell, dt, Q, P, v_max, w_max, params: SetParams) -> None:
        self.cell, self.dt, self.Q, self.P = cell, dt, Q, P
        self.v_max, self.w_max, self.prm = v_max, w_max, params
        vc, wc = cell.center
        sol = lqr_for_twist(vc, wc, dt, Q, P)
        self.K = K = sol.K
        self.Acl = sol.A - sol.B @ K
        self.tau = max(dt, params.tau_min)
        if self.tau == dt:
            self.M = self.Acl
        else:
            self.M = np.eye(3) + (self.tau / dt) * (self.Acl - np.eye(3))
        self.rho = float(max(abs(np.linalg.eigvals(self.M))))
        if self.rho >= 1.0:
            raise ConfigError("the shape map I + tau G is not stable; lower tau_min")
        self.lam_tau = self.rho + params.lam_frac * (1.0 - self.rho)
        self.lam = 1.0 - (dt / self.tau) * (1.0 - self.lam_tau)
        Qcl = (Q + K.T @ P @ K) * dt
        Pf = scipy.linalg.solve_discrete_lyapunov(self.Acl.T, params.alpha * Qcl)
        self.P_f = 0.5 * (Pf + Pf.T)
        # du = -K p within the box for every twist of the cell.
        self.F = np.vstack([-K[0], -K[1], K[0], K[1]])
        self.g = np.array(
            [v_max - cell.v_hi, w_max - cell.w_hi, cell.v_lo, w_max + cell.w_lo], dtype=float
        )
        self.tw_search = cell.twists(dense=False)
        self.tw_final = cell.twists(dense=True)
        self.evals = 0

    def shape(self, box: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rows ``H`` (set ``{H p <= 1}``) and vertices of the shape polytope for ``box (3,)``."""
        C = np.vstack([self.F, np.eye(3), -np.eye(3)])
        d = np.concatenate([self.g, box, box])
        H, V, _ = maximal_admissible_set(self.M / self.lam_tau, C, d)
        return H, V

    def passes(self, X: np.ndarray, H: np.ndarray, s: float, twists: np.ndarray) -> bool:
        """Whether ``s X`` passes the nonlinear checks for ``s {H p <= 1}`` at ``twists``."""
        chk = law_checks(
            s * X,
            twists,
            self.K,
            self.P_f,
            H,
            np.full(len(H), s),
            self.Q,
            self.P,
            self.v_max,
            self.w_max,
            self.dt,
        )
        return not chk.any_violation

    def largest_scale(
        self,
        X: np.ndarray,
        H: np.ndarray,
        twists: np.ndarray,
        s_hi: float = 1.0,
        s_lo: float = 0.0,
        rtol: float = 0.003,
    ) -> float:
        """Largest ``s`` in ``[s_lo, s_hi]`` (to ``rtol``) with ``s X`` passing the checks.

        With ``s_lo > 0`` only scales above ``s_lo`` are of interest: returns 0 at once if
        ``s_lo`` fails. Without, returns 0 if nothing above 1e-7 passes.
        """
        if s_lo > 0.0:
            if not self.passes(X, H, s_lo, twists):
                return 0.0
            if self.passes(X, H, s_hi, twists):
                return s_hi
            lo, hi = s_lo, s_hi
        elif self.passes(X, H, s_hi, twists):
            return s_hi
        else:
            s = s_hi
            while True:
                s *= 0.5
                if s < 1e-7:
                    return 0.0
                if self.passes(X, H, s, twists):
                    break
            lo, hi = s, 2.0 * s
        while hi / lo > 1.0 + rtol:
            mid = math.sqrt(lo * hi)
            if self.passes(X, H, mid, twists):
                lo = mid
            else:
                hi = mid
        return lo

    def evaluate(self, box: np.ndarray, need: float = 0.0) -> _Candidate | None:
        """Certified volume of the shape for ``box`` (fast sample set), or ``None`` when it is
        not certifiable or (``need > 0``) cannot reach the volume ``need``."""
        self.evals += 1
        try:
            H, V = self.shape(box)
        except ValueError:
            return None
        if len(H) > self.prm.max_rows:
            return None
        vol1 = polytope_volume(V)
        s_lo = 0.0
        if need > 0.0:
            s_lo = (need / vol1) ** (1.0 / 3.0)
            if s_lo > 1.0:
                return None
        lin = linear_checks(
            V,
            self.tw_final,
            self.K,
            self.P_f,
            H,
            np.ones(len(H)),
            self.Q,
            self.P,
            self.v_max,
            self.w_max,
            self.dt,
        )
        if not all(lin.values()):
            return None
        if s_lo > 0.0 and not self.passes(V, H, s_lo, self.tw_search):
            return None  # the vertices alone already rule it out
        rng = np.random.default_rng(self.prm.seed + self.evals)
        X = np.vstack(
            [
                V,
                sample_polytope(V, self.prm.search_interior, rng),
                sample_boundary(V, self.prm.search_boundary, rng),
            ]
        )
        s = self.largest_scale(X, H, self.tw_search, s_lo=s_lo, rtol=0.03)
        if s <= 0.0:
            return None
        return _Candidate(vol1 * s**3, s, np.asarray(box, float), H, V)


def _tighten(builder: _CellBuilder, cand: _Candidate, max_evals: int) -> _Candidate:
    """While the certified scale is below 1, replace the box by the certified extents: the
    admissible polytope for ``s b`` contains ``s`` times the one for ``b`` (its input rows are
    looser), so this can only gain volume if it still certifies."""
    while cand.scale < 0.98 and builder.evals < max_evals:
        nxt = builder.evaluate(cand.box * cand.scale, need=cand.volume * 1.005)
        if nxt is None:
            break
        cand = nxt
    return cand


def _nelder_mead(builder: _CellBuilder, start: _Candidate, max_evals: int) -> _Candidate:
    """Maximise the certified volume over ``log(box)`` with Nelder-Mead (``max_evals``)."""
    best = [_tighten(builder, start, max_evals)]

    def f(x: np.ndarray) -> float:
        cand = builder.evaluate(np.exp(x))
        if cand is None:
            return 1e3
        if cand.volume > best[0].volume:
            best[0] = cand
        return -math.log(cand.volume)

    x0 = np.log(best[0].box * min(1.0, best[0].scale))
    simplex = np.vstack([x0, x0 + np.diag(np.full(3, math.log(2.0)))])
    budget = max(0, max_evals - builder.evals)
    if budget > 4:
        minimize(
            f,
            x0,
            method="Nelder-Mead",
            options={"initial_simplex": simplex, "maxfev": budget, "xatol": 0.02, "fatol": 0.005},
        )
    return _tighten(builder, best[0], max_evals + 4)


def _coordinate_search(
    builder: _CellBuilder, start: _Candidate, steps: tuple[float, ...], max_evals: int
) -> _Candidate:
    """Maximise the certified volume over ``log(box)`` by a compass search (a candidate is only
    scaled in full when it beats the best so far), tightening after every gain."""
    best = _tighten(builder, start, max_evals)
    for step in steps:
        improved = True
        while improved and builder.evals < max_evals:
            improved = False
            for i in range(3):
                for sgn in (1.0, -1.0):
                    if builder.evals >= max_evals:
                        break
                    box = best.box.copy()
                    box[i] *= math.exp(sgn * step)
                    cand = builder.evaluate(box, need=best.volume * 1.005)
                    if cand is not None:
                        best, improved = _tighten(builder, cand, max_evals), True
                        break
                if improved:
                    break
    return best


_COLD_STEPS = tuple(math.log(f) for f in (4.0, 2.0, 1.41, 1.19, 1.09))
_WARM_STEPS = (math.log(1.19), math.log(1.09))


def _start_shapes(b: _CellBuilder) -> list[np.ndarray]:
    """Box shapes the cold search starts from: the box-free polytope's bounding box, a cube and
    (per ``SetParams.axis_starts``) the cube stretched to the bounding box along each axis."""
    far = np.array([10.0, 10.0, math.pi / 2])
    try:
        ext = np.abs(b.shape(far)[1]).max(axis=0)
    except ValueError:
        ext = far
    cube = np.full(3, min(ext.min(), 1.0))
    shapes = [ext, cube]
    mode = b.prm.axis_starts
    if mode == "always" or (mode == "small_dt" and b.dt < b.prm.tau_min):
        for i in range(3):
            s = cube.copy()
            s[i] = ext[i]
            shapes.append(s)
    return shapes


def _cold_search(b: _CellBuilder) -> _Candidate | None:
    """Box search from scratch: each start shape shrunk by factors of 4 until it certifies; a
    compass search from each start (the landscape has several local maxima of similar volume
    and different shape), then Nelder-Mead from the best (it follows ridges)."""
    starts: list[_Candidate] = []
    for shape in _start_shapes(b):
        first = None
        for f in 0.25 ** np.arange(8):
            cand = b.evaluate(shape * f, need=0.0 if first is None else first.volume * 1.005)
            if cand is not None:
                first = cand
        if first is not None:
            starts.append(first)
    if not starts:
        return None
    searched = (
        _coordinate_search(b, st, _COLD_STEPS, b.evals + b.prm.search_evals // len(starts))
        for st in starts
    )
    best = max(searched, key=lambda cand: cand.volume)  # the first of the largest
    return _nelder_mead(b, best, b.evals + b.prm.polish_evals)


def _final(b: _CellBuilder, best: _Candidate, t0: float) -> CertifiedSet | None:
    """Certify ``safety * scale`` of ``best`` with fresh, denser samples and nine twists
    (invariance is not monotone in the scale for a nonlinear map, so the returned scale is one
    that was checked, never interpolated)."""
    prm = b.prm
    rng = np.random.default_rng(prm.seed + 10_000)
    V, H = best.V, best.H
    X = np.vstack(
        [
            V,
            sample_polytope(V, prm.final_interior, rng),
            sample_boundary(V, prm.final_boundary, rng),
        ]
    )
    s = b.largest_scale(X, H, b.tw_final, s_hi=prm.safety * best.scale)
    if s <= 0.0:
        return None
    norms = np.linalg.norm(H, axis=1)
    Vs = V * s
    return CertifiedSet(
        H=H / norms[:, None],
        h=s / norms,
        K=b.K,
        P_f=b.P_f,
        vertices=Vs,
        cell=b.cell,
        scale=s,
        box=best.box,
        lam=b.lam,
        rho=b.rho,
        volume=polytope_volume(Vs),
        extent=np.abs(Vs).max(axis=0),
        build_time_s=time.perf_counter() - t0,
        checked=len(X) * len(b.tw_final),
        tau=b.tau,
    )


def build_certified_set(
    cell: TwistCell,
    dt: float,
    Q: np.ndarray,
    P: np.ndarray,
    v_max: float,
    w_max: float,
    params: SetParams | None = None,
    box0: np.ndarray | None = None,
) -> CertifiedSet | None:
    """Certified set for ``cell`` (module docstring), or ``None`` if the cell cannot be certified
    (too wide for the linear checks, touching the bounds of ``U``, or too many rows).

    ``dt`` [s]; ``Q (3, 3)``, ``P (2, 2)``; ``v_max`` [m/s], ``w_max`` [rad/s]. ``box0 (3,)``:
    start the box search there (a neighbouring cell's box) instead of from scratch.
    """
    prm = params or SetParams()
    t0 = time.perf_counter()
    if not (0 < cell.v_lo and cell.v_hi < v_max and -w_max < cell.w_lo and cell.w_hi < w_max):
        return None
    try:
        b = _CellBuilder(cell, dt, np.asarray(Q, float), np.asarray(P, float), v_max, w_max, prm)
    except ConfigError:
        return None
    start = None
    steps: tuple[float, ...] = ()
    budget = 0
    if box0 is not None:
        start = b.evaluate(np.asarray(box0, float))
        steps, budget = _WARM_STEPS, prm.warm_search_evals
    if start is None:
        start = _cold_search(b)
        if start is None:
            return None
        steps, budget = (), 0
    best = _coordinate_search(b, start, steps, b.evals + budget)
    return _final(b, best, t0)

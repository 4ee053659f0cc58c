"""Certified polyhedral terminal sets for the LQR terminal law (design.md §5, issue 3).

The terminal law is ``u_e = K p``, i.e. ``v = v_r cos(the) - (Kp)_1``, ``w = w_r - (Kp)_2``, and
the terminal cost ``V_f(p) = p' P_f p``. A set ``X = {p : H p <= h}`` is *certified* for a cell of
reference twists ``C = [v_lo, v_hi] x [w_lo, w_hi]`` when, for every twist in the cell, every
``p`` in ``X`` satisfies, for the **nonlinear** sampled-data error map ``p+ = error_step(p, u, v_r,
w_r, dt)``:

* admissibility ``u in U`` (``0 <= v <= v_max``, ``|w| <= w_max``);
* invariance ``p+ in X``;
* decrease ``V_f(p+) - V_f(p) + dt (p'Qp + u_e'P u_e) <= 0``;

and, so that the tracking QP (which predicts with the linearization ``p+ = A p + B du``) can use
the standard MPC argument, the same three properties hold for the linear model with
``du = -K p`` (checked exactly: on the vertices for the linear conditions, by an eigenvalue for
the quadratic one).

Construction for one cell (all numbers from the cell centre unless stated):

1. LQR on the discretized linearization (``Qd = Q dt``, ``Rd = P dt``): ``K``, ``A_cl = A - B K``,
   spectral radius ``rho``.
2. ``P_f`` from the Lyapunov equation ``A_cl' P_f A_cl - P_f = -alpha (Qd + K' Rd K)`` with
   ``alpha > 1``: the margin ``(alpha - 1) l(p)`` absorbs the cubic terms of the nonlinear map
   (with ``alpha = 1`` the decrease fails arbitrarily close to the origin) and the twist spread
   of the cell.
3. Maximal ``lam``-contractive admissible polytope (Gilbert–Tan on ``A_cl / lam`` with
   ``rho < lam < 1``) of the input rows, taken for the worst twist of the cell, and a state box
   ``|p_i| <= b_i``. Contraction gives the margin that keeps the set invariant under the
   nonlinear map once it is small enough (a merely invariant polytope has boundary points mapped
   onto the boundary, where any second-order term pushes them out at every scale).
4. The largest scale ``s <= 1`` (bisection) such that ``s X`` passes the nonlinear checks on its
   vertices, uniform interior samples and uniform boundary samples, for the cell's corner and
   centre twists.
5. The box ``b`` is chosen to maximise the certified volume (step 4 inside): compass searches
   in ``log b`` from two starts (the box-free polytope's bounding box and a cube, shrunk until
   they certify), then Nelder-Mead; a cell next to one already built starts from its box and
   only runs a short compass search. A set is therefore a local optimum, not the largest
   possible.
6. A final certification of ``safety * s`` (0.97 s) with fresh, denser samples and nine twists
   per cell (corners, edge midpoints, centre); the scale is halved and bisected again if
   anything fails. The scale that is returned is one that was checked.

Soundness rests on sampling (vertices plus many interior and boundary points, and a grid of
twists over the cell), not on a proof; the verifier (:mod:`qpmpc.verify`) repeats the checks at
the exact twist with independent samples and over 10 s of closed loop. The linear-model checks
are exact. Cost on this 2-core machine: ~0.2-0.8 s for a cell built from scratch, ~50 ms for a
neighbour of a built cell (``figure8``: 52 cells, ~5 s in all).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
from scipy.optimize import linprog
from scipy.spatial import ConvexHull, Delaunay, QhullError

from .discretization import discretize_reference
from .errors import ConfigError
from .lqr import lqr_for_twist
from .models import error_step

#: Relative tolerance of set membership in the checks (floating-point noise of ``H p``).
MEMBERSHIP_RTOL = 1e-9


# ---------------------------------------------------------------------------------- polytopes
def polytope_from_rows(rows: np.ndarray, dedupe: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Irredundant rows and vertices of ``{p : rows @ p <= 1}`` (``rows (m, 3)``).

    Uses polar duality: the set is bounded iff the origin is interior to ``conv(rows)``; the
    hull's vertices are the irredundant rows and each hull facet ``n.x = c`` gives the vertex
    ``n / c`` (a vertex where more than three facets meet appears once per triangle unless
    ``dedupe``). Raises :class:`ValueError` when the set is unbounded or degenerate.
    """
    rows = np.asarray(rows, dtype=float)
    try:
        hull = ConvexHull(rows)
    except QhullError as exc:
        raise ValueError(f"degenerate polytope rows ({exc.args[0].splitlines()[0]})") from None
    off = -hull.equations[:, 3]
    if np.any(off <= 1e-12 * np.abs(rows).max()):
        raise ValueError("the polytope is unbounded (origin not interior to the rows' hull)")
    V = hull.equations[:, :3] / off[:, None]
    return rows[np.sort(hull.vertices)], (_unique_points(V) if dedupe else V)


def _unique_points(V: np.ndarray, rtol: float = 1e-9) -> np.ndarray:
    """``V (n, 3)`` with near-duplicates (coplanar triangles of one facet) merged."""
    scale = max(float(np.abs(V).max()), 1e-300)
    key = np.round(V / (rtol * scale)).astype(np.int64)
    _, idx = np.unique(key, axis=0, return_index=True)
    return V[np.sort(idx)]


def maximal_admissible_set(
    M: np.ndarray, C: np.ndarray, d: np.ndarray, max_steps: int = 4000, tol: float = 1e-9
) -> tuple[np.ndarray, np.ndarray, int]:
    """Gilbert–Tan maximal admissible set ``{p : C M^k p <= d, k >= 0}`` of ``p+ = M p``.

    ``M (3, 3)`` with spectral radius < 1, ``C (r, 3)``, ``d (r,) > 0`` such that ``{C p <= d}``
    is bounded. Rows are added in doubling blocks; the set after step ``k`` is final once the
    rows of step ``k + 1`` are redundant, which is tested exactly on the vertices (a linear
    function's maximum over a polytope is attained at a vertex). Returns normalized irredundant
    rows ``H (m, 3)`` (the set is ``{H p <= 1}``), its vertices ``(nv, 3)`` and ``k``.
    """
    d = np.asarray(d, dtype=float)
    if np.any(d <= 0):
        raise ValueError("maximal_admissible_set needs d > 0 (origin in the interior)")
    if max(abs(np.linalg.eigvals(M))) >= 1.0:
        raise ValueError("maximal_admissible_set needs a strictly stable M")
    Pk = np.asarray(C, float) / d[:, None]
    H, V = polytope_from_rows(Pk, dedupe=False)
    k, block = 0, 1
    while True:
        nxt = Pk @ M
        if float((V @ nxt.T).max()) <= 1.0 + tol:
            return H, _unique_points(V), k
        if k >= max_steps:
            raise ValueError(f"maximal_admissible_set not determined within {max_steps} steps")
        new = []
        for _ in range(block):
            Pk = Pk @ M
            new.append(Pk)
            k += 1
        H, V = polytope_from_rows(np.vstack([H, *new]), dedupe=False)
        block *= 2


def _lp_max(c: np.ndarray, A: np.ndarray, b: np.ndarray) -> float:
    """``max c.p s.t. A p <= b`` with HiGHS (``inf`` if unbounded)."""
    r = linprog(-c, A_ub=A, b_ub=b, bounds=[(None, None)] * A.shape[1], method="highs")
    if r.status == 3:
        return math.inf
    if r.status != 0:
        raise ValueError(f"LP failed: {r.message}")
    return -float(r.fun)


def remove_redundant_rows_lp(H: np.ndarray, h: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Indices of the irredundant rows of ``{H p <= h}``, one HiGHS LP per row.

    Row ``i`` is redundant when ``max H_i p`` subject to the other rows (and ``H_i p <= h_i + 1``
    to keep the LP bounded) does not exceed ``h_i``.
    """
    keep = []
    idx = np.arange(len(h))
    for i in idx:
        others = idx != i
        A = np.vstack([H[others], H[i]])
        b = np.append(h[others], h[i] + 1.0)
        if _lp_max(H[i], A, b) > h[i] * (1 + tol) + tol:
            keep.append(i)
    return np.array(keep, dtype=int)


def maximal_admissible_set_lp(
    M: np.ndarray, C: np.ndarray, d: np.ndarray, max_steps: int = 4000, tol: float = 1e-9
) -> tuple[np.ndarray, int]:
    """Textbook Gilbert–Tan with one HiGHS LP per new row (slow; cross-check of
    :func:`maximal_admissible_set`). Returns irredundant normalized rows ``H`` and ``k``."""
    Pk = np.asarray(C, float) / np.asarray(d, float)[:, None]
    rows = [Pk]
    for k in range(max_steps):
        nxt = Pk @ M
        A = np.vstack(rows)
        b = np.ones(len(A))
        if all(_lp_max(r, A, b) <= 1.0 + tol for r in nxt):
            keep = remove_redundant_rows_lp(A, b)
            return A[keep], k
        Pk = nxt
        rows.append(Pk)
    raise ValueError(f"not determined within {max_steps} steps")


# ---------------------------------------------------------------------------------- sampling
def sample_polytope(V: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` points uniform in ``conv(V)`` (``V (nv, 3)``): tetrahedra by volume, then Dirichlet."""
    tri = Delaunay(V)
    S = V[tri.simplices]
    vol = np.abs(np.linalg.det(S[:, 1:] - S[:, :1]))
    return _mix(S, vol, n, rng)


def _mix(S: np.ndarray, weight: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` uniform points in simplices ``S (T, k, 3)`` chosen with probability ``weight``."""
    cum = np.cumsum(weight)
    idx = np.minimum(np.searchsorted(cum, rng.random(n) * cum[-1]), len(cum) - 1)
    e = -np.log(rng.random((n, S.shape[1])))  # Dirichlet(1, ..., 1) by normalized exponentials
    e /= e.sum(axis=1, keepdims=True)
    return np.einsum("nk,nkd->nd", e, S[idx])


def sample_boundary(V: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` points uniform on the surface of ``conv(V)`` (hull triangles by area, Dirichlet)."""
    hull = ConvexHull(V)
    T = V[hull.simplices]
    area = np.linalg.norm(np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0]), axis=1)
    return _mix(T, area, n, rng)


def polytope_volume(V: np.ndarray) -> float:
    """Volume of ``conv(V)``."""
    return float(ConvexHull(V).volume)


# ---------------------------------------------------------------------------------- checks
@dataclass(frozen=True)
class LawChecks:
    """Per-point outcome of one step of the terminal law: boolean arrays ``(k, n)`` over
    ``k`` twists and ``n`` points (True = violated) and the successors ``p_next (k, n, 3)``."""

    inputs: np.ndarray
    invariance: np.ndarray
    decrease: np.ndarray
    p_next: np.ndarray

    @property
    def any_violation(self) -> bool:
        return bool(self.inputs.any() or self.invariance.any() or self.decrease.any())


def lqr_law(p: np.ndarray, K: np.ndarray, v_r, w_r) -> tuple[np.ndarray, np.ndarray]:
    """Terminal law ``u_e = K p``: commands ``u = (v, w)`` and ``u_e``; ``p (..., 3)``,
    twists broadcast against ``p[..., 0]``."""
    ue = p @ K.T
    v = v_r * np.cos(p[..., 2]) - ue[..., 0]
    w = w_r - ue[..., 1] + 0.0 * v
    return np.stack([v, w], axis=-1), ue


def law_checks(
    X: np.ndarray,
    twists: np.ndarray,
    K: np.ndarray,
    P_f: np.ndarray,
    H: np.ndarray,
    h: np.ndarray,
    Q: np.ndarray,
    P: np.ndarray,
    v_max: float,
    w_max: float,
    dt: float,
) -> LawChecks:
    """Admissibility, invariance of ``{H p <= h}`` and decrease for points ``X (n, 3)`` under the
    law ``u_e = K p`` and the exact nonlinear map, for each twist of ``twists (k, 2)``."""
    tw = np.asarray(twists, float).reshape(-1, 2)
    vr, wr = tw[:, 0:1], tw[:, 1:2]
    ue = X @ K.T  # (n, 2), the same for every twist
    u = np.empty((len(tw), len(X), 2))
    u[..., 0] = vr * np.cos(X[:, 2]) - ue[:, 0]
    u[..., 1] = wr - ue[:, 1]
    bad_u = (u[..., 0] < 0.0) | (u[..., 0] > v_max) | (np.abs(u[..., 1]) > w_max)
    pn = error_step(X, u, vr, wr, dt)
    tol = MEMBERSHIP_RTOL * np.abs(h).max()
    bad_inv = (pn @ H.T > h + tol).any(axis=-1)
    Vf = ((X @ P_f) * X).sum(axis=-1)
    Vn = ((pn @ P_f) * pn).sum(axis=-1)
    stage = ((X @ Q) * X).sum(axis=-1) + ((ue @ P) * ue).sum(axis=-1)
    bad_dec = Vn - (Vf - dt * stage) > 0.0
    return LawChecks(bad_u, bad_inv, bad_dec, pn)


def linear_checks(
    V: np.ndarray,
    twists: np.ndarray,
    K: np.ndarray,
    P_f: np.ndarray,
    H: np.ndarray,
    h: np.ndarray,
    Q: np.ndarray,
    P: np.ndarray,
    v_max: float,
    w_max: float,
    dt: float,
    tol: float = 1e-9,
) -> dict[str, bool]:
    """The three properties for the QP's model ``p+ = A p + B du``, ``du = -K p`` (exact).

    Invariance and the input box ``-v_r <= dv <= v_max - v_r``, ``|w_r + dw| <= w_max`` are
    linear, so checking the vertices ``V`` of ``{H p <= h}`` is exact; the decrease is the
    quadratic form ``A_cl' P_f A_cl - P_f + dt (Q + K'PK) <= 0`` (largest eigenvalue).
    """
    tw = np.asarray(twists, float).reshape(-1, 2)
    A, B = discretize_reference(tw[:, 0], tw[:, 1], dt)
    Acl = A - B @ K
    img = np.einsum("kij,nj->kni", Acl, V)
    inv = bool((img @ H.T <= h * (1 + tol) + tol * np.abs(h).max()).all())
    du = -V @ K.T
    lo = np.stack([-tw[:, 0], -w_max - tw[:, 1]], axis=-1)[:, None, :]
    hi = np.stack([v_max - tw[:, 0], w_max - tw[:, 1]], axis=-1)[:, None, :]
    adm = bool(((du >= lo - tol) & (du <= hi + tol)).all())
    Mdec = np.swapaxes(Acl, 1, 2) @ P_f @ Acl - P_f + dt * (Q + K.T @ P @ K)
    dec = bool(np.linalg.eigvalsh(0.5 * (Mdec + np.swapaxes(Mdec, 1, 2))).max() <= tol)
    return {"invariance": inv, "inputs": adm, "decrease": dec}


# ---------------------------------------------------------------------------------- cells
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
    """Tuning of the construction (see the module docstring).

    ``alpha``: cost margin (> 1); ``lam_frac``: ``lam = rho + lam_frac (1 - rho)``;
    ``max_rows``: most rows a set may have; ``v_log_step``: cell width in ``ln v``;
    ``w_step_rel``: cell width in ``w`` as a multiple of the cell's lowest ``v`` [1/m];
    ``max_level``: how often a cell that cannot be certified is halved; ``v_min`` [m/s]: no set
    below this reference speed; sample counts and evaluation budgets of the box search (cold
    start, and starting from a neighbour's box) and of the final certification; ``safety``: the
    final scale is this fraction of the largest one that passed (then checked again).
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


@dataclass(frozen=True)
class CertifiedSet:
    """A certified terminal set for a twist cell.

    ``H (m, 3)`` unit-norm rows, ``h (m,)`` [m-ish]: the set ``{H p <= h}``; ``K (2, 3)``, ``P_f
    (3, 3)``; ``vertices (nv, 3)``; ``cell``; ``box (3,)`` and ``scale`` of the construction
    (the set is ``scale`` times the admissible polytope for ``box``); ``lam``, ``rho``;
    ``volume`` [m^2 rad]; ``extent (3,)``: largest ``|xe|, |ye|, |the|`` in the set;
    ``build_time_s``; ``checked``: number of (point, twist) pairs checked.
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


@dataclass
class _Candidate:
    volume: float
    scale: float
    box: np.ndarray
    H: np.ndarray  # normalized, set {H p <= 1} before scaling
    V: np.ndarray


class _CellBuilder:
    """Everything fixed for one cell: LQR, ``P_f``, input rows; evaluates boxes."""

    def __init__(self, cell: TwistCell, dt, Q, P, v_max, w_max, params: SetParams) -> None:
        self.cell, self.dt, self.Q, self.P = cell, dt, Q, P
        self.v_max, self.w_max, self.prm = v_max, w_max, params
        vc, wc = cell.center
        sol = lqr_for_twist(vc, wc, dt, Q, P)
        self.K = sol.K
        self.Acl = sol.A - sol.B @ sol.K
        self.rho = float(max(abs(np.linalg.eigvals(self.Acl))))
        self.lam = self.rho + params.lam_frac * (1.0 - self.rho)
        Qcl = (Q + self.K.T @ P @ self.K) * dt
        Pf = scipy.linalg.solve_discrete_lyapunov(self.Acl.T, params.alpha * Qcl)
        self.P_f = 0.5 * (Pf + Pf.T)
        K = self.K
        # du = -K p within the box for every twist of the cell.
        self.F = np.vstack([-K[0], -K[1], K[0], K[1]])
        self.g = np.array(
            [v_max - cell.v_hi, w_max - cell.w_hi, cell.v_lo, w_max + cell.w_lo], dtype=float
        )
        self.tw_search = cell.twists(dense=False)
        self.tw_final = cell.twists(dense=True)
        self.evals = 0

    def shape(self, box: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        C = np.vstack([self.F, np.eye(3), -np.eye(3)])
        d = np.concatenate([self.g, box, box])
        H, V, _ = maximal_admissible_set(self.Acl / self.lam, C, d)
        return H, V

    def _passes(self, X: np.ndarray, H: np.ndarray, s: float, twists: np.ndarray) -> bool:
        chk = law_checks(
            s * X, twists, self.K, self.P_f, H, np.full(len(H), s), self.Q, self.P,
            self.v_max, self.w_max, self.dt,
        )  # fmt: skip
        return not chk.any_violation

    def largest_scale(
        self, X: np.ndarray, H: np.ndarray, twists: np.ndarray, s_hi: float = 1.0,
        s_lo: float = 0.0, rtol: float = 0.003,
    ) -> float:  # fmt: skip
        """Largest ``s`` in ``[s_lo, s_hi]`` (to ``rtol``) with ``s X`` passing the checks.

        With ``s_lo > 0`` only scales above ``s_lo`` are of interest: returns 0 at once if
        ``s_lo`` fails. Without, returns 0 if nothing above 1e-7 passes.
        """
        if s_lo > 0.0:
            if not self._passes(X, H, s_lo, twists):
                return 0.0
            if self._passes(X, H, s_hi, twists):
                return s_hi
            lo, hi = s_lo, s_hi
        elif self._passes(X, H, s_hi, twists):
            return s_hi
        else:
            s = s_hi
            while True:
                s *= 0.5
                if s < 1e-7:
                    return 0.0
                if self._passes(X, H, s, twists):
                    break
            lo, hi = s, 2.0 * s
        while hi / lo > 1.0 + rtol:
            mid = math.sqrt(lo * hi)
            if self._passes(X, H, mid, twists):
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
            V, self.tw_final, self.K, self.P_f, H, np.ones(len(H)), self.Q, self.P,
            self.v_max, self.w_max, self.dt,
        )  # fmt: skip
        if not all(lin.values()):
            return None
        if s_lo > 0.0 and not self._passes(V, H, s_lo, self.tw_search):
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
    from scipy.optimize import minimize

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
        minimize(f, x0, method="Nelder-Mead",
                 options={"initial_simplex": simplex, "maxfev": budget, "xatol": 0.02,
                          "fatol": 0.005})  # fmt: skip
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

    ``box0``: start the box search there (a neighbouring cell's box) instead of from the scaled
    box-free polytope.
    """
    prm = params or SetParams()
    t0 = time.perf_counter()
    vc, wc = cell.center
    if not (0 < cell.v_lo and cell.v_hi < v_max and -w_max < cell.w_lo and cell.w_hi < w_max):
        return None
    try:
        b = _CellBuilder(cell, dt, np.asarray(Q, float), np.asarray(P, float), v_max, w_max, prm)
    except ConfigError:
        return None
    start = None
    if box0 is not None:
        start = b.evaluate(np.asarray(box0, float))
        steps, budget = (math.log(1.19), math.log(1.09)), prm.warm_search_evals
    if start is None:
        # Coarse start: the box-free polytope (a far box only keeps it bounded) is usually too
        # large to certify across the cell and has many rows; try its bounding box and cubes,
        # shrunk by factors of 4, and keep the best.
        far = np.array([10.0, 10.0, math.pi / 2])
        try:
            ext = np.abs(b.shape(far)[1]).max(axis=0)
        except ValueError:
            ext = far
        starts: list[_Candidate] = []
        for shape in (ext, np.full(3, min(ext.min(), 1.0))):
            first = None
            for f in 0.25 ** np.arange(8):
                cand = b.evaluate(shape * f, need=0.0 if first is None else first.volume * 1.005)
                if cand is not None:
                    first = cand
            if first is not None:
                starts.append(first)
        if not starts:
            return None
        # Compass search from each start (the landscape has several local maxima), then
        # Nelder-Mead from the best (it follows ridges that the compass moves cannot).
        steps = (math.log(4.0), math.log(2.0), math.log(1.41), math.log(1.19), math.log(1.09))
        best = None
        for st in starts:
            cand = _coordinate_search(b, st, steps, b.evals + prm.search_evals // len(starts))
            if best is None or cand.volume > best.volume:
                best = cand
        best = _nelder_mead(b, best, b.evals + prm.polish_evals)
        start, steps, budget = best, (), 0
    best = _coordinate_search(b, start, steps, b.evals + budget)
    # Final certification: fresh, denser samples, nine twists.
    rng = np.random.default_rng(prm.seed + 10_000)
    V, H = best.V, best.H
    X = np.vstack(
        [
            V,
            sample_polytope(V, prm.final_interior, rng),
            sample_boundary(V, prm.final_boundary, rng),
        ]
    )
    # The search's scale less a margin against what its sparser sampling may have missed,
    # checked with the dense set (invariance is not monotone in the scale for a nonlinear map,
    # so the final scale is the one that was checked, never interpolated).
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
        cell=cell,
        scale=s,
        box=best.box,
        lam=b.lam,
        rho=b.rho,
        volume=polytope_volume(Vs),
        extent=np.abs(Vs).max(axis=0),
        build_time_s=time.perf_counter() - t0,
        checked=len(X) * len(b.tw_final),
    )


# ---------------------------------------------------------------------------------- cache
_SUBDIVIDED = object()


@dataclass
class CacheStats:
    """Counters of a :class:`CertifiedSetCache`: lookups, sets built, cells that could not be
    certified, total construction time [s]."""

    lookups: int = 0
    builds: int = 0
    uncertified: int = 0
    build_time_s: float = 0.0
    max_build_time_s: float = 0.0
    levels: dict = field(default_factory=dict)


class CertifiedSetCache:
    """Certified sets on a grid of twist cells, built on first use and kept.

    Level-0 cells are ``[e^(i D), e^((i+1) D)]`` in ``v`` (``D = v_log_step``) times
    ``[j dw, (j+1) dw]`` in ``w`` with ``dw = w_step_rel * v_lo`` (slow references have slower
    closed loops and need narrower ``w`` cells). A cell that cannot be certified is split into
    four halves, up to ``max_level`` times. A set is certified for *every* twist of its cell.
    """

    def __init__(
        self, dt: float, Q: np.ndarray, P: np.ndarray, v_max: float, w_max: float,
        params: SetParams | None = None,
    ) -> None:  # fmt: skip
        self.dt, self.Q, self.P = float(dt), np.asarray(Q, float), np.asarray(P, float)
        self.v_max, self.w_max = float(v_max), float(w_max)
        self.params = params or SetParams()
        self._cells: dict[tuple[int, int, int], object] = {}
        self.stats = CacheStats()

    def _key(self, v: float, w: float, level: int) -> tuple[int, int, int]:
        """Cell index ``(level, i, j)`` of the twist ``(v, w)`` (``v > 0``)."""
        D = self.params.v_log_step
        lv = math.log(v)
        dw = self.params.w_step_rel * math.exp(math.floor(lv / D) * D) / (1 << level)
        return (level, math.floor(lv * (1 << level) / D), math.floor(w / dw))

    def cell(self, key: tuple[int, int, int]) -> TwistCell:
        """The twist box of cell ``key``."""
        level, i, j = key
        D = self.params.v_log_step
        Dl = D / (1 << level)
        i0 = math.floor(i / (1 << level))  # the level-0 cell that contains this one
        dw = self.params.w_step_rel * math.exp(i0 * D) / (1 << level)
        return TwistCell(math.exp(i * Dl), math.exp((i + 1) * Dl), j * dw, (j + 1) * dw)

    def lookup(self, v_r: float, w_r: float) -> CertifiedSet | None:
        """The set certified for a cell containing ``(v_r, w_r)``; ``None`` if there is none."""
        self.stats.lookups += 1
        if not (self.params.v_min <= v_r < self.v_max and abs(w_r) < self.w_max):
            return None
        for level in range(self.params.max_level + 1):
            key = self._key(v_r, w_r, level)
            entry = self._cells.get(key, self)  # ``self`` marks "not built yet"
            if entry is self:
                entry = self._build(key, self.cell(key))
            if entry is _SUBDIVIDED:
                continue
            return entry  # type: ignore[return-value]
        return None

    _NEAR = sorted(
        ((di, dj) for di in range(-2, 3) for dj in range(-2, 3) if (di, dj) != (0, 0)),
        key=lambda d: d[0] ** 2 + d[1] ** 2,
    )

    def _neighbour_box(self, key: tuple[int, int, int]) -> np.ndarray | None:
        """Box of the nearest certified cell of the same level (two cells around at most)."""
        lv, i, j = key
        for di, dj in self._NEAR:
            e = self._cells.get((lv, i + di, j + dj))
            if isinstance(e, CertifiedSet):
                return e.box
        return None

    def _build(self, key: tuple[int, int, int], cell: TwistCell) -> object:
        t0 = time.perf_counter()
        cs = build_certified_set(
            cell, self.dt, self.Q, self.P, self.v_max, self.w_max, self.params,
            box0=self._neighbour_box(key),
        )  # fmt: skip
        dt_build = time.perf_counter() - t0
        st = self.stats
        st.builds += 1
        st.build_time_s += dt_build
        st.max_build_time_s = max(st.max_build_time_s, dt_build)
        st.levels[key[0]] = st.levels.get(key[0], 0) + 1
        if cs is None:
            if key[0] < self.params.max_level:
                entry: object = _SUBDIVIDED
            else:
                st.uncertified += 1
                entry = None
        else:
            entry = cs
        self._cells[key] = entry
        return entry

    def certified_sets(self) -> list[CertifiedSet]:
        """All sets built so far."""
        return [e for e in self._cells.values() if isinstance(e, CertifiedSet)]


_SHARED: dict[tuple, CertifiedSetCache] = {}


def shared_cache(
    dt: float, Q: np.ndarray, P: np.ndarray, v_max: float, w_max: float,
    params: SetParams | None = None,
) -> CertifiedSetCache:  # fmt: skip
    """A process-wide :class:`CertifiedSetCache` for these settings (controllers with the same
    weights, bounds and sample time share their sets)."""
    prm = params or SetParams()
    key = (
        float(dt), np.asarray(Q, float).tobytes(), np.asarray(P, float).tobytes(),
        float(v_max), float(w_max), prm,
    )  # fmt: skip
    c = _SHARED.get(key)
    if c is None:
        c = _SHARED[key] = CertifiedSetCache(dt, Q, P, v_max, w_max, prm)
    return c

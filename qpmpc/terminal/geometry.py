"""Polytope geometry for the terminal sets: rows, vertices, maximal admissible sets, sampling.

Owns everything about polytopes ``{p : H p <= 1}`` in the 3-D error space that does not depend
on the robot: irredundant rows and vertices by polar duality (Qhull), the Gilbert–Tan maximal
admissible set of a linear map (vertex-exact and a textbook one-LP-per-row cross-check with
HiGHS), redundant-row removal, uniform sampling of the interior and of the surface, and the
volume. The certification checks (:mod:`qpmpc.terminal.certify`) and the box search
(:mod:`qpmpc.terminal.search`) build on it; the verifier (:mod:`qpmpc.terminal.verify`) deliberately
does not.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import linprog
from scipy.spatial import ConvexHull, Delaunay, QhullError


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

"""The paper's terminal region Omega (eq. 13) and terminal law (eq. 14), corrected
(docs/design.md §5).

**Not certified.** Omega is kept so that the paper's construction can be run faithfully and its
failure seen (see :mod:`qpmpc.terminal.verify`): it is open, non-convex, contains the origin only
in its
closure, and is not invariant under the law.

Corrected law (eq. 14 has the sign of ``k1`` wrong and drops ``w_r``):
``v = v_r cos(the) + k1 xe``, ``w = w_r + k2 the``, i.e. ``u_e = (-k1 xe, -k2 the) = K p`` with
``K = [[-k1, 0, 0], [0, 0, -k2]]``; with ``g = |p|^2 / 2`` it gives
``dg/dt = -k1 xe^2 - k2 the^2 + v_r ye sin(the)``.

Omega with the corrected bounds (``u in U`` exactly):
``|xe| >= |ye|``, ``ye the < 0``, ``-v_r cos(the)/k1 <= xe <= (v_max - v_r cos(the))/k1``,
``-(w_max + w_r)/k2 <= the <= (w_max - w_r)/k2``. The printed eq. 13 has
``(v_r cos(the) -+ v_max)/k1`` for the ``xe`` bounds instead.

Its four convex pieces (signs of ``xe`` and ``the``) are imposed on ``p_N`` as inner polyhedra
with five rows each: on a ``xe >= 0`` piece ``xe <= (v_max - v_r)/k1`` (the tangent of the convex
bound at ``the = 0``, below it everywhere); on a ``xe <= 0`` piece the convex lower bound
``-v_r cos(the)/k1`` is replaced by its chord over ``[0, theta_bar]`` (above it on the interval);
``theta_bar`` is the piece's heading bound, capped at ``pi/2`` where ``-cos`` stops being convex.
"""

from __future__ import annotations

import math

import numpy as np

from ..core.errors import ConfigError

#: Sign patterns ``(sign xe, sign the)`` of the four pieces, in a fixed order.
PIECES = ((1, 1), (1, -1), (-1, 1), (-1, -1))


def paper_gain_margins(Q: np.ndarray, P: np.ndarray, k1: float, k2: float) -> tuple[float, float]:
    """``(k1 - q1 - p1 k1^2 - q2, k2 - q3 - p2 k2^2)``: both must be > 0 (Lemma 3.1)."""
    q = np.diag(np.asarray(Q, float))
    r = np.diag(np.asarray(P, float))
    return k1 - q[0] - r[0] * k1**2 - q[1], k2 - q[2] - r[1] * k2**2


def check_paper_gains(Q: np.ndarray, P: np.ndarray, k1: float, k2: float) -> None:
    """Raise :class:`ConfigError` unless ``k1 - q1 - p1 k1^2 > q2`` and ``k2 - q3 - p2 k2^2 > 0``
    (the paper's conditions, stated for diagonal ``Q = diag(q)``, ``P = diag(p)``)."""
    Q, P = np.asarray(Q, float), np.asarray(P, float)
    if np.any(Q != np.diag(np.diag(Q))) or np.any(P != np.diag(np.diag(P))):
        raise ConfigError("the paper's terminal region needs diagonal Q and P (eq. 11)")
    m1, m2 = paper_gain_margins(Q, P, k1, k2)
    q, r = np.diag(Q), np.diag(P)
    if m1 <= 0:
        raise ConfigError(
            f"paper gain condition k1 - q1 - p1 k1^2 > q2 violated: {k1:g} - {q[0]:g} - "
            f"{r[0]:g}*{k1:g}^2 = {m1 + q[1]:g} is not > {q[1]:g}; choose another k1"
        )
    if m2 <= 0:
        raise ConfigError(
            f"paper gain condition k2 - q3 - p2 k2^2 > 0 violated: {k2:g} - {q[2]:g} - "
            f"{r[1]:g}*{k2:g}^2 = {m2:g}; choose another k2"
        )


def paper_gain_matrix(k1: float, k2: float) -> np.ndarray:
    """``K (2, 3)`` of the corrected law in the convention ``u_e = K p``."""
    return np.array([[-k1, 0.0, 0.0], [0.0, 0.0, -k2]])


def corrected_law(p: np.ndarray, v_r, w_r, k1: float, k2: float) -> np.ndarray:
    """Commands ``(v, w)`` ``(..., 2)`` of the corrected law ``v = v_r cos(the) + k1 xe``,
    ``w = w_r + k2 the`` for errors ``p (..., 3)``."""
    p = np.asarray(p, float)
    v = v_r * np.cos(p[..., 2]) + k1 * p[..., 0]
    return np.stack([v, w_r + k2 * p[..., 2] + 0.0 * v], axis=-1)


def printed_law(p: np.ndarray, v_r, w_r, k1: float, k2: float) -> np.ndarray:
    """Eq. 14 as printed: ``v = -k1 xe + v_r cos(the)``, ``w = k2 the`` (``w_r`` unused)."""
    p = np.asarray(p, float)
    v = v_r * np.cos(p[..., 2]) - k1 * p[..., 0]
    return np.stack([v, k2 * p[..., 2] + 0.0 * v], axis=-1)


def theta_bounds(w_r: float, w_max: float, k2: float) -> tuple[float, float]:
    """``(lo, hi)`` of ``the`` in Omega: ``-(w_max + w_r)/k2 <= the <= (w_max - w_r)/k2``."""
    return -(w_max + w_r) / k2, (w_max - w_r) / k2


def omega_contains(
    p: np.ndarray,
    v_r: float,
    w_r: float,
    v_max: float,
    w_max: float,
    k1: float,
    k2: float,
    bounds: str = "corrected",
) -> np.ndarray:
    """Membership of ``p (..., 3)`` in Omega (eq. 13; open set), boolean ``(...)``.

    ``bounds="corrected"``: ``-v_r cos(the)/k1 <= xe <= (v_max - v_r cos(the))/k1``;
    ``"printed"``: ``(v_r cos(the) - v_max)/k1 <= xe <= (v_r cos(the) + v_max)/k1``.
    """
    if bounds not in ("corrected", "printed"):
        raise ConfigError(f"bounds must be 'corrected' or 'printed', got {bounds!r}")
    p = np.asarray(p, float)
    xe, ye, th = p[..., 0], p[..., 1], p[..., 2]
    c = v_r * np.cos(th)
    if bounds == "corrected":
        lo, hi = -c / k1, (v_max - c) / k1
    else:
        lo, hi = (c - v_max) / k1, (c + v_max) / k1
    t_lo, t_hi = theta_bounds(w_r, w_max, k2)
    return (
        (np.abs(xe) >= np.abs(ye))
        & (ye * th < 0)
        & (xe >= lo)
        & (xe <= hi)
        & (th >= t_lo)
        & (th <= t_hi)
    )


def sample_omega(
    n: int,
    v_r: float,
    w_r: float,
    v_max: float,
    w_max: float,
    k1: float,
    k2: float,
    rng: np.random.Generator,
    bounds: str = "corrected",
) -> np.ndarray:
    """``n`` points uniform in Omega (rejection from its bounding box), ``(n, 3)``."""
    t_lo, t_hi = theta_bounds(w_r, w_max, k2)
    if bounds == "corrected":
        x_lo, x_hi = -abs(v_r) / k1, (v_max + abs(v_r)) / k1
    else:
        x_lo, x_hi = (-abs(v_r) - v_max) / k1, (abs(v_r) + v_max) / k1
    y = max(abs(x_lo), abs(x_hi))
    lo = np.array([x_lo, -y, t_lo])
    hi = np.array([x_hi, y, t_hi])
    out, have = [], 0
    for _ in range(10_000):
        batch = rng.uniform(lo, hi, size=(max(4 * n, 1000), 3))
        keep = batch[omega_contains(batch, v_r, w_r, v_max, w_max, k1, k2, bounds)]
        out.append(keep)
        have += len(keep)
        if have >= n:
            return np.vstack(out)[:n]
    raise ConfigError("Omega is (numerically) empty for these parameters")


def piece_polyhedron(
    piece: tuple[int, int],
    v_r: float,
    w_r: float,
    v_max: float,
    w_max: float,
    k1: float,
    k2: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Inner polyhedron ``{H p <= h}`` (``H (5, 3)`` unit rows) of the piece of Omega with signs
    ``piece = (sign xe, sign the)``; its closure (it contains the origin)."""
    sx, st = piece
    if sx not in (1, -1) or st not in (1, -1):
        raise ConfigError(f"piece must be a pair of signs (+-1, +-1), got {piece!r}")
    t_lo, t_hi = theta_bounds(w_r, w_max, k2)
    tb = min(t_hi if st > 0 else -t_lo, math.pi / 2)
    if sx > 0:
        last = (1.0, 0.0, 0.0, (v_max - v_r) / k1)  # xe <= (v_max - v_r)/k1
    else:
        # xe >= -(v_r/k1) cos(the)  <=  xe >= -(v_r/k1) (1 - slope |the|): the chord on [0, tb].
        slope = (1.0 - math.cos(tb)) / tb if tb > 0 else 0.0
        last = (-1.0, 0.0, st * (v_r / k1) * slope, v_r / k1)
    A = np.array(
        [
            (0.0, st, 0.0, 0.0),  # sign(ye) = -st:  st ye <= 0
            (-sx, -st, 0.0, 0.0),  # |ye| <= |xe|:  -st ye <= sx xe
            (0.0, 0.0, st, tb),  # st the <= theta_bar
            (0.0, 0.0, -st, 0.0),  # st the >= 0
            last,
        ],
        dtype=float,
    )
    H, h = A[:, :3], A[:, 3]
    nrm = np.linalg.norm(H, axis=1)
    return H / nrm[:, None], h / nrm

"""Closed-loop metrics shared by every controller and report (docs/design.md §2)."""

from __future__ import annotations

import numpy as np


def stage_costs(
    error: np.ndarray,
    command: np.ndarray,
    reference: np.ndarray,
    Q: np.ndarray,
    P: np.ndarray,
    dt: float,
) -> np.ndarray:
    """``dt*(p_k' Q p_k + u_e,k' P u_e,k)`` per step, ``(K,)``.

    ``error (K, 3)``, ``command (K, 2)`` applied ``(v, w)``, ``reference (K, 5)``;
    ``u_e,k = (v_r,k cos(the_k) - v_k, w_r,k - w_k)``.
    """
    ue = np.stack(
        [reference[:, 3] * np.cos(error[:, 2]) - command[:, 0], reference[:, 4] - command[:, 1]],
        axis=-1,
    )
    return dt * (np.einsum("ki,ij,kj->k", error, Q, error) + np.einsum("ki,ij,kj->k", ue, P, ue))


def input_violation(command: np.ndarray, v_max: float, w_max: float) -> float:
    """Largest violation of ``U`` by any command in ``command (K, 2)`` (0 when all are inside)."""
    if command.size == 0:
        return 0.0
    v, w = command[:, 0], command[:, 1]
    viol = np.maximum.reduce([-v, v - v_max, np.abs(w) - w_max, np.zeros_like(v)])
    return float(viol.max())


def percentiles_us(samples_us: np.ndarray) -> dict:
    """``{"p50", "p99", "max"}`` of a timing sample [µs] (NaN when empty)."""
    s = np.asarray(samples_us, dtype=float)
    s = s[np.isfinite(s)]
    if s.size == 0:
        return {"p50": float("nan"), "p99": float("nan"), "max": float("nan")}
    return {
        "p50": float(np.percentile(s, 50)),
        "p99": float(np.percentile(s, 99)),
        "max": float(s.max()),
    }


def distance_to_path(points: np.ndarray, path: np.ndarray, chunk: int = 256) -> np.ndarray:
    """Distance ``(K,)`` [m] from each of ``points (K, 2)`` to the polyline ``path (M, 2)``
    (the nearest point of any of its segments; ``M >= 1``; a one-point path is a point)."""
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    path = np.asarray(path, dtype=float).reshape(-1, 2)
    if path.shape[0] == 1:
        return np.hypot(*(pts - path[0]).T)
    a, seg = path[:-1], np.diff(path, axis=0)
    len2 = np.einsum("ij,ij->i", seg, seg)
    safe = np.where(len2 > 0, len2, 1.0)
    out = np.empty(pts.shape[0])
    for s in range(0, pts.shape[0], chunk):  # (chunk, M-1) at a time: bounded memory
        p = pts[s : s + chunk, None, :] - a[None]
        f = np.clip(np.einsum("kij,ij->ki", p, seg) / safe, 0.0, 1.0)
        f[:, len2 == 0] = 0.0
        d = p - f[..., None] * seg[None]
        out[s : s + chunk] = np.sqrt(np.einsum("kij,kij->ki", d, d).min(axis=1))
    return out


def settled_rms(error: np.ndarray, t: np.ndarray, settle_s: float) -> float:
    """rms of the position part of ``error (K+1, 3)`` at times ``t (K+1,)`` [s] after the first
    ``settle_s`` s (NaN when nothing is left)."""
    pos = np.hypot(error[:, 0], error[:, 1])
    keep = t >= t[0] + settle_s - 1e-9
    return float(np.sqrt(np.mean(pos[keep] ** 2))) if np.any(keep) else float("nan")

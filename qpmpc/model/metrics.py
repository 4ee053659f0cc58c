"""Closed-loop metrics shared by every controller and report (design.md §2)."""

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

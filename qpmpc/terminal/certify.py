"""Certification checks of the terminal ingredients for one cell of reference twists.

Owns the three properties a terminal set must have under the LQR terminal law ``u_e = K p``
(``v = v_r cos(the) - (Kp)_1``, ``w = w_r - (Kp)_2``): the command stays in ``U``, the set is
invariant and ``V_f(p+) - V_f(p) + dt (p'Qp + u_e'P u_e) <= 0``; checked on sample points for
the **nonlinear** sampled-data map (:func:`law_checks`) and exactly for the QP's linear model
(:func:`linear_checks`: vertices and an eigenvalue). The box search
(:mod:`qpmpc.terminal.search`) calls these; the verifier (:mod:`qpmpc.terminal.verify`) has its own.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.discretization import discretize_reference
from ..model.models import error_step

__all__ = ["MEMBERSHIP_RTOL", "LawChecks", "law_checks", "linear_checks", "lqr_law"]

#: Relative tolerance of set membership in the checks (floating-point noise of ``H p``).
MEMBERSHIP_RTOL = 1e-9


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

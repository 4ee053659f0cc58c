"""Re-linearization of the tracking problem around a trajectory (RTI-style SQP, design.md §3).

The exact sampled-data error map (``u`` and the reference twist held over a sample, see
:func:`qpmpc.models.error_step`) is, with ``phi = w dt``, ``d(v, w)`` the body-frame arc of the
robot and ``d_r`` the one of the reference::

    r      = p_xy - d(v, w) + R(the) d_r
    p+_xy  = R(-phi) r,        the+ = the + (w_r - w) dt          (heading *not* wrapped)

Its Jacobians have closed forms (:func:`error_map_jacobians`), vectorized over the horizon and
checked against finite differences in the tests. They are the exact linearization of the
discrete dynamics the NMPC uses; the alternative :func:`zoh_linearization` (ZOH of the continuous
Jacobians frozen at the stage start, via :func:`~qpmpc.discretization.zoh_expm`) coincides with it
on the reference but not away from it.

:class:`Relinearizer` turns a linearization trajectory ``(p_bar, u_bar)`` into the QP data of
:class:`~qpmpc.qp.TrackingQP` (decision variable ``du = u - u_r``): ``A_k``, ``B_k``, the
affine term ``c_k`` and a linear cost term that makes the QP's gradient equal to the gradient of
the exact cost ``dt (p'Qp + u_e'P u_e)``, ``u_e = (v_r cos the - v, w_r - w)``, at the
linearization point (the QP's Hessian stays the fixed block diagonal ``2 dt diag(Q, P)``). A fixed
point of the resulting SQP therefore satisfies the KKT conditions of the NMPC.
"""

from __future__ import annotations

import numpy as np

from .discretization import zoh_expm
from .errors import ConfigError
from .models import error_jacobians, error_rhs, trig_factors

METHODS = ("exact", "zoh")


def error_map(
    p: np.ndarray, u: np.ndarray, v_r: np.ndarray, w_r: np.ndarray, dt: float
) -> np.ndarray:
    """Exact sampled-data error map with the heading left unwrapped.

    ``p (..., 3)`` [m, m, rad], ``u (..., 2)`` = (v, w) [m/s, rad/s], ``v_r``, ``w_r`` broadcast
    over ``(...,)``, ``dt`` [s]. Equals :func:`qpmpc.models.error_step` up to the heading wrap.
    """
    return error_map_jacobians(p, u, v_r, w_r, dt)[0]


def error_map_jacobians(
    p: np.ndarray,
    u: np.ndarray,
    v_r: np.ndarray,
    w_r: np.ndarray,
    dt: float,
    out: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact sampled-data error map and its Jacobians, in closed form.

    Shapes: ``p (N, 3)``, ``u (N, 2)``, ``v_r``, ``w_r (N,)`` (or broadcastable). Returns
    ``F (N, 3)`` (next error, heading unwrapped), ``A = dF/dp (N, 3, 3)``,
    ``B = dF/du (N, 3, 2)``.
    ``A[:, 2] = (0, 0, 1)`` and ``B[:, 2] = (0, -dt)``, so ``A`` and ``B`` fit the QP's structural
    patterns ``A_PATTERN``/``B_PATTERN``. ``out = (F, A, B)`` fills preallocated arrays.
    """
    p = np.asarray(p, dtype=float)
    u = np.asarray(u, dtype=float)
    xe, ye, th = p[..., 0], p[..., 1], p[..., 2]
    v, w = u[..., 0], u[..., 1]
    batch = np.broadcast_shapes(p.shape[:-1], u.shape[:-1], np.shape(v_r), np.shape(w_r))
    if out is None:
        F = np.empty(batch + (3,))
        A = np.zeros(batch + (3, 3))
        B = np.zeros(batch + (3, 2))
    else:
        F, A, B = out
    phi = w * dt
    s1, c1, c2, s2 = trig_factors(phi)
    cp, sp = np.cos(phi), np.sin(phi)
    s1r, c1r, _, _ = trig_factors(np.asarray(w_r, dtype=float) * dt)
    dr0 = v_r * dt * s1r
    dr1 = v_r * dt * c1r
    ct, st = np.cos(th), np.sin(th)
    # r = p_xy - d + R(the) d_r, and dr/dthe = R'(the) d_r.
    r0 = xe - v * dt * s1 + ct * dr0 - st * dr1
    r1 = ye - v * dt * c1 + st * dr0 + ct * dr1
    g0 = -st * dr0 - ct * dr1
    g1 = ct * dr0 - st * dr1
    F[..., 0] = cp * r0 + sp * r1
    F[..., 1] = -sp * r0 + cp * r1
    F[..., 2] = th + (w_r - w) * dt
    A[..., 0, 0] = cp
    A[..., 0, 1] = sp
    A[..., 1, 0] = -sp
    A[..., 1, 1] = cp
    A[..., 0, 2] = cp * g0 + sp * g1
    A[..., 1, 2] = -sp * g0 + cp * g1
    A[..., 2, 2] = 1.0
    # dr/dv = -dt (s1, c1); dr/dphi = -v dt (s1', c1') with s1' = s2 - c1, c1' = s1 - c2.
    B[..., 0, 0] = -dt * (cp * s1 + sp * c1)
    B[..., 1, 0] = -dt * (-sp * s1 + cp * c1)
    e0 = -v * dt * (s2 - c1)
    e1 = -v * dt * (s1 - c2)
    B[..., 0, 1] = dt * (F[..., 1] + cp * e0 + sp * e1)
    B[..., 1, 1] = dt * (-F[..., 0] - sp * e0 + cp * e1)
    B[..., 2, 1] = -dt
    return F, A, B


def zoh_linearization(
    p: np.ndarray, u: np.ndarray, v_r: np.ndarray, w_r: np.ndarray, dt: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ZOH of the continuous error dynamics linearized at ``(p, u)`` (frozen over the sample).

    ``p' ~ A_c p + B_c u + c_c`` with ``c_c = f(p, u) - A_c p - B_c u``, discretized exactly by the
    batched augmented matrix exponential. Returns ``(A_d (N, 3, 3), B_d (N, 3, 2), c_d (N, 3))``
    with ``p+ ~ A_d p + B_d u + c_d`` (``u`` absolute). Shapes as in :func:`error_map_jacobians`.
    """
    p = np.asarray(p, dtype=float)
    u = np.asarray(u, dtype=float)
    A_c, B_c = error_jacobians(p, u, v_r, w_r)
    f = error_rhs(p, u, v_r, w_r)
    c_c = f - np.einsum("...ij,...j->...i", A_c, p) - np.einsum("...ij,...j->...i", B_c, u)
    return zoh_expm(A_c, B_c, dt, c_c)


class Relinearizer:
    """Builds the QP data of a linearization around a trajectory; buffers preallocated.

    Parameters
    ----------
    N : int
        Horizon.
    dt : float
        Sample time [s].
    Q, P : ndarray (3, 3), (2, 2)
        Stage weights of design.md §2.
    method : {"exact", "zoh"}
        ``"exact"``: Jacobians of the exact sampled-data map (consistent with the NMPC);
        ``"zoh"``: ZOH of the frozen continuous linearization (:func:`zoh_linearization`).
    """

    def __init__(
        self, N: int, dt: float, Q: np.ndarray, P: np.ndarray, method: str = "exact"
    ) -> None:
        if method not in METHODS:
            raise ConfigError(f"relinearization method must be one of {METHODS}, got {method!r}")
        self.N, self.dt, self.method = N, float(dt), method
        self.Q = np.asarray(Q, dtype=float)
        self.P = np.asarray(P, dtype=float)
        self.p_bar = np.zeros((N, 3))
        self.u_bar = np.zeros((N, 2))
        self.F = np.empty((N, 3))
        self.A = np.zeros((N, 3, 3))
        self.B = np.zeros((N, 3, 2))
        self.c = np.zeros((N, 3))
        self.q_the = np.zeros(N)  # linear cost on the_k, k < N
        self.q_du = np.zeros((N, 2))  # linear cost on du_k
        self._q_p = np.zeros((N + 1, 3))  # state block of the QP linear cost (only the_k used)
        self.const = 0.0  # QP objective + const = quadratic model of J
        self._ue = np.empty((N, 2))
        self._g = np.zeros((N, 2))
        self._du = np.empty((N, 2))
        self._tmp = np.empty((N, 2))
        self.loaded = False  # whether a QP currently holds our affine/linear terms

    # -------------------------------------------------------------- linearization trajectory
    def shift_previous(
        self,
        p0: np.ndarray,
        states: np.ndarray,
        inputs: np.ndarray,
        twist: np.ndarray,
        v_max: float,
        w_max: float,
        K: np.ndarray | None = None,
    ) -> None:
        """Linearization trajectory from the previous plan shifted by one sample.

        ``p0 (3,)``: measured error (stage 0 is linearized there); ``states (N+1, 3)``: previous
        predicted errors; ``inputs (N, 2)``: previous planned ``(v, w)``; ``twist (N, 2)``: current
        reference twists. The last input is the law ``u_e = K p_N`` (``u_e = 0`` if ``K`` is
        ``None``, the default: no DARE on the hot path) at the previous terminal state, saturated
        to ``U``.
        """
        N = self.N
        self.p_bar[0] = p0
        self.p_bar[1:] = states[2 : N + 1]
        self.u_bar[: N - 1] = inputs[1:]
        pN = states[N]
        ue = K @ pN if K is not None else np.zeros(2)
        v_r, w_r = twist[N - 1]
        self.u_bar[N - 1, 0] = min(max(v_r * np.cos(pN[2]) - ue[0], 0.0), v_max)
        self.u_bar[N - 1, 1] = min(max(w_r - ue[1], -w_max), w_max)

    def set_trajectory(self, states: np.ndarray, inputs: np.ndarray) -> None:
        """Linearize around ``states[:N] (N(+1), 3)`` and absolute ``inputs (N, 2)`` as given."""
        self.p_bar[...] = states[: self.N]
        self.u_bar[...] = inputs

    # -------------------------------------------------------------- QP data
    def linearize(self, twist: np.ndarray) -> None:
        """Fill ``A``, ``B``, ``c`` (for ``du``), ``q_the``, ``q_du`` and ``const``.

        ``twist (N, 2)``: reference ``(v_r, w_r)`` held over each stage.
        """
        dt, P = self.dt, self.P
        v_r, w_r = twist[:, 0], twist[:, 1]
        pb, ub = self.p_bar, self.u_bar
        du = np.subtract(ub, twist, out=self._du)
        if self.method == "exact":
            error_map_jacobians(pb, ub, v_r, w_r, dt, out=(self.F, self.A, self.B))
        else:
            A, B, c_d = zoh_linearization(pb, ub, v_r, w_r, dt)
            self.A[...] = A
            self.B[...] = B
            # The linear model's prediction at the point: F = A p_bar + B u_bar + c_d.
            np.einsum("nij,nj->ni", B, ub, out=self.F)
            self.F += c_d
            self.F += np.einsum("nij,nj->ni", A, pb)
        # Model in du: p+ = A p + B du + c with c = F - A p_bar - B du_bar.
        np.einsum("nij,nj->ni", self.A, pb, out=self.c)
        np.subtract(self.F, self.c, out=self.c)
        self.c -= np.einsum("nij,nj->ni", self.B, du)
        # Exact cost gradient through the linear term (design.md §2 u_e).
        cth, sth = np.cos(pb[:, 2]), np.sin(pb[:, 2])
        ue = self._ue
        ue[:, 0] = v_r * cth - ub[:, 0]
        ue[:, 1] = w_r - ub[:, 1]
        Pue = np.matmul(ue, P, out=self._tmp)  # rows (P u_e)' (P symmetric)
        np.multiply(-2.0 * dt * v_r * sth, Pue[:, 0], out=self.q_the)
        self._g[:, 0] = v_r * (cth - 1.0)  # u_e = g(the) - du
        np.matmul(self._g, P, out=self.q_du)
        self.q_du *= -2.0 * dt
        # Constant so that (QP objective + const) is the quadratic model of J at the point.
        self.const = float(
            dt * np.einsum("ni,ni->", ue, Pue)
            - self.q_the @ pb[:, 2]
            + 2.0 * dt * np.einsum("ni,ni->", du, Pue)
            + dt * np.einsum("ni,ij,nj->", du, P, du)
        )

    def load(self, qp) -> None:
        """Write the dynamics and the linear cost into a :class:`~qpmpc.qp.TrackingQP`."""
        qp.set_dynamics(self.A, self.B, self.c)
        self._q_p[:-1, 2] = self.q_the
        qp.set_linear_cost(self._q_p, self.q_du)
        self.loaded = True

    def unload(self, qp) -> None:
        """Remove the affine and linear cost terms from ``qp`` (back to the reference model)."""
        if not self.loaded:
            return
        qp.set_linear_cost(None, None)
        qp.set_affine(np.zeros((self.N, 3)))
        self.loaded = False

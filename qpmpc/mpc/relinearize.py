"""Re-linearization of the tracking problem around a trajectory (RTI-style SQP, docs/design.md §3).

:class:`Relinearizer` linearizes the exact sampled-data error map
(:func:`qpmpc.model.models.error_map_jacobians`, the reference moving by its own relative pose over
each
stage) around a trajectory ``(p_bar, u_bar)`` and returns the QP data as a
:class:`~qpmpc.mpc.linearization.LinearModel` (decision variable ``du = u - held``): ``A_k``,
``B_k``,
the affine term ``c_k`` and a linear cost term that makes the QP's gradient equal to the gradient
of the exact cost ``dt (p'Qp + u_e'P u_e)``, ``u_e = (v_r cos the - v, w_r - w)`` with the
sample-time twist, at the linearization point (the QP's Hessian stays the fixed block diagonal
``2 dt diag(Q, P)``). A fixed point of the resulting SQP therefore satisfies the KKT conditions of
the NMPC. The alternative :func:`zoh_linearization` (ZOH of the continuous Jacobians frozen at the
stage start, via :func:`~qpmpc.model.discretization.zoh_expm`) coincides with it on the reference
but
not away from it.
"""

from __future__ import annotations

import math

import numpy as np

from ..core.errors import ConfigError
from ..model.discretization import zoh_expm
from ..model.lqr import lqr_command
from ..model.models import (
    MapWork,
    error_jacobians,
    error_rhs,
    map_angles,
    map_jacobians_into,
    map_views,
    trig_factors,
)
from ..model.saturation import saturate
from ..model.stage import StageData
from .linearization import RELINEARIZATIONS, LinearModel, diagonal_per_stage

METHODS = RELINEARIZATIONS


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
        Stage weights of docs/design.md §2.
    method : {"exact", "zoh"}
        ``"exact"``: Jacobians of the exact sampled-data map (consistent with the NMPC);
        ``"zoh"``: ZOH of the frozen continuous linearization (:func:`zoh_linearization`, at the
        held twists).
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
        self.model = LinearModel.zeros(N)
        self._ue = np.empty((N, 2))
        self._g = np.zeros((N, 2))
        self._du = np.empty((N, 2))
        self._tmp = np.empty((N, 2))
        self._Pg = np.empty((N, 2))
        self._last = np.empty(2)
        # Column views and buffers of the exact method, made once (a view costs as much as a
        # small ufunc); the constant entries A22 = 1, B21 = -dt written once.
        mdl = self.model
        mdl.A[:, 2, 2] = 1.0
        mdl.B[:, 2, 1] = -self.dt
        pb, ub, F, c, du = self.p_bar, self.u_bar, self.F, mdl.c, self._du
        self._views = map_views(F, mdl.A, mdl.B)
        self._work = MapWork((N,))
        self._c_views = tuple(self._views[i] for i in (0, 1, 6, 7, 8, 9, 10))
        self._pcols = (pb[:, 0], pb[:, 1])
        self._pxy, self._th = pb[:, :2].T, pb[:, 2]
        self._ucols = (ub[:, 0], ub[:, 1])
        self._cxy, self._c2 = c[:, :2].T, c[:, 2]
        self._ducols = (du[:, 0], du[:, 1])
        self._vdt = np.empty(N)
        self._t2, self._t2_0 = np.empty((2, N)), np.empty(N)
        # The cost gradient's views; a diagonal P (the configs' weights) as its diagonal: the
        # matrix products with P are then elementwise (the same numbers: the other terms are
        # exact zeros).
        self._gcols = (self._g[:, 0], self._g[:, 1])
        self._qp_th = mdl.q_p[:-1, 2]
        self._pue0 = self._tmp[:, 0]
        self._P_diag = diagonal_per_stage(self.P, N)

    # -------------------------------------------------------------- linearization trajectory
    def shift_previous(
        self,
        p0: np.ndarray,
        states: np.ndarray,
        inputs: np.ndarray,
        stage: StageData,
        v_max: float,
        w_max: float,
        K: np.ndarray | None = None,
    ) -> None:
        """Linearization trajectory from the previous plan shifted by one sample.

        ``p0 (3,)``: measured error (stage 0 is linearized there); ``states (N+1, 3)``: previous
        predicted errors; ``inputs (N, 2)``: previous planned ``(v, w)``; ``stage``: the current
        stage data. The last input is the law ``u_e = K p_N`` (``u_e = 0`` if ``K`` is ``None``,
        the default: no DARE on the hot path) at the previous terminal state with the last
        stage's cost twist, saturated to ``U``.
        """
        N = self.N
        self.p_bar[0] = p0
        self.p_bar[1:] = states[2 : N + 1]
        self.u_bar[: N - 1] = inputs[1:]
        v_r, w_r = stage.cost_twist[N - 1].tolist()
        if K is None:  # lqr_command with K = 0 (u_e = 0), in floats
            last = self._last
            last[0], last[1] = v_r * math.cos(states[N, 2]), w_r
        else:
            last = lqr_command(states[N], K, v_r, w_r)
        self.u_bar[N - 1] = saturate(last, v_max, w_max)

    def set_trajectory(self, states: np.ndarray, inputs: np.ndarray) -> None:
        """Linearize around ``states[:N] (N(+1), 3)`` and absolute ``inputs (N, 2)`` as given."""
        self.p_bar[...] = states[: self.N]
        self.u_bar[...] = inputs

    def _exact_model(self, stage: StageData) -> tuple[np.ndarray, np.ndarray]:
        """``A``, ``B`` (:func:`~qpmpc.model.models.map_jacobians_into`) and the affine term
        ``c = F - A p_bar - B du_bar`` of the exact map at ``(p_bar, u_bar)``, on the views
        made once; returns ``(cos, sin)`` of the heading errors ``p_bar[:, 2]`` (the cost
        gradient reuses them).

        ``A p`` and ``B du`` are summed in the order of ``np.einsum("nij,nj->ni")`` (terms 0
        and 2 first), x and y rows as one block, the structural zeros and ones left out."""
        dt, th, work = self.dt, self._th, self._work
        v, w = self._ucols
        vdt = np.multiply(v, dt, out=self._vdt)
        map_angles(work, w, th, dt)
        views = self._views
        map_jacobians_into(
            self._pxy,
            th,
            vdt,
            stage.motion_cols,
            dt,
            trig_factors(work.phi, (work.sp, work.cp)),
            views,
            work,
        )
        Fxy, F2, Ath, Bv, Bw, Ax, Ay = self._c_views
        xe, ye = self._pcols
        dv, dw = self._ducols
        cxy, c2, t = self._cxy, self._c2, self._t2
        Apb = np.multiply(Ax, xe, out=work.E)
        Apb += np.multiply(Ath, th, out=t)
        Apb += np.multiply(Ay, ye, out=t)
        np.subtract(Fxy, Apb, out=cxy)
        Bdu = np.multiply(Bv, dv, out=Apb)
        Bdu += np.multiply(Bw, dw, out=t)
        cxy -= Bdu
        np.subtract(F2, th, out=c2)
        c2 -= np.multiply(dw, -dt, out=self._t2_0)
        return work.ct, work.st

    # -------------------------------------------------------------- QP data
    def linearize(self, stage: StageData) -> LinearModel:
        """The QP data (:class:`~qpmpc.mpc.linearization.LinearModel`, owned by this object and
        overwritten by the next call) of the linearization around ``(p_bar, u_bar)``."""
        dt, P, mdl = self.dt, self.P, self.model
        held = stage.held
        pb, ub = self.p_bar, self.u_bar
        du = np.subtract(ub, held, out=self._du)
        if self.method == "exact":
            cth, sth = self._exact_model(stage)
        else:
            A, B, c_d = zoh_linearization(pb, ub, held[:, 0], held[:, 1], dt)
            mdl.A[...] = A
            mdl.B[...] = B
            # The linear model's prediction at the point: F = A p_bar + B u_bar + c_d.
            np.einsum("nij,nj->ni", B, ub, out=self.F)
            self.F += c_d
            self.F += np.einsum("nij,nj->ni", A, pb)
            # Model in du: p+ = A p + B du + c with c = F - A p_bar - B du_bar.
            np.einsum("nij,nj->ni", mdl.A, pb, out=mdl.c)
            np.subtract(self.F, mdl.c, out=mdl.c)
            mdl.c -= np.einsum("nij,nj->ni", mdl.B, du)
            cth, sth = np.cos(pb[:, 2]), np.sin(pb[:, 2])
        # Exact cost gradient through the linear term (docs/design.md §2 u_e, sample-time twist):
        # u_e = g(the) - du with g = (v_r cos the - v_held, w_r - w_held).
        g = self._g
        g0, g1 = self._gcols
        tw0, tw1 = stage.cost_twist_cols
        h0, h1 = stage.held_cols
        np.multiply(tw0, cth, out=g0)
        g0 -= h0
        np.subtract(tw1, h1, out=g1)
        ue = np.subtract(g, du, out=self._ue)
        if self._P_diag is None:
            Pg = np.matmul(g, P, out=self._Pg)  # rows (P g)' (P symmetric)
            Pue = np.matmul(ue, P, out=self._tmp)
        else:
            Pg = np.multiply(g, self._P_diag, out=self._Pg)
            Pue = np.multiply(ue, self._P_diag, out=self._tmp)
        qth = np.multiply(tw0, -2.0 * dt, out=self._qp_th)
        qth *= sth
        qth *= Pue[:, 0] if Pue is not self._tmp else self._pue0
        np.multiply(Pg, -2.0 * dt, out=mdl.q_du)
        # Constant so that (QP objective + const) is the quadratic model of J at the point:
        # dt (u_e' P u_e + 2 du' P u_e + du' P du) - q_p' p_bar = dt g' P g - q_p' p_bar.
        mdl.const = float(dt * np.vdot(g, Pg) - qth @ self._th)
        mdl.dynamics_changed = True
        mdl.cost_changed = True
        return mdl

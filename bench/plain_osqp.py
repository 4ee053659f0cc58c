"""The baseline: the OSQP tracking loop a competent user writes for the QP of ``mpc``.

Same QP content as :class:`qpmpc.TrackingMPC` with ``--terminal none`` (docs/design.md §3), written
here from the math with numpy and scipy only (none of qpmpc's QP, stage or linearization
classes), so that ``mpc`` and ``mpc-default`` are compared with an independent loop that solves
the same problems with the same iterations:

* variables ``z = (p_0..p_N, du_0..du_{N-1})``: robot-frame errors and input deviations from the
  twist ``h_k`` held over stage ``k``;
* ``h_k``: the SE(2) logarithm of the reference's relative motion ``D_k = r_k^-1 r_{k+1}``
  divided by ``dt`` (forward and angular part), clipped into ``U``;
* rows ``p_0 = p(t)``; ``A_k p_k + B_k du_k - p_{k+1} = -c_k`` with the closed-form exact ZOH
  ``A_k, B_k`` of the error dynamics linearized at ``h_k`` and ``c_k`` the exact error map at zero
  error with ``h_k`` applied (the model is exact at zero deviation); the exact input box;
* cost ``sum_k dt (p_k' Q p_k + (du_k - d_k)' P (du_k - d_k)) + 0.5 |p_N|^2`` with
  ``d_k = (v_r, w_r)(t_k) - h_k`` (the twist sampled at the stage start, as the closed-loop
  metric), i.e. the linear term ``-2 dt P d_k``.

Per step it does what ``TrackingMPC.step`` does: one vectorized sample of the reference window
(``Reference.horizon`` into a preallocated buffer, or, with ``precomputed``, a view of the run's
reference sampled once before the loop), the error, the stage data, the update and the solve. The
sparsity is fixed at setup; the numbers go into preallocated arrays through index maps made once,
and OSQP is called at the extension level (``osqp.OSQP()._solver``: ``update_data_vec``,
``update_data_mat`` only when a held twist changed, ``warm_start`` from the previous solution
shifted one stage, ``solve``), because the public wrapper's ``update``/``solve`` check and copy
their arguments and build a result object on every call. OSQP settings: the controller's
(``config.solver``: eps, ``check_termination``, rho, adaptive rho, ``max_iter``, no polishing)
except ``scaling``, which stays OSQP's default (10): a plain loop lets OSQP scale its problem.
"""

from __future__ import annotations

import math
import time

import numpy as np
import osqp
import scipy.sparse as sp

from qpmpc.core.result import StepResult

_ns = time.perf_counter_ns
_SMALL = 1e-2  # |phi| below this: series (closed forms lose digits to cancellation)
#: OSQP's default scaling passes (the plain loop's, whatever the controller sets).
OSQP_DEFAULT_SCALING = 10
#: Held twists within this of the ones the current ``A_k, B_k`` were built for keep that model
#: (a constant-twist reference reproduces its twist only to rounding), as ``TrackingMPC`` does.
TWIST_REUSE_TOL = 1e-12


def trig(phi: np.ndarray) -> tuple[np.ndarray, ...]:
    """``(sin(phi)/phi, (1-cos phi)/phi, (1-cos phi)/phi^2, (phi-sin phi)/phi^2, sin, cos)`` of
    ``phi (n,)``; series (to ``phi^4``, truncation < 1e-16 relative) for ``|phi| < 1e-2``."""
    sn, cs = np.sin(phi), np.cos(phi)
    if np.minimum.reduce(np.abs(phi)) >= _SMALL:  # the common case: closed forms only
        inv = 1.0 / phi
        f1 = sn * inv
        f3 = (1.0 - cs) * inv * inv
        return f1, f3 * phi, f3, (1.0 - f1) * inv, sn, cs
    small = np.abs(phi) < _SMALL
    p = np.where(small, 1.0, phi)
    p2 = phi * phi
    f1 = np.where(small, 1.0 - p2 / 6.0 * (1.0 - p2 / 20.0), sn / p)
    f3 = np.where(small, 0.5 - p2 / 24.0 * (1.0 - p2 / 30.0), (1.0 - cs) / (p * p))
    f4 = np.where(small, phi / 6.0 * (1.0 - p2 / 20.0 * (1.0 - p2 / 42.0)), (p - sn) / (p * p))
    return f1, f3 * phi, f3, f4, sn, cs


def zoh(v: np.ndarray, w: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH of ``A_c = [[0, w, 0], [-w, 0, v], [0, 0, 0]]``, ``B_c = [[-1, 0], [0, 0],
    [0, -1]]`` for ``(v, w) (N,)`` held ``dt`` s: ``A (N, 3, 3)``, ``B (N, 3, 2)`` (the blocks
    :meth:`PlainOSQPController.step` writes, as matrices)."""
    f1, f2, f3, f4, sn, cs = trig(w * dt)
    n = v.shape[0]
    A = np.zeros((n, 3, 3))
    B = np.zeros((n, 3, 2))
    A[:, 0, 0] = A[:, 1, 1] = cs
    A[:, 0, 1] = sn
    A[:, 1, 0] = -sn
    A[:, 0, 2] = v * dt * f2
    A[:, 1, 2] = v * dt * f1
    A[:, 2, 2] = 1.0
    B[:, 0, 0] = -dt * f1
    B[:, 0, 1] = -v * dt * dt * f4
    B[:, 1, 0] = dt * f2
    B[:, 1, 1] = -v * dt * dt * f3
    B[:, 2, 1] = -dt
    return A, B


def robot_frame_error(pose: np.ndarray, ref0: np.ndarray) -> np.ndarray:
    """``R(theta)(q_r - q)`` with the heading error wrapped to ``[-pi, pi]``, ``(3,)``."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    dx, dy = ref0[0] - pose[0], ref0[1] - pose[1]
    return np.array(
        [c * dx + s * dy, -s * dx + c * dy, math.remainder(ref0[2] - pose[2], 2.0 * math.pi)]
    )


def held_twist(ref: np.ndarray, dt: float, v_max: float, w_max: float):
    """Stage data of a window ``ref (N+1, 5)``: ``(D (N, 3), held (N, 2), phi (N,), factors)``:
    the relative motions ``D_k = r_k^-1 r_{k+1}``, the SE(2)-log twists clipped into ``U``,
    ``phi = w_held dt`` and :func:`trig` of ``phi``."""
    th = ref[:-1, 2]
    c, s = np.cos(th), np.sin(th)
    dx, dy = ref[1:, 0] - ref[:-1, 0], ref[1:, 1] - ref[:-1, 1]
    D = np.empty((th.size, 3))
    D[:, 0] = c * dx + s * dy
    D[:, 1] = c * dy - s * dx
    phi = D[:, 2]
    np.remainder(ref[1:, 2] - th + np.pi, 2.0 * np.pi, out=phi)
    phi -= np.pi
    fac = trig(phi)
    f1, f2 = fac[0], fac[1]
    held = np.empty((th.size, 2))
    held[:, 0] = (f1 * D[:, 0] + f2 * D[:, 1]) / ((f1 * f1 + f2 * f2) * dt)
    held[:, 1] = phi / dt
    np.clip(held[:, 0], 0.0, v_max, out=held[:, 0])
    if np.maximum.reduce(np.abs(held[:, 1])) > w_max:  # clipped: the held turn is not D's
        np.clip(held[:, 1], -w_max, w_max, out=held[:, 1])
        phi = held[:, 1] * dt
        fac = trig(phi)
    return D, held, phi, fac


class PlainOSQPController:
    """The plain OSQP loop with the ``step(pose, t) -> StepResult`` API of the controllers.

    ``config``: a :class:`qpmpc.MPCConfig` (horizon, dt, weights, bounds and the OSQP settings of
    ``config.solver`` are read; ``--terminal none``'s terminal cost ``0.5 |p_N|^2``).
    ``reference``: any qpmpc reference. ``precomputed``: sample the reference once for
    ``precomputed`` steps (times ``k dt``) and take each window as a view; a time off that grid
    or past it is sampled as usual. ``last_info`` holds OSQP's info of the last solve.
    """

    def __init__(self, config, reference, precomputed: int = 0) -> None:
        self.config, self.reference = config, reference
        N, dt = config.horizon, config.dt
        self.N, self.dt = N, dt
        Q, R = np.asarray(config.Q, float), np.asarray(config.P, float)
        self._qR = (-2.0 * dt) * R  # q_du = d (-2 dt P) for symmetric P
        nx, nu = 3 * (N + 1), 2 * N
        self.nx, self.nu = nx, nu
        hess = sp.block_diag(
            [sp.kron(sp.eye(N), 2.0 * dt * Q), sp.eye(3), sp.kron(sp.eye(N), 2.0 * dt * R)]
        )
        self.hess = sp.triu(hess, format="csc")
        self._setup_constraints()
        n = nx + nu
        self.q = np.zeros(n)
        self.l = np.zeros(n)
        self.u = np.zeros(n)
        self.l[nx:] = -1.0
        self.u[nx:] = 1.0
        kw = config.solver.osqp_kwargs()
        kw.update(scaling=OSQP_DEFAULT_SCALING, polishing=False, warm_starting=True)
        self.solver = osqp.OSQP()
        self.solver.setup(P=self.hess, q=self.q, A=self.A, l=self.l, u=self.u, **kw)
        self._ext = self.solver._solver
        k = np.minimum(np.arange(N + 1) + 1, N)
        xs = (3 * k[:, None] + np.arange(3)).ravel()
        ku = np.minimum(np.arange(N) + 1, N - 1)
        us = nx + (2 * ku[:, None] + np.arange(2)).ravel()
        self._shift = np.concatenate([xs, us])  # x and y: rows are stage-indexed like z
        self._ref_buf = np.empty((N + 1, 5))
        self._grid = None
        if precomputed:
            self._grid = reference.at(dt * np.arange(int(precomputed) + N + 1))
        self._held_prev = np.full((N, 2), np.nan)
        self._u_lo = np.array([0.0, -config.w_max])
        self._u_hi = np.array([config.v_max, config.w_max])
        self._vals = np.empty((N, 12))
        self._x = self._y = None
        self.last_info = None

    def _setup_constraints(self) -> None:
        """Fixed sparsity; ``_idx (N, 12)``: the slots of ``A_k`` (7 entries) and ``B_k`` (5)."""
        N, nx, nu = self.N, self.nx, self.nu
        a_pat = [(0, 0), (0, 1), (0, 2), (1, 0), (1, 1), (1, 2), (2, 2)]
        b_pat = [(0, 0), (0, 1), (1, 0), (1, 1), (2, 1)]
        rows, cols = list(range(nx + nu)), list(range(nx + nu))  # p_0, -p_{k+1}, box
        for k in range(N):  # setup only
            rows += [3 * (k + 1) + i for i, _ in a_pat + b_pat]
            cols += [3 * k + j for _, j in a_pat] + [nx + 2 * k + j for _, j in b_pat]
        rows_a, cols_a = np.array(rows), np.array(cols)
        nnz = rows_a.size
        # CSC with the COO index of each entry as its value: gives the COO -> CSC data map.
        marker = sp.csc_matrix(
            (np.arange(1, nnz + 1, dtype=float), (rows_a, cols_a)), shape=(nx + nu, nx + nu)
        )
        marker.sort_indices()
        order = np.empty(nnz, dtype=np.int64)
        order[marker.data.astype(np.int64) - 1] = np.arange(nnz)
        self._idx = order[nx + nu :].reshape(N, 12).ravel()
        self.Ax = np.ones(nnz)
        self.Ax[order[3:nx]] = -1.0
        self.Ax[self._idx] = 0.0
        self.A = sp.csc_matrix((self.Ax.copy(), marker.indices, marker.indptr), shape=marker.shape)

    def reset(self) -> None:
        """Forget the warm start."""
        self._x = self._y = None

    def qp_data(self) -> tuple:
        """The QP of the last step: ``(P upper-triangular csc, q, A csc, l, u)`` copies."""
        A = sp.csc_matrix((self.Ax.copy(), self.A.indices, self.A.indptr), shape=self.A.shape)
        return self.hess.copy(), self.q.copy(), A, self.l.copy(), self.u.copy()

    def _window(self, t: float) -> np.ndarray:
        g = self._grid
        if g is not None:
            k = round(t / self.dt)
            if k >= 0 and k * self.dt == t and k + self.N < g.shape[0]:
                return g[k : k + self.N + 1]
        return self.reference.horizon(t, self.dt, self.N, out=self._ref_buf)

    def step(self, pose, t: float) -> StepResult:
        """Command for ``pose (3,)`` at ``t`` [s]; ``timings_us`` has ``total`` only."""
        t0 = _ns()
        cfg, N, dt, nx = self.config, self.N, self.dt, self.nx
        ref = self._window(t)
        p0 = robot_frame_error(pose, ref[0])
        D, held, phi, fac = held_twist(ref, dt, cfg.v_max, cfg.w_max)
        prev = self._held_prev
        # False while prev is NaN (the first step).
        same = np.maximum.reduce(np.abs(held - prev), axis=None) <= TWIST_REUSE_TOL
        if same:  # the model of the previous twists stands (no refactorization)
            held = prev
        f1, f2, f3, f4, sp_, cp = fac
        vdt = held[:, 0] * dt
        if not same:  # a new model: OSQP refactorizes
            prev[...] = held
            m = self._vals  # columns: A (0,0) (0,1) (0,2) (1,0) (1,1) (1,2) (2,2), B ...
            m[:, 0] = m[:, 4] = cp
            m[:, 1] = sp_
            m[:, 3] = -sp_
            m[:, 2] = vdt * f2
            m[:, 5] = vdt * f1
            m[:, 6] = 1.0
            m[:, 7] = -dt * f1
            m[:, 8] = -vdt * dt * f4
            m[:, 9] = dt * f2
            m[:, 10] = -vdt * dt * f3
            m[:, 11] = -dt
            self.Ax[self._idx] = m.ravel()
        # Residual c = R(-phi) (D_xy - (v dt f1, v dt f2)), c_theta = D_theta - phi; rows = -c.
        r0, r1 = D[:, 0] - vdt * f1, D[:, 1] - vdt * f2
        lo, hi = self.l, self.u
        lo[:3] = p0
        dyn = lo[3:nx].reshape(N, 3)
        dyn[:, 0] = -(cp * r0 + sp_ * r1)
        dyn[:, 1] = sp_ * r0 - cp * r1
        dyn[:, 2] = phi - D[:, 2]
        hi[:nx] = lo[:nx]
        box_lo = lo[nx:].reshape(N, 2)
        box_hi = hi[nx:].reshape(N, 2)
        np.subtract(self._u_lo, held, out=box_lo)
        np.subtract(self._u_hi, held, out=box_hi)
        d = ref[:-1, 3:5] - held
        np.matmul(d, self._qR, out=self.q[nx:].reshape(N, 2))
        ext = self._ext
        # Vectors first: a matrix update re-equilibrates with the data OSQP holds then, and the
        # scaling then depends on the current q (the controller's order; the other order gives
        # other iterates).
        ext.update_data_vec(self.q, lo, hi)
        if not same:
            ext.update_data_mat(None, None, self.Ax, None)
        if self._x is not None:
            ext.warm_start(self._x[self._shift], self._y[self._shift])
        ext.solve()
        info = ext.info
        self.last_info = info
        x = ext.solution.x
        ok = info.status_val in (1, 2) and bool(np.isfinite(x).all())
        if ok:
            self._x, self._y = x, ext.solution.y
            u = held[0] + x[nx : nx + 2]
        else:
            self._x = self._y = None
            u = ref[0, 3:5].copy()
        np.clip(u, self._u_lo, self._u_hi, out=u)
        out = StepResult(
            u=u,
            status=str(info.status),
            status_val=int(info.status_val),
            iterations=int(info.iter),
            error=p0,
            cost=float(info.obj_val) - 0.5 * float(np.einsum("ni,ij,nj->", d, self._qR, d)),
            fallback=not ok,
        )
        out.timings_us = {"total": (_ns() - t0) * 1e-3}
        return out

"""The baseline: a plain OSQP tracking loop, written the straightforward way.

What a user writes first for the paper's QP without a terminal set: decision variable
``z = (p_0..p_N, du_0..du_{N-1})`` (robot-frame errors and input deviations from the reference
twist held over each stage, the mean of the twists at its ends), cost
``sum_k dt (p_k' Q p_k + du_k' P du_k) + 0.5 |p_N|^2``, rows ``p_0 = p(t)``,
``A_k p_k + B_k du_k - p_{k+1} = 0`` (exact ZOH of the linearization around the reference, in
closed form) and the input box. The matrices are built here with scipy (not with qpmpc's QP
classes); the sparsity is fixed at setup (every entry of each ``A_k``, ``B_k`` block kept), and
each step computes the new numbers, writes them into ``Ax`` through an index map made once, then
calls ``update(Ax=, l=, u=)`` and ``solve()`` on OSQP's public Python interface with its default
settings except ``eps_abs = eps_rel = 1e-4`` and polishing off (OSQP's own warm start, i.e. the
previous solution unshifted).
"""

from __future__ import annotations

import time

import numpy as np
import osqp
import scipy.sparse as sp

from qpmpc.core.result import StepResult

_ns = time.perf_counter_ns


def zoh(v: np.ndarray, w: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH of ``A_c = [[0, w, 0], [-w, 0, v], [0, 0, 0]]``, ``B_c = [[-1, 0], [0, 0],
    [0, -1]]`` for ``(v, w) (N,)`` held ``dt`` s: ``A (N, 3, 3)``, ``B (N, 3, 2)``."""
    phi = w * dt
    small = np.abs(phi) < 1e-4
    ps = np.where(small, 1.0, phi)
    sin, cos = np.sin(phi), np.cos(phi)
    f1 = np.where(small, 1.0 - phi**2 / 6.0, sin / ps)  # sin(phi)/phi
    f2 = np.where(small, phi / 2.0 - phi**3 / 24.0, (1.0 - cos) / ps)  # (1-cos)/phi
    f3 = np.where(small, 0.5 - phi**2 / 24.0, (1.0 - cos) / ps**2)  # (1-cos)/phi^2
    f4 = np.where(small, phi / 6.0 - phi**3 / 120.0, (phi - sin) / ps**2)  # (phi-sin)/phi^2
    n = v.shape[0]
    A = np.zeros((n, 3, 3))
    B = np.zeros((n, 3, 2))
    A[:, 0, 0] = A[:, 1, 1] = cos
    A[:, 0, 1] = sin
    A[:, 1, 0] = -sin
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
    """``R(theta)(q_r - q)`` with the heading error wrapped to ``(-pi, pi]``, ``(3,)``."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    dx, dy = ref0[0] - pose[0], ref0[1] - pose[1]
    dth = (ref0[2] - pose[2] + np.pi) % (2.0 * np.pi) - np.pi
    return np.array([c * dx + s * dy, -s * dx + c * dy, dth])


class PlainOSQPController:
    """The plain OSQP loop with the ``step(pose, t) -> StepResult`` API of the controllers.

    ``config``: a :class:`qpmpc.MPCConfig` (horizon, dt, weights, bounds are read; its solver
    settings are not: OSQP's defaults apply, with eps 1e-4, no polishing). ``reference``: any
    qpmpc reference. ``last_info`` holds OSQP's info of the last solve (for the time spent inside
    OSQP's own update and solve).
    """

    def __init__(self, config, reference) -> None:
        self.config, self.reference = config, reference
        N, dt = config.horizon, config.dt
        self.N, self.dt = N, dt
        Q, R = np.asarray(config.Q, float), np.asarray(config.P, float)
        nx, nu = 3 * (N + 1), 2 * N
        self.nx, self.nu = nx, nu
        hess = sp.block_diag(
            [sp.kron(sp.eye(N), 2.0 * dt * Q), sp.eye(3), sp.kron(sp.eye(N), 2.0 * dt * R)]
        )
        self.hess = sp.triu(hess, format="csc")
        rows, cols = [], []
        rows += [0, 1, 2]
        cols += [0, 1, 2]
        for k in range(N):  # setup only
            for i in range(3):
                rows.append(3 * (k + 1) + i)
                cols.append(3 * (k + 1) + i)
        n_fixed = len(rows)
        for k in range(N):
            for i in range(3):
                for j in range(3):
                    rows.append(3 * (k + 1) + i)
                    cols.append(3 * k + j)
        for k in range(N):
            for i in range(3):
                for j in range(2):
                    rows.append(3 * (k + 1) + i)
                    cols.append(nx + 2 * k + j)
        for i in range(nu):
            rows.append(nx + i)
            cols.append(nx + i)
        rows_a, cols_a = np.array(rows), np.array(cols)
        nnz = rows_a.size
        # CSC with the COO index of each entry as its value: gives the COO -> CSC data map.
        marker = sp.csc_matrix(
            (np.arange(1, nnz + 1, dtype=float), (rows_a, cols_a)), shape=(nx + nu, nx + nu)
        )
        marker.sort_indices()
        order = np.empty(nnz, dtype=np.int64)
        order[marker.data.astype(np.int64) - 1] = np.arange(nnz)
        self._idx_A = order[n_fixed : n_fixed + 9 * N]
        self._idx_B = order[n_fixed + 9 * N : n_fixed + 15 * N]
        self.Ax = np.ones(nnz)
        self.Ax[order[3:n_fixed]] = -1.0
        self.Ax[self._idx_A] = 0.0
        self.Ax[self._idx_B] = 0.0
        self.A = sp.csc_matrix((self.Ax.copy(), marker.indices, marker.indptr), shape=marker.shape)
        self.l = np.zeros(nx + nu)
        self.u = np.zeros(nx + nu)
        self.solver = osqp.OSQP()
        self.solver.setup(
            P=self.hess,
            q=np.zeros(nx + nu),
            A=self.A,
            l=self.l,
            u=self.u,
            eps_abs=1e-4,
            eps_rel=1e-4,
            polishing=False,
            warm_starting=True,
            verbose=False,
        )
        self.last_info = None

    def reset(self) -> None:
        """Nothing to forget but OSQP's own warm start, which a plain loop keeps."""

    def qp_data(self) -> tuple:
        """The QP of the last step: ``(P upper-triangular csc, q, A csc, l, u)`` copies."""
        A = sp.csc_matrix((self.Ax.copy(), self.A.indices, self.A.indptr), shape=self.A.shape)
        return self.hess.copy(), np.zeros(self.nx + self.nu), A, self.l.copy(), self.u.copy()

    def step(self, pose, t: float) -> StepResult:
        """Command for ``pose (3,)`` at ``t`` [s]; ``timings_us`` has ``total`` only."""
        t0 = _ns()
        cfg, N, dt = self.config, self.N, self.dt
        pose = np.asarray(pose, dtype=float)
        ref = self.reference.horizon(t, dt, N)
        twist = 0.5 * (ref[:-1, 3:5] + ref[1:, 3:5])
        A, B = zoh(twist[:, 0], twist[:, 1], dt)
        self.Ax[self._idx_A] = A.reshape(N, 9).ravel()
        self.Ax[self._idx_B] = B.reshape(N, 6).ravel()
        p0 = robot_frame_error(pose, ref[0])
        self.l[:3] = self.u[:3] = p0
        lo = np.column_stack([-twist[:, 0], -cfg.w_max - twist[:, 1]])
        hi = np.column_stack([cfg.v_max - twist[:, 0], cfg.w_max - twist[:, 1]])
        self.l[self.nx :] = lo.ravel()
        self.u[self.nx :] = hi.ravel()
        self.solver.update(Ax=self.Ax, l=self.l, u=self.u)
        res = self.solver.solve(raise_error=False)
        info = res.info
        self.last_info = info
        ok = info.status_val in (1, 2) and np.all(np.isfinite(res.x))
        u = twist[0] + (res.x[self.nx : self.nx + 2] if ok else 0.0)
        u = np.clip(u, [0.0, -cfg.w_max], [cfg.v_max, cfg.w_max])
        out = StepResult(
            u=u,
            status=str(info.status),
            status_val=int(info.status_val),
            iterations=int(info.iter),
            error=p0,
            cost=float(info.obj_val),
            fallback=not ok,
        )
        out.timings_us = {"total": (_ns() - t0) * 1e-3}
        return out

"""The NMPC baseline: a straightforward CasADi + IPOPT tracking NMPC on the problem of
:class:`qpmpc.NonlinearMPC`, written the way a competent CasADi user writes it.

Same problem (docs/design.md §2): errors ``p_k`` and commands ``u_k = (v, w)`` by direct multiple
shooting; cost ``sum_{k<N} dt (p_k' Q p_k + u_e' P u_e) + p_N' P_f p_N (+ penalty * sum(s))`` with
``u_e = (v_r cos(the) - v, w_r - w)`` at the twist sampled at each stage start; the exact
sampled-data error map (the robot holds ``u_k`` over the stage, the reference moves by its own
relative pose ``D_k``); ``u in U``; the terminal rows ``H p_N <= h (+ s)``, ``s >= 0`` and
``P_f`` from the same terminal provider as the controller (the problem's data, not solver code).
The model, the stage data and the shift are written here from the math (none of qpmpc's model,
stage or NLP code).

How: the NLP is built once with MX symbols and ``expand=True`` (an SX graph, no Python callback
in the loop); every step passes the parameters ``(p_0, twists, motions, P_f, H, h)``, the
previous solution shifted one stage as the primal start and its multipliers shifted as the dual
start. IPOPT options (stated, :data:`IPOPT_OPTIONS`): tolerance ``tol = 1e-8`` (the project
NMPC's), exact bounds (``bound_relax_factor = 0``, as the project, so that both solve the same
problem), and on warm steps ``warm_start_init_point`` with small bound pushes and
``mu_init = 1e-4`` (IPOPT's documented warm-start settings; the start is already near-optimal).
"""

from __future__ import annotations

import math
import time

import numpy as np

from qpmpc.core.result import StepResult
from qpmpc.terminal.choose import make_terminal_provider

_ns = time.perf_counter_ns

#: IPOPT options of every solve.
IPOPT_OPTIONS = {
    "ipopt.tol": 1e-8,
    "ipopt.bound_relax_factor": 0.0,
    "ipopt.print_level": 0,
    "ipopt.sb": "yes",
    "print_time": False,
}
#: Added on warm-started solves.
WARM_OPTIONS = {
    "ipopt.warm_start_init_point": "yes",
    "ipopt.warm_start_bound_push": 1e-6,
    "ipopt.warm_start_slack_bound_push": 1e-6,
    "ipopt.warm_start_mult_bound_push": 1e-6,
    "ipopt.mu_init": 1e-4,
}


def _error_map(ca, p, u, d, dt):
    """Error after one stage: robot arc of ``u`` held ``dt``, reference moved by ``d`` (its
    relative pose); ``p_+ = R(-phi) (p_xy + R(the) d_xy - arc)``, ``the_+ = the + d_th - phi``."""
    phi = u[1] * dt
    small = ca.fabs(phi) < 1e-2
    ps = ca.if_else(small, 1.0, phi)
    p2 = phi * phi
    sinc = ca.if_else(small, 1.0 - p2 / 6.0 * (1.0 - p2 / 20.0), ca.sin(ps) / ps)
    cosc = ca.if_else(small, phi / 2.0 * (1.0 - p2 / 12.0), (1.0 - ca.cos(ps)) / ps)
    c, s = ca.cos(p[2]), ca.sin(p[2])
    ex = p[0] + c * d[0] - s * d[1] - u[0] * dt * sinc
    ey = p[1] + s * d[0] + c * d[1] - u[0] * dt * cosc
    cp, sp = ca.cos(phi), ca.sin(phi)
    return ca.vertcat(cp * ex + sp * ey, cp * ey - sp * ex, p[2] + d[2] - phi)


class PlainCasadiNMPC:
    """The baseline NMPC with the ``step(pose, t) -> StepResult`` API of the controllers.

    ``config``: a :class:`qpmpc.MPCConfig` (horizon, dt, weights, bounds, terminal options);
    ``reference``: any qpmpc reference.
    """

    def __init__(self, config, reference) -> None:
        import casadi as ca

        self.config, self.reference = config, reference
        N, dt = config.horizon, config.dt
        self.N, self.dt = N, dt
        self.terminal = make_terminal_provider(config)
        self.terminal.prepare(reference.twist_samples())
        m = self.terminal.n_rows
        soft = bool(config.terminal_soft and m)
        ns = m if soft else 0
        self.m, self.ns = m, ns
        X, U, S = ca.MX.sym("X", 3, N + 1), ca.MX.sym("U", 2, N), ca.MX.sym("S", ns)
        p0, tw, mo = ca.MX.sym("p0", 3), ca.MX.sym("tw", 2, N), ca.MX.sym("mo", 3, N)
        Pf, H, h = ca.MX.sym("Pf", 3, 3), ca.MX.sym("H", m, 3), ca.MX.sym("h", m)
        Q, R = ca.DM(np.asarray(config.Q)), ca.DM(np.asarray(config.P))
        cost, g = 0, [X[:, 0] - p0]
        for k in range(N):  # built once
            ue = ca.vertcat(tw[0, k] * ca.cos(X[2, k]) - U[0, k], tw[1, k] - U[1, k])
            cost += dt * (X[:, k].T @ Q @ X[:, k] + ue.T @ R @ ue)
            g.append(X[:, k + 1] - _error_map(ca, X[:, k], U[:, k], mo[:, k], dt))
        cost += X[:, N].T @ Pf @ X[:, N]
        if m:
            rows = H @ X[:, N] - h
            if soft:
                rows -= S
                cost += config.terminal_penalty * ca.sum1(S)
            g.append(rows)
        # The model alone, to extend the shifted guess by one stage.
        xs_, us_, ds_ = ca.SX.sym("x", 3), ca.SX.sym("u", 2), ca.SX.sym("d", 3)
        self._model = ca.Function("model", [xs_, us_, ds_], [_error_map(ca, xs_, us_, ds_, dt)])
        z = ca.vertcat(ca.vec(X), ca.vec(U), S)
        par = ca.vertcat(p0, ca.vec(tw), ca.vec(mo), ca.vec(Pf), ca.vec(H), h)
        nlp = {"x": z, "p": par, "f": cost, "g": ca.vertcat(*g)}
        self._cold = ca.nlpsol("plain_cold", "ipopt", nlp, {"expand": True, **IPOPT_OPTIONS})
        self._warm = ca.nlpsol(
            "plain_warm", "ipopt", nlp, {"expand": True, **IPOPT_OPTIONS, **WARM_OPTIONS}
        )
        nx, nu = 3 * (N + 1), 2 * N
        self.nx, self.nu = nx, nu
        inf = np.inf
        self.lbx = np.concatenate(
            [np.full(nx, -inf), np.tile([0.0, -config.w_max], N), np.zeros(ns)]
        )
        self.ubx = np.concatenate(
            [np.full(nx, inf), np.tile([config.v_max, config.w_max], N), np.full(ns, inf)]
        )
        self.lbg = np.concatenate([np.zeros(nx), np.full(m, -inf)])
        self.ubg = np.zeros(nx + m)
        # Shift maps: stage k+1 -> k, the last stage repeated (states, inputs; slacks kept).
        kx = np.minimum(np.arange(N + 1) + 1, N)
        ku = np.minimum(np.arange(N) + 1, N - 1)
        xs = (3 * kx[:, None] + np.arange(3)).ravel()
        us = nx + (2 * ku[:, None] + np.arange(2)).ravel()
        self._shift_x = np.concatenate([xs, us, nx + nu + np.arange(ns)])
        self._shift_g = np.concatenate([xs, nx + np.arange(m)])
        self._par = np.zeros(3 + 5 * N + 9 + 4 * m)
        self._ref = np.empty((N + 1, 5))
        self.reset()

    def reset(self) -> None:
        """Forget the warm start."""
        self._prev = None
        self.terminal.reset()

    def step(self, pose, t: float) -> StepResult:
        """Command for ``pose (3,)`` at ``t`` [s]; ``timings_us`` has ``total`` only."""
        t0 = _ns()
        cfg, N, dt = self.config, self.N, self.dt
        ref = self.reference.horizon(t, dt, N, out=self._ref)
        c, s = math.cos(pose[2]), math.sin(pose[2])
        ex, ey = ref[0, 0] - pose[0], ref[0, 1] - pose[1]
        p0 = np.array(
            [c * ex + s * ey, c * ey - s * ex, math.remainder(ref[0, 2] - pose[2], 2 * math.pi)]
        )
        th = ref[:-1, 2]
        dx, dy = ref[1:, 0] - ref[:-1, 0], ref[1:, 1] - ref[:-1, 1]
        c, s = np.cos(th), np.sin(th)
        dth = np.remainder(ref[1:, 2] - th + np.pi, 2 * np.pi) - np.pi
        motion = np.column_stack([c * dx + s * dy, c * dy - s * dx, dth])
        term = self.terminal.ingredients(ref[N, 3], ref[N, 4], self._terminal_hint())
        par = self._par
        par[:3] = p0
        par[3 : 3 + 2 * N] = ref[:-1, 3:5].ravel()
        par[3 + 2 * N : 3 + 5 * N] = motion.ravel()
        o = 3 + 5 * N
        par[o : o + 9] = term.P_f.ravel(order="F")
        if self.m:
            par[o + 9 : o + 9 + 3 * self.m] = np.asarray(term.H, float).ravel(order="F")
            par[o + 9 + 3 * self.m :] = term.h
        kw = dict(p=par, lbx=self.lbx, ubx=self.ubx, lbg=self.lbg, ubg=self.ubg)
        prev = self._prev
        if prev is None:
            solver = self._cold
            z0 = np.zeros(self.nx + self.nu + self.ns)
            z0[: self.nx] = np.tile(p0, N + 1)
            z0[self.nx : self.nx + self.nu] = ref[:-1, 3:5].ravel()
            kw["x0"] = z0
        else:
            solver = self._warm
            z0 = prev[0][self._shift_x]
            z0[:3] = p0
            # The last stage: the reference's own twist held from the old terminal state.
            nx, N3 = self.nx, 3 * N
            u_last = np.clip(ref[N - 1, 3:5], [0.0, -cfg.w_max], [cfg.v_max, cfg.w_max])
            z0[nx + 2 * N - 2 : nx + 2 * N] = u_last
            z0[N3 : N3 + 3] = np.asarray(
                self._model(z0[N3 - 3 : N3], u_last, motion[N - 1])
            ).ravel()
            kw.update(x0=z0, lam_x0=prev[1][self._shift_x], lam_g0=prev[2][self._shift_g])
        out = solver(**kw)
        st = solver.stats()
        ok = bool(st["success"])
        z = np.asarray(out["x"]).ravel()
        if ok:
            self._prev = (z, np.asarray(out["lam_x"]).ravel(), np.asarray(out["lam_g"]).ravel())
            u = z[self.nx : self.nx + 2].copy()
        else:
            self._prev = None
            u = ref[0, 3:5].copy()
        np.clip(u, [0.0, -cfg.w_max], [cfg.v_max, cfg.w_max], out=u)
        res = StepResult(
            u=u,
            status=str(st["return_status"]),
            status_val=1 if ok else -1,
            iterations=int(st["iter_count"]),
            error=p0,
            cost=float(out["f"]),
            fallback=not ok,
        )
        res.timings_us = {"total": (_ns() - t0) * 1e-3}
        return res

    def _terminal_hint(self):
        """The previous plan's terminal state shifted (the provider picks a piece from it)."""
        if self._prev is None:
            return None
        return self._prev[0][3 * self.N : 3 * self.N + 3]

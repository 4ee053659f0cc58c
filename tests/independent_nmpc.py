"""An independent nonlinear tracking MPC, written from docs/design.md §2 alone, to check the
project's controllers against.

It shares none of the project's model code: its own error ODE (docs/design.md §2, eq. 7), integrated
by RK4 over a fine substep grid on which the reference twist ``(v_r(t), w_r(t))`` is sampled with
``reference.at`` (only the twist: never the poses the project derives the stage motion from), and
its own error and cost. The substep grid of each stage is split at the instants where the
reference twist jumps (``breaks``), so every RK4 substep sees a smooth twist; RK4 nodes that fall
on a break sample the twist ``BREAK_EPS`` inside the substep, i.e. its one-sided limit.

Problem (direct multiple shooting, CasADi + IPOPT)::

    min  sum_{k<N} dt (p_k' Q p_k + u_e,k' P u_e,k) + 0.5 |p_N|^2
    s.t. p_0 = measured error,  p_{k+1} = RK4-flow of the error ODE over stage k,  u_k in U

with ``u_e,k = (v_c,k cos(the_k) - v_k, w_c,k - w_k)`` and the cost twist ``(v_c, w_c)`` the twist
sampled at the stage start ``t_k`` (the closed-loop metric's). ``cost_twist="held"`` instead
uses the constant twist that carries the reference pose at ``t_k`` to the one at ``t_{k+1}``
(computed here from the reference poses: SE(2) logarithm of their relative homogeneous transform):
the variant to show what the metric's choice of twist does to the steady error.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
import scipy.linalg

from qpmpc.model.models import unicycle_step

#: Offset [s] at which an RK4 node lying on a twist jump samples the twist (one-sided limit).
BREAK_EPS = 1e-9


def robot_frame_error(pose: np.ndarray, ref_pose: np.ndarray) -> np.ndarray:
    """``p = R(theta) (q_r - q)`` [m, m, rad] for ``pose (3,)``, ``ref_pose (3+,)``, heading
    wrapped to ``(-pi, pi]``."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    dx, dy = ref_pose[0] - pose[0], ref_pose[1] - pose[1]
    dth = math.atan2(math.sin(ref_pose[2] - pose[2]), math.cos(ref_pose[2] - pose[2]))
    return np.array([c * dx + s * dy, -s * dx + c * dy, dth])


def error_ode(p, u, vr, wr):
    """Right-hand side of the error dynamics (docs/design.md §2) for CasADi or NumPy scalars."""
    cos, sin = (ca.cos, ca.sin) if isinstance(p, (ca.SX, ca.MX)) else (np.cos, np.sin)
    return [
        u[1] * p[1] - u[0] + vr * cos(p[2]),
        -u[1] * p[0] + vr * sin(p[2]),
        wr - u[1],
    ]


def substep_grid(t0: float, dt: float, substeps: int, breaks: np.ndarray) -> np.ndarray:
    """Substep boundaries ``(substeps+1,)`` [s] of the stage ``[t0, t0+dt]``: the breaks inside
    the stage are grid points, and each piece gets substeps in proportion to its length (at
    least one)."""
    inner = breaks[(breaks > t0 + BREAK_EPS) & (breaks < t0 + dt - BREAK_EPS)]
    edges = np.concatenate([[t0], np.sort(inner), [t0 + dt]])
    lengths = np.diff(edges)
    n = np.maximum(1, np.floor(substeps * lengths / dt).astype(int))
    while n.sum() < substeps:  # hand the remainder to the pieces with the longest substeps
        n[np.argmax(lengths / n)] += 1
    while n.sum() > substeps:
        n[np.argmax(np.where(n > 1, n, 0))] -= 1
    pieces = zip(edges[:-1], edges[1:], n, strict=True)
    return np.concatenate([np.linspace(a, b, m + 1)[:-1] for a, b, m in pieces] + [[t0 + dt]])


def se2_log_twist(ref_a: np.ndarray, ref_b: np.ndarray, dt: float) -> np.ndarray:
    """Forward and angular part ``(v, w)`` of the constant body twist that carries pose ``ref_a``
    to ``ref_b`` in ``dt`` [s]: the SE(2) logarithm of the relative homogeneous transform,
    ``(v, v_y) = V(phi)^-1 t / dt`` with ``V = [[a, -b], [b, a]]``, ``a = sin(phi)/phi``,
    ``b = (1 - cos phi)/phi = sin(phi/2) sinc(phi/2)`` (no cancellation near 0)."""

    def hom(q):
        c, s = math.cos(q[2]), math.sin(q[2])
        return np.array([[c, -s, q[0]], [s, c, q[1]], [0.0, 0.0, 1.0]])

    rel = np.linalg.solve(hom(ref_a), hom(ref_b))
    phi = math.atan2(rel[1, 0], rel[0, 0])
    a = float(np.sinc(phi / math.pi))
    b = math.sin(0.5 * phi) * float(np.sinc(0.5 * phi / math.pi))
    return np.array([(a * rel[0, 2] + b * rel[1, 2]) / ((a * a + b * b) * dt), phi / dt])


def se2_log_twist_logm(ref_a: np.ndarray, ref_b: np.ndarray, dt: float) -> np.ndarray:
    """:func:`se2_log_twist` by ``scipy.linalg.logm`` (slow; to check the closed form)."""

    def hom(q):
        c, s = math.cos(q[2]), math.sin(q[2])
        return np.array([[c, -s, q[0]], [s, c, q[1]], [0.0, 0.0, 1.0]])

    xi = np.real(scipy.linalg.logm(np.linalg.solve(hom(ref_a), hom(ref_b)))) / dt
    return np.array([xi[0, 2], xi[1, 0]])


@dataclass
class IndependentStep:
    """One solve: the command ``u (2,)``, IPOPT iterations, the NLP optimum and its plan
    (``states (N+1, 3)``, ``inputs (N, 2)``)."""

    u: np.ndarray
    iterations: int
    cost: float
    states: np.ndarray
    inputs: np.ndarray


@dataclass(frozen=True)
class IndependentConfig:
    """Weights, bounds and timing of :class:`IndependentNMPC`."""

    horizon: int = 20
    dt: float = 0.1
    Q: np.ndarray = field(default_factory=lambda: np.diag([0.5, 0.5, 0.5]))
    P: np.ndarray = field(default_factory=lambda: np.diag([0.2, 0.2]))
    v_max: float = 0.5
    w_max: float = 1.0


def _solvers(cfg: IndependentConfig, M: int, tol: float):
    """The cold- and warm-start IPOPT instances of the NLP (built once per configuration: the
    reference enters only through the parameters)."""
    key = (cfg.horizon, cfg.dt, cfg.Q.tobytes(), cfg.P.tobytes(), M, tol)
    if key not in _SOLVERS:
        _SOLVERS[key] = _build(cfg, M, tol)
    return _SOLVERS[key]


_SOLVERS: dict = {}


def _build(cfg: IndependentConfig, M: int, tol: float):
    """Both IPOPT instances of the multiple-shooting NLP."""
    N = cfg.horizon
    X = ca.SX.sym("X", 3, N + 1)
    U = ca.SX.sym("U", 2, N)
    p0 = ca.SX.sym("p0", 3)
    tw = ca.SX.sym("tw", 2, N)  # cost twists
    h = ca.SX.sym("h", N * M)  # substep lengths
    nodes = ca.SX.sym("nodes", 6, N * M)  # (v_r, w_r) at the substep's start, middle, end
    J = 0
    g = [X[:, 0] - p0]
    for k in range(N):  # symbolic construction, once
        xk, uk = X[:, k], U[:, k]
        ue = ca.vertcat(tw[0, k] * ca.cos(xk[2]) - uk[0], tw[1, k] - uk[1])
        J += cfg.dt * (ca.bilin(ca.DM(cfg.Q), xk, xk) + ca.bilin(ca.DM(cfg.P), ue, ue))
        x = xk
        for j in range(k * M, (k + 1) * M):
            hj, nd = h[j], nodes[:, j]

            def f(p, a, nd=nd, uk=uk):
                return ca.vertcat(*error_ode(p, uk, nd[2 * a], nd[2 * a + 1]))

            k1 = f(x, 0)
            k2 = f(x + 0.5 * hj * k1, 1)
            k3 = f(x + 0.5 * hj * k2, 1)
            k4 = f(x + hj * k3, 2)
            x = x + hj / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        g.append(X[:, k + 1] - x)
    J += 0.5 * ca.sumsqr(X[:, N])
    z = ca.vertcat(ca.vec(X), ca.vec(U))
    par = ca.vertcat(p0, ca.vec(tw), h, ca.vec(nodes))
    nlp = {"x": z, "p": par, "f": J, "g": ca.vertcat(*g)}
    opts = {
        "print_time": False,
        "ipopt.print_level": 0,
        "ipopt.sb": "yes",
        "ipopt.tol": tol,
        "ipopt.bound_relax_factor": 0.0,
    }
    warm = dict(opts)
    warm.update(
        {
            "ipopt.warm_start_init_point": "yes",
            "ipopt.warm_start_bound_push": 1e-9,
            "ipopt.warm_start_mult_bound_push": 1e-9,
            "ipopt.mu_init": 1e-6,
        }
    )
    return ca.nlpsol("indep_cold", "ipopt", nlp, opts), ca.nlpsol("indep_warm", "ipopt", nlp, warm)


class IndependentNMPC:
    """Multiple-shooting NMPC of the exact error ODE (module docstring); ``step(pose, t)``.

    ``breaks``: instants [s] where the reference twist jumps (none for smooth references);
    ``substeps``: RK4 substeps per stage; ``cost_twist``: ``"sample"`` or ``"held"``.
    """

    def __init__(
        self,
        reference,
        config: IndependentConfig | None = None,
        breaks=(),
        substeps: int = 20,
        cost_twist: str = "sample",
        tol: float = 1e-10,
    ) -> None:
        if cost_twist not in ("sample", "held"):
            raise ValueError(f"cost_twist must be 'sample' or 'held', got {cost_twist!r}")
        self.reference = reference
        self.config = cfg = config or IndependentConfig()
        self.breaks = np.asarray(breaks, dtype=float)
        self.M, self.cost_twist = int(substeps), cost_twist
        N = cfg.horizon
        self._cold, self._warm = _solvers(cfg, self.M, tol)
        self.nx, self.nu = 3 * (N + 1), 2 * N
        self.lbx = np.full(self.nx + self.nu, -np.inf)
        self.ubx = np.full(self.nx + self.nu, np.inf)
        self.lbx[self.nx :: 2], self.ubx[self.nx :: 2] = 0.0, cfg.v_max
        self.lbx[self.nx + 1 :: 2], self.ubx[self.nx + 1 :: 2] = -cfg.w_max, cfg.w_max
        self.reset()

    def reset(self) -> None:
        """Forget the warm start."""
        self._prev = None

    def parameters(self, p0: np.ndarray, t: float) -> np.ndarray:
        """The NLP parameter vector for the error ``p0 (3,)`` at time ``t`` [s]."""
        cfg, N, M = self.config, self.config.horizon, self.M
        grids = [substep_grid(t + k * cfg.dt, cfg.dt, M, self.breaks) for k in range(N)]
        a = np.concatenate([g[:-1] for g in grids])
        b = np.concatenate([g[1:] for g in grids])
        times = np.stack([a + BREAK_EPS, 0.5 * (a + b), b - BREAK_EPS], axis=0)  # (3, N M)
        twist = self.reference.at(times.ravel())[:, 3:5].reshape(3, N * M, 2)
        nodes = twist.transpose(0, 2, 1).reshape(6, N * M)  # rows: v0, w0, vm, wm, v1, w1
        t_k = t + cfg.dt * np.arange(N + 1)
        samples = self.reference.at(t_k)
        if self.cost_twist == "sample":
            tw = samples[:N, 3:5]
        else:
            tw = np.array([se2_log_twist(samples[k], samples[k + 1], cfg.dt) for k in range(N)])
        return np.concatenate([p0, tw.ravel(), b - a, nodes.ravel(order="F")])

    def flow(self, p0: np.ndarray, inputs: np.ndarray, t: float) -> np.ndarray:
        """Errors ``(N+1, 3)`` of the RK4 flow from ``p0`` under ``inputs (N, 2)`` from ``t``
        (the NLP's dynamics evaluated numerically: its equality residual at the rollout is 0)."""
        N, M = self.config.horizon, self.M
        par = self.parameters(np.asarray(p0, float), t)
        o = 3 + 2 * N
        h = par[o : o + N * M]
        nodes = par[o + N * M :].reshape(6, N * M, order="F")
        X = np.empty((N + 1, 3))
        X[0] = x = np.asarray(p0, float)
        for k in range(N):  # test utility, not a hot path
            uk = inputs[k]
            for j in range(k * M, (k + 1) * M):
                nd = nodes[:, j]

                def f(p, a, nd=nd, uk=uk):
                    return np.array(error_ode(p, uk, nd[2 * a], nd[2 * a + 1]))

                k1 = f(x, 0)
                k2 = f(x + 0.5 * h[j] * k1, 1)
                k3 = f(x + 0.5 * h[j] * k2, 1)
                k4 = f(x + h[j] * k3, 2)
                x = x + h[j] / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            X[k + 1] = x
        return X

    def step(self, pose, t: float) -> IndependentStep:
        """Command ``u (2,)`` for the measured ``pose (3,)`` at time ``t`` [s]."""
        cfg, N = self.config, self.config.horizon
        p0 = robot_frame_error(np.asarray(pose, float), self.reference.at([t])[0])
        par = self.parameters(p0, t)
        kw = dict(p=par, lbx=self.lbx, ubx=self.ubx, lbg=0.0, ubg=0.0)
        if self._prev is None:
            samples = self.reference.at(t + cfg.dt * np.arange(N))
            U0 = np.clip(samples[:, 3:5], [0.0, -cfg.w_max], [cfg.v_max, cfg.w_max])
            X0 = self.flow(p0, U0, t)
            kw["x0"] = np.concatenate([X0.ravel(), U0.ravel()])
            solver = self._cold
        else:
            z, lam_x, lam_g = self._prev
            X = z[: self.nx].reshape(N + 1, 3)
            U = z[self.nx :].reshape(N, 2)
            Xs = np.vstack([p0, X[2:], X[-1:]])
            Us = np.vstack([U[1:], U[-1:]])
            lx = np.concatenate([lam_x[: self.nx], lam_x[self.nx + 2 :], lam_x[-2:]])
            lg = np.concatenate([lam_g[3:], lam_g[-3:]])
            kw.update(x0=np.concatenate([Xs.ravel(), Us.ravel()]), lam_x0=lx, lam_g0=lg)
            solver = self._warm
        out = solver(**kw)
        stats = solver.stats()
        if not stats["success"]:
            raise RuntimeError(f"independent NMPC: IPOPT {stats['return_status']} at t={t:g} s")
        z = np.asarray(out["x"]).ravel()
        self._prev = (z, np.asarray(out["lam_x"]).ravel(), np.asarray(out["lam_g"]).ravel())
        U = z[self.nx :].reshape(N, 2)
        u = np.clip(U[0], [0.0, -cfg.w_max], [cfg.v_max, cfg.w_max])
        return IndependentStep(
            u=u,
            iterations=int(stats["iter_count"]),
            cost=float(out["f"]),
            states=z[: self.nx].reshape(N + 1, 3),
            inputs=U.copy(),
        )


@dataclass
class ClosedLoop:
    """A closed-loop run of ``K`` steps: times ``t (K,)`` [s], ``poses (K+1, 3)``, applied
    ``commands (K, 2)``, IPOPT ``iterations (K,)``."""

    t: np.ndarray
    poses: np.ndarray
    commands: np.ndarray
    iterations: np.ndarray


def run_closed_loop(controller, pose0, duration: float, dt: float) -> ClosedLoop:
    """Drive the exact unicycle (:func:`qpmpc.model.models.unicycle_step`, the plant every project
    run
    uses) with ``controller.step(pose, t).u`` held over each sample, for ``duration`` s."""
    K = int(round(duration / dt))
    t = dt * np.arange(K)
    poses = np.empty((K + 1, 3))
    commands = np.empty((K, 2))
    iters = np.zeros(K, dtype=int)
    poses[0] = pose0
    controller.reset()
    for k in range(K):  # the closed loop is sequential
        res = controller.step(poses[k], t[k])
        commands[k] = res.u
        iters[k] = getattr(res, "iterations", 0)
        poses[k + 1] = unicycle_step(poses[k], commands[k], dt)
    return ClosedLoop(t, poses, commands, iters)


def closed_loop_cost(
    poses: np.ndarray, commands: np.ndarray, reference, t: np.ndarray, Q, P, dt: float
) -> float:
    """The closed-loop metric of docs/design.md §2 computed here from scratch: ``poses (K+1, 3)``,
    applied ``commands (K, 2)`` at times ``t (K,)``, reference twist sampled at ``t``."""
    ref = reference.at(t)
    J = 0.0
    for k in range(t.size):  # test utility
        p = robot_frame_error(poses[k], ref[k])
        ue = np.array([ref[k, 3] * math.cos(p[2]) - commands[k, 0], ref[k, 4] - commands[k, 1]])
        J += dt * (p @ Q @ p + ue @ P @ ue)
    return float(J)

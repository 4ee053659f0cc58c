"""The NMPC's SciPy backend: single shooting (the states are a function of the inputs) on
SLSQP, with analytic gradients by the adjoint recursion over the exact map's Jacobians."""

from __future__ import annotations

import numpy as np

from ..core.config import MPCConfig
from ..model.models import error_map_jacobians, rollout
from ..model.stage import StageData
from ..terminal.providers import TerminalIngredients
from .nlp import NLPSolution


class ScipyBackend:
    """Single shooting on SLSQP; variables ``z = (u_0..u_{N-1}, sigma)``.

    The soft-terminal slacks enter scaled, ``sigma = penalty * s``: with the raw ``s`` the exact
    penalty's gradient (1e3 by default) stalls SLSQP's line search far from the optimum.
    """

    def __init__(self, config: MPCConfig, m: int, soft: bool, tol: float, max_iter: int) -> None:
        from scipy.optimize import minimize

        self._minimize = minimize
        N = config.horizon
        self.N, self.m, self.soft, self.ns = N, m, soft, (m if soft else 0)
        self.dt = config.dt
        self.Q, self.P = np.asarray(config.Q), np.asarray(config.P)
        self.penalty = config.terminal_penalty
        self.tol, self.max_iter = tol, int(max_iter)
        self.bounds = [(0.0, config.v_max), (-config.w_max, config.w_max)] * N + [
            (0.0, None)
        ] * self.ns
        self._F = np.empty((N, 3))
        self._A = np.zeros((N, 3, 3))
        self._B = np.zeros((N, 3, 2))

    def shift_duals(self, duals):
        return None

    def _evaluate(self, z, p0, stage: StageData, Pf, H, h):
        """Cost, gradient, terminal-row values and their Jacobian at ``z``."""
        N, dt, Q, P = self.N, self.dt, self.Q, self.P
        U = z[: 2 * N].reshape(N, 2)
        sigma = z[2 * N :]  # = penalty * s
        twist = stage.cost_twist
        X = rollout(p0, U, stage.motion, dt)
        p = X[:N]
        error_map_jacobians(p, U, stage.motion, dt, out=(self._F, self._A, self._B))
        ue = np.stack([twist[:, 0] * np.cos(p[:, 2]) - U[:, 0], twist[:, 1] - U[:, 1]], axis=-1)
        Pue = ue @ P
        Qp = p @ Q
        J = dt * (np.einsum("ki,ki->", p, Qp) + np.einsum("ki,ki->", ue, Pue))
        J += X[N] @ Pf @ X[N]
        lp = 2.0 * dt * Qp
        lp[:, 2] -= 2.0 * dt * twist[:, 0] * np.sin(p[:, 2]) * Pue[:, 0]
        lu = -2.0 * dt * Pue
        gU = np.empty((N, 2))
        lam = 2.0 * (Pf @ X[N])
        m = self.m
        Lam = np.array(H, dtype=float) if m else None  # d(H p_N)/d p_k, backwards
        JU = np.empty((m, N, 2))
        for k in range(N - 1, -1, -1):  # adjoint recursion
            Ak, Bk = self._A[k], self._B[k]
            gU[k] = lu[k] + lam @ Bk
            lam = lp[k] + lam @ Ak
            if m:
                JU[:, k] = Lam @ Bk
                Lam = Lam @ Ak
        grad = np.empty_like(z)
        grad[: 2 * N] = gU.ravel()
        if self.ns:
            J += float(sigma.sum())
            grad[2 * N :] = 1.0
        cons = jac = None
        if m:
            # inequality rows for SLSQP: h + s - H p_N >= 0
            cons = np.asarray(h, float) - np.asarray(H, float) @ X[N]
            jac = np.zeros((m, z.size))
            jac[:, : 2 * N] = -JU.reshape(m, 2 * N)
            if self.ns:
                cons = cons + sigma / self.penalty
                jac[:, 2 * N :] = np.eye(m) / self.penalty
        return X, float(J), grad, cons, jac

    def solve(self, p0, stage: StageData, term: TerminalIngredients, X0, U0, S0, duals):
        N = self.N
        Pf, H, h = np.asarray(term.P_f, float), term.H, term.h
        cache: dict = {}

        def ev(z):
            key = z.tobytes()
            if cache.get("key") != key:
                cache["key"] = key
                cache["val"] = self._evaluate(z, p0, stage, Pf, H, h)
            return cache["val"]

        constraints = []
        if self.m:
            constraints.append(
                {"type": "ineq", "fun": lambda z: ev(z)[3], "jac": lambda z: ev(z)[4]}
            )
        lo = np.array([b[0] for b in self.bounds], dtype=float)
        hi = np.array([np.inf if b[1] is None else b[1] for b in self.bounds], dtype=float)
        z = np.concatenate([U0.ravel(), self.penalty * np.asarray(S0, float)])
        ok, iters, f_prev = False, 0, None
        # SLSQP's exit mode 8 ("positive directional derivative for linesearch") can mean either
        # "converged to machine precision" or "stalled": restart once from the point with a
        # fresh quasi-Newton matrix and accept mode 8 only if the restart cannot improve it.
        for attempt in range(3):
            res = self._minimize(
                lambda z: ev(z)[1:3],
                z,
                jac=True,
                method="SLSQP",
                bounds=self.bounds,
                constraints=constraints,
                options={"ftol": self.tol, "maxiter": self.max_iter},
            )
            iters += int(getattr(res, "nit", 0))
            z = np.clip(np.asarray(res.x, dtype=float), lo, hi)  # a hair outside its bounds
            _, f, _, cons, _ = ev(z)
            feasible = cons is None or float(np.min(cons)) >= -1e-8
            if res.success:
                ok = True
                break
            if int(res.status) != 8:
                break
            if attempt and feasible and abs(f - f_prev) <= 1e-10 * (1.0 + abs(f)):
                ok = True
                break
            f_prev = f
        X, J, _, _, _ = self._evaluate(z, p0, stage, Pf, H, h)
        return NLPSolution(
            states=X,
            inputs=z[: 2 * N].reshape(N, 2).copy(),
            slack=z[2 * N :] / self.penalty,
            cost=J,
            success=ok,
            status=str(res.message),
            iterations=iters,
        )

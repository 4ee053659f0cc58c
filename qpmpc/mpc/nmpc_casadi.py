"""The NMPC's CasADi backend: multiple shooting on IPOPT (optional extra ``qpmpc[nmpc]``),
warm-started in primal and dual variables from the shifted previous solution."""

from __future__ import annotations

import numpy as np

from ..core.config import MPCConfig
from ..model.models import SERIES_BELOW
from ..model.stage import StageData
from ..terminal.providers import TerminalIngredients
from .nlp import MissingExtraError, NLPSolution


def _import_casadi():
    try:
        import casadi
    except ImportError:
        raise MissingExtraError(
            "NonlinearMPC(backend='casadi') needs CasADi: pip install 'qpmpc[nmpc]' "
            "(or pip install casadi), or use backend='scipy' (CLI: --nmpc-backend scipy)"
        ) from None
    return casadi


def _ca_trig(ca, phi):
    """CasADi ``(sin(phi)/phi, (1-cos phi)/phi)`` with the series of
    :func:`~qpmpc.model.models.trig_factors` (symbolic twin, tied to it by a test)."""
    small = ca.fabs(phi) < SERIES_BELOW
    ps = ca.if_else(small, 1.0, phi)  # keeps the unused branch finite (and its derivative)
    p2 = phi * phi
    s1 = ca.if_else(small, 1.0 - p2 / 6.0 * (1.0 - p2 / 20.0 * (1.0 - p2 / 42.0)), ca.sin(ps) / ps)
    c2 = ca.if_else(
        small, 0.5 - p2 / 24.0 * (1.0 - p2 / 30.0 * (1.0 - p2 / 56.0)), (1.0 - ca.cos(ps)) / ps**2
    )
    return s1, phi * c2


def _ca_error_map(ca, p, u, m, dt):
    """CasADi expression of :func:`~qpmpc.model.models.error_map` (heading unwrapped); ``m`` is the
    reference motion ``(dx, dy, dtheta)`` of the stage (symbolic twin, tied by a test)."""
    phi = u[1] * dt
    s1, c1 = _ca_trig(ca, phi)
    ct, st = ca.cos(p[2]), ca.sin(p[2])
    r0 = p[0] - u[0] * dt * s1 + ct * m[0] - st * m[1]
    r1 = p[1] - u[0] * dt * c1 + st * m[0] + ct * m[1]
    cp, sp = ca.cos(phi), ca.sin(phi)
    return ca.vertcat(cp * r0 + sp * r1, -sp * r0 + cp * r1, p[2] + m[2] - phi)


class CasadiBackend:
    """Multiple shooting on IPOPT; variables ``z = (p_0..p_N, u_0..u_{N-1}, s)``."""

    def __init__(
        self, config: MPCConfig, m: int, soft: bool, tol: float, max_iter: int, options: dict
    ) -> None:
        ca = _import_casadi()
        self.ca = ca
        N, dt = config.horizon, config.dt
        self.N, self.m, self.soft = N, m, soft
        ns = m if soft else 0
        self.nx, self.nu, self.ns = 3 * (N + 1), 2 * N, ns
        X = ca.SX.sym("X", 3, N + 1)
        U = ca.SX.sym("U", 2, N)
        S = ca.SX.sym("S", ns)
        p0 = ca.SX.sym("p0", 3)
        tw = ca.SX.sym("tw", 2, N)  # cost twists
        mo = ca.SX.sym("mo", 3, N)  # reference motions
        Pf = ca.SX.sym("Pf", 3, 3)
        Hs = ca.SX.sym("H", m, 3)
        hs = ca.SX.sym("h", m)
        Q = ca.DM(np.asarray(config.Q))
        P = ca.DM(np.asarray(config.P))
        J = 0
        g = [X[:, 0] - p0]
        for k in range(N):  # symbolic construction, once
            xk, uk = X[:, k], U[:, k]
            ue = ca.vertcat(tw[0, k] * ca.cos(xk[2]) - uk[0], tw[1, k] - uk[1])
            J += dt * (ca.bilin(Q, xk, xk) + ca.bilin(P, ue, ue))
            g.append(X[:, k + 1] - _ca_error_map(ca, xk, uk, mo[:, k], dt))
        J += ca.bilin(Pf, X[:, N], X[:, N])
        if m:
            term = ca.mtimes(Hs, X[:, N]) - hs
            if soft:
                term -= S
                J += config.terminal_penalty * ca.sum1(S)
            g.append(term)
        z = ca.vertcat(ca.vec(X), ca.vec(U), S)
        par = ca.vertcat(p0, ca.vec(tw), ca.vec(mo), ca.vec(Pf), ca.vec(Hs), hs)
        nlp = {"x": z, "p": par, "f": J, "g": ca.vertcat(*g)}
        base = {
            "print_time": False,
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.tol": tol,
            "ipopt.max_iter": int(max_iter),
            # Keep the bounds of U exact (IPOPT relaxes them by 1e-8 by default), so that the
            # reported optimum is the optimum of the stated problem.
            "ipopt.bound_relax_factor": 0.0,
            # MUMPS without its MC64 permutation/scaling and its own scaling: on this small,
            # well-scaled KKT system they cost 17 % of the solve's instructions (callgrind,
            # figure8, certified set) and change the solutions by ~1e-16 only.
            "ipopt.mumps_permuting_scaling": 0,
            "ipopt.mumps_scaling": 0,
        }
        base.update(options)
        warm = dict(base)
        warm.update(
            {
                "ipopt.warm_start_init_point": "yes",
                "ipopt.warm_start_bound_push": 1e-6,
                "ipopt.warm_start_slack_bound_push": 1e-6,
                "ipopt.warm_start_mult_bound_push": 1e-6,
                "ipopt.mu_init": 1e-4,
            }
        )
        warm.update(options)
        self.cold = ca.nlpsol("nmpc_cold", "ipopt", nlp, base)
        self.warm = ca.nlpsol("nmpc_warm", "ipopt", nlp, warm)
        n = self.nx + self.nu + ns
        self.lbx = np.full(n, -np.inf)
        self.ubx = np.full(n, np.inf)
        self.lbx[self.nx : self.nx + self.nu : 2] = 0.0
        self.ubx[self.nx : self.nx + self.nu : 2] = config.v_max
        self.lbx[self.nx + 1 : self.nx + self.nu : 2] = -config.w_max
        self.ubx[self.nx + 1 : self.nx + self.nu : 2] = config.w_max
        self.lbx[self.nx + self.nu :] = 0.0
        n_g = 3 * (N + 1) + m
        self.lbg = np.zeros(n_g)
        self.ubg = np.zeros(n_g)
        self.lbg[3 * (N + 1) :] = -np.inf
        self._z0 = np.empty(n)
        self._par = np.empty(3 + 5 * N + 9 + 4 * m)

    def shift_duals(self, duals):
        """Multipliers shifted one stage forward (last stage repeated)."""
        lam_x, lam_g = duals
        N, nx, nu = self.N, self.nx, self.nu
        lx = lam_x.copy()
        lx[nx : nx + nu - 2] = lam_x[nx + 2 : nx + nu]
        lg = lam_g.copy()
        lg[: 3 * N] = lam_g[3 : 3 * (N + 1)]
        return lx, lg

    def solve(self, p0, stage: StageData, term: TerminalIngredients, X0, U0, S0, duals):
        N, m = self.N, self.m
        z0 = self._z0
        z0[: self.nx] = X0.ravel()
        z0[self.nx : self.nx + self.nu] = U0.ravel()
        z0[self.nx + self.nu :] = S0
        par = self._par
        par[:3] = p0
        par[3 : 3 + 2 * N] = stage.cost_twist.ravel()
        par[3 + 2 * N : 3 + 5 * N] = stage.motion.ravel()
        o = 3 + 5 * N
        par[o : o + 9] = term.P_f.ravel(order="F")
        if m:
            par[o + 9 : o + 9 + 3 * m] = np.asarray(term.H, float).ravel(order="F")
            par[o + 9 + 3 * m :] = term.h
        kw = dict(x0=z0, p=par, lbx=self.lbx, ubx=self.ubx, lbg=self.lbg, ubg=self.ubg)
        if duals is not None:
            solver = self.warm
            kw["lam_x0"], kw["lam_g0"] = duals
        else:
            solver = self.cold
        out = solver(**kw)
        st = solver.stats()
        z = np.asarray(out["x"]).ravel()
        status = str(st.get("return_status", "unknown"))
        ok = bool(st.get("success", False)) or status == "Solved_To_Acceptable_Level"
        return NLPSolution(
            states=z[: self.nx].reshape(N + 1, 3),
            inputs=z[self.nx : self.nx + self.nu].reshape(N, 2),
            slack=z[self.nx + self.nu :].copy(),
            cost=float(out["f"]),
            success=ok,
            status=status,
            iterations=int(st.get("iter_count", 0)),
            duals=(np.asarray(out["lam_x"]).ravel(), np.asarray(out["lam_g"]).ravel()),
        )

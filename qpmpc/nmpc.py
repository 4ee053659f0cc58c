"""Full nonlinear tracking MPC: the reference that the linearized controller is measured against.

Same problem as :class:`~qpmpc.TrackingMPC` (design.md §2), without linearization::

    min  sum_{k<N} dt (p_k' Q p_k + u_e,k' P u_e,k) + p_N' P_f p_N  (+ rho * sum(s))
    s.t. p_0 = p_e(t),  p_{k+1} = F(p_k, u_k; v_r,k, w_r,k),  u_k in U,  H p_N <= h (+ s), s >= 0

with the *exact* ``u_e = (v_r cos(the) - v, w_r - w)``, ``F`` the exact sampled-data error map
(:func:`~qpmpc.relinearize.error_map`: robot and reference hold their twists over each sample;
the reference twist held over a stage is :func:`~qpmpc.references.held_twists`, as in
``TrackingMPC``),
and ``P_f``, ``H``, ``h`` from the same terminal provider as ``TrackingMPC``.

Backends
--------
``"casadi"``: multiple shooting, CasADi + IPOPT (optional extra ``pip install qpmpc[nmpc]``),
warm-started in primal and dual variables from the shifted previous solution.
``"scipy"``: single shooting (condensed: the states are a function of the inputs), SciPy's
SLSQP with analytic gradients by the adjoint recursion over
:func:`~qpmpc.relinearize.error_map_jacobians`; needs nothing extra, but is one to two orders of
magnitude slower.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from .config import MPCConfig
from .controller import sample_reference, saturate, validate_time
from .errors import ConfigError, InputError, QpmpcError
from .lqr import LQRCache
from .models import tracking_error
from .references import Reference, held_twists
from .relinearize import error_map_jacobians
from .result import StepResult
from .terminal import TerminalIngredients, TerminalProvider, make_terminal_provider

_ns = time.perf_counter_ns

BACKENDS = ("casadi", "scipy")
#: ``StepResult.status_val`` of a usable NLP solution (and of a failed one).
NLP_SOLVED, NLP_FAILED = 1, -1


def trajectory_cost(
    states: np.ndarray,
    inputs: np.ndarray,
    twist: np.ndarray,
    Q: np.ndarray,
    P: np.ndarray,
    dt: float,
    P_f: np.ndarray,
    slack: np.ndarray | None = None,
    penalty: float = 0.0,
) -> float:
    """The NMPC objective of a predicted trajectory (independent of either backend).

    ``states (N+1, 3)`` errors, ``inputs (N, 2)`` commands ``(v, w)``, ``twist (N, 2)`` reference
    ``(v_r, w_r)``; ``P_f (3, 3)``; ``slack (m,)`` of a soft terminal set with L1 ``penalty``.
    """
    p = states[:-1]
    ue = np.stack(
        [twist[:, 0] * np.cos(p[:, 2]) - inputs[:, 0], twist[:, 1] - inputs[:, 1]], axis=-1
    )
    J = dt * (np.einsum("ki,ij,kj->", p, Q, p) + np.einsum("ki,ij,kj->", ue, P, ue))
    J += states[-1] @ P_f @ states[-1]
    if slack is not None and slack.size:
        J += penalty * float(np.sum(slack))
    return float(J)


@dataclass
class NLPSolution:
    """Outcome of one NLP solve.

    ``states (N+1, 3)``, ``inputs (N, 2)`` = (v, w), ``slack (m,)`` (empty without a soft terminal
    set), ``cost`` (objective value), ``success``, backend ``status`` message, ``iterations``,
    ``duals`` (backend-specific multipliers, for the warm start).
    """

    states: np.ndarray
    inputs: np.ndarray
    slack: np.ndarray
    cost: float
    success: bool
    status: str
    iterations: int
    duals: object = None


class MissingExtraError(QpmpcError, ImportError):
    """An optional dependency is not installed (an ``ImportError`` that the CLI reports in one
    line, exit code 2)."""


# ---------------------------------------------------------------------------- CasADi backend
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
    """CasADi ``(sin(phi)/phi, (1-cos phi)/phi)`` with the series of :func:`trig_factors`."""
    small = ca.fabs(phi) < 1e-2
    ps = ca.if_else(small, 1.0, phi)  # keeps the unused branch finite (and its derivative)
    p2 = phi * phi
    s1 = ca.if_else(small, 1.0 - p2 / 6.0 * (1.0 - p2 / 20.0 * (1.0 - p2 / 42.0)), ca.sin(ps) / ps)
    c2 = ca.if_else(
        small, 0.5 - p2 / 24.0 * (1.0 - p2 / 30.0 * (1.0 - p2 / 56.0)), (1.0 - ca.cos(ps)) / ps**2
    )
    return s1, phi * c2


def _ca_error_map(ca, p, u, v_r, w_r, dt):
    """CasADi expression of the exact sampled-data error map (heading unwrapped)."""
    phi = u[1] * dt
    s1, c1 = _ca_trig(ca, phi)
    s1r, c1r = _ca_trig(ca, w_r * dt)
    dr0, dr1 = v_r * dt * s1r, v_r * dt * c1r
    ct, st = ca.cos(p[2]), ca.sin(p[2])
    r0 = p[0] - u[0] * dt * s1 + ct * dr0 - st * dr1
    r1 = p[1] - u[0] * dt * c1 + st * dr0 + ct * dr1
    cp, sp = ca.cos(phi), ca.sin(phi)
    return ca.vertcat(cp * r0 + sp * r1, -sp * r0 + cp * r1, p[2] + (w_r - u[1]) * dt)


class _CasadiBackend:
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
        tw = ca.SX.sym("tw", 2, N)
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
            g.append(X[:, k + 1] - _ca_error_map(ca, xk, uk, tw[0, k], tw[1, k], dt))
        J += ca.bilin(Pf, X[:, N], X[:, N])
        if m:
            term = ca.mtimes(Hs, X[:, N]) - hs
            if soft:
                term -= S
                J += config.terminal_penalty * ca.sum1(S)
            g.append(term)
        z = ca.vertcat(ca.vec(X), ca.vec(U), S)
        par = ca.vertcat(p0, ca.vec(tw), ca.vec(Pf), ca.vec(Hs), hs)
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
        self._par = np.empty(3 + 2 * N + 9 + 4 * m)

    def shift_duals(self, duals):
        """Multipliers shifted one stage forward (last stage repeated)."""
        lam_x, lam_g = duals
        N, nx, nu = self.N, self.nx, self.nu
        lx = lam_x.copy()
        lx[nx : nx + nu - 2] = lam_x[nx + 2 : nx + nu]
        lg = lam_g.copy()
        lg[: 3 * N] = lam_g[3 : 3 * (N + 1)]
        return lx, lg

    def solve(self, p0, twist, term: TerminalIngredients, X0, U0, S0, duals) -> NLPSolution:
        N, m = self.N, self.m
        z0 = self._z0
        z0[: self.nx] = X0.ravel()
        z0[self.nx : self.nx + self.nu] = U0.ravel()
        z0[self.nx + self.nu :] = S0
        par = self._par
        par[:3] = p0
        par[3 : 3 + 2 * N] = twist.ravel()
        o = 3 + 2 * N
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


# ---------------------------------------------------------------------------- SciPy backend
def _trig1(phi: float) -> tuple[float, float]:
    """Scalar ``(sin(phi)/phi, (1-cos phi)/phi)`` with the series of :func:`trig_factors`."""
    if abs(phi) < 1e-2:
        p2 = phi * phi
        return (
            1.0 - p2 / 6.0 * (1.0 - p2 / 20.0 * (1.0 - p2 / 42.0)),
            phi * (0.5 - p2 / 24.0 * (1.0 - p2 / 30.0 * (1.0 - p2 / 56.0))),
        )
    return math.sin(phi) / phi, (1.0 - math.cos(phi)) / phi


def rollout(p0: np.ndarray, inputs: np.ndarray, twist: np.ndarray, dt: float) -> np.ndarray:
    """States ``(N+1, 3)`` of the exact error map from ``p0 (3,)`` under ``inputs (N, 2)``."""
    N = inputs.shape[0]
    X = np.empty((N + 1, 3))
    xe, ye, th = float(p0[0]), float(p0[1]), float(p0[2])
    X[0] = xe, ye, th
    for k in range(N):  # sequential by nature; scalar math is ~10x faster than numpy here
        v, w = float(inputs[k, 0]), float(inputs[k, 1])
        vr, wr = float(twist[k, 0]), float(twist[k, 1])
        phi = w * dt
        s1, c1 = _trig1(phi)
        s1r, c1r = _trig1(wr * dt)
        dr0, dr1 = vr * dt * s1r, vr * dt * c1r
        ct, st = math.cos(th), math.sin(th)
        r0 = xe - v * dt * s1 + ct * dr0 - st * dr1
        r1 = ye - v * dt * c1 + st * dr0 + ct * dr1
        cp, sp = math.cos(phi), math.sin(phi)
        xe, ye, th = cp * r0 + sp * r1, -sp * r0 + cp * r1, th + (wr - w) * dt
        X[k + 1] = xe, ye, th
    return X


class _ScipyBackend:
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

    def _evaluate(self, z, p0, twist, Pf, H, h):
        """Cost, gradient, terminal-row values and their Jacobian at ``z``."""
        N, dt, Q, P = self.N, self.dt, self.Q, self.P
        U = z[: 2 * N].reshape(N, 2)
        sigma = z[2 * N :]  # = penalty * s
        X = rollout(p0, U, twist, dt)
        p = X[:N]
        error_map_jacobians(p, U, twist[:, 0], twist[:, 1], dt, out=(self._F, self._A, self._B))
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

    def solve(self, p0, twist, term: TerminalIngredients, X0, U0, S0, duals) -> NLPSolution:
        N = self.N
        Pf, H, h = np.asarray(term.P_f, float), term.H, term.h
        cache: dict = {}

        def ev(z):
            key = z.tobytes()
            if cache.get("key") != key:
                cache["key"] = key
                cache["val"] = self._evaluate(z, p0, twist, Pf, H, h)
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
        X, J, _, _, _ = self._evaluate(z, p0, twist, Pf, H, h)
        return NLPSolution(
            states=X,
            inputs=z[: 2 * N].reshape(N, 2).copy(),
            slack=z[2 * N :] / self.penalty,
            cost=J,
            success=ok,
            status=str(res.message),
            iterations=iters,
        )


# ---------------------------------------------------------------------------- controller
class NonlinearMPC:
    """Full nonlinear tracking MPC with the ``step`` API of :class:`~qpmpc.TrackingMPC`.

    Parameters
    ----------
    config : MPCConfig
        Same configuration as ``TrackingMPC`` (horizon, dt, Q, P, bounds, terminal options);
        ``config.solver`` (OSQP settings) is not used.
    reference : Reference
        The trajectory to track; rejected if its twist leaves ``U`` anywhere.
    backend : {"casadi", "scipy"}
        NLP solver (see the module docstring).
    tol : float, optional
        Solver tolerance: IPOPT's ``tol`` (default 1e-8) or SLSQP's ``ftol`` (default 1e-12).
    max_iter : int
        Iteration cap per solve.
    ipopt_options : dict, optional
        Extra CasADi ``nlpsol`` options (e.g. ``{"ipopt.linear_solver": "ma27"}``).

    ``step`` returns a :class:`~qpmpc.StepResult`: ``status`` is the solver's message,
    ``status_val`` is :data:`NLP_SOLVED` or :data:`NLP_FAILED`, ``cost`` the NLP optimum; on a
    failed solve the next input of the previous plan, else the LQR law saturated to ``U``, is
    applied.
    """

    def __init__(
        self,
        config: MPCConfig,
        reference: Reference,
        backend: str = "casadi",
        *,
        tol: float | None = None,
        max_iter: int = 300,
        ipopt_options: dict | None = None,
    ) -> None:
        if not isinstance(config, MPCConfig):
            raise TypeError(f"config must be an MPCConfig, got {type(config).__name__}")
        if not isinstance(reference, Reference):
            raise TypeError(f"reference must be a qpmpc Reference, got {type(reference).__name__}")
        if backend not in BACKENDS:
            raise ConfigError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
        if (
            isinstance(max_iter, bool)
            or not isinstance(max_iter, (int, np.integer))
            or max_iter < 1
        ):
            raise ConfigError(f"max_iter must be an integer >= 1, got {max_iter!r}")
        if tol is not None and not (
            isinstance(tol, (int, float)) and math.isfinite(tol) and tol > 0
        ):
            raise ConfigError(f"tol must be a finite number > 0, got {tol!r}")
        reference.check_input_bounds(config.v_max, config.w_max)
        self.config = config
        self.reference = reference
        self.backend = backend
        self.terminal: TerminalProvider = make_terminal_provider(config)
        m = self.terminal.n_rows
        soft = bool(config.terminal_soft and m > 0)
        if backend == "casadi":
            self._nlp = _CasadiBackend(
                config, m, soft, 1e-8 if tol is None else tol, max_iter, dict(ipopt_options or {})
            )
        else:
            self._nlp = _ScipyBackend(config, m, soft, 1e-12 if tol is None else tol, max_iter)
        self._ns = m if soft else 0
        self._fallback_lqr = LQRCache(
            config.dt, config.Q, config.P, resolution=1e-3, v_floor=0.05 * config.v_max
        )
        self._ref = np.empty((config.horizon + 1, 5))
        self.reset()

    @property
    def horizon(self) -> int:
        """Prediction horizon ``N`` (stages)."""
        return self.config.horizon

    def reset(self) -> None:
        """Forget the warm start and the stored plan (call before a new run)."""
        self._prev: NLPSolution | None = None  # warm start (None after a failed solve)
        self._plan_u: np.ndarray | None = None  # last usable plan (v, w) (N, 2), for fallbacks
        self._plan_t: float | None = None
        self._p_hint: np.ndarray | None = None
        self.terminal.reset()

    # ------------------------------------------------------------------ guesses
    def _law_input(self, p: np.ndarray, v_r: float, w_r: float) -> np.ndarray:
        """The LQR law ``u_e = K p`` saturated to ``U`` (initial guesses and fallback)."""
        K = self._fallback_lqr.get(v_r, w_r).K
        ue = K @ p
        u = np.array([v_r * math.cos(p[2]) - ue[0], w_r - ue[1]])
        return saturate(u, self.config.v_max, self.config.w_max)

    def initial_guess(
        self, p0: np.ndarray, twist: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cold-start guess ``(states (N+1, 3), inputs (N, 2), slack (m,))``: rollout of the LQR
        law of the first twist, saturated to ``U``."""
        cfg = self.config
        N, dt = cfg.horizon, cfg.dt
        K = self._fallback_lqr.get(twist[0, 0], twist[0, 1]).K
        X = np.empty((N + 1, 3))
        U = np.empty((N, 2))
        X[0] = p0
        for k in range(N):  # cold start only
            ue = K @ X[k]
            U[k] = twist[k, 0] * math.cos(X[k, 2]) - ue[0], twist[k, 1] - ue[1]
            saturate(U[k], cfg.v_max, cfg.w_max)
            X[k + 1] = rollout(X[k], U[k : k + 1], twist[k : k + 1], dt)[1]
        return X, U, np.zeros(self._ns)

    def _shifted_guess(self, p0: np.ndarray, twist: np.ndarray):
        """The previous solution shifted one sample; the new last input is ``u_e = 0`` at the old
        terminal state (``v = v_r cos(the)``, ``w = w_r``, saturated), which needs no DARE."""
        prev = self._prev
        cfg = self.config
        N, dt = cfg.horizon, cfg.dt
        U = np.empty((N, 2))
        U[: N - 1] = prev.inputs[1:]
        pN = prev.states[N]
        U[N - 1, 0] = twist[N - 1, 0] * math.cos(pN[2])
        U[N - 1, 1] = twist[N - 1, 1]
        saturate(U[N - 1], cfg.v_max, cfg.w_max)
        X = np.empty((N + 1, 3))
        X[0] = p0
        X[1:N] = prev.states[2:]
        X[N] = rollout(pN, U[N - 1 :], twist[N - 1 :], dt)[1]
        return X, U, prev.slack.copy(), self._nlp.shift_duals(prev.duals)

    # ------------------------------------------------------------------ solve
    def solve(
        self,
        p0: np.ndarray,
        twist: np.ndarray,
        terminal: TerminalIngredients,
        guess: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
        duals=None,
    ) -> NLPSolution:
        """Solve the NLP for the error ``p0 (3,)`` and reference twists ``twist (N, 2)``.

        ``guess = (states, inputs, slack)`` defaults to :meth:`initial_guess`; ``duals`` (CasADi
        only) switches to the warm-started IPOPT instance.
        """
        p0 = np.asarray(p0, dtype=float)
        twist = np.asarray(twist, dtype=float)
        N = self.config.horizon
        if p0.shape != (3,) or twist.shape != (N, 2):
            raise InputError(f"need p0 (3,) and twist ({N}, 2), got {p0.shape} and {twist.shape}")
        X0, U0, S0 = guess if guess is not None else self.initial_guess(p0, twist)
        return self._nlp.solve(p0, twist, terminal, X0, U0, S0, duals)

    def step(self, pose, t: float) -> StepResult:
        """Command for the measured ``pose (3,)`` = (x, y [m], theta [rad]) at time ``t`` [s]."""
        t0 = _ns()
        cfg = self.config
        N, dt = cfg.horizon, cfg.dt
        timings: dict[str, float] = {}
        q, t, ref = sample_reference(self.reference, pose, t, dt, N, self._ref)
        t1 = _ns()
        timings["reference"] = (t1 - t0) * 1e-3

        p0 = tracking_error(q, ref[0])
        twist = held_twists(ref)  # same stage twists as TrackingMPC
        term = self.terminal.ingredients(ref[N, 3], ref[N, 4], self._p_hint)
        shifted = (
            self._prev is not None
            and self._plan_t is not None
            and int(round((t - self._plan_t) / dt)) == 1
        )
        if shifted:
            X0, U0, S0, duals = self._shifted_guess(p0, twist)
        else:
            (X0, U0, S0), duals = self.initial_guess(p0, twist), None
        t2 = _ns()
        timings["qp_update"] = (t2 - t1) * 1e-3

        sol = self._nlp.solve(p0, twist, term, X0, U0, S0, duals)
        t3 = _ns()
        timings["solve"] = (t3 - t2) * 1e-3

        reason = self._gate(sol)
        if reason is None:
            u = saturate(sol.inputs[0].copy(), cfg.v_max, cfg.w_max)
            self._prev, self._plan_u, self._plan_t = sol, sol.inputs.copy(), t
            self._p_hint = sol.states[N].copy()
            slack_max = float(sol.slack.max()) if sol.slack.size else 0.0
            result = StepResult(
                u=u,
                status=sol.status,
                status_val=NLP_SOLVED,
                iterations=sol.iterations,
                error=p0,
                predicted_states=sol.states.copy(),
                predicted_inputs=sol.inputs.copy(),
                cost=sol.cost,
                slack_active=slack_max > 1e-6,
                slack_max=slack_max,
            )
        else:
            u, source = self._fallback(t, q, ref[0])
            self._prev = None
            result = StepResult(
                u=u,
                status=sol.status,
                status_val=NLP_FAILED,
                iterations=sol.iterations,
                error=p0,
                fallback=True,
                fallback_reason=reason,
                fallback_source=source,
            )
        t4 = _ns()
        timings["post"] = (t4 - t3) * 1e-3
        timings["total"] = (t4 - t0) * 1e-3
        result.timings_us = timings
        return result

    def _gate(self, sol: NLPSolution) -> str | None:
        if not sol.success:
            return f"solver status {sol.status}"
        if not (np.all(np.isfinite(sol.inputs)) and np.all(np.isfinite(sol.states))):
            return "non-finite solution"
        v, w = sol.inputs[:, 0], sol.inputs[:, 1]
        tol = 1e-6
        if (
            np.any(v < -tol)
            or np.any(v > self.config.v_max + tol)
            or np.any(np.abs(w) > self.config.w_max + tol)
        ):
            return "solution violates the input bounds"
        return None

    # ------------------------------------------------------------------ fallback
    def fallback_command(self, t: float, pose=None) -> tuple[np.ndarray, str]:
        """A safe command in ``U`` without solving: ``(u (2,), source)`` (as ``TrackingMPC``)."""
        t = validate_time(t)
        ref0 = self.reference.at(np.array([t]))[0]
        q = None
        if pose is not None:
            q = np.asarray(pose, dtype=float)
            if q.shape != (3,) or not np.all(np.isfinite(q)):
                q = None
        return self._fallback(t, q, ref0)

    def _fallback(self, t: float, q: np.ndarray | None, ref0: np.ndarray):
        cfg = self.config
        if self._plan_u is not None and self._plan_t is not None:
            j = int(round((t - self._plan_t) / cfg.dt))
            if 1 <= j < cfg.horizon:
                return saturate(self._plan_u[j].copy(), cfg.v_max, cfg.w_max), "shifted"
        if q is not None:
            return self._law_input(tracking_error(q, ref0), ref0[3], ref0[4]), "terminal_law"
        return saturate(ref0[3:5].copy(), cfg.v_max, cfg.w_max), "feedforward"

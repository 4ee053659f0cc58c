"""Fixed equilibration of the tracking QP, chosen once at construction (docs/math.md, "The QP").

OSQP's own scaling (Ruiz equilibration, ``scaling=10``) is recomputed on every matrix update,
i.e. on every step of a time-varying reference: about a third of the generated C step's work.
Instead the QP is posed in scaled variables fixed at construction, and OSQP runs with its
scaling off, so that a matrix update costs a refactorization and nothing more.

The scaled problem: ``x = D xs``, rows scaled by ``E``, cost by ``c``: ``Hs = c D Hess D`` (the
cost Hessian, OSQP's ``P``), ``qs = c D q``, ``As = E A D``, ``ls = E l``, ``us = E u``; its
solution maps back by ``x = D xs``, ``y = E ys / c``, objective ``= objs / c``. ``D``, ``E``
and ``c`` are those of OSQP's own Ruiz passes (:func:`ruiz`) on a representative QP, then made
*stage-periodic*: one factor per component of ``p_k`` (``k < N``), of ``p_N``, of ``du_k``, of
the slack, and per row block (initial state, dynamics, input box, terminal rows, slack row), the
geometric mean over the block. One factor per block keeps the warm-start shift maps valid in
scaled space and makes the scaling independent of the number of terminal rows.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import scipy.sparse as sp

from ..core.errors import ConfigError
from ..model.discretization import discretize_reference
from ..model.lqr import lqr_for_twist
from .layout import QPLayout

#: OSQP's bounds on one Ruiz factor (``OSQP_MIN_SCALING``, ``OSQP_MAX_SCALING``).
MIN_SCALING, MAX_SCALING = 1e-4, 1e4
#: Largest spread ``max / min`` of the factors we accept. OSQP tests termination on the
#: residuals of the problem it is given: scaled ones here, which differ from the residuals in
#: original units by the factors. Beyond this spread ``eps_abs``/``eps_rel`` would lose their
#: meaning by more than two orders of magnitude somewhere (and such a spread means the weights
#: or bounds are badly posed).
MAX_SPREAD = 1e2


@dataclass(frozen=True)
class QPScaling:
    """Stage-periodic diagonal scaling of the tracking QP (see the module docstring).

    Variable factors ``p (3,)`` (``p_0..p_{N-1}``), ``p_N (3,)``, ``du (2,)``, ``sigma``; row
    factors ``init (3,)``, ``dyn (3,)`` (per stage), ``box (2,)``, ``term`` (every terminal
    row), ``slack``; cost factor ``cost``; ``passes``: the Ruiz passes it came from.
    """

    p: tuple = (1.0, 1.0, 1.0)
    p_N: tuple = (1.0, 1.0, 1.0)
    du: tuple = (1.0, 1.0)
    sigma: float = 1.0
    init: tuple = (1.0, 1.0, 1.0)
    dyn: tuple = (1.0, 1.0, 1.0)
    box: tuple = (1.0, 1.0)
    term: float = 1.0
    slack: float = 1.0
    cost: float = 1.0
    passes: int = 0

    def factors(self) -> np.ndarray:
        """Every factor in one array (for checks)."""
        vals = [getattr(self, f.name) for f in fields(self) if f.name != "passes"]
        return np.concatenate([np.atleast_1d(np.asarray(v, float)) for v in vals])

    @property
    def is_identity(self) -> bool:
        """All factors 1 (the QP is solved as posed)."""
        return bool(np.all(self.factors() == 1.0))

    def expand(self, lay: QPLayout) -> tuple[np.ndarray, np.ndarray, float]:
        """``(D (n,), E (n_con,), c)`` for the layout ``lay``."""
        N = lay.N
        D = np.concatenate(
            [np.tile(self.p, N), self.p_N, np.tile(self.du, N), np.full(lay.ns, self.sigma)]
        )
        E = np.concatenate(
            [
                self.init,
                np.tile(self.dyn, N),
                np.tile(self.box, N),
                np.full(lay.m, self.term),
                np.full(lay.n_con - lay.ir_slack, self.slack),
            ]
        )
        return D.astype(float), E.astype(float), float(self.cost)

    def to_dict(self) -> dict:
        """Plain-JSON view."""
        return {
            f.name: (list(map(float, v)) if isinstance(v, tuple) else v)
            for f in fields(self)
            for v in [getattr(self, f.name)]
        }


def _limit(v: np.ndarray) -> np.ndarray:
    """OSQP's ``limit_scaling``: norms below the minimum count as 1, above the maximum clip."""
    return np.where(v < MIN_SCALING, 1.0, np.minimum(v, MAX_SCALING))


def ruiz(
    hess_upper: sp.spmatrix,
    qvec: np.ndarray | None,
    A: sp.spmatrix,
    passes: int,
) -> tuple[np.ndarray, np.ndarray, float]:
    """OSQP's ``scale_data``: ``passes`` Ruiz equilibration passes of the KKT matrix
    ``[[Hess, A'], [A, 0]]`` with cost normalization; returns ``(D (n,), E (m,), c)``. ``Hess``
    (OSQP's ``P``) is the upper triangle (OSQP's convention) and, as in OSQP, its column norms
    are those of the stored triangle.
    ``qvec=None``: normalize the cost by the Hessian alone (OSQP's rule with ``q = 0`` would
    count the zero norm as 1)."""
    Hess = sp.csc_matrix(hess_upper, dtype=float)
    A = sp.csc_matrix(A, dtype=float)
    n, m = A.shape[1], A.shape[0]
    q = np.zeros(n) if qvec is None else np.array(qvec, float)
    D, E, c = np.ones(n), np.ones(m), 1.0
    for _ in range(int(passes)):
        # Column norms of the stored upper triangle of Hess, as OSQP computes them
        # (OSQPMatrix_col_norm_inf ignores the symmetry; row norms of A are plain).
        absA = abs(A)
        d_col = np.maximum(
            abs(Hess).max(axis=0).toarray().ravel(), absA.max(axis=0).toarray().ravel()
        )
        e_row = absA.max(axis=1).toarray().ravel() if m else np.zeros(0)
        dt = 1.0 / np.sqrt(_limit(d_col))
        et = 1.0 / np.sqrt(_limit(e_row))
        Hess = sp.csc_matrix(sp.diags(dt) @ Hess @ sp.diags(dt))
        A = sp.csc_matrix(sp.diags(et) @ A @ sp.diags(dt))
        q = q * dt
        D, E = D * dt, E * et
        mean_col = float(abs(Hess).max(axis=0).toarray().sum()) / n
        norm_q = float(np.max(np.abs(q))) if n else 0.0
        norm_q = 1.0 if norm_q < MIN_SCALING else min(norm_q, MAX_SCALING)
        ct = mean_col if qvec is None else max(mean_col, norm_q)
        ct = 1.0 / (1.0 if ct < MIN_SCALING else min(ct, MAX_SCALING))
        Hess = Hess * ct
        q = q * ct
        c *= ct
    return D, E, c


def _geomean(v: np.ndarray) -> float:
    return float(np.exp(np.mean(np.log(v)))) if v.size else 1.0


def periodic(lay: QPLayout, D: np.ndarray, E: np.ndarray, c: float, passes: int) -> QPScaling:
    """The stage-periodic :class:`QPScaling` nearest (geometric means per block) to the
    per-entry factors ``D (n,)``, ``E (n_con,)`` of ``lay``."""
    N = lay.N
    Dp = D[: 3 * N].reshape(N, 3)
    Du = D[lay.ix_u : lay.ix_s].reshape(N, 2)
    Ed = E[3 : 3 * (N + 1)].reshape(N, 3)
    Eb = E[lay.rows_box].reshape(N, 2)
    return QPScaling(
        p=tuple(_geomean(Dp[:, i]) for i in range(3)),
        p_N=tuple(float(x) for x in D[3 * N : 3 * N + 3]),
        du=tuple(_geomean(Du[:, i]) for i in range(2)),
        sigma=_geomean(D[lay.ix_s :]),
        init=tuple(float(x) for x in E[:3]),
        dyn=tuple(_geomean(Ed[:, i]) for i in range(3)),
        box=tuple(_geomean(Eb[:, i]) for i in range(2)),
        term=_geomean(E[lay.rows_term]),
        slack=_geomean(E[lay.rows_slack]),
        cost=float(c),
        passes=int(passes),
    )


#: Terminal rows of the representative QP: the six faces of the unit cube. Certified sets
#: come with rows of unit infinity norm (cells differ in their faces, not in row scale).
CANONICAL_ROWS = np.vstack([np.eye(3), -np.eye(3)])


def representative_scaling(
    N: int,
    dt: float,
    Q: np.ndarray,
    P: np.ndarray,
    passes: int,
    P_f: np.ndarray | None = None,
    held_twist: tuple[float, float] = (0.0, 0.0),
    terminal_rows: bool = True,
    soft_terminal: bool = True,
    terminal_penalty: float = 1e3,
    cost_from_q: bool = True,
) -> QPScaling:
    """The fixed scaling: :func:`ruiz` with ``passes`` passes on a representative QP (the
    reference model at ``held_twist`` [m/s, rad/s] on every stage, terminal cost ``P_f (3, 3)``
    (default ``I/2``), the :data:`CANONICAL_ROWS` as terminal set if ``terminal_rows``, zero
    linear cost but the slack's), made stage-periodic by :func:`periodic`.

    Raises :class:`~qpmpc.core.errors.ConfigError` when the factors spread over more than
    :data:`MAX_SPREAD` (the termination tolerances would not mean what they say).
    """
    if passes == 0:
        return QPScaling()
    m = CANONICAL_ROWS.shape[0] if terminal_rows else 0
    lay = QPLayout(N, dt, Q, P, m, soft_terminal, terminal_penalty)
    v, w = (float(x) for x in held_twist)
    A, B = discretize_reference(np.full(N, v), np.full(N, w), dt)
    Ax = lay.Ax0.copy()
    lay.write_dynamics(Ax, A, B)
    if m:
        Ax[lay.idx_H] = CANONICAL_ROWS
    hess = lay.hess_x0.copy()
    hess[lay.idx_Pf] = lay.terminal_cost_data(0.5 * np.eye(3) if P_f is None else P_f)
    D, E, c = ruiz(
        lay.hessian(hess), lay.qvec0 if cost_from_q else None, lay.constraint_matrix(Ax), passes
    )
    sc = periodic(lay, D, E, c, passes)
    f = sc.factors()
    spread = float(f.max() / f.min())
    if not spread <= MAX_SPREAD:
        raise ConfigError(
            f"solver.scaling={passes}: the equilibration of this QP spans a factor {spread:.3g} "
            f"(> {MAX_SPREAD:g}), so eps_abs/eps_rel would not bound the residuals in original "
            "units; rescale the weights Q, P or the terminal penalty, or use scaling=0"
        )
    return sc


def controller_scaling(config) -> QPScaling:
    """The fixed scaling of a :class:`~qpmpc.TrackingMPC` for ``config`` (an
    :class:`~qpmpc.core.config.MPCConfig`): the representative QP holds the reference model at
    the twist ``(v_max / 2, 0)`` in the middle of ``U``, the LQR terminal cost there (or the
    paper's ``I/2``) and canonical terminal rows when a terminal set is configured. A function
    of the configuration only, so every controller of one configuration (and its generated C)
    solves the same scaled problem whatever its terminal rows."""
    twist = (0.5 * config.v_max, 0.0)
    P_f = None
    if config.terminal_cost == "lqr":
        P_f = lqr_for_twist(*twist, config.dt, config.Q, config.P).P_f
    return representative_scaling(
        config.horizon,
        config.dt,
        config.Q,
        config.P,
        config.solver.scaling,
        P_f=P_f,
        held_twist=twist,
        terminal_rows=config.terminal_set != "none",
        soft_terminal=config.terminal_soft,
        terminal_penalty=config.terminal_penalty,
    )

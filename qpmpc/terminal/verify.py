"""Independent check of terminal ingredients: sample the set, run the nonlinear map.

For a terminal set ``X``, law ``u_e = K p`` and cost ``V_f = p' P_f p`` at one reference twist,
:func:`verify_terminal` samples ``X`` (uniform interior points, uniform boundary points and the
vertices; for the paper's region, uniform points of Omega and its pieces' vertices), applies the
law over one sample of the **nonlinear** error dynamics, and counts points that leave ``X``,
whose command leaves ``U``, or that violate ``V_f(p+) - V_f(p) + dt (p'Qp + u_e'P u_e) <= 0``;
then it keeps simulating for ``horizon_s`` (10 s) and counts points whose trajectory does any of
these while still inside ``X``.

Independent of the construction by design: the law, the sampled-data map (RK4 of the error ODE
on fine substeps), the vertices, the sampling and the membership test are the verifier's own
(:mod:`qpmpc.terminal.verify_primitives`), and the samples are drawn with their own seed.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np
from scipy.spatial import ConvexHull

from ..core.config import MPCConfig
from ..core.errors import ConfigError, QpmpcError
from .paper_region import (
    PIECES,
    check_paper_gains,
    omega_contains,
    paper_gain_matrix,
    piece_polyhedron,
    sample_omega,
)
from .verify_primitives import (
    contains,
    error_flow,
    polytope_vertices,
    sample_boundary_radial,
    sample_interior_rejection,
    terminal_law,
)

MODES = ("lqr", "paper")


@dataclass
class TerminalVerification:
    """Outcome of :func:`verify_terminal` (``to_dict()`` is the CLI's JSON).

    Keys: ``mode, v_r, w_r, v_max, w_max, dt``; ``Q (3,)``, ``P (2,)`` diagonals;
    ``K (2, 3)`` (``u_e = K p``), ``P_f (3, 3)``, ``H (m, 3)``, ``h (m,)`` (the set
    ``{H p <= h}``; for ``paper`` one piece); ``samples`` (points checked); ``left_set``,
    ``input_violations``, ``decrease_violations``: points whose closed-loop trajectory leaves the
    set / leaves ``U`` / violates the decrease within ``horizon_s`` (``one_step`` holds the same
    counts after one sample); ``certified``: all counts zero (and, for ``lqr``, a set exists).

    Extras: ``interior_samples``, ``boundary_samples`` (how the points were drawn), ``vertices``,
    ``rows``, ``volume`` [m^2 rad], ``extent`` (largest ``|xe|, |ye|, |the|``) of the set;
    ``region`` (what was checked), ``cell`` (the twist cell of an ``lqr`` set),
    ``continuous_decrease_violations`` (``paper``: points where the continuous-time decrease
    fails), ``pieces`` (``paper``: per-piece counts), ``seed`` of the sampling, ``time_s`` wall
    time of the check.
    """

    mode: str
    v_r: float
    w_r: float
    v_max: float
    w_max: float
    dt: float
    Q: list
    P: list
    K: list
    P_f: list
    H: list
    h: list
    samples: int
    left_set: int
    input_violations: int
    decrease_violations: int
    certified: bool
    one_step: dict = field(default_factory=dict)
    horizon_s: float = 10.0
    interior_samples: int = 0
    boundary_samples: int = 0
    vertices: int = 0
    rows: int = 0
    volume: float = float("nan")
    extent: list = field(default_factory=list)
    region: str = ""
    cell: dict | None = None
    continuous_decrease_violations: int | None = None
    pieces: dict | None = None
    seed: int = 0
    time_s: float = 0.0

    def to_dict(self) -> dict:
        """Plain-JSON view."""
        return asdict(self)

    def summary(self) -> str:
        """A few human-readable lines (what the CLI prints)."""
        e = self.extent
        lines = [
            f"verify-terminal: mode {self.mode}, v_r={self.v_r:g} m/s, w_r={self.w_r:g} rad/s, "
            f"U = [0, {self.v_max:g}] x [-{self.w_max:g}, {self.w_max:g}], dt={self.dt:g} s",
            f"  region: {self.region}",
            f"  size: {'inner pieces volume' if self.pieces else 'volume'} {self.volume:.3g} "
            f"m^2 rad; |xe| <= {e[0]:.3g} m, |ye| <= {e[1]:.3g} m, |the| <= {e[2]:.3g} rad; "
            f"{self.rows} rows",
            f"  checked {self.samples} points ({self.interior_samples} interior, "
            f"{self.boundary_samples} boundary, {self.vertices} vertices)",
            "  after one sample: left set {left_set}, input violations {input_violations}, "
            "decrease violations {decrease_violations}".format(**self.one_step),
            f"  within {self.horizon_s:g} s:     left set {self.left_set}, input violations "
            f"{self.input_violations}, decrease violations {self.decrease_violations}",
        ]
        if self.continuous_decrease_violations is not None:
            lines.append(
                f"  continuous time dg/dt + L > 0 at {self.continuous_decrease_violations} points"
            )
        lines.append(f"  certified: {'yes' if self.certified else 'NO'}")
        return "\n".join(lines)


def simulate_terminal_law(
    X: np.ndarray,
    contains: Callable[[np.ndarray], np.ndarray],
    K: np.ndarray,
    P_f: np.ndarray,
    Q: np.ndarray,
    P: np.ndarray,
    v_r: float,
    w_r: float,
    v_max: float,
    w_max: float,
    dt: float,
    horizon_s: float = 10.0,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[dict, dict]:
    """Run the law ``u_e = K p`` from every point of ``X (n, 3)`` for ``horizon_s`` s.

    Returns ``(one_step, within)``: counts of points that leave the set (``contains`` is False
    for the successor), whose command leaves ``U``, or that violate the decrease; ``one_step``
    after the first sample, ``within`` at any sample up to ``horizon_s`` while the state is
    still in the set. ``progress(k, n_steps)``, if given, is called after each sample.
    """
    n_steps = max(1, int(round(horizon_s / dt)))
    p = np.array(X, dtype=float)
    inside = np.ones(len(p), dtype=bool)
    left = np.zeros(len(p), dtype=bool)
    bad_u = np.zeros(len(p), dtype=bool)
    bad_d = np.zeros(len(p), dtype=bool)
    one = {}
    for k in range(n_steps):
        u, ue = terminal_law(p, K, v_r, w_r)
        bu = (u[:, 0] < 0.0) | (u[:, 0] > v_max) | (np.abs(u[:, 1]) > w_max)
        pn = error_flow(p, u, v_r, w_r, dt)
        dec = (
            ((pn @ P_f) * pn).sum(-1)
            - ((p @ P_f) * p).sum(-1)
            + dt * (((p @ Q) * p).sum(-1) + ((ue @ P) * ue).sum(-1))
        )
        out = ~contains(pn)
        bad_u |= inside & bu
        bad_d |= inside & (dec > 0.0)
        left |= inside & out
        if k == 0:
            one = {
                "left_set": int(left.sum()),
                "input_violations": int(bad_u.sum()),
                "decrease_violations": int(bad_d.sum()),
            }
        inside &= ~out
        p = pn
        if progress is not None:
            progress(k + 1, n_steps)
    within = {
        "left_set": int(left.sum()),
        "input_violations": int(bad_u.sum()),
        "decrease_violations": int(bad_d.sum()),
    }
    return one, within


def _validated_config(v_r, w_r, v_max, w_max, dt, Q, P, k1, k2) -> MPCConfig:
    cfg = MPCConfig(dt=dt, v_max=v_max, w_max=w_max, Q=Q, P=P, k1=k1, k2=k2)
    for name, val in (("v_r", v_r), ("w_r", w_r)):
        if isinstance(val, bool) or not isinstance(val, (int, float, np.floating, np.integer)):
            raise ConfigError(f"{name} must be a number, got {val!r}")
        if not math.isfinite(val):
            raise ConfigError(f"{name} must be finite, got {val!r}")
    if not (0.0 <= v_r < cfg.v_max) or not (abs(w_r) < cfg.w_max):
        raise ConfigError(
            f"the reference twist (v_r, w_r) = ({v_r:g}, {w_r:g}) must be inside U: "
            f"0 <= v_r < v_max = {cfg.v_max:g}, |w_r| < w_max = {cfg.w_max:g}"
        )
    return cfg


def verify_polytope(
    H: np.ndarray,
    h: np.ndarray,
    K: np.ndarray,
    P_f: np.ndarray,
    v_r: float,
    w_r: float,
    v_max: float = 0.5,
    w_max: float = 1.0,
    dt: float = 0.1,
    samples: int = 10_000,
    Q=(0.5, 0.5, 0.5),
    P=(0.2, 0.2),
    horizon_s: float = 10.0,
    seed: int = 12345,
    mode: str = "polytope",
    progress: Callable[[int, int], None] | None = None,
) -> TerminalVerification:
    """Check any polytope ``{H p <= h}`` (``h > 0``) with law ``K (2, 3)`` and cost ``P_f``.

    At the twist ``(v_r, w_r)`` [m/s, rad/s] with bounds ``v_max``, ``w_max``, sample time
    ``dt`` [s] and stage weights ``Q``, ``P`` (diagonals or matrices); trajectories are followed
    for ``horizon_s`` [s]. Points: ``samples`` uniform interior points, ``samples // 4`` uniform
    boundary points and all vertices, drawn with ``seed``; ``mode`` labels the report;
    ``progress(k, n)`` follows the samples. Used by :func:`verify_terminal` and to show that
    plausible but uncertified sets fail."""
    t0 = time.perf_counter()
    cfg = _validated_config(v_r, w_r, v_max, w_max, dt, Q, P, 2.0, 1.0)
    n = _count(samples)
    H = np.asarray(H, float)
    h = np.asarray(h, float)
    K = np.asarray(K, float)
    P_f = np.asarray(P_f, float)
    if H.ndim != 2 or H.shape[1] != 3 or h.shape != (len(H),) or np.any(h <= 0):
        raise ConfigError("H must be (m, 3) and h (m,) > 0 (the origin inside the set)")
    active = np.any(H != 0, axis=1)
    Ha, ha = H[active], h[active]
    try:
        V = polytope_vertices(Ha, ha)
    except ValueError as exc:
        raise ConfigError(f"the polytope {{H p <= h}} is not a bounded 3-D set ({exc})") from None
    rng = np.random.default_rng(seed)
    n_b = max(1, n // 4)
    X = np.vstack(
        [
            sample_interior_rejection(Ha, ha, V, n, rng),
            sample_boundary_radial(Ha, ha, V, n_b, rng),
            V,
        ]
    )

    def inside(p: np.ndarray) -> np.ndarray:
        return contains(p, Ha, ha)

    law = (K, P_f, cfg.Q, cfg.P, v_r, w_r, cfg.v_max, cfg.w_max, cfg.dt, horizon_s)
    one, within = simulate_terminal_law(X, inside, *law, progress=progress)
    return _report(
        mode,
        v_r,
        w_r,
        cfg,
        K,
        P_f,
        Ha,
        ha,
        X,
        one,
        within,
        horizon_s,
        interior_samples=n,
        boundary_samples=n_b,
        vertices=len(V),
        rows=len(ha),
        volume=float(ConvexHull(V).volume),
        extent=np.abs(V).max(axis=0).tolist(),
        region="polytope {H p <= h}",
        seed=int(seed),
        time_s=time.perf_counter() - t0,
    )


def _report(
    mode, v_r, w_r, cfg, K, P_f, H, h, X, one: dict, within: dict, horizon_s: float, **extra
) -> TerminalVerification:
    """The fields every verification reports; ``certified`` only when every count is zero."""
    ok = all(v == 0 for v in one.values()) and all(v == 0 for v in within.values())
    return TerminalVerification(
        mode=mode,
        v_r=float(v_r),
        w_r=float(w_r),
        v_max=cfg.v_max,
        w_max=cfg.w_max,
        dt=cfg.dt,
        Q=np.diag(cfg.Q).tolist(),
        P=np.diag(cfg.P).tolist(),
        K=np.asarray(K).tolist(),
        P_f=np.asarray(P_f).tolist(),
        H=np.asarray(H).tolist(),
        h=np.asarray(h).tolist(),
        samples=len(X),
        left_set=within["left_set"],
        input_violations=within["input_violations"],
        decrease_violations=within["decrease_violations"],
        certified=ok,
        one_step=one,
        horizon_s=float(horizon_s),
        **extra,
    )


def _count(samples) -> int:
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 1:
        raise ConfigError(f"samples must be an integer >= 1, got {samples!r}")
    return int(samples)


def verify_terminal(
    mode: str = "lqr",
    v_r: float = 0.3,
    w_r: float = 0.3,
    v_max: float = 0.5,
    w_max: float = 1.0,
    dt: float = 0.1,
    samples: int = 10_000,
    Q=(0.5, 0.5, 0.5),
    P=(0.2, 0.2),
    k1: float = 2.0,
    k2: float = 1.0,
    horizon_s: float = 10.0,
    seed: int = 12345,
    progress: Callable[[int, int], None] | None = None,
) -> TerminalVerification:
    """Verify the terminal ingredients the MPC would use for the twist ``(v_r, w_r)``.

    ``mode="lqr"``: the certified set of
    :class:`~qpmpc.terminal.providers.CertifiedTerminalProvider`
    (the cached set of the twist's cell, checked here at the exact twist); raises
    :class:`~qpmpc.core.errors.QpmpcError` if no set exists for that twist. ``mode="paper"``: the
    paper's region Omega with the corrected bounds and law, cost ``|p|^2/2`` (gain conditions
    checked first); ``H``/``h`` report the ``(+, +)`` piece, the counts are for all of Omega.
    Bounds ``v_max``, ``w_max``; sample time ``dt``; ``samples`` interior points (and a quarter
    as many on the boundary) drawn with ``seed``; stage weights ``Q``, ``P``; the paper's gains
    ``k1``, ``k2``; trajectories followed for ``horizon_s``; ``progress(k, n)`` is called after
    each simulated sample. Units: m/s, rad/s, s.
    """
    if mode not in MODES:
        raise ConfigError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    cfg = _validated_config(v_r, w_r, v_max, w_max, dt, Q, P, k1, k2)
    n = _count(samples)
    if mode == "lqr":
        from .cell import CertifiedSet
        from .providers import CertifiedTerminalProvider

        prov = CertifiedTerminalProvider(cfg.replace(terminal_cost="lqr", terminal_set="lqr"))
        ing = prov.ingredients(v_r, w_r)
        cs = ing.source
        if not isinstance(cs, CertifiedSet):  # None: no set for this twist
            raise QpmpcError(
                f"no certified terminal set for (v_r, w_r) = ({v_r:g}, {w_r:g}): the reference "
                f"is slower than {prov.params.v_min:g} m/s, at the edge of U, or its twist cell "
                f"could not be certified"
            )
        rep = verify_polytope(
            cs.H, cs.h, cs.K, cs.P_f, v_r, w_r, v_max, w_max, dt, n, cfg.Q, cfg.P, horizon_s,
            seed, mode="lqr", progress=progress,
        )  # fmt: skip
        c = cs.cell
        rep.cell = {
            "v": [c.v_lo, c.v_hi],
            "w": [c.w_lo, c.w_hi],
            "scale": cs.scale,
            "box": cs.box.tolist(),
            "lam": cs.lam,
            "rho": cs.rho,
            "tau": cs.tau,
            "build_time_s": cs.build_time_s,
        }
        rep.region = (
            f"certified polytope, {len(cs.h)} rows (twist cell v in [{c.v_lo:.4g}, {c.v_hi:.4g}],"
            f" w in [{c.w_lo:.4g}, {c.w_hi:.4g}])"
        )
        return rep
    return _verify_paper(cfg, float(v_r), float(w_r), n, horizon_s, seed, progress)


def _verify_paper(
    cfg: MPCConfig,
    v_r: float,
    w_r: float,
    n: int,
    horizon_s: float,
    seed: int,
    progress: Callable[[int, int], None] | None = None,
) -> TerminalVerification:
    t0 = time.perf_counter()
    check_paper_gains(cfg.Q, cfg.P, cfg.k1, cfg.k2)
    k1, k2 = cfg.k1, cfg.k2
    K = paper_gain_matrix(k1, k2)
    P_f = 0.5 * np.eye(3)
    rng = np.random.default_rng(seed)
    X = sample_omega(n, v_r, w_r, cfg.v_max, cfg.w_max, k1, k2, rng)
    pieces, verts, vol = {}, [], 0.0
    polys = [piece_polyhedron(pc, v_r, w_r, cfg.v_max, cfg.w_max, k1, k2) for pc in PIECES]
    for pc, (H, h) in zip(PIECES, polys, strict=True):
        pieces[f"{'+' if pc[0] > 0 else '-'}{'+' if pc[1] > 0 else '-'}"] = {
            "H": H.tolist(),
            "h": h.tolist(),
        }
        # Vertices of the (closed) piece, moved a hair towards its centroid: Omega is open.
        V = _polyhedron_vertices(H, h)
        vol += float(
            ConvexHull(V).volume
        )  # the pieces' inner polyhedra: a lower bound on Omega's volume
        c = V.mean(axis=0)
        verts.append(V + 1e-6 * (c - V))
    Vall = np.vstack(verts)
    Vall = Vall[omega_contains(Vall, v_r, w_r, cfg.v_max, cfg.w_max, k1, k2)]
    X = np.vstack([X, Vall])

    def in_omega(p: np.ndarray) -> np.ndarray:
        return omega_contains(p, v_r, w_r, cfg.v_max, cfg.w_max, k1, k2)

    bounds = (cfg.v_max, cfg.w_max, cfg.dt, horizon_s)
    one, within = simulate_terminal_law(
        X, in_omega, K, P_f, cfg.Q, cfg.P, v_r, w_r, *bounds, progress=progress
    )
    u, ue = terminal_law(X, K, v_r, w_r)
    xe, ye, th = X.T
    pdot = np.column_stack(  # docs/design.md §2
        [u[:, 1] * ye - u[:, 0] + v_r * np.cos(th), -u[:, 1] * xe + v_r * np.sin(th), w_r - u[:, 1]]
    )
    gdot_L = (X * pdot).sum(-1) + ((X @ cfg.Q) * X).sum(-1) + ((ue @ cfg.P) * ue).sum(-1)
    H0, h0 = polys[0]
    return _report(
        "paper",
        v_r,
        w_r,
        cfg,
        K,
        P_f,
        H0,
        h0,
        X,
        one,
        within,
        horizon_s,
        interior_samples=n,
        boundary_samples=0,
        vertices=len(Vall),
        rows=len(h0),
        volume=vol,
        extent=np.abs(X).max(axis=0).tolist(),
        region="Omega (eq. 13, corrected x_e bounds, corrected law eq. 14), all four pieces; "
        "H/h: the (+,+) piece",
        continuous_decrease_violations=int((gdot_L > 0).sum()),
        pieces=pieces,
        seed=int(seed),
        time_s=time.perf_counter() - t0,
    )


def _polyhedron_vertices(H: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Vertices of a bounded 3-D polyhedron ``{H p <= h}`` whose rows may pass through the
    origin (``h_i = 0``): every triple of rows, solved, kept if feasible (5 rows: 10 triples)."""
    from itertools import combinations

    out = []
    for idx in combinations(range(len(h)), 3):
        A = H[list(idx)]
        if abs(np.linalg.det(A)) < 1e-12:
            continue
        x = np.linalg.solve(A, h[list(idx)])
        if np.all(H @ x <= h + 1e-9 * (1 + np.abs(h).max())):
            out.append(x)
    V = np.array(out)
    key = np.round(V / max(np.abs(V).max(), 1e-300), 9)
    _, i = np.unique(key, axis=0, return_index=True)
    return V[np.sort(i)]

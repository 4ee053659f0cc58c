"""Terminal ingredients of the MPC: cost ``V_f = p' P_f p`` and polyhedral set ``{H p <= h}``.

A :class:`TerminalProvider` hands the QP the ingredients for the reference twist at the horizon
end. Its ingredients have a *fixed* number of rows ``n_rows`` (the most any of its sets can
have; sets with fewer are padded with inactive rows ``0 p <= 1``, what the NMPC's fixed
problem takes); ``rows`` of the ingredients says how many are the set's own, and
:attr:`TerminalProvider.max_set_rows` is the most rows among the sets the provider has handed
out or prepared so far: the tracking QP carries only that many (:mod:`qpmpc.mpc.layout`). A
provider with ``n_rows = 0`` imposes no terminal set. Providers by ``config.terminal_set``:

* ``"none"``: :class:`TerminalProvider` (cost only);
* ``"lqr"``: :class:`CertifiedTerminalProvider`, the certified polyhedral set of
  :mod:`qpmpc.terminal.search` for the LQR law, looked up in a cache of twist cells
  (``n_rows = 64``, the sets' own row counts 26-62 on figure8);
* ``"paper"``: :class:`PaperRegionProvider`, one convex piece of the paper's region Omega
  (:mod:`qpmpc.terminal.paper_region`; **not certified**), chosen from the sign pattern of the
  shifted
  previous terminal state with hysteresis, 5 rows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..core.config import MPCConfig
from ..core.errors import ConfigError
from ..model.lqr import LQRCache
from ..model.models import error_step
from .cache import CacheStats, shared_cache
from .cell import CertifiedSet, SetParams
from .paper_region import (
    PIECES,
    check_paper_gains,
    corrected_law,
    paper_gain_matrix,
    piece_polyhedron,
)
from .store import TerminalSetStore

#: Default of ``CertifiedTerminalProvider(store=...)``: :meth:`TerminalSetStore.from_env`.
FROM_ENV = "from_env"


@dataclass
class TerminalIngredients:
    """``P_f (3, 3)``: terminal cost ``p' P_f p``; ``H (m, 3)``, ``h (m,)``: set ``H p <= h``;
    ``K (2, 3)`` or ``None``: local terminal law ``u_e = K p`` behind the set; ``certified``:
    whether set, law and cost pass the checks of :mod:`qpmpc.terminal.certify` for this twist;
    ``source``: what they came from (a :class:`~qpmpc.terminal.cell.CertifiedSet`, a piece of
    the paper's region ``(sign xe, sign the)``, or ``None``); ``imposed``: False when the rows
    are all inactive (``0 p <= 1``) this step although a set exists (see
    :class:`CertifiedTerminalProvider`); ``rows``: how many leading rows of ``H``, ``h`` are the
    set's own (the rest is padding; ``None``: all). Never modified once handed out (the QP
    keeps what it made of each by identity)."""

    P_f: np.ndarray
    H: np.ndarray
    h: np.ndarray
    K: np.ndarray | None = None
    certified: bool = False
    source: object = None
    imposed: bool = True
    rows: int | None = None


class TerminalProvider:
    """Base provider: terminal cost from the config, no terminal set (``n_rows = 0``)."""

    n_rows: int = 0

    @property
    def max_set_rows(self) -> int:
        """Most rows of a set this provider has handed out or prepared (all ``n_rows`` here)."""
        return self.n_rows

    def __init__(self, config: MPCConfig) -> None:
        self.config = config
        self._empty_H = np.zeros((0, 3))
        self._empty_h = np.zeros(0)
        self._paper_Pf = 0.5 * np.eye(3)
        self._lqr = (
            LQRCache(config.dt, config.Q, config.P, v_floor=0.05 * config.v_max)
            if config.terminal_cost == "lqr"
            else None
        )
        self._paper_ingredients = TerminalIngredients(
            self._paper_Pf, self._empty_H, self._empty_h, None
        )
        self._memo: tuple = (None, None)

    def ingredients(
        self, v_r: float, w_r: float, p_hint: np.ndarray | None = None
    ) -> TerminalIngredients:
        """Ingredients for the twist ``(v_r, w_r)`` at the horizon end.

        ``p_hint (3,)`` is the shifted previous terminal state (providers whose set is a union of
        pieces choose the piece from it); may be ``None`` on the first step.
        """
        if self._lqr is not None:
            sol = self._lqr.get(v_r, w_r)
            if sol is not self._memo[0]:  # built once per LQR solution (they are cached)
                self._memo = (
                    sol,
                    TerminalIngredients(sol.P_f, self._empty_H, self._empty_h, sol.K),
                )
            return self._memo[1]
        return self._paper_ingredients

    def reset(self) -> None:
        """Forget per-run state (e.g. the piece chosen last step)."""

    def prepare(self, twists: np.ndarray, progress=None) -> None:
        """Build what the twists ``(n, 2)`` need ahead of a run (nothing for this provider)."""

    def solve_failed(self) -> None:
        """The controller's last solve was unusable (providers with state may react)."""

    @property
    def cells(self) -> int:
        """Certified twist cells available to the provider (none for this one)."""
        return 0


class CertifiedTerminalProvider(TerminalProvider):
    """``terminal_set="lqr"``: certified set, LQR law and Lyapunov cost for the horizon-end twist.

    Sets come from a process-wide :class:`~qpmpc.terminal.cache.CertifiedSetCache` (built on
    first use of a twist cell, then a dictionary lookup); each set is certified for every twist
    of its cell. Rows are padded to ``n_rows`` with ``0 p <= 1``; ``rows`` of the ingredients
    is the set's own count, :attr:`max_set_rows` the most of any set resolved so far.

    *Activation.* The rows are imposed once the previous plan's terminal state ``p_hint`` lies
    in ``activate_below`` times the set (gauge ``max_i H_i p / h_i``), and dropped again only if
    it is pushed beyond ``deactivate_above`` times the set (a large disturbance), or when the
    last solve was unusable: the controller calls :meth:`solve_failed` (a missing or non-finite
    ``p_hint`` has the same effect). While not imposed the QP has the set's cost but no set rows.
    Reason: OSQP needs thousands of iterations when the terminal rows are active (or their
    slack is), e.g. while the start transient makes the set unreachable within the horizon
    (measured on ``circle``: 7000 - 20000 iterations with the L1 slack at penalty 1e3,
    900 - 12000 with hard rows, against 25 - 40 without), so imposing the set from the first
    step costs real-time fallbacks.
    Once imposed, the set is rarely active and the standard MPC argument (recursive feasibility,
    decrease of the optimal cost) applies from that step on.

    Where no set exists (reference slower than ``params.v_min``, twist at the edge of ``U``, or
    a cell that failed at the finest level) the rows are inactive, ``P_f`` is the DARE cost
    (``v_r`` floored at 5 % of ``v_max``) and ``certified`` is False; :attr:`uncertified_calls`
    counts such calls.

    *Report.* Every returned :class:`TerminalIngredients` says ``certified`` and ``imposed``;
    :attr:`cells` is the number of certified twist cells available to this provider (built in
    this process or loaded from the disk store), :attr:`cell_stats` the cache's counters
    (``builds``, ``disk_loaded``, ``disk_rejected``, build times); :attr:`activations` and
    :attr:`failed_solves` count per run (since :meth:`reset`).

    *Disk store.* ``store`` is a :class:`~qpmpc.terminal.store.TerminalSetStore`, ``None``
    (memory only) or, by default, the one of the environment (``QPMPC_CACHE_DIR``, ...;
    ``QPMPC_TERMINAL_CACHE=off`` disables it). With ``terminal_cost="paper"`` the cost is
    ``|p|^2 / 2`` and ``certified`` is False (the decrease is only certified for the set's own
    ``P_f``).
    """

    def __init__(
        self,
        config: MPCConfig,
        params: SetParams | None = None,
        activate_below: float = 0.5,
        deactivate_above: float = 2.0,
        store: TerminalSetStore | None | str = FROM_ENV,
    ) -> None:
        super().__init__(config)
        if not (0.0 < activate_below <= 1.0 <= deactivate_above):
            raise ConfigError(
                "need 0 < activate_below <= 1 <= deactivate_above, got "
                f"{activate_below!r}, {deactivate_above!r}"
            )
        self.params = params or SetParams()
        self.activate_below = float(activate_below)
        self.deactivate_above = float(deactivate_above)
        self.n_rows = self.params.max_rows
        if isinstance(store, str):
            if store != FROM_ENV:
                raise ConfigError(f"store must be a TerminalSetStore, None or {FROM_ENV!r}")
            store = TerminalSetStore.from_env()
        self.use_store(store)
        self._fallback = LQRCache(config.dt, config.Q, config.P, v_floor=0.05 * config.v_max)
        self._padded: dict[int, tuple] = {}  # id(set) -> (set, on, off, H/h, max row norm)
        self._inactive_H = np.zeros((self.n_rows, 3))
        self._inactive_h = np.ones(self.n_rows)
        self.uncertified_calls = 0
        self._max_set_rows = 0
        self.reset()

    @property
    def max_set_rows(self) -> int:
        """Most rows of a certified set this provider has looked up (prepared or handed out)."""
        return self._max_set_rows

    def _lookup(self, v_r: float, w_r: float):
        cs = self.cache.lookup(v_r, w_r)
        if cs is not None and len(cs.h) > self._max_set_rows:
            self._max_set_rows = len(cs.h)
        return cs

    def use_store(self, store: TerminalSetStore | None) -> None:
        """Take the sets from the process-wide cache for this configuration and ``store``
        (``None``: memory only). Call before :meth:`prepare`."""
        c = self.config
        self.cache = shared_cache(c.dt, c.Q, c.P, c.v_max, c.w_max, self.params, store)
        self._last_twist: tuple = (math.nan, math.nan, None)

    @property
    def cells(self) -> int:
        """Number of certified twist cells available (built or loaded)."""
        return len(self.cache.certified_sets())

    @property
    def cell_stats(self) -> CacheStats:
        """The cache's counters (builds, disk loads and rejections, build times)."""
        return self.cache.stats

    def reset(self) -> None:
        """Start a run with the set not imposed."""
        self.active = False
        self.activations = 0
        self.failed_solves = 0
        self._failed = False
        self._last_twist = (math.nan, math.nan, None)

    def solve_failed(self) -> None:
        """Tell the provider that the last solve was unusable: the next call drops the rows
        (the previous plan, whose terminal state decided the activation, is not valid)."""
        self._failed = True
        self.failed_solves += 1

    def gauge(self, cs: CertifiedSet, p: np.ndarray) -> float:
        """``max_i H_i p / h_i``: ``p`` is in ``g X`` iff the gauge is ``<= g``."""
        return float(np.max(cs.H @ p / cs.h))

    def ingredients(
        self, v_r: float, w_r: float, p_hint: np.ndarray | None = None
    ) -> TerminalIngredients:
        """Ingredients for the horizon-end twist ``(v_r, w_r)``; ``p_hint (3,)`` (previous
        ``p_N``) decides whether the rows are imposed (see the class docstring)."""
        v_r, w_r = float(v_r), float(w_r)
        failed, self._failed = self._failed, False  # one solve_failed() drops the rows once
        if failed:
            self.active = False
        if v_r == self._last_twist[0] and w_r == self._last_twist[1]:
            cs = self._last_twist[2]  # same twist as last call (constant references)
        else:
            cs = self._lookup(v_r, w_r)
            self._last_twist = (v_r, w_r, cs)
        if cs is None:
            self.uncertified_calls += 1
            sol = self._fallback.get(v_r, w_r)
            Pf = sol.P_f if self.config.terminal_cost == "lqr" else self._paper_Pf
            return TerminalIngredients(
                Pf, self._inactive_H, self._inactive_h, sol.K, False, None, False
            )
        hit = self._padded.get(id(cs))
        if hit is None:
            m = len(cs.h)
            H = self._inactive_H.copy()
            h = self._inactive_h.copy()
            H[:m], h[:m] = cs.H, cs.h
            lqr_cost = self.config.terminal_cost == "lqr"
            Pf = cs.P_f if lqr_cost else self._paper_Pf
            on = TerminalIngredients(Pf, H, h, cs.K, lqr_cost, cs, True, m)
            off = TerminalIngredients(
                Pf, self._inactive_H, self._inactive_h, cs.K, lqr_cost, cs, False
            )
            Hn = cs.H / cs.h[:, None]
            row_norm = float(np.max(np.sqrt(np.einsum("ij,ij->i", Hn, Hn))))
            hit = self._padded[id(cs)] = (cs, on, off, Hn, row_norm)
        if p_hint is None or failed:
            self.active = False
        else:
            g = self._gauge_bound(hit[4], p_hint)
            if g is None:
                g = float(np.maximum.reduce(hit[3].dot(p_hint)))  # gauge: p in g X
            # A non-finite p_hint makes every row's product nan or +-inf (0 * inf is nan), so
            # the gauge is finite exactly when p_hint is (H finite).
            if not math.isfinite(g):
                self.active = False
            elif not self.active and g <= self.activate_below:
                self.active = True
                self.activations += 1
            elif self.active and g > self.deactivate_above:
                self.active = False
        return hit[1] if self.active else hit[2]

    def _gauge_bound(self, row_norm: float, p_hint) -> float | None:
        """An upper bound of the gauge that decides the activation rule as the gauge would, or
        ``None`` when it does not (the gauge is then computed).

        Cauchy-Schwarz: ``max_i H_i p / h_i <= |p| max_i |H_i / h_i|``. A bound below the
        threshold that applies (``activate_below`` if the rows are off, ``deactivate_above``
        if on), with a margin far above rounding, leads the rule to the same outcome as the
        gauge; the gauge's matrix product is then not needed (a plan deep inside its set, the
        usual case)."""
        if type(p_hint) is not np.ndarray or p_hint.shape != (3,):
            return None
        a, b, c = p_hint.tolist()
        bound = math.sqrt(a * a + b * b + c * c) * row_norm
        thr = self.deactivate_above if self.active else self.activate_below
        if not bound <= thr * (1.0 - 1e-9):  # also a non-finite p_hint (nan bound)
            return None
        return bound

    def prepare(self, twists: np.ndarray, progress=None) -> None:
        """Build (or find) the sets for the twists ``(n, 2)`` [m/s, rad/s] ahead of a run, so
        that no step pays for a construction (up to ~0.5 s for a new cell).

        ``progress(k, n)``, if given, is called after each twist.
        """
        tw = np.asarray(twists, float).reshape(-1, 2)
        for k, (v, w) in enumerate(tw):
            self._lookup(float(v), float(w))
            if progress is not None:
                progress(k + 1, len(tw))

    def prepare_reference(self, reference, duration: float, t0: float = 0.0) -> None:
        """:meth:`prepare` for every horizon-end twist of a run of ``duration`` s of
        ``reference`` (a :class:`~qpmpc.model.references.Reference`) starting at ``t0``."""
        c = self.config
        t = t0 + c.horizon * c.dt + c.dt * np.arange(int(np.ceil(duration / c.dt)) + 1)
        self.prepare(reference.at(t)[:, 3:5])


class PaperRegionProvider(TerminalProvider):
    """``terminal_set="paper"``: one convex piece of the paper's region Omega (**not certified**).

    The piece ``(sign xe, sign the)`` follows the shifted previous terminal state: ``p_hint``
    (the previous plan's ``p_N``) advanced by one sample of the corrected law with the exact
    error map, which is where the shifted plan's terminal state lands. A sign only flips once
    ``p_hint`` is past zero by ``hysteresis`` times the extent of the piece it would switch to
    (so that ``p_N`` sitting on a shared face does not make the rows chatter). Without a hint
    the piece ``(+, +)`` is used. Raises :class:`ConfigError` when the gains violate the paper's
    conditions.
    """

    n_rows = 5

    def __init__(self, config: MPCConfig, hysteresis: float = 0.05) -> None:
        super().__init__(config)
        check_paper_gains(config.Q, config.P, config.k1, config.k2)
        if not (0.0 <= hysteresis < 1.0):
            raise ConfigError(f"hysteresis must be in [0, 1), got {hysteresis!r}")
        self.hysteresis = float(hysteresis)
        self.K = paper_gain_matrix(config.k1, config.k2)
        self._cache: dict[tuple, TerminalIngredients] = {}
        self.reset()

    def reset(self) -> None:
        """Back to the piece ``(+, +)``; forget the switch count."""
        self.piece = PIECES[0]
        self.switches = 0

    def select_piece(self, p_hint: np.ndarray | None, v_r: float, w_r: float) -> tuple[int, int]:
        """Update and return the current piece from ``p_hint (3,)`` (previous ``p_N``)."""
        if p_hint is None or not np.all(np.isfinite(p_hint)):
            return self.piece
        c = self.config
        p = np.asarray(p_hint, float)
        u = corrected_law(p, v_r, w_r, c.k1, c.k2)
        p = error_step(p, u, v_r, w_r, c.dt)
        sx, st = self.piece
        xe, th = float(p[0]), float(p[2])
        x_ext = (c.v_max - v_r) / c.k1 if sx < 0 else max(v_r, 0.0) / c.k1
        t_ext = (c.w_max - w_r) / c.k2 if st < 0 else (c.w_max + w_r) / c.k2
        if sx * xe < -self.hysteresis * x_ext:
            sx = -sx
        if st * th < -self.hysteresis * t_ext:
            st = -st
        if (sx, st) != self.piece:
            self.switches += 1
            self.piece = (sx, st)
        return self.piece

    def ingredients(
        self, v_r: float, w_r: float, p_hint: np.ndarray | None = None
    ) -> TerminalIngredients:
        """The current piece's 5 rows for the twist ``(v_r, w_r)``, cost per ``terminal_cost``."""
        piece = self.select_piece(p_hint, v_r, w_r)
        key = (piece, float(v_r), float(w_r))
        ing = self._cache.get(key)
        if ing is None:
            c = self.config
            H, h = piece_polyhedron(piece, v_r, w_r, c.v_max, c.w_max, c.k1, c.k2)
            Pf = self._lqr.get(v_r, w_r).P_f if self._lqr is not None else self._paper_Pf
            ing = TerminalIngredients(Pf, H, h, self.K, False, piece)
            if len(self._cache) > 4096:
                self._cache.clear()
            self._cache[key] = ing
        return ing


def __getattr__(name: str):
    """``make_terminal_provider`` moved to :mod:`qpmpc.terminal.choose` (above this module and
    :mod:`~qpmpc.terminal.grid_provider`); the old import path still works until the next
    release, with a ``DeprecationWarning``, resolved on use so that no import runs back up."""
    if name == "make_terminal_provider":
        import warnings

        from .choose import make_terminal_provider

        warnings.warn(
            "qpmpc.terminal.providers.make_terminal_provider moved to qpmpc.terminal.choose "
            "(also qpmpc.make_terminal_provider); the old path goes in the next release",
            DeprecationWarning,
            stacklevel=2,
        )

        return make_terminal_provider
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

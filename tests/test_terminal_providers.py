"""The terminal providers' wiring (:mod:`qpmpc.terminal.providers`, :mod:`qpmpc.terminal.choose`):
which provider a config gets, the cost-only provider's ingredients against the LQR of the
(floored) twist, the certified provider's checks, counters, uncertified path, paper cost,
preparation and store, the paper region provider's settings and cache. The sets themselves are
checked in ``test_terminal_lqr.py`` (sampling, vertices) and ``test_terminal_verify.py``; one
set is built here (the default config at ``(0.3, 0.3)``, shared with those tests in one
session)."""

from __future__ import annotations

import numpy as np
import pytest

from qpmpc import MPCConfig
from qpmpc.core.errors import ConfigError
from qpmpc.model.lqr import lqr_for_twist
from qpmpc.model.references import PiecewiseTwist
from qpmpc.terminal.choose import make_terminal_provider
from qpmpc.terminal.grid_provider import GridTerminalProvider
from qpmpc.terminal.paper_region import PIECES, paper_gain_matrix, piece_polyhedron
from qpmpc.terminal.providers import (
    CertifiedTerminalProvider,
    PaperRegionProvider,
    TerminalProvider,
)


def _floored_lqr(cfg: MPCConfig, v: float, w: float):
    """The LQR of the twist with ``v`` floored at 5 % of ``v_max`` (the providers' rule)."""
    return lqr_for_twist(max(v, 0.05 * cfg.v_max), w, cfg.dt, cfg.Q, cfg.P)


def test_each_terminal_set_gets_its_provider():
    assert type(make_terminal_provider(MPCConfig(terminal_set="none"))) is TerminalProvider
    assert type(make_terminal_provider(MPCConfig(terminal_set="lqr"))) is CertifiedTerminalProvider
    grid = make_terminal_provider(MPCConfig(terminal_set="lqr", terminal_twists="grid"))
    assert type(grid) is GridTerminalProvider
    assert type(make_terminal_provider(MPCConfig(terminal_set="paper"))) is PaperRegionProvider


@pytest.mark.parametrize("v", [0.3, 0.01, 0.0])
def test_the_cost_only_provider_hands_out_the_lqr_of_the_floored_twist(v):
    cfg = MPCConfig(terminal_set="none", terminal_cost="lqr")
    prov = TerminalProvider(cfg)
    ing = prov.ingredients(v, -0.2)
    sol = _floored_lqr(cfg, v, -0.2)
    np.testing.assert_allclose(ing.P_f, sol.P_f, rtol=1e-12)
    np.testing.assert_allclose(ing.K, sol.K, rtol=1e-12)
    assert ing.H.shape == (0, 3) and ing.h.shape == (0,)
    assert not ing.certified and ing.source is None and ing.imposed and ing.rows is None
    assert prov.ingredients(v, -0.2) is ing  # memoized while the twist stays
    assert prov.ingredients(v, 0.2) is not ing
    assert prov.n_rows == prov.max_set_rows == prov.cells == 0
    paper = TerminalProvider(MPCConfig(terminal_set="none", terminal_cost="paper"))
    ing = paper.ingredients(v, -0.2)
    np.testing.assert_array_equal(ing.P_f, 0.5 * np.eye(3))
    assert ing.K is None and ing.H.shape == (0, 3) and ing.h.shape == (0,)


def test_activation_settings_are_checked():
    cfg = MPCConfig()
    for a, d in ((0.0, 2.0), (1.2, 2.0), (0.5, 0.9), (-0.1, 2.0)):
        with pytest.raises(
            ConfigError,
            match=rf"^need 0 < activate_below <= 1 <= deactivate_above, got {a!r}, {d!r}$",
        ):
            CertifiedTerminalProvider(cfg, activate_below=a, deactivate_above=d, store=None)
    edge = CertifiedTerminalProvider(cfg, activate_below=1.0, deactivate_above=1.0, store=None)
    assert (edge.activate_below, edge.deactivate_above) == (1.0, 1.0)
    assert edge.n_rows == 64


@pytest.fixture(scope="module")
def provider():
    prov = CertifiedTerminalProvider(MPCConfig())
    prov.prepare(np.array([[0.3, 0.3]]))
    return prov


def test_the_counters_and_the_store_of_the_certified_provider(provider):
    cs = provider.cache.lookup(0.3, 0.3)
    assert cs is not None and provider.max_set_rows >= len(cs.h) > 0
    assert provider.cells == len(provider.cache.certified_sets()) >= 1
    assert provider.cell_stats is provider.cache.stats
    fresh = CertifiedTerminalProvider(MPCConfig(), store=None)
    assert fresh.max_set_rows == 0 and fresh.uncertified_calls == 0  # nothing looked up yet
    assert fresh.cache.store is None  # memory only
    calls = []
    fresh.prepare(np.array([0.3, 0.3, 0.3, 0.3]), progress=lambda k, n: calls.append((k, n)))
    assert calls == [(1, 2), (2, 2)] and fresh.max_set_rows == len(fresh.cache.lookup(0.3, 0.3).h)
    # a run's counters start from zero again after reset
    inside = 0.1 * cs.vertices[0]
    provider.reset()
    assert provider.ingredients(0.3, 0.3, inside).imposed and provider.activations == 1
    provider.solve_failed()
    provider.solve_failed()
    assert provider.failed_solves == 2
    assert not provider.ingredients(0.3, 0.3, inside).imposed  # dropped once after a failure
    assert provider.ingredients(0.3, 0.3, inside).imposed and provider.activations == 2
    provider.reset()
    assert (provider.active, provider.activations, provider.failed_solves) == (False, 0, 0)
    assert not provider.ingredients(0.3, 0.3, None).imposed


def test_where_no_set_exists_the_rows_are_inactive_and_the_cost_is_the_floored_lqr(provider):
    cfg = provider.config
    before = provider.uncertified_calls
    for v, w in ((0.0, 0.0), (0.0005, 0.2)):  # below v_min: no set
        ing = provider.ingredients(v, w, np.zeros(3))
        sol = _floored_lqr(cfg, v, w)
        np.testing.assert_allclose(ing.P_f, sol.P_f, rtol=1e-12)
        np.testing.assert_allclose(ing.K, sol.K, rtol=1e-12)
        assert ing.H.shape == (64, 3) and not ing.H.any() and np.all(ing.h == 1.0)
        assert (ing.certified, ing.source, ing.imposed) == (False, None, False)
    assert provider.uncertified_calls == before + 2
    paper = CertifiedTerminalProvider(MPCConfig(terminal_cost="paper"))
    np.testing.assert_array_equal(paper.ingredients(0.0, 0.0).P_f, 0.5 * np.eye(3))


def test_the_paper_cost_with_a_certified_set_is_not_certified(provider):
    paper = CertifiedTerminalProvider(MPCConfig(terminal_cost="paper"))
    cs = provider.cache.lookup(0.3, 0.3)
    ing = paper.ingredients(0.3, 0.3, 0.1 * cs.vertices[0])
    assert ing.source is not None and ing.imposed and not ing.certified
    np.testing.assert_array_equal(ing.P_f, 0.5 * np.eye(3))
    own = provider.ingredients(0.3, 0.3, None)
    assert own.certified and np.array_equal(own.P_f, own.source.P_f)
    m = len(own.source.h)
    on = provider.ingredients(0.3, 0.3, 0.05 * own.source.vertices[0])
    assert on.rows == m and on.imposed
    np.testing.assert_array_equal(on.h[:m], own.source.h)
    np.testing.assert_array_equal(on.K, own.source.K)


def test_prepare_reference_looks_up_every_horizon_end_twist_of_the_run():
    class Recording(CertifiedTerminalProvider):
        def prepare(self, twists, progress=None):
            self.seen = np.array(twists)

    cfg = MPCConfig()
    # the twist switches between the run's 3rd and 4th horizon-end times
    switch = 0.3 + cfg.horizon * cfg.dt + 2.5 * cfg.dt
    ref = PiecewiseTwist([switch, 10.0], [0.1, 0.35], [0.0, -0.2])
    prov = Recording(cfg, store=None)
    prov.prepare_reference(ref, duration=0.45, t0=0.3)
    k = int(np.ceil(0.45 / cfg.dt)) + 1
    t = 0.3 + cfg.horizon * cfg.dt + cfg.dt * np.arange(k)
    np.testing.assert_array_equal(prov.seen, ref.at(t)[:, 3:5])
    assert len(prov.seen) == k == 6
    np.testing.assert_array_equal(prov.seen[:, 0], [0.1, 0.1, 0.1, 0.35, 0.35, 0.35])


def test_the_paper_region_provider_settings_and_cache():
    cfg = MPCConfig(terminal_set="paper")
    for hy in (-0.01, 1.0):
        with pytest.raises(ConfigError, match=rf"^hysteresis must be in \[0, 1\), got {hy!r}$"):
            PaperRegionProvider(cfg, hysteresis=hy)
    prov = PaperRegionProvider(cfg, hysteresis=0.0)
    assert prov.hysteresis == 0.0 and prov.n_rows == 5
    np.testing.assert_array_equal(prov.K, paper_gain_matrix(cfg.k1, cfg.k2))
    ing = prov.ingredients(0.3, 0.2, None)
    assert ing.source == PIECES[0] == prov.piece and not ing.certified
    H, h = piece_polyhedron(PIECES[0], 0.3, 0.2, cfg.v_max, cfg.w_max, cfg.k1, cfg.k2)
    np.testing.assert_array_equal(ing.H, H)
    np.testing.assert_array_equal(ing.h, h)
    expected_pf = (
        0.5 * np.eye(3) if cfg.terminal_cost == "paper" else _floored_lqr(cfg, 0.3, 0.2).P_f
    )
    np.testing.assert_allclose(ing.P_f, expected_pf, rtol=1e-12)
    assert prov.ingredients(0.3, 0.2, np.full(3, np.nan)) is ing  # no usable hint: same piece
    lqr = PaperRegionProvider(MPCConfig(terminal_set="paper", terminal_cost="lqr"))
    np.testing.assert_allclose(
        lqr.ingredients(0.3, 0.2).P_f, _floored_lqr(cfg, 0.3, 0.2).P_f, rtol=1e-12
    )
    # a hint well past both zeros switches both signs once; reset goes back to (+, +)
    prov.ingredients(0.3, 0.2, np.array([-0.5, 0.0, -0.5]))
    assert prov.piece == (-1, -1) and prov.switches == 1
    prov.reset()
    assert prov.piece == PIECES[0] and prov.switches == 0
    assert make_terminal_provider(cfg).hysteresis == 0.05  # the documented default
    with pytest.raises(ConfigError, match="unknown terminal_set 'box'"):
        make_terminal_provider(_Config(cfg, "box"))


class _Config:
    """A config whose ``terminal_set`` is outside what :class:`MPCConfig` accepts (the
    provider's own last check is reached only so)."""

    def __init__(self, cfg, terminal_set):
        self.__dict__.update(vars(cfg) if hasattr(cfg, "__dict__") else {})
        self.terminal_set = terminal_set
        self.terminal_twists = "reference"


def test_make_terminal_provider_keeps_its_old_import_path():
    """Moved to qpmpc.terminal.choose; the name stays importable from providers (API contract),
    with a deprecation warning."""
    from qpmpc.terminal import choose, providers

    with pytest.warns(DeprecationWarning, match="qpmpc.terminal.choose"):
        assert providers.make_terminal_provider is choose.make_terminal_provider
    with pytest.raises(AttributeError, match="has no attribute 'no_such_name'"):
        providers.no_such_name  # noqa: B018


def _expected_piece(cfg, piece, p_hint, v_r, w_r, hysteresis):
    """The rule of :meth:`PaperRegionProvider.select_piece` from its docstring: advance the hint
    one sample under the corrected law with the exact error map; flip a sign once the advanced
    state is past zero by ``hysteresis`` times the extent of the piece it would switch to (in
    ``xe``: ``(v_max - v_r)/k1`` for ``+``, ``v_r/k1`` for ``-``; in ``the``: the bounds of
    ``theta_bounds``)."""
    from qpmpc.model.models import error_step
    from qpmpc.terminal.paper_region import corrected_law, theta_bounds

    u = corrected_law(np.asarray(p_hint, float), v_r, w_r, cfg.k1, cfg.k2)
    xe, _, th = error_step(np.asarray(p_hint, float), u, v_r, w_r, cfg.dt)
    t_lo, t_hi = theta_bounds(w_r, cfg.w_max, cfg.k2)
    sx, st = piece
    x_new_ext = (cfg.v_max - v_r) / cfg.k1 if sx < 0 else max(v_r, 0.0) / cfg.k1
    t_new_ext = t_hi if st < 0 else -t_lo
    if sx * xe < -hysteresis * x_new_ext:
        sx = -sx
    if st * th < -hysteresis * t_new_ext:
        st = -st
    return sx, st


@pytest.mark.parametrize(("hysteresis", "k2"), [(0.0, 1.0), (0.3, 1.0), (0.3, 1.6)])
def test_the_paper_piece_follows_the_advanced_hint_with_hysteresis(hysteresis, k2):
    """600 random hints from random current pieces and twists (with ``v_r = 0`` and ``v_r <
    0``, where the ``xe < 0`` piece has no extent) against the rule re-computed here; the
    switch count is the number of changes. ``k2 = 1.6``: the default ``k2 = 1`` hides a
    product for the quotient."""
    cfg = MPCConfig(terminal_set="paper", k2=k2)
    rng = np.random.default_rng(20)
    prov = PaperRegionProvider(cfg, hysteresis=hysteresis)
    switches = flipped_x = flipped_t = 0
    for _ in range(600):
        v_r = float(rng.choice([0.0, -0.05, rng.uniform(0.02, 0.45)]))
        w_r = float(rng.uniform(-0.8, 0.8))
        start = PIECES[int(rng.integers(len(PIECES)))]
        prov.piece = start
        hint = rng.uniform(-1, 1, 3) * np.array([0.6, 0.3, 1.2]) * rng.choice([0.05, 0.3, 1.0])
        want = _expected_piece(cfg, start, hint, v_r, w_r, hysteresis)
        assert prov.select_piece(hint, v_r, w_r) == want == prov.piece
        switches += want != start
        flipped_x += want[0] != start[0]
        flipped_t += want[1] != start[1]
        assert prov.switches == switches
    assert 100 < flipped_x < 500 and 100 < flipped_t < 500  # both rules decide both ways
    # no hint, or a hint with a NaN: the piece stays and no switch is counted
    assert prov.select_piece(None, 0.3, 0.2) == prov.piece
    assert prov.select_piece(np.array([np.nan, -1.0, -1.0]), 0.3, 0.2) == prov.piece
    assert prov.switches == switches


def test_the_paper_provider_caches_per_piece_and_twist_and_bounds_its_cache():
    cfg = MPCConfig(terminal_set="paper")
    prov = PaperRegionProvider(cfg)
    a = prov.ingredients(0.3, 0.2)
    assert prov.ingredients(0.3, 0.2) is a
    assert prov.ingredients(0.3, 0.25) is not a  # another twist
    prov.piece = (-1, 1)
    b = prov.ingredients(0.3, 0.2)
    assert b is not a and b.source == (-1, 1)
    H, h = piece_polyhedron((-1, 1), 0.3, 0.2, cfg.v_max, cfg.w_max, cfg.k1, cfg.k2)
    np.testing.assert_array_equal(b.H, H)
    np.testing.assert_array_equal(b.h, h)
    np.testing.assert_array_equal(b.K, paper_gain_matrix(cfg.k1, cfg.k2))
    assert (b.certified, b.imposed) == (False, True)
    fast = PaperRegionProvider(MPCConfig(terminal_set="paper", terminal_cost="paper"))
    first = fast.ingredients(0.3, 0.2)
    for k in range(1, 4300):  # the cache is cleared past 4096 entries, never larger
        fast.ingredients(0.3, 0.2 + 1e-5 * k)
        assert len(fast._cache) <= 4097
    again = fast.ingredients(0.3, 0.2)
    assert again is not first  # cleared meanwhile, built again, equal
    np.testing.assert_array_equal(again.H, first.H)


def test_the_set_of_the_last_twist_is_reused_only_for_the_same_twist(provider):
    """The memo of the last twist compares both parts; the padded rows are built once per set
    (the hot path allocates nothing per step) and keyed by the set itself."""
    cs = provider.cache.lookup(0.3, 0.3)
    other = provider.cache.lookup(0.2, -0.4)
    assert cs is not None and other is not None and other is not cs
    a = provider.ingredients(0.3, 0.3, None)
    assert a.source is cs and provider.ingredients(0.3, 0.3, None) is a
    assert provider.ingredients(0.3, 1.5, None).source is None  # same v, w out of range
    provider.ingredients(0.3, 0.3, None)
    assert provider.ingredients(0.0005, 0.3, None).source is None  # same w, v below v_min
    provider.reset()
    b = provider.ingredients(0.2, -0.4, 0.01 * other.vertices[0])  # imposed: the set's rows
    assert b.source is other and b.imposed and b.rows == len(other.h)
    np.testing.assert_array_equal(b.H[: len(other.h)], other.H)  # its own rows, not cs's
    assert provider.ingredients(-0.4, -0.4, None).source is None  # v_r equal to the last w_r
    provider.reset()
    assert provider.ingredients(0.3, 0.3, None) is a  # still the rows built first


def test_a_failed_solve_drops_the_rows_even_across_a_twist_without_a_set(provider):
    """After ``solve_failed`` the rows are dropped, also when the next twist has no set: coming
    back to the set, a hint at gauge 0.7 (between ``activate_below = 0.5`` and
    ``deactivate_above = 2``) does not impose them again."""
    cs = provider.cache.lookup(0.3, 0.3)
    vertex = cs.vertices[0]
    gauge = float(np.max(cs.H @ vertex / cs.h))
    provider.reset()
    assert provider.ingredients(0.3, 0.3, 0.1 * vertex / gauge).imposed  # active
    assert provider.ingredients(0.3, 0.3, 0.7 * vertex / gauge).imposed  # stays active
    provider.solve_failed()
    assert provider.ingredients(0.0005, 0.2, np.zeros(3)).source is None
    assert not provider.ingredients(0.3, 0.3, 0.7 * vertex / gauge).imposed
    assert provider.ingredients(0.3, 0.3, 0.1 * vertex / gauge).imposed
    assert provider.activations == 2
    provider.reset()


def test_the_certified_provider_uses_the_given_store_and_set_parameters(tmp_path):
    from qpmpc.terminal.cell import SetParams
    from qpmpc.terminal.store import TerminalSetStore

    store = TerminalSetStore(tmp_path)
    prov = CertifiedTerminalProvider(MPCConfig(), store=store)
    assert prov.cache.store.root == tmp_path
    prov.use_store(None)  # switched after construction: memory only, and usable at once
    assert (
        prov.cache.store is None
        and prov.cache is not CertifiedTerminalProvider(MPCConfig(), store=store).cache
    )
    assert prov.ingredients(0.0005, 0.2).source is None
    prm = SetParams(max_rows=32)
    small = CertifiedTerminalProvider(MPCConfig(), params=prm, store=None)
    assert small.cache.params == prm and small.n_rows == 32 and small.cache.store is None
    with pytest.raises(ConfigError, match="store must be a TerminalSetStore, None or"):
        CertifiedTerminalProvider(MPCConfig(), store="elsewhere")


def test_the_gauge_scales_with_the_point_and_is_one_on_the_boundary(provider):
    """``p in g X`` iff ``gauge(p) <= g``: 1 at a vertex of the set (on its boundary), linear
    along the ray, and the largest row ratio computed row by row."""
    cs = provider.cache.lookup(0.3, 0.3)
    for vertex in cs.vertices[:5]:
        assert provider.gauge(cs, vertex) == pytest.approx(1.0, abs=1e-9)
        assert provider.gauge(cs, 0.3 * vertex) == pytest.approx(0.3, abs=1e-9)
    p = np.array([0.01, -0.02, 0.03])
    ratios = [float(cs.H[i] @ p) / float(cs.h[i]) for i in range(len(cs.h))]
    assert provider.gauge(cs, p) == pytest.approx(max(ratios), rel=1e-12)


def test_the_activation_decided_by_the_gauge_bound_is_the_gauge_rule():
    """The shortcut (a Cauchy-Schwarz bound of the gauge that lies inside the threshold)
    decides like the gauge itself: over random hints at all scales and near both thresholds,
    a provider with the shortcut and one that computes the gauge at every call agree."""
    cfg = MPCConfig()
    fast = CertifiedTerminalProvider(cfg)
    slow = CertifiedTerminalProvider(cfg)
    slow._gauge_bound = lambda row_norm, p: None  # the gauge at every call
    decided = []
    bound_rule = fast._gauge_bound

    def recorded(row_norm, p):
        g = bound_rule(row_norm, p)
        decided.append(g is not None)
        return g

    fast._gauge_bound = recorded
    vertices = fast.cache.lookup(0.3, 0.3).vertices
    rng = np.random.default_rng(7)
    for k in range(1500):
        if k % 3 == 0:  # anywhere, from deep inside the set to far outside
            p = rng.normal(size=3) * 10.0 ** rng.uniform(-4, 0)
        else:  # along a vertex ray, near the thresholds (gauge 0.5 and 2)
            scale = rng.choice([0.5, 2.0]) * rng.uniform(0.9, 1.1)
            p = vertices[rng.integers(len(vertices))] * scale
        a, b = fast.ingredients(0.3, 0.3, p), slow.ingredients(0.3, 0.3, p)
        assert (a.imposed, fast.activations) == (b.imposed, slow.activations)
    assert slow.activations > 10  # both thresholds were crossed, many times
    assert 0 < sum(decided) < len(decided)  # the bound decided some calls, not all

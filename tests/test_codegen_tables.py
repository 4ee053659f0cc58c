"""The constant tables of the generated C controller (:mod:`qpmpc.codegen.tables`), in Python:
the twists a run meets against the reference sampled by hand, the LQR / DARE twist tables
against ``lqr_for_twist`` of the rounded twists, and the certified-cell tables walked the way
the C lookup walks them (level by level until a cell is not subdivided) against the cache's own
lookup. The compiled tables are checked against the Python controller in ``test_codegen.py``;
these tests need no compiler. Three sets are built (shared with the other tests of the session)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from qpmpc import MPCConfig, TrackingMPC
from qpmpc.codegen import tables
from qpmpc.model.lqr import LQRCache, lqr_for_twist
from qpmpc.model.references import Lemniscate, PiecewiseTwist
from qpmpc.terminal.providers import CertifiedTerminalProvider

SEGMENTS = ([1.0, 2.0], [0.2, 0.4], [0.1, -0.3])  # durations [s], v [m/s], w [rad/s]


def _twist_at(t: float) -> tuple[float, float]:
    """The twist of :data:`SEGMENTS` at ``t`` [s] (the new one at the switch, the last past the
    end)."""
    return (0.2, 0.1) if t < 1.0 else (0.4, -0.3)


def _mpc(ref) -> TrackingMPC:
    return TrackingMPC(MPCConfig.from_terminal("none"), ref, prepare_terminal=False)


@pytest.mark.parametrize("duration", [1.05, 2.0, 0.1])
def test_the_twists_of_a_run_are_the_reference_at_the_sample_times(duration):
    mpc = _mpc(PiecewiseTwist(*SEGMENTS))
    dt, N = mpc.config.dt, mpc.config.horizon
    steps = math.ceil(duration / dt - 1e-9)  # 1.05 s is 11 samples, 2.0 s is 20
    assert steps == {1.05: 11, 2.0: 20, 0.1: 1}[duration]
    grid = tables.twist_grid(mpc, duration)  # every sample time and horizon end
    want = np.array([_twist_at(k * dt) for k in range(steps + N + 2)])
    assert grid.shape == want.shape
    np.testing.assert_allclose(grid, want, rtol=0, atol=1e-12)
    sample = tables.sample_time_twists(mpc, duration)  # the fallback law's: the sample times
    np.testing.assert_allclose(sample, want[: steps + 1], rtol=0, atol=1e-12)


def test_without_a_duration_the_twists_are_the_reference_samples():
    mpc = _mpc(Lemniscate(30.0, 0.4))
    tw = np.asarray(mpc.reference.twist_samples(), float)
    assert tw.ndim == 2 and len(tw) > 20
    np.testing.assert_array_equal(tables.twist_grid(mpc, None), tw)
    np.testing.assert_array_equal(tables.sample_time_twists(mpc, None, limit=len(tw)), tw)
    np.testing.assert_array_equal(tables.sample_time_twists(mpc, None, limit=10 * len(tw)), tw)
    stride = len(tw) // 7
    thin = tables.sample_time_twists(mpc, None, limit=7)
    np.testing.assert_array_equal(thin, tw[::stride])
    assert 7 <= len(thin) < 2 * 7  # at least `limit`, fewer than twice as many
    assert len(tables.sample_time_twists(mpc, None)) <= 2 * 400  # the default limit


@pytest.mark.parametrize("what", ["K", "P_f"])
def test_lqr_tables_hold_the_lqr_of_each_rounded_twist_once(what):
    cfg = MPCConfig()
    floor = 0.05 * cfg.v_max
    cache = LQRCache(cfg.dt, cfg.Q, cfg.P, resolution=1e-3, v_floor=floor)
    twists = np.array(
        [[0.3004, 0.2], [0.2996, 0.2001], [0.1, -0.35], [0.3, 0.2], [0.0, 0.4], [0.1, -0.3504]]
    )
    tab = tables.lqr_table(cache, twists, what)
    # (300, 200) three times, (100, -350) twice (-350.4 rounds to -350), (0, 400); sorted by v
    # then w
    np.testing.assert_array_equal(tab.keys, [[0, 400], [100, -350], [300, 200]])
    assert tab.keys.dtype.kind == "i" and tab.resolution == 1e-3
    assert tab.values.shape == (3, 6)
    triu = np.triu_indices(3)
    for (kv, kw), row in zip(tab.keys, tab.values, strict=True):
        sol = lqr_for_twist(max(kv * 1e-3, floor), kw * 1e-3, cfg.dt, cfg.Q, cfg.P)
        want = sol.K.reshape(-1) if what == "K" else 2.0 * sol.P_f[triu]
        np.testing.assert_allclose(row, want, rtol=1e-12, atol=1e-14)
    one = tables.lqr_table(cache, np.array([[0.3, 0.2]]), what)  # a single twist: still (1, 6)
    assert one.values.shape == (1, 6) and one.keys.shape == (1, 2)


@pytest.fixture(scope="module")
def provider():
    return CertifiedTerminalProvider(MPCConfig())


# in range: two twists of one cell (0.3, 0.3 and 0.31), another cell, a repeated twist, and a
# twist whose level-0 cell is subdivided (its set is a level-1 cell); out of range: below v_min,
# at v_max and at |w| = w_max (excluded), and beyond
IN = [(0.3, 0.3), (0.3, 0.31), (0.2, -0.4), (0.3, 0.3), (0.45, 0.95)]
OUT = [(0.0, 0.0), (0.0005, 0.2), (0.5, 0.1), (0.3, 1.0), (0.3, -1.0), (0.7, 0.0)]


def _walk(cells: tables.CellTables, cache, v: float, w: float):
    """The C lookup on the tables: level by level until the cell is not subdivided; the set,
    ``None`` (no set) or ``"absent"`` (a twist the tables do not hold)."""
    if v <= 0.0:
        return "absent"  # no cell index (the C tests the range first)
    index = {tuple(int(x) for x in k): int(e) for k, e in zip(cells.keys, cells.entry, strict=True)}
    for level in range(cache.params.max_level + 1):
        e = index.get(cache._key(v, w, level))
        if e is None:
            return "absent"
        if e == tables.SUBDIVIDED:
            continue
        return None if e == tables.NO_SET else cells.sets[e]
    raise AssertionError("subdivided below the finest level")


def test_the_cell_tables_give_the_caches_set_for_every_twist_and_hold_nothing_else(provider):
    cache = provider.cache
    cells = tables.cell_tables(provider, np.array(IN + OUT), "lqr")
    assert cells.params is cache.params
    for v, w in IN:
        cs = cache.lookup(v, w)
        assert cs is not None and _walk(cells, cache, v, w) is cs
    for v, w in OUT:
        assert _walk(cells, cache, v, w) == "absent"
    assert len(cells.sets) == 3 and len({id(cs) for cs in cells.sets}) == 3
    # the keys are exactly the cells on the walks, sorted, each once
    deep = cache._key(0.45, 0.95, 1)
    assert cache.cells().get(deep) is cache.lookup(0.45, 0.95)  # (the set is a level-1 cell)
    walked = {cache._key(v, w, 0) for v, w in IN} | {deep}
    assert [tuple(k) for k in cells.keys] == sorted(walked)
    assert cells.keys.shape == (4, 3) and cells.entry.dtype.kind == "i"
    assert sorted(cells.entry.tolist()) == [tables.SUBDIVIDED, 0, 1, 2]


def test_each_tabulated_set_is_its_own_rows_filled_by_repetition(provider):
    cells = tables.cell_tables(provider, np.array(IN), "lqr")
    most = max(len(cs.h) for cs in cells.sets)
    assert len({len(cs.h) for cs in cells.sets}) > 1  # sets of different sizes
    assert cells.H.shape == (3, most, 3) and cells.h.shape == (3, most)
    assert cells.Hh.shape == (3, most, 3)
    triu = np.triu_indices(3)
    for i, cs in enumerate(cells.sets):
        r = len(cs.h)
        assert cells.rows[i] == r
        np.testing.assert_array_equal(cells.H[i, :r], cs.H)
        np.testing.assert_array_equal(cells.h[i, :r], cs.h)
        # the filling rows are the set's own, so the polyhedron is the same
        own = {(*row, b) for row, b in zip(cs.H.tolist(), cs.h.tolist(), strict=True)}
        got = {(*row, b) for row, b in zip(cells.H[i].tolist(), cells.h[i].tolist(), strict=True)}
        assert got == own
        np.testing.assert_allclose(cells.Hh[i, :r], cs.H / cs.h[:, None], rtol=1e-15)
        assert not cells.Hh[i, r:].any()  # gauge rows past the set's own are zero
        np.testing.assert_allclose(cells.pf[i], 2.0 * cs.P_f[triu], rtol=1e-15)
    m = 64
    wide = tables.cell_tables(provider, np.array(IN), "paper", m)
    assert wide.H.shape == (3, m, 3) and wide.h.shape == (3, m) and wide.Hh.shape == (3, m, 3)
    np.testing.assert_array_equal(wide.pf, np.tile(2.0 * (0.5 * np.eye(3))[triu], (3, 1)))
    with pytest.raises(ValueError, match=f"has {most} rows, more than the QP's {most - 1}"):
        tables.cell_tables(provider, np.array(IN), "lqr", most - 1)


@pytest.mark.parametrize("m", [None, 5])
def test_without_a_set_in_range_the_tables_are_one_empty_slot(provider, m):
    cells = tables.cell_tables(provider, np.array(OUT), "lqr", m)
    width = 1 if m is None else m
    assert cells.keys.shape == (0, 3) and cells.entry.shape == (0,) and cells.sets == []
    assert cells.H.shape == (1, width, 3) and not cells.H.any() and not cells.Hh.any()
    np.testing.assert_array_equal(cells.h, np.ones((1, width)))
    np.testing.assert_array_equal(cells.rows, [0])
    np.testing.assert_array_equal(cells.pf, [[1.0, 0, 0, 1.0, 0, 1.0]])  # 2 * (I / 2)[triu]

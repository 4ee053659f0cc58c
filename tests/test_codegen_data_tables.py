"""The values of the generator's tables (``generate._data_tables``), without compiling: which
twists the fallback-LQR, DARE and cell tables hold, and what they hold, against independent
computations (the error model's ZOH by ``scipy.linalg.expm``, its LQR by
``scipy.linalg.solve_discrete_are``, the provider's own sets) and the vectors build's held input.
The compiled tables are checked in test_codegen.py; each test here builds its own controllers
(no module fixture, so that mutation testing sees which test reaches which code)."""

from __future__ import annotations

import importlib

import numpy as np
import pytest
import scipy.linalg

from qpmpc import ConstantTwist, MPCConfig, PiecewiseTwist, TrackingMPC
from qpmpc.codegen import parameters as osqp_parameters
from qpmpc.codegen import tables
from qpmpc.mpc.layout import terminal_cost_entries
from qpmpc.mpc.qp import TrackingQP

gen = importlib.import_module("qpmpc.codegen.generate")  # the module (``generate`` is the function)

N = 5
#: Segments of the reference (0.5 s each, then the last held): A = (0.3, 0.3) and A2 = (0.4, 0.3)
#: lie in the certified cells' range; B = (0.3, w_max) does not (|w| < w_max is needed), so it
#: never has a set. With dt = 0.1, N = 5 a run of 0.2 s meets only A at its sample times and
#: A, A2 at its horizon ends (ceil(0.2 / 0.1) + N + 2 = 9 samples, t <= 0.8 s); a run of 2 s
#: meets all three.
SEGMENTS = ((0.3, 0.3), (0.4, 0.3), (0.3, None))
SHORT, LONG = 0.2, 2.0
#: The DARE of two models equal to rounding (closed-form ZOH vs expm): relative 1e-8 is far
#: above that and far below the change of a neighbouring twist key (1e-4 m/s moves K by ~1e-4).
RTOL, ATOL = 1e-8, 1e-10


def _mpc(terminal: str, **kw) -> TrackingMPC:
    lin = kw.pop("linearization", "previous")
    cfg = MPCConfig.from_terminal(terminal, horizon=N, **kw).replace(linearization=lin)
    v = [s[0] for s in SEGMENTS]
    w = [cfg.w_max if s[1] is None else s[1] for s in SEGMENTS]
    return TrackingMPC(cfg, PiecewiseTwist([0.5, 0.5, 10.0], v, w), prepare_terminal=False)


def _tables(mpc, duration, fixed=None, extra_rows: int = 0) -> dict:
    """``_data_tables`` on a solver built as ``generate`` builds it (its terminal rows), with
    ``extra_rows`` more terminal rows (to see the cells' rows filled to the QP's)."""
    cfg = mpc.config
    qp = TrackingQP(
        cfg.horizon, cfg.dt, cfg.Q, cfg.P,
        n_terminal_rows=gen.terminal_rows(mpc, duration) + extra_rows,
        soft_terminal=cfg.terminal_soft, terminal_penalty=cfg.terminal_penalty,
        settings=cfg.solver, scaling=mpc.qp.layout.scaling,
    )  # fmt: skip
    return gen._data_tables(mpc, qp, duration, fixed)


def _twists_at(mpc, n: int) -> set[tuple[float, float]]:
    """The reference's twists at the first ``n`` sample times, from the segments' definition."""
    cfg = mpc.config
    out = set()
    for k in range(n):
        seg = min(int(np.floor(k * cfg.dt / 0.5 + 1e-9)), len(SEGMENTS) - 1)
        v, w = SEGMENTS[seg]
        out.add((v, cfg.w_max if w is None else w))
    return out


def _keys(twists, res: float) -> set[tuple[int, int]]:
    return {(round(v / res), round(w / res)) for v, w in twists}


def _lqr(v: float, w: float, cfg) -> tuple[np.ndarray, np.ndarray]:
    """``(K (2, 3), S (3, 3))``: discrete LQR of the error model at the twist, built here: the
    linearization ``A_c = [[0, w, 0], [-w, 0, v], [0, 0, 0]]``, ``B_c = [[-1, 0], [0, 0], [0,
    -1]]``, its ZOH over dt by the matrix exponential, weights ``Q dt``, ``P dt``; ``v`` below the
    fallbacks' floor 0.05 v_max is raised to it."""
    v, dt = max(v, 0.05 * cfg.v_max), cfg.dt
    M = np.zeros((5, 5))
    M[:3, :3] = [[0.0, w, 0.0], [-w, 0.0, v], [0.0, 0.0, 0.0]]
    M[:3, 3:] = [[-1.0, 0.0], [0.0, 0.0], [0.0, -1.0]]
    E = scipy.linalg.expm(M * dt)
    A, B = E[:3, :3], E[:3, 3:]
    R = np.asarray(cfg.P, float) * dt
    S = scipy.linalg.solve_discrete_are(A, B, np.asarray(cfg.Q, float) * dt, R)
    return np.linalg.solve(R + B.T @ S @ B, B.T @ S @ A), S


def _check_dare(table, twists, cfg) -> None:
    """``table`` holds exactly ``twists`` (at its resolution), each with its DARE ``P_f``."""
    assert _keys(twists, table.resolution) == {tuple(k) for k in table.keys}
    for key, val in zip(table.keys, table.values, strict=True):
        _, S = _lqr(key[0] * table.resolution, key[1] * table.resolution, cfg)
        np.testing.assert_allclose(val, terminal_cost_entries(S), rtol=RTOL, atol=ATOL)


def test_the_fallback_lqr_table_holds_the_run_s_sample_time_twists_and_their_gains():
    mpc = _mpc("lqr-cost")
    cfg = mpc.config
    for duration in (SHORT, LONG):
        fl = _tables(mpc, duration)["fl"]
        n = int(np.ceil(duration / cfg.dt)) + 1
        want = _twists_at(mpc, n)
        assert want == {tuple(t) for t in tables.sample_time_twists(mpc, duration)}
        assert {tuple(k) for k in fl.keys} == _keys(want, fl.resolution)
        assert fl.resolution == mpc.safe.lqr.resolution == 1e-3
        for key, val in zip(fl.keys, fl.values, strict=True):
            K, _ = _lqr(key[0] * fl.resolution, key[1] * fl.resolution, cfg)
            np.testing.assert_allclose(val, K.reshape(-1), rtol=RTOL, atol=ATOL)
    # The short run misses the later segments, the long one meets all three.
    assert len(_tables(mpc, SHORT)["fl"].keys) == 1 and len(_tables(mpc, LONG)["fl"].keys) == 3


def test_the_dare_table_of_the_lqr_cost_holds_every_twist_of_the_grid():
    mpc = _mpc("lqr-cost")
    for duration in (SHORT, LONG):
        tab = _tables(mpc, duration)
        assert tab["mode"] == 1 and tab["cells"] is None
        grid = _twists_at(mpc, int(np.ceil(duration / mpc.config.dt)) + N + 2)
        assert len(grid) == (2 if duration == SHORT else 3)
        _check_dare(tab["dare"], grid, mpc.config)


def test_the_dare_table_of_the_paper_cost_holds_the_first_twist_only():
    mpc = _mpc("none")
    assert mpc.config.terminal_cost == "paper"
    tab = _tables(mpc, LONG)
    assert tab["mode"] == 0
    _check_dare(tab["dare"], [SEGMENTS[0]], mpc.config)
    # A first twist slower than the floor 0.05 v_max: its DARE is the floor's (``_lqr``).
    # It lasts one sample: the second twist of the grid differs, and is not in the table.
    slow = TrackingMPC(mpc.config, PiecewiseTwist([0.1, 10.0], [0.01, 0.3], [0.0, 0.3]),
                       prepare_terminal=False)  # fmt: skip
    assert 0.01 < 0.05 * mpc.config.v_max
    _check_dare(_tables(slow, LONG)["dare"], [(0.01, 0.0)], mpc.config)


def test_the_dare_table_of_a_cells_build_holds_the_twists_without_a_set():
    """The twists of the grid without a certified set (B); when every twist has one (the short
    run: A, A2), the first twist alone."""
    mpc = _mpc("lqr")
    cfg, term = mpc.config, mpc.terminal
    A, A2, B = (0.3, 0.3), (0.4, 0.3), (0.3, cfg.w_max)
    assert term.cache.lookup(*A) is not None and term.cache.lookup(*A2) is not None
    assert term.cache.lookup(*B) is None
    short = _tables(mpc, SHORT)
    assert short["mode"] == 2
    assert _twists_at(mpc, int(np.ceil(SHORT / cfg.dt)) + N + 2) == {A, A2}
    _check_dare(short["dare"], [A], cfg)
    _check_dare(_tables(mpc, LONG)["dare"], [B], cfg)
    # A first twist held for one sample only: still the first twist alone, not the second.
    ref = PiecewiseTwist([0.1, 10.0], [A[0], A2[0]], [A[1], A2[1]])
    once = TrackingMPC(cfg, ref, prepare_terminal=False)
    assert {tuple(t) for t in tables.twist_grid(once, SHORT)[:2]} == {A, A2}
    _check_dare(_tables(once, SHORT)["dare"], [A], cfg)


@pytest.mark.parametrize("extra_rows, slots", [(0, 0), (3, 0), (0, 4)])
def test_the_cell_tables_hold_the_provider_s_set_of_each_twist(extra_rows, slots):
    """Per twist of the grid in the cells' range, the table's set (followed through its cell
    keys) is the provider's ``cache.lookup``: its rows, filled to the QP's rows by repeating its
    own (with 4 slot rows, fewer than a set's: to the sets' most), and its ``P_f`` (the LQR
    cost)."""
    mpc = _mpc("lqr", terminal_slots=slots)
    term, cfg = mpc.terminal, mpc.config
    tab = _tables(mpc, LONG, extra_rows=extra_rows)
    most = max(len(cs.h) for cs in tab["cells"].sets)
    cells, m = tab["cells"], max(gen.terminal_rows(mpc, LONG) + extra_rows, most)
    assert (gen.terminal_rows(mpc, LONG) == 4 < most) is (slots == 4)
    assert cfg.terminal_cost == "lqr" and cells.H.shape[1] == cells.h.shape[1] == m
    entry = {tuple(k): e for k, e in zip(cells.keys, cells.entry, strict=True)}
    found = 0
    for v, w in sorted(_twists_at(mpc, int(np.ceil(LONG / cfg.dt)) + N + 2)):
        cs = term.cache.lookup(v, w)
        if cs is None:
            continue
        level = next(
            lv
            for lv in range(cells.params.max_level + 1)
            if entry.get(term.cache._key(v, w, lv), tables.SUBDIVIDED) != tables.SUBDIVIDED
        )
        i = entry[term.cache._key(v, w, level)]
        r = len(cs.h)
        assert cells.rows[i] == r
        np.testing.assert_array_equal(cells.H[i, :r], cs.H)
        np.testing.assert_array_equal(cells.h[i, :r], cs.h)
        for j in range(r, m):  # the filled rows are the set's own, in turn
            np.testing.assert_array_equal(cells.H[i, j], cs.H[j % r])
            assert cells.h[i, j] == cs.h[j % r]
        np.testing.assert_allclose(cells.Hh[i, :r], cs.H / cs.h[:, None], rtol=1e-15)
        np.testing.assert_array_equal(cells.pf[i], terminal_cost_entries(cs.P_f))
        assert not np.allclose(cells.pf[i], terminal_cost_entries(0.5 * np.eye(3)))
        found += 1
    assert found == 2 == len(cells.sets)


def test_held0_is_zero_without_a_fixed_model_and_the_held_twist_with_one():
    mpc = _mpc("none")  # RTI: the matrices build
    np.testing.assert_array_equal(_tables(mpc, LONG)["held0"], np.zeros((N, 2)))
    cfg = MPCConfig.from_terminal("none", horizon=N).replace(linearization="reference")
    vec = TrackingMPC(cfg, ConstantTwist(0.3, 0.3), prepare_terminal=False)
    mode, fixed = osqp_parameters.choose(vec, LONG, "auto")
    assert mode == "vectors" and fixed is not None
    held0 = _tables(vec, LONG, fixed)["held0"]
    # A constant twist: every stage holds it (the SE(2) logarithm of its motion over dt).
    np.testing.assert_allclose(held0, np.tile([0.3, 0.3], (N, 1)), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(held0, fixed.held)

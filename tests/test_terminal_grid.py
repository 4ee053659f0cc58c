"""The terminal grid: cells that cover the input box, each set certified for every twist of its
cell (construction, the exact linear checks at random twists of the cell, and the independent
verifier's simulation from many points of the set), the flat tables and their lookup, the store,
the provider's cost-only ingredients, and the closed loop on paths the grid was not built for.

The grid here is a cheap one (few large cells above 0.3 v_max, few samples; about 15 s cold);
the default grid's figures are in docs/terminal.md.
"""

import dataclasses
import math

import numpy as np
import pytest

from qpmpc import ConstantTwist, Lemniscate, MPCConfig, SampledReference, TrackingMPC
from qpmpc.core.errors import ConfigError
from qpmpc.model.discretization import discretize_reference
from qpmpc.model.lqr import LQRGrid, lqr_for_twist
from qpmpc.run.simulation import simulate
from qpmpc.terminal import grid_provider
from qpmpc.terminal.certify import linear_checks
from qpmpc.terminal.choose import make_terminal_provider
from qpmpc.terminal.grid import TerminalGrid, mirror_symmetric
from qpmpc.terminal.grid_layout import EDGE_PAD, GridLayout, GridParams
from qpmpc.terminal.grid_provider import GRID_SET_PARAMS, GridTerminalProvider
from qpmpc.terminal.grid_tables import grid_tables
from qpmpc.terminal.store import TerminalSetStore
from qpmpc.terminal.verify import verify_polytope

CFG = MPCConfig(terminal_twists="grid")
CHEAP_GRID = GridParams(
    v_min_frac=0.3, row_step=1.6, col_step=2.0, max_level=1, lqr_v_nodes=6, lqr_w_nodes=6
)
CHEAP_SETS = dataclasses.replace(
    GRID_SET_PARAMS,
    search_interior=100,
    search_boundary=100,
    search_evals=20,
    polish_evals=10,
    final_interior=800,
    final_boundary=500,
)


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """``(provider, store root, progress calls)`` of the cheap grid, built cold."""
    root = tmp_path_factory.mktemp("grid-store")
    calls = []
    prov = GridTerminalProvider(
        CFG, params=CHEAP_SETS, grid=CHEAP_GRID, store=TerminalSetStore(root)
    )
    prov.prepare(progress=lambda k, n: calls.append((k, n)))
    return prov, root, calls


def _twists_in_box(lay: GridLayout, n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.column_stack(
        [rng.uniform(lay.v_lo, lay.v_hi, n), rng.uniform(-lay.w_hi, lay.w_hi, n)]
    )


# ---------------------------------------------------------------------------- layout
def test_layout_index_is_the_cell_that_contains_the_twist():
    lay = GridLayout(0.5, 1.0, GridParams())
    lay.set_level(0, 1)  # a refined coarse row too
    tw = _twists_in_box(lay, 3000)
    edges = [(lay.v_lo, 0.0), (lay.v_hi, lay.w_hi), (lay.v_hi, -lay.w_hi), (lay.v_lo, -1e-300)]
    for v, w in [*tw, *edges]:
        row, col = lay.index(v, w)
        assert lay.cell(row, col).contains(v, w), (v, w)
    assert lay.index(lay.v_lo * 0.999, 0.0) is None
    assert lay.index(0.3, lay.w_hi * 1.001) is None


def test_layout_cells_tile_the_box_and_mirror_exactly():
    lay = GridLayout(0.5, 1.0, GridParams())
    area = 0.0
    for i in range(lay.n_coarse):
        for row in lay.rows(i):
            assert np.all(np.diff(row.w_edges) > 0) and row.w_edges[-1] == lay.w_hi
            for col in range(row.n_half):
                c, m = lay.cell(row, col), lay.cell(row, -1 - col)
                assert (m.w_lo, m.w_hi) == (-c.w_hi, -c.w_lo)
                area += 2 * (c.v_hi - c.v_lo - 2 * EDGE_PAD) * (c.w_hi - c.w_lo - 2 * EDGE_PAD)
    box = (lay.v_hi - lay.v_lo) * 2 * lay.w_hi
    assert area == pytest.approx(box, rel=1e-9)  # no gap, no overlap


def test_grid_params_are_validated():
    for bad in (
        dict(v_min_frac=0.0),
        dict(v_top=1.0),
        dict(w_top=1.2),
        dict(row_step=-1.0),
        dict(col_step=math.nan),
        dict(max_level=-1),
        dict(max_level=1.5),
        dict(mirror=1),
        dict(lqr_v_nodes=1),
        dict(v_min_frac=0.99, v_top=0.98),
    ):
        with pytest.raises(ConfigError):
            GridParams(**bad)


# ---------------------------------------------------------------------------- the grid
def test_grid_covers_the_box_every_twist_certified(built):
    prov, _, calls = built
    grid = prov.grid
    cells = grid.final_cells()
    assert cells and all(cs is not None for _, _, cs in cells), "a cell without a set"
    for v, w in _twists_in_box(grid.layout, 2000, seed=1):
        ing = prov.ingredients(v, w, np.zeros(3))
        assert ing.certified and ing.source.cell.contains(v, w)
    # Progress: one call per resolved cell, counting up to the final total.
    ks = [k for k, _ in calls]
    assert ks == list(range(1, len(ks) + 1)) and calls[-1][0] == calls[-1][1] == grid.stats.builds


def test_every_grid_set_is_certified_for_its_whole_cell(built):
    """Exact linear checks at random twists of each cell, and the independent verifier (its own
    law, RK4 map, sampling: invariance, inputs in U, decrease along 2 s of closed loop from 250
    interior, 62 boundary points and the vertices) at two opposite corners of the cell (its
    slowest and fastest twist)."""
    prov, _, _ = built
    rng = np.random.default_rng(2)
    c = CFG
    for _, cell, cs in prov.grid.final_cells():
        tw = np.column_stack(
            [rng.uniform(cell.v_lo, cell.v_hi, 20), rng.uniform(cell.w_lo, cell.w_hi, 20)]
        )
        lin = linear_checks(
            cs.vertices, tw, cs.K, cs.P_f, cs.H, cs.h, c.Q, c.P, c.v_max, c.w_max, c.dt
        )
        assert all(lin.values()), (cell, lin)
        for v, w in cell.twists()[[1, 4]]:
            rep = verify_polytope(
                cs.H,
                cs.h,
                cs.K,
                cs.P_f,
                v,
                w,
                c.v_max,
                c.w_max,
                c.dt,
                samples=250,
                horizon_s=2.0,
                seed=7,
            )
            assert rep.certified, (cell, v, w, rep.summary())


def test_mirrored_sets_are_the_images_of_their_twins(built):
    prov, _, _ = built
    assert prov.grid.mirrored and mirror_symmetric(CFG.Q, CFG.P)
    assert not mirror_symmetric(np.array([[1, 0.1, 0], [0.1, 1, 0], [0, 0, 1]]), CFG.P)
    S = np.diag([1.0, -1.0, -1.0])
    ents = prov.grid.entries
    for (lv, r, col), cs in ents.items():
        if col >= 0:
            m = ents[(lv, r, -1 - col)]
            np.testing.assert_array_equal(m.H, cs.H @ S)
            np.testing.assert_array_equal(m.P_f, S @ cs.P_f @ S)
            assert m.cell.w_lo == -cs.cell.w_hi


def test_store_gives_back_the_same_grid_without_building(built):
    prov, root, _ = built
    again = TerminalGrid(
        CFG.dt, CFG.Q, CFG.P, CFG.v_max, CFG.w_max, CHEAP_SETS, CHEAP_GRID, TerminalSetStore(root)
    ).build()
    assert again.stats.builds == 0 and again.stats.disk_loaded == prov.grid.stats.builds
    assert again.layout.levels == prov.grid.layout.levels
    for key, cs in prov.grid.entries.items():
        np.testing.assert_array_equal(again.entries[key].H, cs.H)
        np.testing.assert_array_equal(again.entries[key].h, cs.h)
    other = dataclasses.replace(CHEAP_GRID, col_step=2.1)  # another grid: another key
    assert (
        TerminalGrid(
            CFG.dt, CFG.Q, CFG.P, CFG.v_max, CFG.w_max, CHEAP_SETS, other, TerminalSetStore(root)
        )._config
        != again._config
    )


# ---------------------------------------------------------------------------- tables
def test_tables_lookup_is_the_grid_lookup_and_packs_without_padding(built):
    prov, _, _ = built
    tab = grid_tables(prov.grid, prov.fallback_lqr)
    lay = prov.grid.layout
    tw = np.vstack([_twists_in_box(lay, 3000, seed=3), [[lay.v_lo * 0.9, 0.0], [0.3, 0.995]]])
    for v, w in tw:
        cs = prov.grid.lookup(v, w)
        k, mirror = tab.lookup(v, w)
        if cs is None:
            assert k == -1
            continue
        H, h, K, Pf = tab.set_arrays(k, mirror)
        np.testing.assert_array_equal(H, cs.H)
        np.testing.assert_array_equal(h, cs.h)
        np.testing.assert_array_equal(K, cs.K)
        np.testing.assert_allclose(Pf, cs.P_f, rtol=1e-15, atol=0)
    n_sets = len(prov.grid.certified_sets()) // 2  # mirrored: half stored
    assert tab.n_sets == n_sets and tab.set_row0[-1] == len(tab.h) == len(tab.H)
    assert len(tab.h) == sum(len(cs.h) for _, _, cs in prov.grid.final_cells()) // 2
    b8, b4 = tab.nbytes(8), tab.nbytes(4)
    assert b8["H"] == 24 * len(tab.h) and b4["H"] == 12 * len(tab.h)
    assert tab.cell_set.dtype.itemsize == 1 and tab.set_row0.dtype.itemsize <= 2
    for v, w in tw[:200]:
        K, Pf = tab.lqr(v, w)
        sol = prov.fallback_lqr.get(v, w)
        np.testing.assert_allclose(K, sol.K, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(Pf, sol.P_f, rtol=1e-12, atol=1e-14)


# ---------------------------------------------------------------------------- LQR tables
def test_interpolated_gain_stabilizes_and_cost_is_close_between_nodes():
    """Default node grid (8 x 8 on w >= 0): at 600 twists between the nodes, over the whole
    box, the bilinear gain keeps the linearization stable and ``P_f`` is within 6 % of the
    DARE solution at that twist (measured 3.9 %; 7.9 % with 6 x 6 nodes, 22 % with 4 x 4)."""
    c, gp = CFG, GridParams()
    grid = LQRGrid(c.dt, c.Q, c.P, c.v_max, c.w_max, gp.lqr_v_nodes, gp.lqr_w_nodes)
    rng = np.random.default_rng(4)
    v = rng.uniform(grid.v_floor, c.v_max, 600)
    w = rng.uniform(-c.w_max, c.w_max, 600)
    A, B = discretize_reference(v, w, c.dt)
    worst_rho, worst_err = 0.0, 0.0
    for k in range(len(v)):
        sol = grid.get(v[k], w[k])
        rho = max(abs(np.linalg.eigvals(A[k] - B[k] @ sol.K)))
        exact = lqr_for_twist(v[k], w[k], c.dt, c.Q, c.P)
        err = np.linalg.norm(sol.P_f - exact.P_f, 2) / np.linalg.norm(exact.P_f, 2)
        worst_rho, worst_err = max(worst_rho, rho), max(worst_err, err)
        assert np.linalg.eigvalsh(sol.P_f).min() > 0
    assert worst_rho < 1.0 and worst_err < 0.06, (worst_rho, worst_err)
    # At a node the table is the DARE itself; the mirror equals a direct solve at -w.
    a, b = 3, 5
    node = grid.get(grid.v_nodes[a], -grid.w_nodes[b])
    exact = lqr_for_twist(grid.v_nodes[a], -grid.w_nodes[b], c.dt, c.Q, c.P)
    np.testing.assert_allclose(node.K, exact.K, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(node.P_f, exact.P_f, rtol=1e-9, atol=1e-12)


# ---------------------------------------------------------------------------- provider, loop
def test_cost_only_where_no_set_is_what_the_controller_uses(built, monkeypatch):
    """Below the grid (v_r < v_min_frac v_max) the step says so and the QP gets the table's
    DARE cost and no rows."""
    prov, root, _ = built
    monkeypatch.setattr(grid_provider, "GRID_SET_PARAMS", CHEAP_SETS)
    monkeypatch.setattr(grid_provider, "GridParams", lambda: CHEAP_GRID)
    monkeypatch.setenv("QPMPC_CACHE_DIR", str(root))
    ref = ConstantTwist(0.05, 0.2)  # 0.1 v_max: below the cheap grid's 0.3 v_max
    mpc = TrackingMPC(CFG, ref)
    assert isinstance(mpc.terminal, GridTerminalProvider)
    assert mpc.terminal.grid is prov.grid  # the process-wide grid of this store, built once
    res = simulate(mpc, ref, (0.02, -0.02, 0.1), 1.0)
    assert res.terminal["steps_certified"] == 0
    assert res.terminal["steps_uncertified"] == res.terminal["steps"] == 10
    term = mpc._qp_terminal
    np.testing.assert_array_equal(term.P_f, mpc.terminal.fallback_lqr.get(0.05, 0.2).P_f)
    assert not term.certified and not term.imposed and term.source is None


def _wavy(seed: int, duration: float) -> SampledReference:
    """A random smooth reference with v in [0.17, 0.43], |w| <= 0.8 (sums of slow sines)."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration, 0.05)
    v = 0.3 + sum(0.045 * np.sin(rng.uniform(0.1, 0.5) * t + rng.uniform(0, 6)) for _ in range(3))
    w = sum(0.27 * np.sin(rng.uniform(0.1, 0.6) * t + rng.uniform(0, 6)) for _ in range(3))
    return SampledReference.from_twists(t, v, w)


def test_closed_loop_on_paths_the_grid_was_not_built_for(built, monkeypatch):
    prov, root, _ = built
    monkeypatch.setattr(grid_provider, "GRID_SET_PARAMS", CHEAP_SETS)
    monkeypatch.setattr(grid_provider, "GridParams", lambda: CHEAP_GRID)
    monkeypatch.setenv("QPMPC_CACHE_DIR", str(root))
    for ref, pose0, dur in (
        (Lemniscate(30.0, 0.4), (-0.2, 0.2, 0.3), 6.0),
        (_wavy(5, 20.0), (0.05, -0.05, 0.1), 6.0),
    ):
        mpc = TrackingMPC(CFG, ref)
        res = simulate(mpc, ref, pose0, dur)
        t = res.terminal
        assert t["steps_certified"] == t["steps"] and t["steps_uncertified"] == 0, t
        assert res.metrics["fallbacks"] == 0


def test_terminal_twists_is_validated_and_picks_the_provider():
    with pytest.raises(ConfigError, match="terminal_twists"):
        MPCConfig(terminal_twists="everywhere")
    assert type(make_terminal_provider(MPCConfig())).__name__ == "CertifiedTerminalProvider"
    assert MPCConfig.from_dict(CFG.to_dict()).terminal_twists == "grid"


@pytest.mark.parametrize(
    "argv,match",
    [
        (
            ["simulate", "--scenario", "circle", "--terminal-twists", "all"],
            "--terminal-twists must be one of reference, grid",
        ),
        (
            ["codegen", "--scenario", "circle", "--out", "OUT", "--terminal-twists", "x"],
            "--terminal-twists must be one of reference, grid",
        ),
    ],
)
def test_terminal_twists_flag_is_validated_before_any_work(argv, match, capsys, tmp_path):
    from qpmpc.cli.main import main

    argv = [str(tmp_path / "out") if a == "OUT" else a for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("qpmpc: error:") and match in err and "\n" not in err
    assert not (tmp_path / "out").exists()


def test_codegen_emits_the_grid_by_default():
    """The C generator lists the grid among what it emits, and ``qpmpc codegen`` defaults to it
    (the generated builds are tested in tests/test_codegen_grid.py, test_cli_generated.py)."""
    from qpmpc.cli.codegen import _terminal_twists
    from qpmpc.codegen.generate import TERMINAL_TWISTS

    assert "grid" in TERMINAL_TWISTS
    assert _terminal_twists(None) == "grid" and _terminal_twists("reference") == "reference"

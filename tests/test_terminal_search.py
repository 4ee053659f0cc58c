"""The construction of one certified set (qpmpc.terminal.search) against its own docstring.

Every number of the returned set is recomputed here from the formulas of the module docstring
(the LQR at the cell centre, the Lyapunov equation of ``P_f`` by its residual, the shape map and
its contraction, the vertices and volume by scipy's hull) and the set is checked by the
independent verifier; the refusals (a cell touching ``U``, an unstable shape map, too many rows)
and the warm start (a neighbour's box, or a box that does not certify) are checked by behaviour.
One cheap construction per case (``FAST``), cells at dt 0.1 s and 0.05 s (below ``tau_min``).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from qpmpc.model.lqr import lqr_for_twist
from qpmpc.terminal.cell import SetParams, TwistCell
from qpmpc.terminal.search import build_certified_set
from qpmpc.terminal.verify import verify_polytope

VMAX, WMAX = 0.5, 1.0
Q = np.diag([0.5, 0.5, 0.5])
P = np.diag([0.2, 0.2])
FAST = SetParams(
    search_interior=60,
    search_boundary=60,
    search_evals=8,
    polish_evals=6,
    final_interior=300,
    final_boundary=200,
)
CELL = TwistCell(0.3, 0.33, 0.24, 0.3)


@pytest.fixture(scope="module", params=[0.1, 0.05], ids=["dt=0.1", "dt=0.05"])
def built(request):
    dt = request.param
    return dt, build_certified_set(CELL, dt, Q, P, VMAX, WMAX, FAST)


def test_the_set_is_the_documented_construction(built):
    dt, cs = built
    assert cs is not None and cs.cell == CELL
    vc, wc = CELL.center
    lqr = lqr_for_twist(vc, wc, dt, Q, P)
    np.testing.assert_allclose(cs.K, lqr.K, rtol=1e-12, atol=1e-14)
    Acl = lqr.A - lqr.B @ cs.K
    # P_f: A_cl' P_f A_cl - P_f = -alpha dt (Q + K' P K), symmetric positive definite
    rhs = -FAST.alpha * dt * (Q + cs.K.T @ P @ cs.K)
    np.testing.assert_allclose(Acl.T @ cs.P_f @ Acl - cs.P_f, rhs, rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(cs.P_f, cs.P_f.T)
    assert np.all(np.linalg.eigvalsh(cs.P_f) > 0)
    # the shape map over tau = max(dt, tau_min) and its contraction rate
    tau = max(dt, FAST.tau_min)
    assert cs.tau == tau
    M = Acl if tau == dt else np.eye(3) + (tau / dt) * (Acl - np.eye(3))
    rho = max(abs(np.linalg.eigvals(M)))
    assert cs.rho == pytest.approx(rho, rel=1e-12)
    lam_tau = rho + FAST.lam_frac * (1 - rho)
    assert cs.lam == pytest.approx(1 - (dt / tau) * (1 - lam_tau), rel=1e-12)
    # rows and vertices: unit rows, the origin inside, every vertex on >= 3 faces
    m = len(cs.h)
    assert cs.H.shape == (m, 3) and 4 <= m <= FAST.max_rows
    np.testing.assert_allclose(np.linalg.norm(cs.H, axis=1), 1.0, rtol=0, atol=1e-12)
    assert np.all(cs.h > 0)
    slack = cs.h - cs.vertices @ cs.H.T
    assert slack.min() > -1e-9 * cs.h.max()
    assert np.all(np.sum(np.abs(slack) < 1e-8 * cs.h.max(), axis=1) >= 3)
    assert cs.volume == pytest.approx(ConvexHull(cs.vertices).volume, rel=1e-9)
    np.testing.assert_allclose(cs.extent, np.abs(cs.vertices).max(axis=0), rtol=0, atol=0)
    assert 0 < cs.scale <= 1 and cs.box.shape == (3,) and np.all(cs.box > 0)
    # the final check: every vertex and every sample, at nine twists of the cell
    assert cs.checked == (len(cs.vertices) + FAST.final_interior + FAST.final_boundary) * 9
    assert cs.build_time_s > 0


def test_the_set_passes_the_independent_verifier_at_the_corners_of_its_cell(built):
    dt, cs = built
    for v, w in ((CELL.v_lo, CELL.w_lo), (CELL.v_hi, CELL.w_hi), CELL.center):
        rep = verify_polytope(
            cs.H,
            cs.h,
            cs.K,
            cs.P_f,
            v,
            w,
            VMAX,
            WMAX,
            dt,
            samples=400,
            horizon_s=1.0,
            Q=Q,
            P=P,
            seed=3,
        )
        assert rep.certified, (v, w, rep)


@pytest.mark.parametrize(
    "cell",
    [
        TwistCell(0.0, 0.05, 0.0, 0.01),  # v_lo = 0
        TwistCell(0.45, 0.5, 0.0, 0.1),  # v_hi = v_max
        TwistCell(0.3, 0.33, 0.9, 1.0),  # w_hi = w_max
        TwistCell(0.3, 0.33, -1.0, -0.9),  # w_lo = -w_max
    ],
)
def test_a_cell_touching_the_bounds_of_u_has_no_set(cell, monkeypatch):
    """Refused before any construction (no builder is made for it)."""
    import qpmpc.terminal.search as search

    made = []
    monkeypatch.setattr(search, "_CellBuilder", lambda *a: made.append(a) or 1 / 0)
    assert build_certified_set(cell, 0.1, Q, P, VMAX, WMAX, FAST) is None and made == []
    with pytest.raises(ZeroDivisionError):  # a cell inside U is built
        build_certified_set(CELL, 0.1, Q, P, VMAX, WMAX, FAST)


def test_refusals_of_the_construction():
    # an unstable shape map (tau far above the closed loop's time constants): no set
    slow = dataclasses.replace(FAST, tau_min=50.0)
    assert build_certified_set(CELL, 0.1, Q, P, VMAX, WMAX, slow) is None
    # no polytope of at most 4 rows: none
    few = dataclasses.replace(FAST, max_rows=4)
    assert build_certified_set(CELL, 0.1, Q, P, VMAX, WMAX, few) is None


def _certified(cs, dt, cell) -> bool:
    rep = verify_polytope(
        cs.H,
        cs.h,
        cs.K,
        cs.P_f,
        *cell.center,
        VMAX,
        WMAX,
        dt,
        samples=400,
        horizon_s=1.0,
        Q=Q,
        P=P,
        seed=4,
    )
    return bool(rep.certified)


def test_the_construction_is_deterministic_and_a_warm_start_keeps_its_volume(built):
    """Seeded sampling: the same cell gives the same set. Started from its own box the short
    warm search cannot lose volume (it only accepts gains)."""
    dt, cs = built
    assert _same_set(build_certified_set(CELL, dt, Q, P, VMAX, WMAX, FAST), cs)
    warm = build_certified_set(CELL, dt, Q, P, VMAX, WMAX, FAST, box0=cs.box)
    assert warm.volume >= cs.volume * (1 - 1e-12) and _certified(warm, dt, CELL)


def test_a_warm_start_from_a_neighbour_or_from_a_box_that_cannot_start(built, monkeypatch):
    """A neighbour's box starts the next cell's search (no cold search); a box no shape can be
    built for (zero) falls back to the cold search. Both certify their cell."""
    import qpmpc.terminal.search as search

    cold, last = [], []  # the cold searches; the last compass search's (steps, budget)
    real_cold, real_cs = search._cold_search, search._coordinate_search
    monkeypatch.setattr(search, "_cold_search", lambda b: cold.append(b) or real_cold(b))

    def compass(b, start, steps, max_evals):
        last[:] = [(steps, max_evals - b.evals)]
        return real_cs(b, start, steps, max_evals)

    dt, cs = built
    nxt = TwistCell(0.33, 0.363, 0.24, 0.3)
    warm = build_certified_set(nxt, dt, Q, P, VMAX, WMAX, FAST, box0=cs.box)
    assert warm is not None and warm.cell == nxt and _certified(warm, dt, nxt)
    assert cold == []
    monkeypatch.setattr(search, "_coordinate_search", compass)
    build_certified_set(nxt, dt, Q, P, VMAX, WMAX, FAST, box0=cs.box)
    assert last == [(search._WARM_STEPS, FAST.warm_search_evals)]  # the short warm search
    zero = build_certified_set(CELL, dt, Q, P, VMAX, WMAX, FAST, box0=np.zeros(3))
    assert zero is not None and _certified(zero, dt, CELL) and len(cold) == 1
    assert last == [((), 0)]  # after a cold search: none (it ran its own)


def _same_set(a, b) -> bool:
    return all(
        np.array_equal(getattr(a, f.name), getattr(b, f.name))
        for f in dataclasses.fields(a)
        if f.name != "build_time_s"
    )


# ------------------------------------------------------------------ the optimizer's parts
class _Threshold:
    """Stands for a builder whose checks pass exactly for scales up to ``limit`` (a monotone
    predicate: the bisection's contract can be checked exactly); counts the checks."""

    def __init__(self, limit: float) -> None:
        self.limit, self.calls = limit, []

    def passes(self, X, H, s, twists) -> bool:
        self.calls.append(s)
        return s <= self.limit


@pytest.mark.parametrize("limit", [0.3, 0.017, 0.93])
def test_largest_scale_brackets_the_limit_to_its_tolerance(limit):
    from qpmpc.terminal.search import _CellBuilder

    b = _Threshold(limit)
    s = _CellBuilder.largest_scale(b, None, None, None)  # default rtol 0.003
    assert limit / 1.003 <= s <= limit and b.passes(None, None, s, None)
    s = _CellBuilder.largest_scale(b, None, None, None, rtol=0.03)
    assert limit / 1.03 <= s <= limit
    # from below: above s_lo only; s_lo itself failing means 0 at once
    s = _CellBuilder.largest_scale(b, None, None, None, s_lo=0.5 * limit, rtol=0.003)
    assert limit / 1.003 <= s <= limit
    b.calls.clear()
    assert _CellBuilder.largest_scale(b, None, None, None, s_lo=1.5 * limit) == 0.0
    assert b.calls == [1.5 * limit]
    # the upper end passing is returned as it is
    assert _CellBuilder.largest_scale(b, None, None, None, s_hi=0.5 * limit) == 0.5 * limit
    assert (
        _CellBuilder.largest_scale(b, None, None, None, s_hi=0.5 * limit, s_lo=0.1 * limit)
        == 0.5 * limit
    )


def test_largest_scale_gives_up_below_1e_minus_7():
    from qpmpc.terminal.search import _CellBuilder

    b = _Threshold(1e-9)
    assert _CellBuilder.largest_scale(b, None, None, None) == 0.0
    # 1, 1/2, ..., 2^-23 (the last above 1e-7) are checked, nothing smaller
    assert b.calls == [0.5**k for k in range(24)]


class _Synthetic:
    """A stand-in for the cell builder with a known optimum: for a box ``b`` the shape's volume
    is ``prod(min(b, R w))`` (fixed admissible bounds ``R w``) and the certified scale
    ``min(1, (R / max(b / w))^2)``; the certified volume ``scale^3 x shape volume`` has its
    unique maximum ``R^3 prod(w)`` at ``b = R w``. A candidate is returned only when it reaches
    ``need`` (as ``_CellBuilder.evaluate``)."""

    def __init__(self, w, R: float = 0.1) -> None:
        self.w, self.R, self.evals = np.asarray(w, float), R, 0

    @property
    def best_volume(self) -> float:
        return self.R**3 * float(np.prod(self.w))

    def evaluate(self, box, need: float = 0.0):
        from qpmpc.terminal.search import _Candidate

        self.evals += 1
        box = np.asarray(box, float)
        scale = min(1.0, (self.R / np.max(box / self.w)) ** 2)
        vol = scale**3 * float(np.prod(np.minimum(box, self.R * self.w)))
        return None if vol < need else _Candidate(vol, scale, box.copy(), None, None)


class _Recorded(_Synthetic):
    """``_Synthetic`` that keeps every box it was asked to evaluate, in order (``boxes``)."""

    def __init__(self, w, R: float = 0.1) -> None:
        super().__init__(w, R)
        self.boxes: list[np.ndarray] = []

    def evaluate(self, box, need: float = 0.0):
        self.boxes.append(np.array(box, float))
        return super().evaluate(box, need)


def test_tighten_moves_an_oversized_box_to_its_certified_extents():
    from qpmpc.terminal.search import _tighten

    b = _Synthetic((2.0, 1.0, 0.5))
    start = b.evaluate(4 * b.R * b.w)
    assert start.scale == 1 / 16
    out = _tighten(b, start, max_evals=10)
    np.testing.assert_allclose(out.box, b.R * b.w / 4)
    assert out.scale == 1.0 and out.volume == pytest.approx(64 * start.volume)
    assert b.evals == 2  # one step, then scale 1 ends it
    assert _tighten(b, start, max_evals=b.evals) is start  # no budget left: unchanged


def test_the_compass_search_finds_the_optimum_to_its_finest_step():
    from qpmpc.terminal.search import _COLD_STEPS, _WARM_STEPS, _coordinate_search

    b = _Synthetic((2.0, 1.0, 0.5))
    start = b.evaluate(np.full(3, 0.01))
    out = _coordinate_search(b, start, _COLD_STEPS, max_evals=400)
    ratio = out.box / (b.R * b.w)
    assert np.all(ratio <= 1.0 + 1e-12) and np.all(ratio >= 1 / 1.09**2), ratio
    assert out.volume >= b.best_volume / 1.09**3 and out.scale == 1.0
    assert b.evals <= 400
    # a budget is a budget; the warm steps (1.19, 1.09) refine but do not leap
    small = _Synthetic((2.0, 1.0, 0.5))
    _coordinate_search(small, small.evaluate(np.full(3, 0.01)), _COLD_STEPS, max_evals=7)
    assert small.evals == 7
    warm = _Synthetic((2.0, 1.0, 0.5))
    near = warm.evaluate(warm.R * warm.w / 1.2)
    out = _coordinate_search(warm, near, _WARM_STEPS, max_evals=100)
    assert out.volume > near.volume and np.all(out.box <= warm.R * warm.w * (1 + 1e-12))


def test_nelder_mead_improves_on_its_start_within_its_budget():
    from qpmpc.terminal.search import _nelder_mead

    b = _Synthetic((2.0, 1.0, 0.5))
    start = b.evaluate(b.R * np.array([0.5, 1.5, 0.2]))
    out = _nelder_mead(b, start, max_evals=120)
    assert out.volume >= 0.9 * b.best_volume > start.volume
    assert b.evals <= 120 + 4 + 1  # the budget, the final tightening, the start
    idle = _Synthetic((2.0, 1.0, 0.5))
    s0 = idle.evaluate(idle.R * idle.w / 2)
    assert _nelder_mead(idle, s0, max_evals=idle.evals + 4).box is s0.box  # budget <= 4: no run


def test_at_the_optimum_the_compass_search_tries_every_direction_at_every_step():
    from qpmpc.terminal.search import _COLD_STEPS, _coordinate_search, _tighten

    b = _Synthetic((2.0, 1.0, 0.5))
    top = b.evaluate(b.R * b.w)
    out = _coordinate_search(b, top, _COLD_STEPS, max_evals=1000)
    assert out is top and b.evals == 1 + 6 * len(_COLD_STEPS)  # +-1 on each axis, each step
    # a scale just below 0.98 is tightened too (0.907 here), one at 0.98 or above is not
    near = b.evaluate(1.05 * b.R * b.w)
    assert _tighten(b, near, max_evals=10_000).scale == 1.0
    close = b.evaluate(1.009 * b.R * b.w)  # scale 0.982
    assert close.scale >= 0.98 and _tighten(b, close, max_evals=10_000) is close


@pytest.mark.parametrize("limit", [0.3, 0.017, 0.93])
def test_every_bisection_check_lies_between_the_largest_pass_and_the_smallest_failure(limit):
    """The bracket ``[s, 2 s]`` after the halving holds the limit; no check is spent outside the
    current bracket (above a scale already failed or below one already passed)."""
    from qpmpc.terminal.search import _CellBuilder

    for kw in ({}, {"s_lo": 0.5 * limit}):
        b = _Threshold(limit)
        _CellBuilder.largest_scale(b, None, None, None, **kw)
        lo, hi = 0.0, math.inf
        for s in b.calls:
            assert lo < s < hi, (s, lo, hi, b.calls)
            lo, hi = (s, hi) if s <= limit else (lo, s)


def test_at_the_optimum_the_compass_search_tries_one_step_up_and_down_on_each_axis():
    from qpmpc.terminal.search import _COLD_STEPS, _coordinate_search

    b = _Recorded((2.0, 1.0, 0.5))
    top = b.evaluate(b.R * b.w)
    assert _coordinate_search(b, top, _COLD_STEPS, max_evals=1000) is top
    tried = iter(b.boxes[1:])
    for step in _COLD_STEPS:
        for i in range(3):
            for sgn in (1.0, -1.0):
                want = b.R * b.w
                want[i] *= math.exp(sgn * step)
                np.testing.assert_allclose(next(tried), want, rtol=1e-15)
    assert next(tried, None) is None


class _FinalBuilder:
    """A stand-in builder for ``_final``: records what the final certification checks and
    returns a chosen scale (``s_hi`` itself by default: everything up to it passes)."""

    def __init__(self, returns=None) -> None:
        vc = TwistCell(0.3, 0.33, 0.24, 0.3)
        self.prm, self.cell, self.tw_final = FAST, vc, vc.twists(dense=True)
        self.K, self.P_f = np.ones((2, 3)), np.eye(3)
        self.lam, self.rho, self.tau = 0.9, 0.8, 0.1
        self.returns, self.calls = returns, []

    def largest_scale(self, X, H, twists, s_hi=1.0, s_lo=0.0, rtol=0.003):
        self.calls.append((X.copy(), s_hi, s_lo, twists))
        return s_hi if self.returns is None else self.returns


def test_the_final_certification_checks_safety_times_the_searched_scale_with_fresh_samples():
    """``_final`` (module docstring, step 6): ``safety * scale`` of the best candidate is checked
    on its vertices and ``final_interior + final_boundary`` seeded samples at the dense twists;
    the set is the scaled polytope (rows normalised), its volume the hull's; a scale of 0 means
    no set; ``build_time_s`` runs from the given start."""
    import time

    from qpmpc.terminal.search import _Candidate, _final

    H = np.vstack([np.eye(3), -np.eye(3)]) * np.array([[2.0], [1.0], [4.0], [2.0], [1.0], [4.0]])
    V = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-1, 1) for z in (-0.25, 0.25)])
    best = _Candidate(1.0, 0.6, np.array([0.5, 1.0, 0.25]), H, V)  # {H p <= 1} = conv(V)
    b = _FinalBuilder()
    t0 = time.perf_counter()
    cs = _final(b, best, t0)
    elapsed = time.perf_counter() - t0
    ((X, s_hi, s_lo, twists),) = b.calls
    s = FAST.safety * 0.6
    assert s_hi == s and s_lo == 0.0 and twists is b.tw_final and len(twists) == 9
    assert len(X) == 8 + FAST.final_interior + FAST.final_boundary
    np.testing.assert_array_equal(X[:8], V)
    assert np.all(np.abs(X) <= np.abs(V).max(axis=0) + 1e-12)  # inside the box
    assert cs.scale == s and cs.checked == len(X) * 9
    np.testing.assert_allclose(cs.H, np.vstack([np.eye(3), -np.eye(3)]), rtol=0, atol=0)
    np.testing.assert_allclose(cs.h, s * np.array([0.5, 1.0, 0.25] * 2), rtol=1e-15)
    np.testing.assert_allclose(cs.vertices, s * V, rtol=0, atol=0)
    assert cs.volume == pytest.approx(s**3 * 1.0 * 2.0 * 0.5, rel=1e-12)  # the box's volume
    np.testing.assert_allclose(cs.extent, s * np.array([0.5, 1.0, 0.25]), rtol=1e-15)
    assert cs.box is best.box and cs.cell == b.cell and (cs.lam, cs.rho, cs.tau) == (0.9, 0.8, 0.1)
    assert 0.0 <= cs.build_time_s <= elapsed
    again = _FinalBuilder()
    _final(again, best, t0)
    np.testing.assert_array_equal(again.calls[0][0], X)  # seeded: the same samples
    assert _final(_FinalBuilder(returns=0.0), best, t0) is None


def test_an_equal_volume_is_no_gain_for_the_compass_search():
    """On a flat landscape (every box the same certified volume) no candidate reaches 1.005 x
    the best: the search stays at its start after six probes per step."""
    from qpmpc.terminal.search import _COLD_STEPS, _Candidate, _coordinate_search

    class Flat(_Synthetic):
        def evaluate(self, box, need=0.0):
            self.evals += 1
            return None if 1.0 < need else _Candidate(1.0, 1.0, np.array(box, float), None, None)

    b = Flat((1.0, 1.0, 1.0))
    start = b.evaluate(np.ones(3))
    assert _coordinate_search(b, start, _COLD_STEPS, max_evals=1000) is start
    assert b.evals == 1 + 6 * len(_COLD_STEPS)


def test_nelder_mead_starts_from_the_certified_box_with_a_doubling_simplex():
    """Its simplex is ``log(scale x box)`` and that point doubled along each axis (scipy
    evaluates the four vertices first); a start at scale 0.982 is not tightened (>= 0.98)."""
    from qpmpc.terminal.search import _nelder_mead

    b = _Recorded((2.0, 1.0, 0.5))
    close = b.evaluate(1.009 * b.R * b.w)
    assert 0.98 <= close.scale < 1.0
    _nelder_mead(b, close, max_evals=40)
    x0 = close.box * close.scale
    np.testing.assert_allclose(b.boxes[1], x0, rtol=1e-12)
    for i in range(3):
        want = x0.copy()
        want[i] *= 2.0
        np.testing.assert_allclose(b.boxes[2 + i], want, rtol=1e-12)


def test_the_shape_s_input_rows_are_u_in_u_at_every_corner_of_the_cell():
    """``F p <= g`` (the shape polytope's input rows) holds exactly where the terminal law's input
    ``u_r - K p`` is in ``U`` for all four corner twists ``u_r`` of the cell (then for the whole
    cell: the input is affine in ``u_r``), sampled on 4000 points around the boundary."""
    from qpmpc.terminal.search import _CellBuilder

    for dt in (0.1, 0.05):
        b = _CellBuilder(CELL, dt, Q, P, VMAX, WMAX, FAST)
        K = lqr_for_twist(*CELL.center, dt, Q, P).K
        p = np.random.default_rng(3).normal(size=(4000, 3)) * 0.3
        du = p @ K.T
        ok = np.ones(len(p), bool)
        for v in (CELL.v_lo, CELL.v_hi):
            for w in (CELL.w_lo, CELL.w_hi):
                u_v, u_w = v - du[:, 0], w - du[:, 1]
                ok &= (u_v >= 0) & (u_v <= VMAX) & (np.abs(u_w) <= WMAX)
        inside = np.all(p @ b.F.T <= b.g, axis=1)
        assert 500 < ok.sum() < 3500  # both sides sampled
        np.testing.assert_array_equal(inside, ok)
        # the search checks the corners and the centre, the final check nine twists
        corners = {(v, w) for v in (CELL.v_lo, CELL.v_hi) for w in (CELL.w_lo, CELL.w_hi)}
        assert set(map(tuple, b.tw_search)) == corners | {CELL.center}
        assert len(b.tw_search) == 5 and len(b.tw_final) == 9
        assert b.evals == 0  # one count per evaluation (the budgets are counts)
        b.evaluate(np.array([0.1, 0.1, 0.1]))
        assert b.evals == 1


def test_a_shape_map_that_is_not_stable_is_refused_with_the_remedy():
    """``rho(I + tau G) >= 1`` is refused (here 1.5: a tau that a looser threshold would pass)."""
    from qpmpc.core.errors import ConfigError
    from qpmpc.terminal.search import _CellBuilder

    dt = 0.05
    lqr = lqr_for_twist(*CELL.center, dt, Q, P)
    lam = np.linalg.eigvals(lqr.A - lqr.B @ lqr.K)
    assert np.allclose(lam.imag, 0)  # real: |1 - r (1 - lam)| is 1.5 at r = 2.5 / (1 - lam)
    tau = dt * 2.5 / (1 - lam.real.min())
    M = np.eye(3) + (tau / dt) * (lqr.A - lqr.B @ lqr.K - np.eye(3))
    assert 1.4 < max(abs(np.linalg.eigvals(M))) < 1.6
    with pytest.raises(
        ConfigError, match=r"^the shape map I \+ tau G is not stable; lower tau_min$"
    ):
        _CellBuilder(CELL, dt, Q, P, VMAX, WMAX, dataclasses.replace(FAST, tau_min=tau))


def test_tightening_is_taken_only_for_a_gain_and_only_below_0_98():
    from qpmpc.terminal.search import _Candidate, _tighten

    class Flat(_Synthetic):  # every box: the same volume at scale 0.5
        def evaluate(self, box, need=0.0):
            self.evals += 1
            return None if 1.0 < need else _Candidate(1.0, 0.5, np.array(box, float), None, None)

    b = Flat((1.0, 1.0, 1.0))
    start = _Candidate(1.0, 0.5, np.ones(3), None, None)
    assert _tighten(b, start, max_evals=50) is start and b.evals == 1
    edge = _Candidate(1.0, 0.98, np.ones(3), None, None)
    assert _tighten(b, edge, max_evals=50) is edge and b.evals == 1  # 0.98: not tried


def test_nelder_mead_keeps_to_its_budget_and_runs_from_five_evaluations():
    from qpmpc.terminal.search import _nelder_mead

    b = _Synthetic((2.0, 1.0, 0.5))
    start = b.evaluate(b.R * np.array([0.5, 1.5, 0.2]))
    start = _nelder_mead(b, start, max_evals=0)  # tightened only (no budget)
    n0 = b.evals
    _nelder_mead(b, start, max_evals=n0 + 12)
    assert n0 + 5 <= b.evals <= n0 + 12 + 4  # its budget and the final tightening
    five = _Synthetic((2.0, 1.0, 0.5))
    s0 = five.evaluate(five.R * np.array([0.5, 1.5, 0.2]))
    s0 = _nelder_mead(five, s0, max_evals=0)
    n0 = five.evals
    _nelder_mead(five, s0, max_evals=n0 + 5)  # a budget of 5 runs it
    assert five.evals > n0


def test_evaluate_returns_only_candidates_that_reach_the_volume_asked_for():
    """``evaluate(box, need)``: a candidate of at least ``need`` (its scale searched from
    ``(need / shape volume)^(1/3)`` up), ``None`` when it cannot be reached, at once (no check)
    when even the whole shape is too small; a shape of more than ``max_rows`` rows is none."""
    from qpmpc.terminal.geometry import polytope_volume
    from qpmpc.terminal.search import _CellBuilder

    b = _CellBuilder(CELL, 0.1, Q, P, VMAX, WMAX, FAST)
    box = np.array([0.1, 0.1, 0.1])
    H, V = b.shape(box)
    vol1 = polytope_volume(V)
    free = b.evaluate(box)
    assert 0.3 < free.scale < 0.9 and free.volume == pytest.approx(free.scale**3 * vol1)
    near = b.evaluate(box, need=0.9 * free.volume)  # (0.9)^(1/3): 3.5 % below the scale found
    assert near is not None and near.volume >= 0.9 * free.volume
    assert b.evaluate(box, need=1.25 * free.volume) is None  # 7.7 % above it
    checks = []
    b.passes = lambda *a: checks.append(a) or True
    assert b.evaluate(box, need=1.5 * vol1) is None and checks == []
    b = _CellBuilder(CELL, 0.1, Q, P, VMAX, WMAX, dataclasses.replace(FAST, max_rows=len(H)))
    assert b.evaluate(box) is not None
    b = _CellBuilder(CELL, 0.1, Q, P, VMAX, WMAX, dataclasses.replace(FAST, max_rows=len(H) - 1))
    assert b.evaluate(box) is None


@pytest.mark.parametrize("mode", ["always", "small_dt", "never"])
def test_the_cold_search_starts_from_the_bounding_box_a_cube_and_per_mode_stretched_cubes(mode):
    """``_start_shapes`` (its docstring): the bounding box of the polytope without a state box
    (here: with a box of 1000 on every axis, which never binds), the cube of its smallest
    extent (at most 1), and, for ``"always"`` or ``"small_dt"`` below ``tau_min``, the cube
    stretched to the bounding box along each axis in turn."""
    from qpmpc.terminal.search import _CellBuilder, _start_shapes

    for dt in (0.1, 0.05):  # tau_min 0.1: dt = 0.05 is below it
        b = _CellBuilder(CELL, dt, Q, P, VMAX, WMAX, dataclasses.replace(FAST, axis_starts=mode))
        ext = np.abs(b.shape(np.full(3, 1e3))[1]).max(axis=0)
        assert ext.min() < 1.0
        cube = np.full(3, ext.min())
        want = [ext, cube]
        if mode == "always" or (mode == "small_dt" and dt < 0.1):
            want += [np.where(np.arange(3) == i, ext, cube) for i in range(3)]
        got = _start_shapes(b)
        assert len(got) == len(want)
        for g, w in zip(got, want, strict=True):
            np.testing.assert_allclose(g, w, rtol=1e-12)


def test_the_cold_search_shrinks_each_start_shape_by_factors_of_4_keeping_gains_only(
    monkeypatch,
):
    """``_cold_search``: per start shape (here the bounding box and the cube), the shape times
    ``4^-k`` for k = 0..7, asked for nothing until a candidate is found and then for 1.005 x
    the last one's volume (a shrunk box is kept only for a gain)."""
    from qpmpc.terminal.search import _cold_search

    ext = np.array([4.0, 2.0, 1.0])

    class Cold(_Synthetic):
        dt, prm = 0.1, FAST  # dt = tau_min: two start shapes

        def __init__(self, w):
            super().__init__(w)
            self.calls = []

        def shape(self, box):
            return None, np.array([[x, y, z] for x in (-4, 4) for y in (-2, 2) for z in (-1, 1)])

        def evaluate(self, box, need=0.0):
            cand = super().evaluate(box, need)
            self.calls.append((np.array(box, float), need, cand))
            return cand

    import qpmpc.terminal.search as search

    budgets = []  # (which, budget) of each compass search and of Nelder-Mead
    real_cs, real_nm = search._coordinate_search, search._nelder_mead

    def compass(b, start, steps, max_evals):
        budgets.append(("compass", max_evals - b.evals))
        return real_cs(b, start, steps, max_evals)

    def nm(b, start, max_evals):
        budgets.append(("nelder-mead", max_evals - b.evals))
        return real_nm(b, start, max_evals)

    monkeypatch.setattr(search, "_coordinate_search", compass)
    monkeypatch.setattr(search, "_nelder_mead", nm)
    b = Cold((2.0, 1.0, 0.5))
    _cold_search(b)
    # the search budget shared by the two starts, then the polish
    half = FAST.search_evals // 2
    assert budgets == [("compass", half), ("compass", half), ("nelder-mead", FAST.polish_evals)]
    k = 0
    for shape in (ext, np.full(3, 1.0)):
        last = None
        for f in 0.25 ** np.arange(8):
            box, need, cand = b.calls[k]
            np.testing.assert_allclose(box, shape * f, rtol=1e-15)
            assert need == (0.0 if last is None else last.volume * 1.005)
            last = cand if cand is not None else last
            k += 1
        assert last is not None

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
FAST = SetParams(search_interior=60, search_boundary=60, search_evals=8, polish_evals=6,
                 final_interior=300, final_boundary=200)  # fmt: skip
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
        rep = verify_polytope(cs.H, cs.h, cs.K, cs.P_f, v, w, VMAX, WMAX, dt, samples=400,
                              horizon_s=1.0, Q=Q, P=P, seed=3)  # fmt: skip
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
def test_a_cell_touching_the_bounds_of_u_has_no_set(cell):
    assert build_certified_set(cell, 0.1, Q, P, VMAX, WMAX, FAST) is None


def test_refusals_of_the_construction():
    # an unstable shape map (tau far above the closed loop's time constants): no set
    slow = dataclasses.replace(FAST, tau_min=50.0)
    assert build_certified_set(CELL, 0.1, Q, P, VMAX, WMAX, slow) is None
    # no polytope of at most 4 rows: none
    few = dataclasses.replace(FAST, max_rows=4)
    assert build_certified_set(CELL, 0.1, Q, P, VMAX, WMAX, few) is None


def _certified(cs, dt, cell) -> bool:
    rep = verify_polytope(cs.H, cs.h, cs.K, cs.P_f, *cell.center, VMAX, WMAX, dt, samples=400,
                          horizon_s=1.0, Q=Q, P=P, seed=4)  # fmt: skip
    return bool(rep.certified)


def test_the_construction_is_deterministic_and_a_warm_start_keeps_its_volume(built):
    """Seeded sampling: the same cell gives the same set. Started from its own box the short
    warm search cannot lose volume (it only accepts gains)."""
    dt, cs = built
    assert _same_set(build_certified_set(CELL, dt, Q, P, VMAX, WMAX, FAST), cs)
    warm = build_certified_set(CELL, dt, Q, P, VMAX, WMAX, FAST, box0=cs.box)
    assert warm.volume >= cs.volume * (1 - 1e-12) and _certified(warm, dt, CELL)


def test_a_warm_start_from_a_neighbour_or_from_a_box_that_cannot_start(built):
    """A neighbour's box starts the next cell's search; a box no shape can be built for (zero)
    falls back to the cold search. Both certify their cell."""
    dt, cs = built
    nxt = TwistCell(0.33, 0.363, 0.24, 0.3)
    warm = build_certified_set(nxt, dt, Q, P, VMAX, WMAX, FAST, box0=cs.box)
    assert warm is not None and warm.cell == nxt and _certified(warm, dt, nxt)
    zero = build_certified_set(CELL, dt, Q, P, VMAX, WMAX, FAST, box0=np.zeros(3))
    assert zero is not None and _certified(zero, dt, CELL)


def _same_set(a, b) -> bool:
    return all(
        np.array_equal(getattr(a, f.name), getattr(b, f.name))
        for f in dataclasses.fields(a)
        if f.name != "build_time_s"
    )

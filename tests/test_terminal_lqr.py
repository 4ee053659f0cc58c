"""The certified LQR terminal set: verified on >= 10^4 samples with the exact nonlinear map, and
the verifier shown able to fail. v_max 0.5, w_max 1, dt 0.1, paper weights."""

import itertools

import numpy as np
import pytest
from scipy.optimize import minimize

from qpmpc import MPCConfig
from qpmpc.core.config import TERMINAL_PRESETS
from qpmpc.model.discretization import discretize_reference
from qpmpc.model.lqr import lqr_for_twist
from qpmpc.terminal import linear_checks
from qpmpc.terminal.choose import make_terminal_provider
from qpmpc.terminal.providers import CertifiedTerminalProvider
from qpmpc.terminal.verify import verify_polytope, verify_terminal

VMAX, WMAX, DT = 0.5, 1.0, 0.1
Q = np.diag([0.5, 0.5, 0.5])
P = np.diag([0.2, 0.2])


@pytest.mark.parametrize(
    "v_r,w_r,rank", [(0.015, 0.0, 3), (0.015, 0.04, 3), (0.3, 0.3, 3), (0.0, 0.0, 2)]
)
def test_controllability_rank_of_the_discretized_linearization(v_r, w_r, rank):
    A, B = discretize_reference(np.array([v_r]), np.array([w_r]), DT)
    A, B = A[0], B[0]
    C = np.hstack([B, A @ B, A @ A @ B])
    s = np.linalg.svd(C, compute_uv=False)
    # Weak but clear for the slow references: the smallest singular value is ~ v_r dt^2
    # (1.5e-4 at v_r = 0.015), far above the 1e-15 of a structural zero.
    assert np.linalg.matrix_rank(C, tol=1e-9) == rank, s


def test_defaults_and_presets():
    cfg = MPCConfig()
    assert (cfg.terminal_cost, cfg.terminal_set) == ("lqr", "lqr")
    assert TERMINAL_PRESETS["lqr"] == ("lqr", "lqr")
    assert TERMINAL_PRESETS["paper"] == ("paper", "paper")
    assert {"none", "lqr-cost"} <= set(TERMINAL_PRESETS)
    assert isinstance(make_terminal_provider(cfg), CertifiedTerminalProvider)


def test_certified_set_passes_10k_samples_and_all_vertices():
    rep = verify_terminal("lqr", 0.3, 0.3, VMAX, WMAX, DT, samples=10_000)
    assert rep.interior_samples >= 10_000 and rep.vertices > 0
    assert rep.samples == rep.interior_samples + rep.boundary_samples + rep.vertices
    assert rep.one_step == {"left_set": 0, "input_violations": 0, "decrease_violations": 0}
    assert (rep.left_set, rep.input_violations, rep.decrease_violations) == (0, 0, 0)
    assert rep.certified and rep.rows <= 64
    H, h = np.array(rep.H), np.array(rep.h)
    assert np.all(h > 0) and H.shape == (rep.rows, 3)
    # The set is not trivially small: it reaches several centimetres / degrees in each axis.
    assert min(rep.extent) > 0.02


def _inscribed_box_in_lqr_ellipsoid(v_r, w_r):
    """Largest box in the largest LQR sublevel set {p' S p <= c} on which du = -K p is in the
    input box (the classic ellipsoidal recipe, made polyhedral)."""
    sol = lqr_for_twist(v_r, w_r, DT, Q, P)
    K, S = sol.K, sol.P_f
    F = np.vstack([-K, K])
    g = np.array([VMAX - v_r, WMAX - w_r, v_r, WMAX + w_r])
    Si = np.linalg.inv(S)
    c = min(g[i] ** 2 / (F[i] @ Si @ F[i]) for i in range(4))
    corners = np.array(list(itertools.product([1, -1], repeat=3)))

    def room(x):
        b = np.exp(x)
        return c - np.einsum("ki,ij,kj->k", corners * b, S, corners * b)

    r = minimize(
        lambda x: -x.sum(),
        np.log([1e-2] * 3),
        method="SLSQP",
        constraints=[{"type": "ineq", "fun": room}],
    )
    assert r.success and room(r.x).min() > -1e-9
    b = np.exp(r.x)
    return np.vstack([np.eye(3), -np.eye(3)]), np.concatenate([b, b]), K, S


def test_verifier_rejects_the_inscribed_box():
    H, h, K, S = _inscribed_box_in_lqr_ellipsoid(0.3, 0.3)
    rep = verify_polytope(H, h, K, S, 0.3, 0.3, VMAX, WMAX, DT, samples=10_000)
    assert not rep.certified
    frac = rep.left_set / rep.samples
    # The independent check: about 8 % leave within 10 s (here ~9 % with boundary
    # points and vertices included); and with the DARE cost itself (no margin) the decrease
    # fails for most points.
    assert 0.02 < frac < 0.2, frac
    assert rep.decrease_violations > rep.samples // 2


def test_no_cost_margin_means_no_decrease_near_the_origin():
    """With V_f the DARE cost (alpha = 1) the cubic terms of the exact map break the decrease
    arbitrarily close to the origin: why the certified cost uses alpha > 1."""
    prov = CertifiedTerminalProvider(MPCConfig())
    cs = prov.ingredients(0.3, 0.3).source
    S = lqr_for_twist(0.3, 0.3, DT, Q, P).P_f
    for shrink in (0.1, 0.01):
        rep = verify_polytope(cs.H, shrink * cs.h, cs.K, S, 0.3, 0.3, samples=2000, horizon_s=0.1)
        assert rep.one_step["decrease_violations"] > 0 and rep.one_step["left_set"] == 0
        ok = verify_polytope(cs.H, shrink * cs.h, cs.K, cs.P_f, 0.3, 0.3, samples=2000)
        assert ok.certified


@pytest.mark.parametrize("center", [(0.3, 0.3), (0.25, -0.5), (0.015, 0.04)])
def test_cached_set_is_certified_for_every_twist_of_its_cell(center):
    """Ingredients are cached per twist cell; they must hold at the exact twist wherever it is
    in the cell (random twists, fresh samples, 10 s of closed loop)."""
    prov = CertifiedTerminalProvider(MPCConfig())
    cs = prov.ingredients(*center).source
    cell = cs.cell
    assert cell.v_lo <= center[0] <= cell.v_hi and cell.w_lo <= center[1] <= cell.w_hi
    rng = np.random.default_rng(11)
    twists = np.column_stack(
        [rng.uniform(cell.v_lo, cell.v_hi, 3), rng.uniform(cell.w_lo, cell.w_hi, 3)]
    )
    for v, w in twists:
        assert prov.ingredients(v, w).source is cs  # the same cached set
        rep = verify_polytope(cs.H, cs.h, cs.K, cs.P_f, v, w, samples=3000, seed=int(1e3 * v))
        assert rep.certified, (v, w, rep.one_step, rep.left_set)
    # The QP's own model (linear) also keeps the set invariant and admissible, with decrease,
    # at those twists (exact checks: vertices and an eigenvalue).
    lin = linear_checks(cs.vertices, twists, cs.K, cs.P_f, cs.H, cs.h, Q, P, VMAX, WMAX, DT)
    assert all(lin.values()), lin


def test_provider_rows_padding_and_activation():
    cfg = MPCConfig()
    prov = CertifiedTerminalProvider(cfg)
    assert prov.n_rows == 64
    ing = prov.ingredients(0.3, 0.3, None)
    cs = ing.source
    assert ing.H.shape == (64, 3) and ing.h.shape == (64,) and not ing.imposed
    assert ing.certified and ing.K.shape == (2, 3)
    builds = prov.cache.stats.builds
    # Far from the set: not imposed; well inside: imposed; rows = set rows + inactive padding.
    far = 3.0 * cs.vertices[0]
    assert not prov.ingredients(0.3, 0.3, far).imposed
    inside = 0.3 * cs.vertices[0]
    on = prov.ingredients(0.3, 0.3, inside)
    assert on.imposed and prov.active and prov.activations == 1
    m = len(cs.h)
    np.testing.assert_array_equal(on.H[:m], cs.H)
    assert np.all(on.H[m:] == 0) and np.all(on.h[m:] == 1)
    # Stays imposed inside 2 X, is dropped beyond it or after a failed solve.
    assert prov.ingredients(0.3, 0.3, 1.5 * cs.vertices[0]).imposed
    prov.solve_failed()
    assert not prov.ingredients(0.3, 0.3, 1.5 * cs.vertices[0]).imposed  # the plan is stale
    assert not prov.ingredients(0.3, 0.3, np.full(3, np.nan)).imposed  # no usable hint
    assert prov.ingredients(0.3, 0.3, 0.2 * cs.vertices[0]).imposed
    assert not prov.ingredients(0.3, 0.3, 2.5 * cs.vertices[0]).imposed
    assert prov.cache.stats.builds == builds  # all lookups, no new construction
    # No set for a stopped reference: inactive rows, finite LQR cost (v_r floored), uncertified.
    stop = prov.ingredients(0.0, 0.0, inside)
    assert not stop.certified and stop.source is None and not stop.imposed
    assert np.all(stop.H == 0) and np.all(np.isfinite(stop.P_f))


def test_scaling_the_plain_invariant_polytope_never_makes_it_invariant():
    """docs/design.md §5's recipe needs a *contractive* polytope: the plain maximal admissible set
    of the linear loop (lam = 1) has vertices mapped onto its boundary, so the O(s^2) terms of the
    exact map push some out at every scale s (the overshoot shrinks only like s). With
    lam = (1 + rho)/2 the margin (1 - lam) s wins once s is small."""
    from qpmpc.model.models import error_step
    from qpmpc.terminal import lqr_law, maximal_admissible_set

    sol = lqr_for_twist(0.3, 0.3, DT, Q, P)
    K, Acl = sol.K, sol.A - sol.B @ sol.K
    rho = max(abs(np.linalg.eigvals(Acl)))
    C = np.vstack([-K, K, np.eye(3), -np.eye(3)])
    far = [10.0, 10.0, np.pi / 2]
    d = np.concatenate([[VMAX - 0.3, WMAX - 0.3, 0.3, WMAX + 0.3], far, far])

    def worst_overshoot(lam, s):
        H, V, _ = maximal_admissible_set(Acl / lam, C, d)
        u, _ = lqr_law(s * V, K, 0.3, 0.3)
        return float(((error_step(s * V, u, 0.3, 0.3, DT) @ H.T).max(axis=1) / s - 1).max())

    plain = [worst_overshoot(1.0, s) for s in (0.1, 0.01, 0.001)]
    assert all(x > 0 for x in plain)  # leaves at every scale ...
    assert plain[2] < plain[0] / 50  # ... by an overshoot proportional to s
    assert worst_overshoot(0.5 * (1 + rho), 0.01) < 0


def test_prepare_reference_builds_ahead_of_the_run():
    from qpmpc import ConstantTwist, TrackingMPC

    cfg = MPCConfig()
    ref = ConstantTwist(0.25, 0.1)
    ctl = TrackingMPC(cfg, ref)
    ctl.terminal.prepare_reference(ref, duration=5.0)
    builds = ctl.terminal.cache.stats.builds
    assert ctl.terminal.cache.lookup(0.25, 0.1) is not None
    for k in range(10):
        ctl.step((-0.05, 0.02, 0.1 * k), 0.1 * k)
    assert ctl.terminal.cache.stats.builds == builds


def test_activation_thresholds_of_the_documented_defaults():
    """The rows are imposed once the hint lies in 0.5 X (the default ``activate_below``) and
    dropped beyond 2 X (``deactivate_above``): at 0.8 X not yet, at 0.4 X yes, at 1.5 X kept
    (hysteresis), beyond 2 X dropped. The gauge of each hint is computed here from the set's
    rows (``max_i H_i p / h_i``), so the test does not rest on the provider's own gauge."""
    prov = CertifiedTerminalProvider(MPCConfig())
    cs = prov.ingredients(0.3, 0.3, None).source
    # a direction of the set and its boundary point: gauge(c * edge) = c
    d = np.array([1.0, -0.5, 0.3])
    edge = d / np.max(cs.H @ d / cs.h)

    def imposed(c):
        p = c * edge
        assert np.max(cs.H @ p / cs.h) == pytest.approx(c, rel=1e-12)
        return prov.ingredients(0.3, 0.3, p).imposed

    assert [imposed(c) for c in (0.8, 0.55, 0.45)] == [False, False, True]
    assert prov.activations == 1
    assert [imposed(c) for c in (0.8, 1.5, 1.95, 2.05)] == [True, True, True, False]
    assert [imposed(c) for c in (1.5, 0.8, 0.4)] == [False, False, True]
    assert prov.activations == 2

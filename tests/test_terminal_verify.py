"""The verifier is independent of the set construction, and its own parts are right.

Its map (RK4 of the error ODE) against the closed-form SE(2) map of :mod:`qpmpc.model.models` and
its
own convergence order; its vertices against Qhull's (the construction's); its sampling against
uniform moments; and a planted bug in the construction's membership tolerance, which the
construction's own checks cannot see, caught by the verifier.
"""

import itertools

import numpy as np
import pytest

from qpmpc.model.models import error_step
from qpmpc.terminal import certify as terminal_certify
from qpmpc.terminal.cache import CertifiedSetCache
from qpmpc.terminal.geometry import polytope_from_rows
from qpmpc.terminal.verify import verify_polytope
from qpmpc.terminal.verify_primitives import (
    error_flow,
    polytope_vertices,
    sample_boundary_radial,
    sample_interior_rejection,
    terminal_law,
)

Q = np.diag([0.5, 0.5, 0.5])
P = np.diag([0.2, 0.2])


def _random_states(n, seed=0):
    rng = np.random.default_rng(seed)
    p = rng.uniform([-0.3, -0.3, -1.0], [0.3, 0.3, 1.0], (n, 3))
    u = np.column_stack([rng.uniform(0, 0.5, n), rng.uniform(-1, 1, n)])
    return p, u


@pytest.mark.parametrize("dt", [0.01, 0.1, 0.25])
@pytest.mark.parametrize("v_r,w_r", [(0.3, 0.3), (0.2, 0.0), (0.02, -0.9)])
def test_rk4_map_matches_the_closed_form_error_map(dt, v_r, w_r):
    """The deviation grows like dt (fixed substep): measured max 4.5e-13 - 6.4e-13 at dt 0.01,
    4.4e-12 - 6.1e-12 at 0.1, 1.1e-11 - 1.5e-11 at 0.25 for |p| <= 0.3, 1 rad; bound 3e-11 per
    0.1 s of flow."""
    p, u = _random_states(5000)
    a, b = error_flow(p, u, v_r, w_r, dt), error_step(p, u, v_r, w_r, dt)
    d = np.abs(a - b)
    d[:, 2] = np.abs(np.mod(a[:, 2] - b[:, 2] + np.pi, 2 * np.pi) - np.pi)
    assert d.max() < 3e-11 * dt / 0.1, d.max()


def test_rk4_map_converges_with_order_four():
    """Independent of :mod:`qpmpc.model.models`: halving the substep divides the error by 2^4 = 16
    (measured 16.0)."""
    p, u = _random_states(2000, seed=1)
    ref = error_flow(p, u, 0.3, 0.3, 0.4, max_step=0.4 / 256)
    e = [np.abs(error_flow(p, u, 0.3, 0.3, 0.4, max_step=0.4 / n) - ref).max() for n in (4, 8)]
    assert 14 < e[0] / e[1] < 18, e


def test_terminal_law_is_design_section_5():
    p, _ = _random_states(100)
    K = np.array([[0.7, 0.1, -0.2], [0.05, 0.9, 1.3]])
    u, ue = terminal_law(p, K, 0.3, -0.2)
    np.testing.assert_allclose(ue, p @ K.T, rtol=0, atol=1e-15)
    np.testing.assert_allclose(u[:, 0], 0.3 * np.cos(p[:, 2]) - ue[:, 0], rtol=0, atol=1e-15)
    np.testing.assert_allclose(u[:, 1], -0.2 - ue[:, 1], rtol=0, atol=1e-15)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_vertex_enumeration_matches_qhull(seed):
    rng = np.random.default_rng(seed)
    rows = np.vstack([np.eye(3), -np.eye(3), rng.normal(size=(20, 3))])
    H, V_qhull = polytope_from_rows(rows)
    V = polytope_vertices(rows, np.ones(len(rows)))
    key = lambda A: np.array(sorted(map(tuple, np.round(A, 7))))  # noqa: E731
    np.testing.assert_allclose(key(V), key(V_qhull), atol=1e-8)


def test_rejection_and_radial_sampling():
    V = np.array(list(itertools.product([-1.0, 1.0], repeat=3)))
    H = np.vstack([np.eye(3), -np.eye(3)])
    h = np.ones(6)
    rng = np.random.default_rng(3)
    X = sample_interior_rejection(H, h, V, 40_000, rng)
    assert len(X) == 40_000 and np.all(np.abs(X) <= 1)
    np.testing.assert_allclose(X.mean(axis=0), 0.0, atol=0.02)  # sd of the mean ~ 0.003
    np.testing.assert_allclose(X.var(axis=0), 1 / 3, atol=0.02)
    B = sample_boundary_radial(H, h, V, 6000, rng)
    np.testing.assert_allclose(np.abs(B).max(axis=1), 1.0, rtol=1e-12)
    face = np.argmax(np.abs(B), axis=1) * 2 + (B[np.arange(len(B)), np.argmax(np.abs(B), 1)] > 0)
    np.testing.assert_allclose(np.bincount(face, minlength=6) / len(B), 1 / 6, atol=0.02)


def test_a_loosened_construction_tolerance_is_caught(monkeypatch):
    """The planted bug: membership tolerance 1e-9 -> 0.05 in the construction's checks. The
    construction then certifies a set that points leave after one sample; the verifier, with its
    own membership test and map, says so."""
    monkeypatch.setattr(terminal_certify, "MEMBERSHIP_RTOL", 0.05)
    cs = CertifiedSetCache(0.1, Q, P, 0.5, 1.0).lookup(0.3, 0.3)
    assert cs is not None  # the construction is fooled
    rep = verify_polytope(cs.H, cs.h, cs.K, cs.P_f, 0.3, 0.3, samples=3000, horizon_s=0.1)
    assert not rep.certified and rep.one_step["left_set"] > 0, rep.one_step


def test_rk4_map_wraps_the_heading_into_minus_pi_pi():
    """The heading is linear in time (exact) and returned in ``(-pi, pi]``: ``-pi`` itself is
    reported as ``+pi``, values past ``+-pi`` come back by one turn."""
    th0 = np.array([np.pi, -np.pi, 3.1, -3.0, 0.5, np.pi - 0.01])
    p = np.column_stack([np.zeros(6), np.zeros(6), th0])
    u = np.column_stack([np.full(6, 0.3), np.array([0.3, 0.3, -0.5, 1.5, 0.3, 0.0])])
    w_r = 0.3
    got = error_flow(p, u, 0.3, w_r, 0.1)[:, 2]
    raw = th0 + (w_r - u[:, 1]) * 0.1  # pi, -pi, 3.18, -3.12, 0.5, pi + 0.02
    want = np.array([np.pi, np.pi, raw[2] - 2 * np.pi, raw[3], 0.5, raw[5] - 2 * np.pi])
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-15)
    assert np.all((got > -np.pi) & (got <= np.pi))


def test_rk4_map_takes_one_substep_when_dt_is_at_most_max_step():
    """``ceil(dt / max_step)`` substeps: at ``dt = max_step`` exactly one classical RK4 step of
    the error ODE, written out here."""
    p, u = _random_states(20, seed=4)
    v_r, w_r, h = 0.3, -0.4, 0.01
    got = error_flow(p, u, v_r, w_r, h, max_step=h)
    for i in range(20):
        v, w = u[i]

        def f(t, z, th0=p[i, 2], v=v, w=w):
            th = th0 + (w_r - w) * t
            return np.array([w * z[1] - v + v_r * np.cos(th), -w * z[0] + v_r * np.sin(th)])

        z = p[i, :2]
        k1 = f(0.0, z)
        k2 = f(h / 2, z + h / 2 * k1)
        k3 = f(h / 2, z + h / 2 * k2)
        k4 = f(h, z + h * k3)
        np.testing.assert_allclose(got[i, :2], z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4), atol=1e-16)
    # Two substeps differ (RK4's local error ~ h^5): the test above can tell them apart.
    two = error_flow(p, u, v_r, w_r, h, max_step=h / 2)
    assert np.abs(two - got).max() > 1e-15


def test_membership_of_batches_with_its_relative_tolerance():
    from qpmpc.terminal.verify_primitives import MEMBER_RTOL, contains

    rng = np.random.default_rng(5)
    H = rng.normal(size=(7, 3))
    h = rng.uniform(0.5, 2.0, 7)
    p = rng.uniform(-1.5, 1.5, (2, 40, 3))  # a batch of batches: shape (..., 3)
    got = contains(p, H, h)
    assert got.shape == (2, 40)
    want = np.array([[all(H @ x <= h + MEMBER_RTOL * h.max()) for x in row] for row in p])
    np.testing.assert_array_equal(got, want)
    assert 0.1 < want.mean() < 0.9
    # On the tolerance edge (relative to max|h|): 0.5 tol past a face is in, 2 tol is out.
    Hb = np.vstack([np.eye(3), -np.eye(3)])
    hb = np.array([1.0, 2.0, 4.0, 1.0, 2.0, 4.0])  # max|h| = 4: tol 4e-9
    for frac, inside in ((0.5, True), (2.0, False)):
        q = np.array([1.0 + frac * MEMBER_RTOL * 4.0, 0.0, 0.0])
        assert bool(contains(q, Hb, hb)) is inside
        assert bool(contains(-q, Hb, hb)) is inside
    assert MEMBER_RTOL == 1e-9


def _rotation(seed):
    q, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    return q


def test_vertices_of_a_simplex_and_of_scaled_octahedra():
    """A tetrahedron has exactly four vertices (the fewest allowed); an octahedron's six
    vertices each solve four triples of rows, merged at any scale (1e-3 to 1e4)."""
    simplex = np.array([[-1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0], [1.0, 1.0, 1.0]])
    V = polytope_vertices(simplex, np.array([0.0, 0.0, 0.0, 1.0]))
    key = lambda A: np.array(sorted(map(tuple, np.round(A, 7))))  # noqa: E731
    np.testing.assert_allclose(key(V), key(np.vstack([np.zeros(3), np.eye(3)])), atol=1e-12)
    R = _rotation(6)
    signs = np.array(list(itertools.product([-1.0, 1.0], repeat=3)))
    for scale in (1e-3, 1.0, 1e4):
        H = signs @ R.T  # faces of the octahedron |R' p|_1 <= scale
        V = polytope_vertices(H, np.full(8, scale))
        want = scale * np.vstack([np.eye(3), -np.eye(3)]) @ R.T
        assert len(V) == 6, (scale, len(V))
        np.testing.assert_allclose(key(V / scale), key(want / scale), atol=1e-9)


@pytest.mark.parametrize(
    "H,h",
    [
        (np.eye(3), np.ones(3)),  # one vertex, unbounded
        (np.vstack([np.eye(3), -np.eye(3)[:1]]), np.ones(4)),  # two vertices, a slab
    ],
)
def test_vertices_of_an_unbounded_polytope_are_refused(H, h):
    msg = r"^the polytope has fewer than four vertices \(degenerate or unbounded\)$"
    with pytest.raises(ValueError, match=msg):
        polytope_vertices(H, h)


def test_sampling_of_a_box_beyond_the_unit_cube():
    """The samplers use the bounding box of ``V`` itself (here [-3, 3]^3, h = 3): uniform
    interior moments, boundary points on the boundary, every face hit equally."""
    V = 3.0 * np.array(list(itertools.product([-1.0, 1.0], repeat=3)))
    H = np.vstack([np.eye(3), -np.eye(3)])
    h = np.full(6, 3.0)
    rng = np.random.default_rng(7)
    X = sample_interior_rejection(H, h, V, 20_000, rng)
    assert len(X) == 20_000 and np.all(np.abs(X) <= 3)
    # sd of the mean sqrt(3 / 20000) ~ 0.012, of the variance ~ 0.05: bounds ~4 sd.
    np.testing.assert_allclose(X.mean(axis=0), 0.0, atol=0.05)
    np.testing.assert_allclose(X.var(axis=0), 3.0, atol=0.2)
    B = sample_boundary_radial(H, h, V, 6000, rng)
    np.testing.assert_allclose(np.abs(B).max(axis=1), 3.0, rtol=1e-12)
    idx = np.argmax(np.abs(B), axis=1)
    face = idx * 2 + (B[np.arange(len(B)), idx] > 0)
    np.testing.assert_allclose(np.bincount(face, minlength=6) / len(B), 1 / 6, atol=0.02)

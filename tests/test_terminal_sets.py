"""Polytope machinery of qpmpc.terminal against independent LP (HiGHS) computations."""

import itertools

import numpy as np
import pytest
from scipy.optimize import linprog

from qpmpc.model.lqr import lqr_for_twist
from qpmpc.terminal import (
    maximal_admissible_set,
    maximal_admissible_set_lp,
    polytope_from_rows,
    polytope_volume,
    sample_boundary,
    sample_polytope,
)

Q = np.diag([0.5, 0.5, 0.5])
P = np.diag([0.2, 0.2])


def _lp_max(c, A, b):
    r = linprog(-c, A_ub=A, b_ub=b, bounds=[(None, None)] * 3, method="highs")
    assert r.status == 0
    return -r.fun


def _problem(v_r=0.3, w_r=0.3, box=(0.1, 0.1, 0.1)):
    sol = lqr_for_twist(v_r, w_r, 0.1, Q, P)
    Acl = sol.A - sol.B @ sol.K
    rho = max(abs(np.linalg.eigvals(Acl)))
    lam = 0.5 * (1 + rho)
    K = sol.K
    C = np.vstack([-K, K, np.eye(3), -np.eye(3)])
    d = np.concatenate([[0.5 - v_r, 1.0 - w_r, v_r, 1.0 + w_r], box, box])
    return Acl, lam, C, d


def test_cube_vertices_and_rows():
    rows = np.vstack([np.eye(3), -np.eye(3), [[0.5, 0.5, 0.0]]])  # last row redundant
    H, V = polytope_from_rows(rows)
    assert len(H) == 6 and len(V) == 8
    np.testing.assert_allclose(np.sort(np.abs(V), axis=0), np.ones((8, 3)))
    assert polytope_volume(V) == pytest.approx(8.0)
    with pytest.raises(ValueError, match="unbounded"):
        polytope_from_rows(np.vstack([np.eye(3), -np.eye(3)[:2]]))


def test_uniform_sampling_of_a_cube():
    V = np.array(list(itertools.product([-1.0, 1.0], repeat=3)))
    rng = np.random.default_rng(0)
    X = sample_polytope(V, 40_000, rng)
    assert np.all(np.abs(X) <= 1.0)
    # Uniform on [-1, 1]^3: mean 0, variance 1/3 (sd of the estimate ~ 0.003).
    np.testing.assert_allclose(X.mean(axis=0), 0.0, atol=0.02)
    np.testing.assert_allclose(X.var(axis=0), 1 / 3, atol=0.02)
    B = sample_boundary(V, 6000, rng)
    np.testing.assert_allclose(np.abs(B).max(axis=1), 1.0)
    # Uniform over the six faces: each face gets ~1/6.
    face = np.argmax(np.abs(B), axis=1) * 2 + (B[np.arange(len(B)), np.argmax(np.abs(B), 1)] > 0)
    np.testing.assert_allclose(np.bincount(face, minlength=6) / len(B), 1 / 6, atol=0.02)


@pytest.mark.parametrize("v_r,w_r,box", [(0.3, 0.3, (0.1, 0.1, 0.1)), (0.2, -0.6, (0.2, 0.1, 0.3))])
def test_maximal_admissible_set_matches_textbook_lp_version(v_r, w_r, box):
    Acl, lam, C, d = _problem(v_r, w_r, box)
    M = Acl / lam
    H, V, k = maximal_admissible_set(M, C, d)
    H_lp, k_lp = maximal_admissible_set_lp(M, C, d)
    assert len(H) <= 64
    # Same polytope: identical irredundant rows (rows are normalized, so compare as sets).
    key = lambda A: np.array(sorted(map(tuple, np.round(A, 8))))  # noqa: E731
    np.testing.assert_allclose(key(H), key(H_lp), atol=1e-7)
    # Every row is irredundant and every vertex is tight on >= 3 rows (LP, HiGHS).
    for i in range(len(H)):
        others = np.delete(H, i, axis=0)
        A = np.vstack([others, H[i]])
        assert _lp_max(H[i], A, np.append(np.ones(len(others)), 2.0)) > 1.0 + 1e-9
    assert np.all((np.abs(V @ H.T - 1.0) < 1e-8).sum(axis=1) >= 3)


def test_maximal_admissible_set_is_contractive_admissible_and_maximal():
    Acl, lam, C, d = _problem()
    H, V, k = maximal_admissible_set(Acl / lam, C, d)
    ones = np.ones(len(H))
    # lam-contractive: max H_i Acl p over the set is <= lam (LP per row).
    for row in H @ Acl:
        assert _lp_max(row, H, ones) <= lam + 1e-9
    # Admissible: the constraint rows hold on the whole set.
    for c, di in zip(C, d, strict=True):
        assert _lp_max(c, H, ones) <= di + 1e-9
    # Maximal: pushed 1 % out of the set, every vertex violates C (Acl/lam)^j p <= d for some j.
    M = Acl / lam
    for v in 1.01 * V:
        x, violated = v.copy(), False
        for _ in range(k + 50):
            if np.any(C @ x > d * (1 + 1e-12)):
                violated = True
                break
            x = M @ x
        assert violated

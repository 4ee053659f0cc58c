"""Certified terminal sets at every sample time from 0.01 s to 0.25 s.

Each set is built from scratch (memory only; a smaller search budget than the default, to keep the
grid affordable: the default is measured on a larger grid by ``bench/bench_terminal_sets.py``
and checked at dt 0.02 and 0.01 by ``test_verify_cli.py``) and checked by the independent verifier
(:mod:`qpmpc.terminal.verify`: its own law, RK4 map, sampling and membership) at its twist and at a
random
twist of its cell: invariance, law inside ``U`` and decrease of ``V_f`` plus stage cost along the
nonlinear sampled map. Then the sets must not vanish as ``dt`` shrinks, and the reason they used
to (rows ~ 1/dt) is shown. v_max 0.5, w_max 1, paper weights.
"""

import numpy as np
import pytest

from qpmpc.model.lqr import lqr_for_twist
from qpmpc.terminal.cache import CertifiedSetCache
from qpmpc.terminal.cell import SetParams
from qpmpc.terminal.geometry import maximal_admissible_set
from qpmpc.terminal.verify import verify_polytope
from qpmpc.terminal.verify_primitives import polytope_vertices

VMAX, WMAX = 0.5, 1.0
Q = np.diag([0.5, 0.5, 0.5])
P = np.diag([0.2, 0.2])
DTS = (0.01, 0.02, 0.05, 0.1, 0.25)
# Spread over 0.02 <= v_r <= 0.9 v_max, |w_r| <= 0.9 w_max (the six of the report included).
TWISTS = (
    (0.3, 0.3),
    (0.35, 0.5),
    (0.2, -0.25),
    (0.1, 0.0),
    (0.45, 0.1),
    (0.05, 0.2),
    (0.02, 0.0),
    (0.45, -0.9),
    (0.02, 0.9),
)


GRID = SetParams(
    search_interior=150,
    search_boundary=150,
    search_evals=30,
    polish_evals=12,
    final_interior=1000,
    final_boundary=800,
)


@pytest.fixture(scope="module")
def sets():
    """``{(dt, twist): CertifiedSet | None}``, one fresh cache per ``dt``."""
    out = {}
    for dt in DTS:
        cache = CertifiedSetCache(dt, Q, P, VMAX, WMAX, params=GRID)
        for tw in TWISTS:
            out[dt, tw] = cache.lookup(*tw)
    return out


@pytest.mark.parametrize("dt", DTS)
@pytest.mark.parametrize("twist", TWISTS)
def test_a_certified_set_exists_and_passes_the_independent_check(sets, dt, twist):
    cs = sets[dt, twist]
    assert cs is not None, f"no certified set at dt={dt} for {twist}"
    assert len(cs.h) <= 64 and cs.cell.contains(*twist)
    c = cs.cell
    rng = np.random.default_rng(round(1e4 * dt) + 7)
    other = (rng.uniform(c.v_lo, c.v_hi), rng.uniform(c.w_lo, c.w_hi))
    for k, (v, w) in enumerate((twist, other)):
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
            samples=800,
            horizon_s=1.0,
            seed=1000 + k,
        )
        assert rep.certified, (dt, (v, w), rep.one_step, rep.left_set, rep.decrease_violations)


@pytest.mark.parametrize("twist", TWISTS)
def test_sets_do_not_vanish_as_dt_shrinks(sets, twist):
    """In physical units, every axis's extent at dt 0.02 is at least half the one at dt 0.1."""
    ratio = sets[0.02, twist].extent / sets[0.1, twist].extent
    assert np.all(ratio >= 0.5), ratio


def _shape_rows(dt, tau, box=0.1, v_r=0.3, w_r=0.3):
    """Rows of the maximal lam-contractive admissible polytope of ``I + tau G`` (``G`` the
    closed loop's generator ``(A_cl - I)/dt``), built here from the LQR, not by the package's
    builder; ``tau = dt`` is the construction used before (Gilbert–Tan on ``A_cl``)."""
    sol = lqr_for_twist(v_r, w_r, dt, Q, P)
    Acl = sol.A - sol.B @ sol.K
    M = np.eye(3) + (tau / dt) * (Acl - np.eye(3))
    rho = max(abs(np.linalg.eigvals(M)))
    lam_tau = 0.5 * (1 + rho)
    C = np.vstack([-sol.K, sol.K, np.eye(3), -np.eye(3)])
    d = np.concatenate([[VMAX - v_r, WMAX - w_r, v_r, WMAX + w_r], [box] * 6])
    H, _, _ = maximal_admissible_set(M / lam_tau, C, d)
    return H, Acl, lam_tau


def test_why_the_old_construction_failed_at_small_dt():
    """Gilbert–Tan on A_cl needs rows ~ 1/dt (consecutive rows C (A_cl/lam)^k differ by O(dt)
    and sample a curved surface), beyond the QP's 64 at dt 0.02; on the Euler map over a fixed
    tau the row count does not depend on dt."""
    old = {dt: len(_shape_rows(dt, dt)[0]) for dt in (0.1, 0.05, 0.02)}
    assert old[0.02] > 64 >= old[0.1]
    assert old[0.02] > 3 * old[0.1]  # ~1/dt (measured 116 vs 29)
    new = [len(_shape_rows(dt, 0.1)[0]) for dt in (0.01, 0.02, 0.05, 0.1)]
    assert max(new) <= 64 and max(new) <= 1.3 * min(new), new


@pytest.mark.parametrize("dt", [0.01, 0.02, 0.05])
def test_the_tau_shape_contracts_under_the_one_step_closed_loop(dt):
    """The convexity argument, checked exactly on vertices (independent vertex enumeration):
    ``max_i H_i A_cl v <= 1 - (dt / tau)(1 - lam_tau)`` for every vertex ``v`` of ``{H p <= 1}``;
    i.e. contraction at a rate per unit time, ``-ln(lam)/dt`` nearly independent of dt."""
    tau = 0.1
    H, Acl, lam_tau = _shape_rows(dt, tau)
    V = polytope_vertices(H, np.ones(len(H)))
    lam = 1 - (dt / tau) * (1 - lam_tau)
    worst = float((V @ Acl.T @ H.T).max())
    assert worst <= lam + 1e-12, (worst, lam)
    assert worst >= 1 - 2 * (1 - lam)  # and not vacuous: the contraction is of that order

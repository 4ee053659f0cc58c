"""The warm start reaches OSQP after the data updates of the same solve, and only that solve.

OSQP scales a warm start with its current data scaling and forms ``z = A x`` with its current
``A``; a matrix update rescales the data, not the iterates. Started at the exact optimum of the
QP being solved, the solve must stay there: the check below fails (30 iterations, solution
off by ~1e-6) when the warm start is handed to OSQP before the matrix update."""

import numpy as np
import pytest

from qpmpc import MPCConfig
from qpmpc.model.discretization import discretize_reference
from qpmpc.mpc.qp import TrackingQP

CFG = MPCConfig.from_terminal("none")
N = CFG.horizon


def _qp() -> TrackingQP:
    return TrackingQP(N, CFG.dt, CFG.Q, CFG.P, settings=CFG.solver)


def _data(seed: int):
    """Stage models of the unicycle at random twists (the project's discretization) and an
    initial error."""
    r = np.random.default_rng(seed)
    A, B = discretize_reference(r.uniform(0.05, 0.45, N), r.uniform(-0.9, 0.9, N), CFG.dt)
    return A, B, r.uniform(-0.2, 0.2, 3)


def _optimum(A, B, p0):
    """The QP's solution to 1e-10 from a fresh solver (independent of the one under test)."""
    ref = _qp()
    ref.set_dynamics(A, B)
    ref.set_initial_error(p0)
    ref.solver.update_settings(eps_abs=1e-10, eps_rel=1e-10)
    ref.set_max_iter(100_000)  # the QP's termination schedule owns the cap
    sol = ref.solve()
    assert sol.status == "solved"
    return sol


@pytest.mark.parametrize("seed", range(4))
def test_a_warm_start_at_the_optimum_survives_a_matrix_update(seed):
    A1, B1, p1 = _data(seed)
    A2, B2, p2 = _data(seed + 100)
    best = _optimum(A2, B2, p2)
    qp = _qp()
    qp.set_dynamics(A1, B1)
    qp.set_initial_error(p1)
    assert qp.solve().status == "solved"
    qp.warm_start(best.x, best.y)  # given before the new data, as the controller does
    qp.set_dynamics(A2, B2)
    qp.set_initial_error(p2)
    sol = qp.solve()
    # Measured: converged at OSQP's first termination check (check_termination iterations:
    # the matrices changed, so no early test) and within 1e-11 with the warm start after the
    # update, against 30 iterations and 6e-7..9e-7 before it.
    assert sol.status == "solved"
    assert sol.iterations == CFG.solver.check_termination
    np.testing.assert_allclose(sol.x, best.x, rtol=0, atol=1e-9)


def test_a_warm_start_is_used_by_one_solve_only_even_one_that_raises():
    A, B, p0 = _data(7)
    best = _optimum(A, B, p0)
    qp = _qp()
    qp.set_dynamics(A, B)
    qp.set_initial_error(p0)
    qp.warm_start(best.x, best.y)
    first = qp.solve()
    np.testing.assert_allclose(first.x, best.x, rtol=0, atol=1e-9)
    # A zero warm start for a solve whose data update raises (injected once): it must not be
    # carried over to the next solve, which then continues from OSQP's own last iterate.
    real = qp.direct.update_vectors

    def fail_once(*args):
        qp.direct.update_vectors = real
        raise RuntimeError("injected")

    qp.direct.update_vectors = fail_once
    qp.warm_start(np.zeros(qp.n), np.zeros(qp.n_con))
    qp.set_initial_error(p0)
    with pytest.raises(RuntimeError, match="injected"):
        qp.solve()
    qp.set_initial_error(p0)
    again = qp.solve()
    # From the optimum: the first termination test, here the early one after first_check
    # iterations (the matrices did not change); from zero it takes ~100 iterations.
    assert again.iterations == CFG.solver.first_check
    np.testing.assert_allclose(again.x, best.x, rtol=0, atol=1e-9)

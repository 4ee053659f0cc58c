"""The fast paths of the controller step (the stage functions called with ``out=`` buffers and
shared trig factors, the shortcuts of the wrap and the clip) against the straightforward
computations: identical floating-point results (bit for bit), identical decisions at the
boundaries.

Straightforward references: the relative pose written out with NumPy (``np.mod`` always),
:func:`~qpmpc.model.stage.log_twist`,
:func:`~qpmpc.model.models.trig_factors`, :func:`~qpmpc.model.discretization.discretize_reference`,
:func:`~qpmpc.model.stage.stage_residual`, and the gate and validation written out with NumPy's
plain reductions.
"""

import math
import warnings

import numpy as np
import pytest

from qpmpc import ConstantTwist, InputError, Lemniscate, MPCConfig, PiecewiseTwist, TrackingMPC
from qpmpc.core.result import FallbackReason
from qpmpc.model.discretization import discretize_reference
from qpmpc.model.measurement import sample_reference
from qpmpc.model.models import trig_factors
from qpmpc.model.stage import StageData, log_twist, reference_motion, stage_residual
from qpmpc.mpc.controller import finite_test_weights
from qpmpc.mpc.linearization import ReferenceLinearization
from qpmpc.mpc.qp import OSQP_SOLVED, QPSolution

N, DT, V_MAX, W_MAX = 20, 0.1, 0.5, 1.0


def straightforward_stage(ref: np.ndarray) -> dict:
    """Stage data composed from plain NumPy and the module's functions without buffers."""
    th, dx, dy = ref[:-1, 2], ref[1:, 0] - ref[:-1, 0], ref[1:, 1] - ref[:-1, 1]
    c, s = np.cos(th), np.sin(th)
    turn = np.mod(ref[1:, 2] - ref[:-1, 2] + np.pi, 2.0 * np.pi) - np.pi
    motion = np.column_stack([c * dx + s * dy, c * dy - s * dx, turn])
    assert np.array_equal(reference_motion(ref), motion)  # the function, without a buffer
    trig = trig_factors(motion[:, 2])
    held = log_twist(motion, DT, trig=trig)
    w = held[:, 1]
    if np.max(np.abs(w)) > W_MAX:
        np.clip(w, -W_MAX, W_MAX, out=w)
        trig = trig_factors(w * DT)
    np.clip(held[:, 0], 0.0, V_MAX, out=held[:, 0])
    cost = ref[:-1, 3:5].copy()
    return dict(motion=motion, held=held, trig=trig, cost_twist=cost, offset=cost - held)


def windows(rng, count: int):
    """Reference windows ``(N+1, 5)``: random smooth paths with tiny, ordinary and fast turns
    (series branch, closed forms, turns clipped to ``w_max``) and backwards steps (``v`` clip)."""
    for k in range(count):
        turn = [1e-4, 0.03, 0.2, 0.15][k % 4] * rng.uniform(0.2, 1.0, N).cumsum()
        step = rng.uniform(-0.01 if k % 5 == 0 else 0.0, 0.06, N)
        th = np.concatenate([[rng.uniform(-3, 3)], rng.uniform(-3, 3) + turn])
        if k % 3 == 0:  # headings wrapped to (-pi, pi]: steps of about 2 pi to unwrap
            th = np.remainder(th + np.pi, 2 * np.pi) - np.pi
        x = np.concatenate([[0.0], np.cumsum(step * np.cos(th[:-1]))]) + rng.normal()
        y = np.concatenate([[0.0], np.cumsum(step * np.sin(th[:-1]))]) + rng.normal()
        yield np.column_stack([x, y, th, rng.uniform(0, V_MAX, N + 1), rng.normal(0, 0.5, N + 1)])


def test_stage_update_is_bitwise_the_composed_plain_functions():
    rng = np.random.default_rng(11)
    stage = StageData(N, DT, V_MAX, W_MAX)
    buf = np.empty((N + 1, 5))  # the controller passes one buffer: cached views must follow it
    branches = set()
    for k, ref in enumerate(windows(rng, 200)):
        if k % 2:
            buf[...] = ref
            ref = buf
        want = straightforward_stage(ref)
        stage.update(ref)
        for name in ("motion", "held", "cost_twist", "offset"):
            assert np.array_equal(getattr(stage, name), want[name]), name
        for a, b in zip(stage.trig, want["trig"], strict=True):
            assert np.array_equal(a, b)
        small = bool(np.any(np.abs(stage.motion[:, 2]) < 1e-2))
        clipped = bool(np.max(np.abs(stage.motion[:, 2] / DT)) > W_MAX)
        backwards = bool(np.any(log_twist(stage.motion, DT)[:, 0] < 0))
        wrapped = bool(np.any(np.abs(np.diff(ref[:, 2])) > np.pi))
        branches.add((small, clipped, backwards, wrapped))
    assert {b[0] for b in branches} == {True, False}  # both trig branches were exercised
    assert {b[1] for b in branches} == {True, False}  # with and without the w clip
    assert True in {b[2] for b in branches}  # the v clip acted
    assert {b[3] for b in branches} == {True, False}  # heading steps needing the wrap or not


def test_reference_linearization_is_bitwise_discretize_reference_plus_stage_residual():
    rng = np.random.default_rng(12)
    P = np.array([[0.2, 0.03], [0.03, 0.3]])
    lin = ReferenceLinearization(N, DT, P)
    stage = StageData(N, DT, V_MAX, W_MAX)
    for ref in windows(rng, 120):
        stage.update(ref)
        mdl = lin.linearize(stage)
        assert mdl.dynamics_changed
        A, B = discretize_reference(stage.held[:, 0], stage.held[:, 1], DT, trig=stage.trig)
        c = stage_residual(stage.motion, stage.held, DT, trig=stage.trig)
        assert np.array_equal(mdl.A, A) and np.array_equal(mdl.B, B)
        assert np.array_equal(mdl.c, c)
        d = stage.cost_twist - stage.held
        assert np.array_equal(mdl.q_du, -2.0 * DT * (d @ P))
        assert mdl.const == DT * float(np.einsum("ni,ni->", d @ P, d))
    # Same stage again: the cached A, B are kept, the residual recomputed the plain way.
    again = lin.linearize(stage)
    assert not again.dynamics_changed and not again.cost_changed
    assert np.array_equal(again.c, stage_residual(stage.motion, lin.held, DT, trig=stage.trig))


def plain_gate(mpc: TrackingMPC, sol: QPSolution):
    """The gate's box and finiteness checks written with plain reductions."""
    s = mpc.config.solver
    if not np.all(np.isfinite(sol.x)):
        return FallbackReason.NON_FINITE
    du = mpc.qp.inputs(sol.x)
    tol = 1e2 * (s.eps_abs + s.eps_rel)
    if np.any(du < mpc._lo - tol) or np.any(du > mpc._hi + tol):
        return FallbackReason.INPUT_BOX
    return None


def test_gate_decides_like_the_plain_checks_at_the_box_edges_and_on_non_finite_entries():
    mpc = TrackingMPC(MPCConfig.from_terminal("none", horizon=N), ConstantTwist(0.3, 0.3))
    mpc.step(np.array([-0.3, -0.3, -0.5]), 0.0)
    x0 = mpc.qp.solve().x
    qp = mpc.qp
    tol = 1e2 * (mpc.config.solver.eps_abs + mpc.config.solver.eps_rel)
    lo_edge, hi_edge = mpc._lo - tol, mpc._hi + tol
    rng = np.random.default_rng(13)
    seen = set()
    for k in range(400):
        x = x0.copy()
        du = qp.inputs(x)
        i, j = rng.integers(N), rng.integers(2)
        edge = lo_edge if k % 2 else hi_edge
        du[i, j] = edge[i, j] + rng.choice([-1, 0, 1]) * math.ulp(edge[i, j]) * rng.integers(3)
        if k % 37 == 0:
            x[rng.integers(x.size)] = [np.nan, np.inf, -np.inf][k % 3]
        if k % 41 == 0:
            x[: qp.nx] = 1e308  # finite entries whose sum overflows
        sol = QPSolution(x, x0[:0], "solved", OSQP_SOLVED, 10, 0.0, 0.0, 0.0)
        want = plain_gate(mpc, sol)
        assert mpc._gate(sol) is want
        seen.add(want)
    assert seen == {None, FallbackReason.INPUT_BOX, FallbackReason.NON_FINITE}


@pytest.mark.parametrize(
    "pose",
    [
        np.array([1e308, 1e308, 0.0]),  # finite, its sum overflows
        [0.1, 0.2, 0.3],
        (1, 2, 3),
        np.array([1, 2, 3]),
        np.array([0.1, 0.2, 0.3], dtype=np.float32),
    ],
)
def test_sample_reference_accepts_what_validation_accepts(pose):
    out = np.empty((N + 1, 5))
    q, t, ref = sample_reference(Lemniscate(), pose, np.float64(1.5), DT, N, out)
    assert q.dtype == np.float64 and q.shape == (3,)
    assert np.array_equal(q, np.asarray(pose, float)) and type(t) is float and t == 1.5
    assert ref is out and np.all(np.isfinite(ref))


@pytest.mark.parametrize(
    "pose", [np.array([np.nan, 0.0, 0.0]), np.array([0.0, np.inf, -np.inf]), np.zeros(4)]
)
def test_sample_reference_rejects_what_validation_rejects(pose):
    with pytest.raises(InputError):
        sample_reference(Lemniscate(), pose, 0.0, DT, N, np.empty((N + 1, 5)))
    with pytest.raises(InputError):
        sample_reference(Lemniscate(), np.zeros(3), math.inf, DT, N, np.empty((N + 1, 5)))


def test_step_results_do_not_share_memory_with_the_controller_or_each_other():
    mpc = TrackingMPC(MPCConfig.from_terminal("none", horizon=N), ConstantTwist(0.3, 0.3))
    r = mpc.step(np.array([-0.3, -0.3, -0.5]), 0.0)
    arrays = [r.u, r.error, r.predicted_states, r.predicted_inputs]
    internal = [mpc.plan.inputs, mpc.plan.states, *mpc.plan.warm, mpc._p0, mpc.stage.held]
    for k, a in enumerate(arrays):
        for b in arrays[k + 1 :] + internal:
            assert not np.shares_memory(a, b)


def test_cache_lookup_finds_the_cells_of_the_per_level_keys():
    from qpmpc.terminal.cache import CertifiedSetCache
    from qpmpc.terminal.store import SUBDIVIDED

    cache = CertifiedSetCache(DT, np.eye(3), np.eye(2), V_MAX, W_MAX)
    rng = np.random.default_rng(14)
    max_level = cache.params.max_level
    for _ in range(2000):
        v, w = float(rng.uniform(1e-3, V_MAX)), float(rng.uniform(-W_MAX, W_MAX) * 0.999)
        found = int(rng.integers(max_level + 1))
        marker = object()
        for level in range(max_level + 1):  # levels above ``found`` subdivided
            entry = SUBDIVIDED if level < found else marker
            cache._cells[cache._key(v, w, level)] = entry
        assert cache.lookup(v, w) is marker
        cache._cells.clear()


def test_skipping_an_unchanged_terminal_update_leaves_the_qp_as_always_updating_does():
    ref = ConstantTwist(0.3, 0.3)
    fast, plain = (TrackingMPC(MPCConfig(horizon=N), ref) for _ in range(2))
    plain_update = plain._update_qp

    def always(p0, ref_window):
        plain._qp_terminal = None  # forces qp.set_terminal every step
        return plain_update(p0, ref_window)

    plain._update_qp = always
    pose_f = pose_p = np.array([-0.3, -0.3, -0.5])
    imposed = set()
    for k in range(80):
        rf, rp = fast.step(pose_f, k * DT), plain.step(pose_p, k * DT)
        assert np.array_equal(rf.u, rp.u) and rf.iterations == rp.iterations
        for name in ("upper", "lower", "hess_x", "Ax", "qvec"):
            assert np.array_equal(getattr(fast.qp, name), getattr(plain.qp, name)), name
        imposed.add(rf.terminal_imposed)
        pose_f = pose_f + DT * np.array(
            [np.cos(pose_f[2]) * rf.u[0], np.sin(pose_f[2]) * rf.u[0], rf.u[1]]
        )
        pose_p = pose_p + DT * np.array(
            [np.cos(pose_p[2]) * rp.u[0], np.sin(pose_p[2]) * rp.u[0], rp.u[1]]
        )
    assert imposed == {True, False}  # the rows were switched on during the run


def test_terminal_entries_made_once_per_set_leave_the_qp_as_made_every_call():
    """``set_terminal(..., key=ingredients)`` (entries memoized per set, canonical, compared by
    identity) against the same calls without the key (made and compared every call): the same
    QP data, commands and iterations at every step of a run whose twist switches between two
    certified cells every 1.2 s (the horizon end sees the switches); some keyed calls are
    dropped and the controllers reset midway, so that keyed, unkeyed and restored entries
    follow one another."""
    ref = PiecewiseTwist([1.2] * 20, [0.3, 0.2] * 10, [0.3, -0.2] * 10)
    fast, plain = (TrackingMPC(MPCConfig(horizon=N), ref) for _ in range(2))
    calls = {"keyed": 0}

    def without_key(qp, every: int):
        real = qp.set_terminal

        def call(*args, key=None, **kw):
            calls["keyed"] += key is not None and every == 0
            drop = every == 0 or calls.setdefault("n", 0) % every == 0
            calls["n"] = calls.get("n", 0) + (every != 0)
            return real(*args, key=None if drop else key, **kw)

        return call

    plain.qp.set_terminal = without_key(plain.qp, 0)
    fast.qp.set_terminal = without_key(fast.qp, 7)
    pose_f = pose_p = np.array([-0.2, 0.2, 0.3])
    changes, last = 0, None
    for k in range(200):
        if k == 100:
            fast.reset()
            plain.reset()
        rf, rp = fast.step(pose_f, k * DT), plain.step(pose_p, k * DT)
        assert np.array_equal(rf.u, rp.u) and rf.iterations == rp.iterations
        for name in ("upper", "lower", "hess_x", "Ax", "qvec"):
            assert np.array_equal(getattr(fast.qp, name), getattr(plain.qp, name)), name
        changes += fast._qp_terminal is not last
        last = fast._qp_terminal
        pose_f = pose_f + DT * np.array(
            [np.cos(pose_f[2]) * rf.u[0], np.sin(pose_f[2]) * rf.u[0], rf.u[1]]
        )
        pose_p = pose_p + DT * np.array(
            [np.cos(pose_p[2]) * rp.u[0], np.sin(pose_p[2]) * rp.u[0], rp.u[1]]
        )
    assert changes > 15  # the terminal data changed often
    assert fast.qp._terminal_data  # the memo was used


@pytest.mark.parametrize("n", [1, 2, 3, 167, 231, 5000])
def test_gate_finite_test_takes_every_entry_at_the_float_limit_without_a_warning(n):
    """The gate's one-call finite test: ``n`` entries at +-DBL_MAX (the worst sum) are finite
    and raise no floating-point warning (a user may turn warnings into errors; the former
    ``np.add.reduce`` test warned "overflow encountered in reduce" here); one nan, +inf or -inf
    among them is caught wherever it sits."""
    big = np.finfo(float).max
    w = finite_test_weights(n)
    rng = np.random.default_rng(n)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for sign in (1.0, -1.0):
            assert math.isfinite(np.dot(np.full(n, sign * big), w))
        x = rng.choice([-big, big], size=n)
        assert math.isfinite(np.dot(x, w))
        for bad in (np.nan, np.inf, -np.inf):
            for i in {0, n // 2, n - 1}:
                y = x.copy()
                y[i] = bad
                assert not math.isfinite(np.dot(y, w))


def test_gate_refuses_nothing_finite_and_warns_nothing_at_the_float_limit():
    mpc = TrackingMPC(MPCConfig.from_terminal("none", horizon=N), ConstantTwist(0.3, 0.3))
    mpc.step(np.array([-0.3, -0.3, -0.5]), 0.0)
    x = mpc.qp.solve().x.copy()
    x[: mpc.qp.nx] = np.finfo(float).max  # finite states, the inputs inside the box
    sol = QPSolution(x, x[:0], "solved", OSQP_SOLVED, 10, 0.0, 0.0, 0.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert mpc._gate(sol) is None
        x[3] = np.nan
        assert mpc._gate(sol) is FallbackReason.NON_FINITE


def test_the_diagonal_per_stage_gives_the_products_of_the_full_matrix():
    """``diagonal_per_stage``: for a diagonal ``P`` the elementwise product with the tiled
    diagonal equals ``d @ P`` bit for bit (the off-diagonal terms are exact zeros); a ``P`` with
    an off-diagonal entry has no diagonal form."""
    from qpmpc.mpc.linearization import diagonal_per_stage

    rng = np.random.default_rng(3)
    d = rng.normal(size=(7, 2))
    P = np.diag([0.2, 0.05])
    tiled = diagonal_per_stage(P, 7)
    assert tiled.shape == (7, 2) and tiled.flags.c_contiguous
    np.testing.assert_array_equal(d * tiled, d @ P)
    assert diagonal_per_stage(np.array([[0.2, 1e-3], [1e-3, 0.05]]), 7) is None

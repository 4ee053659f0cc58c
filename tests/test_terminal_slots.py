"""Terminal slot rows (:mod:`qpmpc.mpc.terminal_slots`): a QP with ``terminal_slots`` rows for a
certified set of more, made exact by cutting planes.

Oracles: the same controller with every row of the set in its QP (``terminal_slots=0``, the QP
before slots) on the same poses; the set's rows evaluated at the plan's terminal state with
plain numpy; the input set ``U``. Closed loops on the circle (``v_r = w_r = 0.3``) with the set
imposed and a kick that pushes the terminal state against it (measured: cut rounds on the kick's
next step). The exactness against an independent solver (Clarabel on the QP with every row,
reachable and unreachable set) is in tests/test_terminal_soft.py; C == Python with cut rounds in
tests/test_codegen_grid.py.
"""

import numpy as np
import pytest

from qpmpc import ConstantTwist, MPCConfig, TrackingMPC
from qpmpc.core.errors import ConfigError

REF = ConstantTwist(0.3, 0.3)
START = np.array([0.05, -0.05, 0.05])
#: Kicks (pose jumps, m, m, rad) after step 30 that make the set bind at step 31 (measured on a
#: fresh set store: 1-6 cut rounds per run, both linearizations, both twist modes, for most).
KICKS = ([0.0, -0.2, -0.25], [0.05, -0.15, -0.25], [-0.05, 0.2, 0.25], [-0.05, 0.15, 0.25])


def _unicycle(pose, u, dt=0.1):
    """Exact unicycle motion over ``dt`` under the constant twist ``u`` (w != 0 here)."""
    v, w = u
    th = pose[2]
    return pose + [
        v / w * (np.sin(th + w * dt) - np.sin(th)),
        -v / w * (np.cos(th + w * dt) - np.cos(th)),
        w * dt,
    ]


def _run(mpc, kick, steps=36, poses=None):
    """Closed loop (or the given ``poses``) with ``kick`` added after step 30: ``(results,
    poses, the set's rows H (r, 3), h (r,) and the slack at each step, None if not imposed)``."""
    pose = np.array(REF.at(np.array([0.0]))[0, :3]) + START
    out, seen, sets = [], [], []
    for k in range(steps):
        if poses is not None:
            pose = poses[k]
        seen.append(pose.copy())
        r = mpc.step(pose, 0.1 * k)
        term = getattr(mpc, "_qp_terminal", None)  # (a generated controller has none)
        rows = None
        if term is not None and r.terminal_imposed and not r.fallback:
            n = term.rows if term.rows is not None else len(term.h)
            rows = (term.H[:n], term.h[:n])
        sets.append(rows)
        out.append(r)
        pose = _unicycle(pose, r.u)
        if k == 30:
            pose = pose + kick
    return out, seen, sets


def _config(**kw):
    return MPCConfig(**{"terminal_twists": "reference", "linearization": "reference", **kw})


@pytest.mark.parametrize("lin", ["reference", "previous"])
def test_every_accepted_step_satisfies_every_row_and_equals_all_rows(lin):
    """Four slots: every accepted step's terminal state satisfies all the set's rows (with its
    slack) within 10x the cut tolerance, the QP has 4 rows, and the commands equal those of the
    QP with every row on the same poses within 1e-3 (both OSQP at eps 1e-5 on steps where the
    set binds and ADMM needs hundreds of iterations: the two QPs' iterates stop at different
    points of the same optimum's eps-neighbourhood, up to 5e-4 where one stops "solved
    inaccurate" at the cap), up to the first fallback of either."""
    rounds, tol = 0, 10 * MPCConfig().solver.terminal_cut_tolerance
    for kick in KICKS:
        slots = TrackingMPC(_config(linearization=lin), REF)
        res, poses, sets = _run(slots, kick)
        full = TrackingMPC(_config(linearization=lin, terminal_slots=0), REF)
        ref, _, _ = _run(full, kick, poses=poses)
        assert slots.qp.m == 4 < full.qp.m
        for r, rows in zip(res, sets, strict=True):
            if rows is not None:
                H, h = rows
                assert float(np.max(H @ r.predicted_states[-1] - h)) - r.slack_max <= tol
        rounds += sum(r.terminal_cut_rounds for r in res)
        for a, b in zip(res, ref, strict=True):
            if a.fallback or b.fallback:
                break  # (from here the two runs' plans, warm starts and activations differ)
            np.testing.assert_allclose(a.u, b.u, atol=1e-3)
    assert rounds >= 1  # the kicks made the set bind where the slots did not hold its rows


def test_rounds_exhausted_keep_a_safe_plan_and_report_the_violation():
    """No cut round allowed (``terminal_cut_rounds=0``): where the set binds the relaxed plan
    stands, flagged ``terminal_cuts_exhausted``; its commands lie in ``U`` and ``slack_max`` is
    the set's largest violation at its terminal state (numpy on the set's rows)."""
    found = 0
    for kick in KICKS:
        mpc = TrackingMPC(_config(terminal_cut_rounds=0), REF)
        res, _, sets = _run(mpc, kick)
        assert all(r.terminal_cut_rounds == 0 for r in res)
        hit = [k for k, r in enumerate(res) if r.terminal_cuts_exhausted]
        found += len(hit)
        _check_exhausted(mpc, res, sets, hit)
    assert found


def _check_exhausted(mpc, res, sets, hit):
    for k in hit:
        r = res[k]
        H, h = sets[k]
        viol = float(np.max(H @ r.predicted_states[-1] - h))
        assert viol > mpc.config.solver.terminal_cut_tolerance
        assert r.slack_max == pytest.approx(viol, rel=1e-9, abs=1e-12)
        u = r.predicted_inputs
        assert np.all(u[:, 0] >= 0) and np.all(u[:, 0] <= mpc.config.v_max)
        assert np.all(np.abs(u[:, 1]) <= mpc.config.w_max)
        assert r.slack_active == (viol > mpc.config.solver.slack_tolerance) and not r.fallback


def test_the_step_budget_counts_the_cut_rounds():
    """``set_step_iteration_budget``: the cut rounds' iterations count in the step's budget
    (a step's iterations never exceed it, cut rounds included)."""
    for kick in KICKS:
        free = TrackingMPC(_config(), REF)
        res, poses, _ = _run(free, kick)
        k = next((k for k, r in enumerate(res) if r.terminal_cut_rounds), None)
        if k is not None:
            break
    assert k is not None
    budget = res[k].iterations - 1  # what the step took with its rounds, less one
    capped = TrackingMPC(_config(), REF)
    capped.set_step_iteration_budget(budget)
    out, _, _ = _run(capped, kick, steps=k + 1, poses=poses)
    assert all(r.iterations <= budget for r in out)
    assert out[k].iterations <= budget < res[k].iterations


def test_slot_options_validated_and_echoed():
    cfg = MPCConfig()
    assert (cfg.terminal_slots, cfg.terminal_cut_rounds) == (4, 4)
    d = cfg.to_dict()
    assert d["terminal_slots"] == 4 and d["terminal_cut_rounds"] == 4
    assert MPCConfig.from_dict({**d, "terminal_slots": 0}).terminal_slots == 0
    for name in ("terminal_slots", "terminal_cut_rounds"):
        for bad in (-1, 2.0, "4", True):
            with pytest.raises(ConfigError, match=name):
                MPCConfig(**{name: bad})


def test_all_rows_reachable_with_zero_slots():
    """``terminal_slots=0``: every row of the largest set in the QP, no slots, no cuts."""
    mpc = TrackingMPC(_config(terminal_slots=0), REF)
    assert mpc.qp.m == mpc.terminal.max_set_rows > 4 and mpc.qp.slots is None


def test_slots_take_the_rows_nearest_the_hint_and_keep_them_while_the_set_stays():
    """On entering a set the slots hold its 4 rows of largest ``H_i p / h_i`` (numpy's sort of
    the gauge rows); the same set again keeps them (no change of the constraint matrix) whatever
    the hint; after the rows were off, entering again takes the new hint's rows."""
    mpc = TrackingMPC(_config(), REF)
    qp = mpc.qp
    cs = mpc.terminal.cache.lookup(0.3, 0.3)
    lay = qp.layout
    rng = np.random.default_rng(3)
    hints = [0.5 * cs.vertices[rng.integers(len(cs.vertices))] for _ in range(2)]

    def top(p):
        return set(np.argsort(cs.H @ p / cs.h)[-4:].tolist())

    assert top(hints[0]) != top(hints[1])
    qp.set_terminal(cs.P_f, cs.H, cs.h, True, None, None, hints[0])
    assert set(qp.slots.rows.tolist()) == top(hints[0])
    np.testing.assert_array_equal(qp.Ax[lay.idx_H], cs.H[qp.slots.rows])
    np.testing.assert_array_equal(qp.upper[lay.rows_term], cs.h[qp.slots.rows])
    qp.push()
    qp.set_terminal(cs.P_f, cs.H, cs.h, True, None, None, hints[1])
    assert set(qp.slots.rows.tolist()) == top(hints[0]) and not qp._dirty_A
    qp.set_terminal(cs.P_f, cs.H, cs.h, False)
    assert qp.slots.H is None and np.all(qp.upper[lay.rows_term] >= 1e30)
    qp.set_terminal(cs.P_f, cs.H, cs.h, True, None, None, hints[1])
    assert set(qp.slots.rows.tolist()) == top(hints[1]) and qp._dirty_A


class _KickedUnicycle:
    """The exact unicycle with ``kick`` added to the pose after the hold that starts at step
    ``at`` (a plant for :func:`qpmpc.simulate`)."""

    name = "kicked"

    def __init__(self, kick, at=30, dt=0.1):
        self.kick, self.t_kick = np.asarray(kick, float), at * dt

    def reset(self, pose0, t0=0.0):
        self.pose = np.array(pose0, float)

    def advance(self, u, t, dt):
        self.pose = _unicycle(self.pose, u, dt)
        if abs(t - self.t_kick) < 1e-9:
            self.pose = self.pose + self.kick
        return self.pose

    def metrics(self, t, dt):
        return {}

    def log(self):
        return {}


def test_a_run_summary_counts_the_cut_rounds_of_its_steps():
    """``simulate``'s ``terminal`` object: ``cut_rounds`` is the sum of the steps' rounds,
    ``steps_cut`` the steps with one, ``steps_cuts_exhausted`` the flagged steps; checked
    against the same run stepped by hand (same controller settings, same plant, deterministic),
    on kicks that make the set bind (with and without rounds allowed)."""
    from qpmpc import simulate

    pose0 = np.array(REF.at(np.array([0.0]))[0, :3]) + START
    seen = {"rounds": 0, "exhausted": 0}
    for rounds in (4, 0):
        for kick in KICKS[:2]:
            run = simulate(
                TrackingMPC(_config(terminal_cut_rounds=rounds), REF),
                pose0=pose0,
                duration=3.6,
                plant=_KickedUnicycle(kick),
            )
            mpc, plant = (
                TrackingMPC(_config(terminal_cut_rounds=rounds), REF),
                _KickedUnicycle(kick),
            )
            plant.reset(pose0)
            res, pose = [], pose0.copy()
            for k in range(36):
                res.append(mpc.step(pose, 0.1 * k))
                pose = plant.advance(res[-1].u, 0.1 * k, 0.1)
            np.testing.assert_array_equal(run.command, [r.u for r in res])  # the same run
            t = run.terminal
            assert t["cut_rounds"] == sum(r.terminal_cut_rounds for r in res)
            assert t["steps_cut"] == sum(r.terminal_cut_rounds > 0 for r in res)
            assert t["steps_cuts_exhausted"] == sum(r.terminal_cuts_exhausted for r in res)
            seen["rounds"] += t["cut_rounds"]
            seen["exhausted"] += t["steps_cuts_exhausted"]
    assert seen["rounds"] > 0 and seen["exhausted"] > 0  # both counts were exercised


def test_the_run_report_names_cut_rounds_only_when_they_ran():
    from qpmpc.run.report import terminal_line

    term = dict(
        mode="lqr", terminal_set=True, steps=36, steps_certified=36, steps_imposed=30,
        steps_slack_active=0, steps_uncertified=0, cells=2, cut_rounds=0, steps_cut=0,
        steps_cuts_exhausted=0,
    )  # fmt: skip
    assert "cut" not in terminal_line(term)
    term.update(cut_rounds=5, steps_cut=2, steps_cuts_exhausted=1)
    assert terminal_line(term).endswith(", 5 cut rounds on 2 steps (1 left violated)")


def test_a_rescued_slot_qp_is_checked_against_every_row_of_the_set():
    """The rescue solver (:class:`qpmpc.mpc.rescue.RescueSolver`) solves the QP with the slot
    rows only: where its optimum violates a row outside the slots (no cut rounds allowed, a kick
    that makes the set bind), it says so as exhausted rounds do, with the set's largest
    violation at its terminal state (numpy on the set's rows); where it does not, it does not."""
    pytest.importorskip("qpsolvers")
    pytest.importorskip("clarabel")
    from qpmpc.mpc.rescue import RescueSolver

    rescue, flagged, clean = RescueSolver("clarabel"), 0, 0
    for kick in KICKS:
        mpc = TrackingMPC(_config(terminal_cut_rounds=0), REF)
        pose = np.array(REF.at(np.array([0.0]))[0, :3]) + START
        for k in range(36):
            r = mpc.step(pose, 0.1 * k)
            term = mpc._qp_terminal
            if r.terminal_imposed and not r.fallback and mpc.qp.slots.H is not None:
                sol = rescue.solve(mpc.qp)  # the QP of this step, as OSQP holds it
                H, h = term.H[: term.rows], term.h[: term.rows]
                viol = float(np.max(H @ mpc.qp.states(sol.x)[-1] - h))
                tol = mpc.config.solver.terminal_cut_tolerance
                assert sol.cuts_exhausted is (viol - mpc.qp.layout.slack_max(sol.x) > tol)
                if sol.cuts_exhausted:
                    assert sol.terminal_violation == pytest.approx(viol, rel=1e-9, abs=1e-12)
                    flagged += 1
                else:
                    clean += 1
            pose = _unicycle(pose, r.u)
            if k == 30:
                pose = pose + kick
    assert flagged and clean

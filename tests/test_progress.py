"""Progress on stderr for the long phases (issue 21): the bar's ETA, the phase messages, and the
progress hooks of the run layer (terminal verification, animation frames, paper cases)."""

import threading
import time

import numpy as np
import pytest

from qpmpc.cli import progress as progress_mod
from qpmpc.cli.progress import Phase, Progress


class _Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_eta_comes_from_the_rate_since_the_first_count(monkeypatch, capsys):
    """The paper's first ETA read 3527 s: a 2.2 s set-up before the first of 1600 steps was
    taken as the time of one step. Now the set-up is not part of the rate."""
    clock = _Clock()
    monkeypatch.setattr(progress_mod.time, "monotonic", clock)
    bar = Progress("paper case1", after=2.0)
    clock.now += 2.2  # terminal sets, first step
    bar(1, 1600)
    assert "eta    ? s" in capsys.readouterr().err  # shown (past 2 s), no rate yet
    assert bar.eta(clock.now, 1, 1600) is None
    clock.now += 6.0  # 100 steps at 0.06 s
    bar(101, 1600)
    assert bar.eta(clock.now, 101, 1600) == pytest.approx(0.06 * 1499)
    err = capsys.readouterr().err
    assert "eta   89.9 s" in err and "3527" not in err
    clock.now += 1.0
    bar(1600, 1600)
    assert "1600/1600 (100%, 9.2 s)" in capsys.readouterr().err  # total time at the end


def test_bar_stays_silent_for_short_phases_and_when_disabled(monkeypatch, capsys):
    clock = _Clock()
    monkeypatch.setattr(progress_mod.time, "monotonic", clock)
    quick, off = Progress("quick"), Progress("off", enabled=False)
    for k in range(1, 11):
        clock.now += 0.1
        quick(k, 10)
        off(k, 10)
    assert capsys.readouterr().err == "" and not quick.shown


def test_detail_is_appended(monkeypatch, capsys):
    clock = _Clock()
    monkeypatch.setattr(progress_mod.time, "monotonic", clock)
    bar = Progress("sets", after=0.0, detail=lambda: "3 cells built, 1 loaded")
    bar(5, 10)
    assert "5/10" in capsys.readouterr().err.splitlines()[-1]
    clock.now += 1.0
    bar(10, 10)
    assert capsys.readouterr().err.rstrip().endswith("3 cells built, 1 loaded")


def test_phase_speaks_only_when_it_lasts(capsys):
    with Phase("quick phase", after=30.0) as quick:
        pass
    assert not quick.shown and capsys.readouterr().err == ""
    release = threading.Event()
    with Phase("slow phase", after=0.01) as slow:
        deadline = time.monotonic() + 30.0  # the timer thread announces it; wait for it
        while not slow.shown and time.monotonic() < deadline:
            release.wait(0.01)
    err = capsys.readouterr().err
    assert slow.shown and err.startswith("slow phase ...\n") and "slow phase: done in" in err


def test_verification_reports_every_simulated_sample():
    from qpmpc import verify_terminal

    calls = []
    rep = verify_terminal(
        "paper", 0.3, 0.3, samples=50, horizon_s=1.0, progress=lambda k, n: calls.append((k, n))
    )
    assert calls == [(k, 10) for k in range(1, 11)]
    assert rep.samples > 50


def test_animation_reports_every_frame(tmp_path):
    pytest.importorskip("matplotlib")
    pytest.importorskip("PIL")
    from qpmpc import ConstantTwist, MPCConfig, TrackingMPC, simulate
    from qpmpc.run.animate import animate_run

    ref = ConstantTwist(0.3, 0.3)
    mpc = TrackingMPC(MPCConfig.from_terminal("none", horizon=5), ref)
    res = simulate(mpc, ref, (-0.1, 0.1, 0.0), 0.5)
    calls = []
    animate_run(res, tmp_path / "a.gif", max_frames=4, progress=lambda i, n: calls.append((i, n)))
    assert calls == [(1, 4), (2, 4), (3, 4), (4, 4)]
    assert (tmp_path / "a.gif").stat().st_size > 0


def test_prepare_terminal_sets_counts_cells(capsys, tmp_path):
    from qpmpc import ConstantTwist, MPCConfig, TerminalSetStore, TrackingMPC
    from qpmpc.cli.progress import prepare_terminal_sets

    ref = ConstantTwist(0.21, -0.17)  # one cell, in a store of its own: built here
    store = TerminalSetStore(tmp_path / "sets")
    mpc = TrackingMPC(MPCConfig(), ref, prepare_terminal=False)
    mpc.terminal.use_store(store)
    prepare_terminal_sets(mpc, ref, enabled=True, after=0.0)
    first = capsys.readouterr().err.strip().splitlines()[-1]
    assert "1/1 (100%" in first and first.endswith("1 cells built, 0 loaded"), first
    again = TrackingMPC(MPCConfig(), ref, prepare_terminal=False)
    again.terminal.use_store(store)
    prepare_terminal_sets(again, ref, enabled=True, after=0.0)  # in memory now: none built
    second = capsys.readouterr().err.strip().splitlines()[-1]
    assert second.endswith("0 cells built, 0 loaded"), second
    assert np.isfinite(again.step(np.array([0.0, 0.01, 0.0]), 0.0).u).all()

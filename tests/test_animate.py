"""GIF animations (``--animate``): horizon rollout, body outline, recording, the file, the CLI."""

from __future__ import annotations

import math

import numpy as np
import pytest

from qpmpc import MPCConfig
from qpmpc.run.animate import RecordingController, animate_run, body_outline, rollout
from qpmpc.run.factory import build_controller
from qpmpc.run.scenarios import get_scenario
from qpmpc.run.simulation import simulate

pytest.importorskip("matplotlib")
Image = pytest.importorskip("PIL.Image")


def test_rollout_follows_the_exact_arc():
    v, w, dt, n = 0.3, 0.5, 0.1, 20
    pose0 = np.array([1.0, -2.0, 0.4])
    r = rollout(pose0, np.tile([v, w], (n, 1)), dt)
    t = dt * np.arange(n + 1)
    th = pose0[2] + w * t
    x = pose0[0] + v / w * (np.sin(th) - math.sin(pose0[2]))
    y = pose0[1] - v / w * (np.cos(th) - math.cos(pose0[2]))
    np.testing.assert_allclose(r, np.stack([x, y, th], axis=1), atol=1e-12)


def test_body_outline_points_along_the_heading():
    o = body_outline(np.array([1.0, 2.0, math.pi / 2]), size=(0.5, 0.3))
    np.testing.assert_allclose(o[0], o[-1])
    nose = o[np.argmax(o[:, 1])]
    np.testing.assert_allclose(nose, [1.0, 2.25], atol=1e-12)
    assert np.ptp(o[:, 0]) == pytest.approx(0.3)


@pytest.mark.parametrize("name", ["mpc", "lqr-law"])
def test_recorded_run_becomes_a_gif(tmp_path, name):
    s = get_scenario("circle")
    ref = s.reference()
    ctl = RecordingController(build_controller(name, MPCConfig(**s.config), ref, {}))
    res = simulate(ctl, ref, s.pose0, 2.0)
    assert len(ctl.predictions) == res.steps
    if name == "mpc":
        assert all(p is not None and p.shape == (ctl.config.horizon, 2) for p in ctl.predictions)
        # the first predicted input is the applied command
        np.testing.assert_allclose(ctl.predictions[0][0], res.command[0], atol=1e-9)
    path = ctl.animate(res, tmp_path / "run.gif", max_frames=8)
    with Image.open(path) as im:
        assert im.format == "GIF" and im.n_frames == 8


def test_animate_without_predictions(tmp_path):
    s = get_scenario("circle")
    ref = s.reference()
    res = simulate(build_controller("mpc", MPCConfig(**s.config), ref, {}), ref, s.pose0, 1.0)
    with Image.open(animate_run(res, tmp_path / "a.gif", max_frames=50)) as im:
        assert im.n_frames == res.steps + 1


def test_cli_animate(tmp_path, capsys):
    from qpmpc.cli.main import main

    out = tmp_path / "c.gif"
    args = ["simulate", "--scenario", "circle", "--duration", "1", "--no-progress"]
    assert main([*args, "--animate", str(out)]) == 0
    assert out.stat().st_size > 0
    assert main([*args, "--animate", str(tmp_path / "c.mp4")]) == 2
    assert ".gif" in capsys.readouterr().err

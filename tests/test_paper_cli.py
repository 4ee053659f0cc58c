"""``qpmpc paper``: both cases through the cascade, the two figures and the JSON (short runs)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from qpmpc.cli.main import main
from qpmpc.run.paper_figures import PaperSettings, run_paper_case

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def paper_out(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    rc = main(["paper", "--out", str(out), "--duration", "6", "--no-progress"])
    assert rc == 0
    return out


def test_writes_figures_and_json(paper_out):
    for name in ("figure2_trajectories.png", "figure3_controls.png"):
        data = (paper_out / name).read_bytes()
        assert data.startswith(PNG) and len(data) > 10_000
    doc = json.loads((paper_out / "paper.json").read_text())
    assert set(doc["cases"]) == {"case1", "case2"}
    cfg = doc["config"]
    assert cfg["Q"] == np.diag([0.5] * 3).tolist() and cfg["P"] == np.diag([0.2] * 2).tolist()
    assert cfg["k1"] == 2.0 and cfg["k2"] == 1.0
    for case, w_r in (("case1", 0.0), ("case2", 0.04)):
        d = doc["cases"][case]
        ref = np.array(d["reference"])
        np.testing.assert_allclose(ref[:, 3], 0.015)
        np.testing.assert_allclose(ref[:, 4], w_r)
        np.testing.assert_allclose(ref[0, :3], [0.0, 0.0, np.pi / 3])
        assert d["plant"] == "dynamic"
        assert d["dynamic_plant"]["disturbance"] == {
            "kind": "sin",
            "amplitude": [2.0, 0.5],
            "omega": 0.1,
            "phase": 0.0,
        }
        assert len(d["velocity"]) == d["steps"] + 1 and len(d["torque"]) == d["steps"]
        assert "max_velocity_tracking_error" in d["metrics"]
        assert "kinematic_metrics" in d
    assert "robot_start" in doc["choices"] and "duration" in doc["choices"]


def test_cascade_follows_the_kinematic_run_in_the_paper_case():
    # A terminal choice that never falls back here, so the runs differ only by the plant.
    s = PaperSettings(duration=20.0, terminal="lqr-cost")
    dyn = run_paper_case("case2", s, "dynamic")
    kin = run_paper_case("case2", s, "kinematic")
    gap = np.hypot(*(dyn.pose[:, :2] - kin.pose[:, :2]).T)
    # Slow reference (1.5 cm/s): the inner loop's start from rest costs < 1 cm (measured ~7 mm).
    assert gap.max() < 0.015
    assert dyn.metrics["max_input_violation"] == 0.0


@pytest.mark.parametrize(
    "argv, msg",
    [
        (["--inner-rate", "333"], "whole multiple"),
        (["--terminal", "bogus"], "--terminal must be one of"),
        (["--duration", "-1"], "--duration"),
        (["--inner", "pid"], "invalid choice"),
    ],
)
def test_bad_arguments_exit_2(tmp_path, argv, msg, capsys):
    rc = main(["paper", "--out", str(tmp_path / "o"), "--no-progress", *argv])
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert msg in err and len(err.splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_out_must_be_a_directory(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["paper", "--out", str(f), "--no-progress"]) == 2
    assert "must be a directory" in capsys.readouterr().err

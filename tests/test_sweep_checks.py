"""A campaign is checked before its first run (reference files, plants' packages, the output
directory: one line, exit 2, nothing run); the robustness axes of issue 19 (friction, mass,
reference point, recalibrate) and the code revision in the summary."""

from __future__ import annotations

import json
import re

import pytest

from qpmpc.core.errors import ConfigError
from qpmpc.run.sweep import run_campaign
from qpmpc.run.sweep_checks import check_campaign, code_revision
from qpmpc.run.sweep_config import expand_runs, load_config, parse_config
from qpmpc.run.sweep_run import _plant, execute_run


def _write(path, doc) -> str:
    path.write_text(json.dumps(doc))
    return str(path)


def test_a_missing_reference_file_stops_the_campaign_before_any_run(tmp_path, capsys):
    from qpmpc.cli.main import main

    conf = _write(
        tmp_path / "c.json", {"duration": 2.0, "axes": {"reference": ["circle", "gone.csv"]}}
    )
    out = tmp_path / "out"
    with pytest.raises(ConfigError, match="no such file .*gone.csv"):
        run_campaign(load_config(conf), out, workers=0)
    assert not out.exists()
    assert main(["sweep", "--config", conf, "--out", str(out), "--workers", "0"]) == 2
    err = capsys.readouterr().err
    assert "gone.csv" in err and err.count("\n") == 1
    assert not out.exists()


def test_a_bad_reference_file_and_a_bad_output_are_refused_up_front(tmp_path):
    (tmp_path / "bad.csv").write_text("t,x,y\n0,0,0\n")
    cfg = load_config(_write(tmp_path / "c.json", {"axes": {"reference": ["bad.csv"]}}))
    with pytest.raises(ConfigError, match="axes.reference: .*bad.csv"):
        check_campaign(cfg, tmp_path / "out")
    ok = parse_config({"axes": {"reference": ["circle"]}})
    (tmp_path / "file").write_text("")
    with pytest.raises(ConfigError, match="cannot write there"):
        check_campaign(ok, tmp_path / "file" / "out")
    with pytest.raises(ConfigError, match="neither a scenario"):
        check_campaign(parse_config({"axes": {"reference": ["moon"]}}), tmp_path / "o")
    # a directory holding another campaign is refused before anything runs
    other = tmp_path / "other"
    other.mkdir()
    (other / "campaign.json").write_text(json.dumps({"digest": "0" * 16}))
    with pytest.raises(ConfigError, match="holds another campaign"):
        check_campaign(ok, other)


@pytest.mark.parametrize(
    ("doc", "match"),
    [
        ({"axes": {"friction": [0.0]}}, "friction must be > 0"),
        ({"axes": {"mass_scale": [-1.5]}}, "mass_scale"),
        ({"axes": {"reference_point": ["middle"]}}, "reference_point must be one of"),
        ({"recalibrate": "yes"}, "recalibrate must be true or false"),
    ],
)
def test_bad_robustness_axes_raise(doc, match):
    with pytest.raises(ConfigError, match=match):
        parse_config(doc)


def test_the_new_axes_expand_and_leave_old_digests_alone():
    old = {"name": "x", "axes": {"noise": [0.0, 0.01]}}
    assert parse_config(old).digest() == parse_config({**old, "recalibrate": False}).digest()
    assert parse_config(old).digest() != parse_config({**old, "recalibrate": True}).digest()
    runs = expand_runs(parse_config({"axes": {"friction": [1.0, 0.5], "mass_scale": [1.5]}}))
    assert [(r["friction"], r["mass_scale"], r["reference_point"]) for r in runs] == [
        (1.0, 1.5, "base"),
        (0.5, 1.5, "base"),
    ]


def test_mass_scale_changes_the_dynamic_robot_not_its_inner_model():
    spec = expand_runs(parse_config({"axes": {"plant": ["dynamic"], "mass_scale": [1.5]}}))[0]
    plant = _plant(spec)
    assert plant.params.m_r == pytest.approx(15.0) and plant.params.I_wy == pytest.approx(0.00375)
    assert plant.inner.nominal.m_v == pytest.approx(13.0)  # the default robot's Mbar[0, 0]
    rows = [execute_run(dict(spec, mass_scale=s), 3.0, 0.05, 5)["row"] for s in (1.0, 1.5)]
    assert rows[0]["error"] == rows[1]["error"] == ""
    assert rows[0]["cost"] != rows[1]["cost"]
    assert "base_cross_track_max" in rows[0] and "settled_rms_position_error" in rows[0]


def test_the_summary_records_the_code_revision(tmp_path):
    rev = code_revision()
    assert set(rev) == {"version", "commit", "dirty"}
    if rev["commit"] is not None:  # inside a git checkout
        assert re.fullmatch(r"[0-9a-f]{40}", rev["commit"]) and isinstance(rev["dirty"], bool)
    cfg = parse_config({"duration": 1.0, "axes": {"noise": [0.0]}})
    res = run_campaign(cfg, tmp_path / "o", workers=0, plots=False)
    assert res.summary["code"]["version"] == rev["version"]
    assert res.summary["code"]["commit"] == rev["commit"]


def test_a_husky_row_runs_in_the_changed_world():
    pytest.importorskip("pybullet")
    doc = {"axes": {"plant": ["bullet"], "friction": [0.5], "mass_scale": [1.5]}}
    spec = expand_runs(parse_config(doc))[0]
    plant = _plant(spec)
    try:
        assert (plant.friction, plant.mass_scale, plant.recalibrate) == (0.5, 1.5, False)
        assert plant.reference_point == "base" and plant.actuation == "velocity"
    finally:
        plant.close()
    row = execute_run(spec, 2.0, 0.05, 5)["row"]
    assert row["error"] == ""
    assert row["friction"] == 0.5 and row["base_cross_track_max"] >= 0.0
    assert "torque_limit_fraction" in row


def test_a_bullet_torque_row_builds_the_torque_driven_husky_with_the_row_s_model_error():
    pytest.importorskip("pybullet")
    axes = {
        "plant": ["bullet-torque"],
        "model_error": [0.7],
        "friction": [0.5],
        "disturbance": [0.5],
    }
    spec = expand_runs(parse_config({"axes": axes}))[0]
    plant = _plant(spec)
    try:
        assert plant.actuation == "torque" and plant.friction == 0.5
        assert tuple(plant.model_error) == (0.7, 0.7)
        # the axis scales the Husky's documented disturbance (9.0 N, 2.3 N m) on both parts
        assert plant.disturbance == (9.0 * 0.5, 2.3 * 0.5)
    finally:
        plant.close()

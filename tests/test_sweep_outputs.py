"""What a campaign writes and reads back (:mod:`qpmpc.run.sweep`), on hand-made rows and logs:
the resume log (torn lines, foreign ids), plain JSON values, the results table, the heat-map
axes, the summary's rates and quantiles against plain-Python recomputations, and the terminal
text. No run is simulated here (the campaigns themselves are in ``test_sweep.py``)."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from qpmpc.run.sweep import (
    _cell,
    _Log,
    _plain,
    _quantiles,
    columns,
    heatmap_axes,
    read_log,
    summarize,
    summary_text,
    write_table,
)
from qpmpc.run.sweep_config import AXES, DEFAULTS, parse_config
from qpmpc.run.sweep_run import METRIC_KEYS


def _rec(rid: int, **row) -> dict:
    return {"row": {"run_id": rid, **row}, "wall_s": 0.5 + rid, "terminal_builds": rid % 2}


def test_read_log_keeps_finished_runs_of_this_campaign_and_skips_the_rest(tmp_path):
    path = tmp_path / "runs.jsonl"
    assert read_log(path, 3) == {}  # no log yet
    lines = [
        json.dumps(_rec(2, cost=2.0)),
        '{"row": {"run_id": 1, "cost"',  # torn by an interruption
        json.dumps({"wall_s": 1.0}),  # no row
        json.dumps({"row": {"cost": 1.0}}),  # no id
        json.dumps({"row": {"run_id": "x"}}),  # not a number
        json.dumps({"row": None}),
        json.dumps(_rec(3, cost=3.0)),  # beyond this campaign's 3 runs
        json.dumps(_rec(-1, cost=-1.0)),
        json.dumps(_rec(0, cost=0.0)),
        json.dumps(_rec(2, cost=2.5)),  # a later record of the same run wins
    ]
    path.write_text("\n".join(lines) + "\n")
    done = read_log(path, 3)
    assert sorted(done) == [0, 2]
    assert done[0]["row"]["cost"] == 0.0 and done[2]["row"]["cost"] == 2.5


def test_the_log_appends_plain_json_and_mends_a_torn_last_line(tmp_path):
    path = tmp_path / "runs.jsonl"
    path.write_text(json.dumps(_rec(0, cost=1.0)) + "\n" + '{"row": {"run_')  # torn
    log = _Log(path)
    back = log.write(
        {
            "row": {
                "run_id": np.int64(1),
                "cost": np.float64(0.25),
                "bad": float("nan"),
                "ok": np.bool_(True),
                "pair": (np.float32(0.5), math.inf),
                "name": "x",
            },
            "wall_s": 2.0,
            "terminal_builds": 3,
            "ignored": "not logged",
        }
    )
    log.close()
    expected = {
        "row": {
            "run_id": 1,
            "cost": 0.25,
            "bad": None,
            "ok": True,
            "pair": [0.5, None],
            "name": "x",
        },
        "wall_s": 2.0,
        "terminal_builds": 3,
    }
    assert back == expected
    assert type(back["row"]["run_id"]) is int and type(back["row"]["ok"]) is bool
    lines = path.read_text().split("\n")
    assert lines[1] == '{"row": {"run_' and json.loads(lines[2]) == expected and lines[3] == ""
    assert sorted(read_log(path, 5)) == [0, 1]
    # a log ending in a newline gets no empty line
    path2 = tmp_path / "two.jsonl"
    path2.write_text(json.dumps(_rec(0)) + "\n")
    log = _Log(path2)
    log.write(_rec(1))
    log.close()
    assert path2.read_text().count("\n") == 2 and "\n\n" not in path2.read_text()


def test_plain_values():
    assert _plain(np.float64(1.5)) == 1.5 and type(_plain(np.float64(1.5))) is float
    assert _plain(-math.inf) is None and _plain(np.float32("nan")) is None
    assert _plain(np.int32(-4)) == -4 and type(_plain(np.int32(-4))) is int
    assert _plain(np.bool_(False)) is False
    assert _plain([np.int64(2), (np.float64(0.5),)]) == [2, [0.5]]
    assert _plain("text") == "text" and _plain(None) is None and _plain(7) == 7


def test_the_results_table_holds_every_row_at_full_precision(tmp_path):
    rows = [
        {
            "run_id": 0,
            "seed": 11,
            **DEFAULTS,
            "success": True,
            "cost": 0.1 + 0.2,
            "max_slip": 0.125,
            "error": "",
        },
        {
            "run_id": 1,
            "seed": 12,
            **DEFAULTS,
            "start_distance": 0.3,
            "success": False,
            "cost": float("nan"),
            "base_cross_track_max": 2.0,
            "error": "boom",
        },
    ]
    cols = columns(rows)
    assert cols == [
        "run_id",
        "seed",
        *AXES,
        "success",
        *METRIC_KEYS,
        "base_cross_track_max",
        "max_slip",
        "error",
    ]
    path = write_table(rows, tmp_path / "results.csv")
    with open(path, newline="") as f:
        table = list(csv.reader(f))
    assert table[0] == cols and len(table) == 3
    got = [dict(zip(cols, r, strict=True)) for r in table[1:]]
    assert float(got[0]["cost"]) == 0.1 + 0.2  # repr: every digit
    assert got[0]["success"] == "true" and got[1]["success"] == "false"
    assert got[0]["start_distance"] == "" and got[1]["start_distance"] == "0.3"  # None: empty
    assert got[1]["cost"] == "" and got[0]["base_cross_track_max"] == ""  # NaN, missing
    assert got[1]["error"] == "boom" and got[0]["max_slip"] == "0.125"
    assert got[0]["seed"] == "11" and got[1]["reference"] == "circle"
    assert [_cell(x) for x in (None, True, False, 1.5, math.inf, 3, "a")] == [
        "",
        "true",
        "false",
        "1.5",
        "",
        "3",
        "a",
    ]


def test_heatmap_axes_are_the_configured_or_the_first_two_varied():
    both = {"noise": [0.0, 0.01], "model_error": [0.7, 1.3], "plant": ["kinematic", "dynamic"]}
    assert heatmap_axes(parse_config({"axes": both})) == ("noise", "model_error")
    cfg = parse_config({"heatmap": ["plant", "noise"], "axes": both})
    assert heatmap_axes(cfg) == ("plant", "noise")
    assert heatmap_axes(parse_config({"axes": {"noise": [0.0, 0.01]}})) is None
    assert heatmap_axes(parse_config({})) is None


def test_quantiles_ignore_missing_and_non_finite_values():
    vals = [3.0, None, 1.0, math.nan, 2.0, math.inf, 10.0]
    kept = sorted([3.0, 1.0, 2.0, 10.0])
    # the median and the 90th percentile by linear interpolation between order statistics
    pos = 0.9 * (len(kept) - 1)
    p90 = kept[int(pos)] + (pos - int(pos)) * (kept[int(pos) + 1] - kept[int(pos)])
    assert _quantiles(vals) == {"median": 2.5, "p90": pytest.approx(p90, rel=1e-15), "max": 10.0}
    assert _quantiles([None, math.nan]) == {"median": None, "p90": None, "max": None}
    assert _quantiles([]) == {"median": None, "p90": None, "max": None}


def test_the_summary_counts_rates_by_group_and_axis():
    cfg = parse_config(
        {
            "name": "s",
            "success_bound": 0.2,
            "max_fallbacks": 3,
            "axes": {
                "noise": [0.0, 0.01],
                "plant": ["kinematic", "dynamic"],
                "controller": ["mpc"],
            },
        }
    )
    spec = [
        ("kinematic", 0.0, True, ""),
        ("kinematic", 0.01, False, ""),
        ("dynamic", 0.0, True, ""),
        ("dynamic", 0.01, False, "solver died"),
    ]
    rows = []
    for i, (plant, noise, ok, err) in enumerate(spec):
        rows.append(
            {
                "run_id": i,
                "controller": "mpc",
                "plant": plant,
                "noise": noise,
                "success": ok,
                "error": err,
                "cost": 1.0 + i,
                "final_position_error": 0.01 * (i + 1),
                "rms_position_error_settled": None if i == 3 else 0.1 * i,
            }
        )
    records = [_rec(i) for i in range(4)]
    s = summarize(cfg, rows, records)
    assert (s["name"], s["digest"], s["runs"]) == ("s", cfg.digest(), 4)
    assert (s["success_bound"], s["max_fallbacks"]) == (0.2, 3)
    o = s["overall"]
    assert (o["runs"], o["success_rate"], o["errors"]) == (4, 0.5, 1)
    assert o["cost"] == {"median": 2.5, "p90": pytest.approx(3.7), "max": 4.0}
    assert o["final_position_error"]["max"] == 0.04
    assert o["rms_position_error_settled"]["max"] == pytest.approx(0.2)  # the None left out
    assert list(s["by_controller_plant"]) == ["mpc / dynamic", "mpc / kinematic"]
    dyn = s["by_controller_plant"]["mpc / dynamic"]
    assert (dyn["runs"], dyn["success_rate"], dyn["errors"]) == (2, 0.5, 1)
    assert dyn["cost"]["median"] == 3.5
    kin = s["by_controller_plant"]["mpc / kinematic"]
    assert (kin["runs"], kin["errors"], kin["final_position_error"]["max"]) == (2, 0, 0.02)
    # per varied axis: the success rate of each value (the one-value controller axis: none)
    assert s["success_rate_by_axis"] == {
        "noise": {"0.0": 1.0, "0.01": 0.0},
        "plant": {"dynamic": 0.5, "kinematic": 0.5},
    }
    assert list(s["success_rate_by_axis"]["plant"]) == ["dynamic", "kinematic"]
    assert s["run_wall_s"] == {"median": 2.0, "p90": pytest.approx(3.2), "max": 3.5}
    assert s["terminal_builds"] == 2 and isinstance(s["terminal_builds"], int)
    assert summarize(cfg, rows, [{"wall_s": 1.0}])["terminal_builds"] == 0
    assert set(s["code"]) == {"version", "commit", "dirty"}
    assert summarize(cfg, [], [])["overall"]["success_rate"] is None

    text = summary_text(s)
    assert text.split("\n") == [
        "  campaign s: 4 runs, success rate 50 %",
        f"    {'mpc / dynamic':<32} success  50.0 %  median final error 3.50 cm  runs 2",
        f"    {'mpc / kinematic':<32} success  50.0 %  median final error 1.50 cm  runs 2",
    ]
    s["by_controller_plant"]["mpc / dynamic"]["final_position_error"]["median"] = None
    assert "median final error n/a  runs 2" in summary_text(s)

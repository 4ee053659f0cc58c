"""Robustness campaigns: configuration, run expansion, serial vs Dask (loopback LocalCluster),
resume after an interruption, outputs and the CLI."""

from __future__ import annotations

import csv
import json
import math
import sys

import numpy as np
import pytest

from qpmpc import MPCConfig
from qpmpc.core.errors import ConfigError, QpmpcError
from qpmpc.run.factory import build_controller
from qpmpc.run.scenarios import get_scenario
from qpmpc.run.simulation import simulate
from qpmpc.run.sweep import import_distributed, read_log, run_campaign
from qpmpc.run.sweep_config import expand_runs, load_config, parse_config
from qpmpc.run.sweep_plots import success_grid
from qpmpc.run.sweep_run import execute_run

try:
    import distributed

    HAVE_DASK = True
except ImportError:
    distributed = None
    HAVE_DASK = False
needs_dask = pytest.mark.skipif(not HAVE_DASK, reason="needs dask.distributed (qpmpc[sweep])")

SMALL = {
    "name": "small",
    "seed": 3,
    "duration": 4.0,
    "success_bound": 0.3,
    "heatmap": ["model_error", "noise"],
    "axes": {
        "reference": ["circle"],
        "plant": ["kinematic", "dynamic"],
        "model_error": [0.7, 1.3],
        "noise": [0.0, 0.02],
    },
}  # 8 runs


def _table(path) -> list[list[str]]:
    with open(path, newline="") as f:
        return list(csv.reader(f))


def test_toml_and_json_give_the_same_campaign(tmp_path):
    toml = tmp_path / "c.toml"
    toml.write_text(
        'name = "small"\nseed = 3\nduration = 4.0\nsuccess_bound = 0.3\n'
        'heatmap = ["model_error", "noise"]\n[axes]\nreference = ["circle"]\n'
        'plant = ["kinematic", "dynamic"]\nmodel_error = [0.7, 1.3]\nnoise = [0.0, 0.02]\n'
    )
    js = tmp_path / "c.json"
    js.write_text(json.dumps(SMALL))
    a, b = load_config(toml), load_config(js)
    assert a == b and a.digest() == b.digest()
    runs = expand_runs(a)
    assert len(runs) == 8 and [r["run_id"] for r in runs] == list(range(8))
    assert {(r["plant"], r["model_error"], r["noise"]) for r in runs} == {
        (p, m, n) for p in ("kinematic", "dynamic") for m in (0.7, 1.3) for n in (0.0, 0.02)
    }
    assert len({r["seed"] for r in runs}) == 8
    assert all(r["controller"] == "mpc" and r["terminal"] == "lqr" for r in runs)


def test_random_mode_is_seeded_and_in_range():
    axes = {"model_error": {"low": 0.7, "high": 1.3}, "plant": ["kinematic", "dynamic"]}
    doc = {"mode": "random", "samples": 50, "seed": 7, "axes": axes}
    a, b = expand_runs(parse_config(doc)), expand_runs(parse_config(doc))
    assert a == b
    me = np.array([r["model_error"] for r in a])
    assert me.min() >= 0.7 and me.max() <= 1.3 and me.std() > 0.1
    assert {r["plant"] for r in a} == {"kinematic", "dynamic"}
    doc["seed"] = 8
    assert expand_runs(parse_config(doc)) != a


@pytest.mark.parametrize(
    ("doc", "match"),
    [
        ({"axes": {"plant": ["tank"]}}, "unknown plant"),
        ({"axes": {"wind": [1]}}, "unknown axes"),
        ({"bogus": 1}, "unknown campaign keys"),
        ({"mode": "sobol"}, "mode must be"),
        ({"axes": {"noise": [-0.1]}}, "noise"),
        ({"axes": {"noise": {"low": 0, "high": 1}}}, "random"),
        ({"heatmap": ["noise", "noise"]}, "heatmap"),
        ({"duration": 0}, "duration"),
    ],
)
def test_bad_campaigns_raise(doc, match):
    with pytest.raises(ConfigError, match=match):
        parse_config(doc)


def _metrics_by_hand(res, cfg) -> dict:
    """The row's metrics of a run recomputed here from its poses, commands and reference (one
    sample at a time, plain floats; shares no code with ``compute_metrics``)."""
    Q, P = np.asarray(cfg.Q, float), np.asarray(cfg.P, float)
    pos, cost, viol, last = [], 0.0, 0.0, None
    for k in range(res.steps + 1):
        x, y, th = res.pose[k]
        xr, yr, thr, vr, wr = res.reference[k]
        dx, dy = xr - x, yr - y
        e = np.array(
            [
                math.cos(th) * dx + math.sin(th) * dy,
                -math.sin(th) * dx + math.cos(th) * dy,
                math.atan2(math.sin(thr - th), math.cos(thr - th)),
            ]
        )
        pos.append(math.hypot(e[0], e[1]))
        last = e
        if k < res.steps:
            v, w = res.command[k]
            ue = np.array([vr * math.cos(e[2]) - v, wr - w])
            cost += res.dt * (e @ Q @ e + ue @ P @ ue)
            viol = max(viol, -v, v - cfg.v_max, abs(w) - cfg.w_max)
    settled = pos[int(round(min(5.0, 0.5 * res.steps * res.dt) / res.dt)) :]
    return {
        "cost": cost,
        "rms_position_error": math.sqrt(sum(p * p for p in pos) / len(pos)),
        "rms_position_error_settled": math.sqrt(sum(p * p for p in settled) / len(settled)),
        "max_position_error": max(pos),
        "final_position_error": pos[-1],
        "final_heading_error": abs(last[2]),
        "max_input_violation": viol,
        "fallbacks": int(np.count_nonzero(res.fallback)),
    }


def test_a_run_row_matches_a_direct_simulation():
    """The row of a run equals the metrics recomputed by hand from a direct simulation of the
    same scenario (not through ``compute_metrics``, which both would share)."""
    spec = expand_runs(parse_config({"duration": 8.0, "axes": {"disturbance": [0.0]}}))[0]
    row = execute_run(spec, 8.0, 0.05, 5)["row"]
    s = get_scenario("circle")
    cfg = MPCConfig.from_terminal("lqr", **s.config)
    ref = s.reference()
    res = simulate(build_controller("mpc", cfg, ref, {}), ref, s.pose0, 8.0)
    want = _metrics_by_hand(res, cfg)
    for key, value in want.items():
        # rounding of a 80-step sum in another order: 1e-12 relative
        assert row[key] == pytest.approx(value, rel=1e-12, abs=1e-15), key
    assert want["final_position_error"] < want["max_position_error"]  # it converged
    assert row["success"] == (want["final_position_error"] < 0.05)
    assert row["error"] == ""


@needs_dask
def test_dask_campaign_equals_serial(tmp_path):
    cfg = parse_config(SMALL)
    serial = run_campaign(cfg, tmp_path / "serial", workers=0, plots=False)
    dask = run_campaign(cfg, tmp_path / "dask", workers=2, processes=False, plots=False)
    assert serial.executed == dask.executed == 8
    assert _table(serial.paths["results"]) == _table(dask.paths["results"])
    assert [r["run_id"] for r in dask.rows] == list(range(8))
    # noise changed the runs, model error changed the dynamic runs only
    rows = {(r["plant"], r["model_error"], r["noise"]): r for r in serial.rows}
    assert rows[("kinematic", 0.7, 0.0)]["cost"] == rows[("kinematic", 1.3, 0.0)]["cost"]
    assert rows[("dynamic", 0.7, 0.0)]["cost"] != rows[("dynamic", 1.3, 0.0)]["cost"]
    assert rows[("dynamic", 0.7, 0.0)]["cost"] != rows[("dynamic", 0.7, 0.02)]["cost"]


@needs_dask
def test_resumed_campaign_equals_uninterrupted(tmp_path):
    cfg = parse_config(SMALL)
    full = run_campaign(cfg, tmp_path / "full", workers=0)
    part = run_campaign(cfg, tmp_path / "part", workers=2, processes=False, stop_after=3)
    assert part.executed == 3 and "results" not in part.paths
    log = tmp_path / "part" / "runs.jsonl"
    with log.open("a") as f:
        f.write('{"row": {"run_id": 5, "cost"')  # a line torn by the interruption
    assert len(read_log(log, 8)) == 3
    resumed = run_campaign(cfg, tmp_path / "part", workers=0)
    assert resumed.executed == 5
    assert _table(resumed.paths["results"]) == _table(full.paths["results"])
    assert resumed.summary["overall"] == full.summary["overall"]
    assert (tmp_path / "part" / "heatmap.png").stat().st_size > 0
    again = run_campaign(cfg, tmp_path / "part", workers=0)
    assert again.executed == 0
    other = parse_config({**SMALL, "seed": 4})
    with pytest.raises(ConfigError, match="another campaign"):
        run_campaign(other, tmp_path / "part", workers=0)


@needs_dask
def test_campaign_on_an_existing_scheduler(tmp_path):
    cfg = parse_config({**SMALL, "axes": {"plant": ["kinematic"], "noise": [0.0, 0.01]}})
    serial = run_campaign(cfg, tmp_path / "serial", workers=0, plots=False)
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None
    ) as cluster:
        res = run_campaign(cfg, tmp_path / "sched", scheduler=cluster.scheduler_address)
    assert res.executed == 2
    assert _table(res.paths["results"]) == _table(serial.paths["results"])


def test_unknown_controller_is_refused_before_running(tmp_path):
    cfg = parse_config({"axes": {"controller": ["mpc", "telepathy"]}})
    with pytest.raises(ConfigError, match="unknown controller 'telepathy'"):
        run_campaign(cfg, tmp_path / "x", workers=0)
    assert not (tmp_path / "x").exists()


def test_success_grid_counts():
    rows = [
        {"a": 1.0, "b": "x", "success": True},
        {"a": 1.0, "b": "x", "success": False},
        {"a": 2.0, "b": "x", "success": True},
        {"a": 2.0, "b": "y", "success": False},
    ]
    xl, yl, rate, cnt = success_grid(rows, ("a", "b"))
    assert xl == ["1", "2"] and yl == ["x", "y"]
    np.testing.assert_array_equal(cnt, [[2, 1], [0, 1]])
    assert rate[0, 0] == 0.5 and rate[0, 1] == 1.0 and rate[1, 1] == 0.0
    assert np.isnan(rate[1, 0])


def test_cli_sweep(tmp_path, capsys):
    from qpmpc.cli.main import main

    conf = tmp_path / "c.json"
    conf.write_text(json.dumps({**SMALL, "axes": {"plant": ["kinematic"], "noise": [0.0, 0.01]}}))
    out = tmp_path / "out"
    rc = main(
        [
            "sweep",
            "--config",
            str(conf),
            "--out",
            str(out),
            "--workers",
            "0",
            "--no-progress",
            "--no-plots",
        ]
    )
    assert rc == 0
    text = capsys.readouterr().out
    assert "2 runs executed" in text and "success" in text
    summary = json.loads((out / "summary.json").read_text())
    assert summary["runs"] == 2
    assert len(_table(out / "results.csv")) == 3
    bad = tmp_path / "bad.json"
    bad.write_text('{"axes": {"plant": ["tank"]}}')
    assert main(["sweep", "--config", str(bad), "--out", str(out), "--workers", "0"]) == 2
    assert "unknown plant" in capsys.readouterr().err
    assert main(["sweep", "--config", str(tmp_path / "nope.toml"), "--out", str(out)]) == 2


def test_missing_dask_says_how_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)
    with pytest.raises(QpmpcError, match=r"pip install 'qpmpc\[sweep\]'"):
        import_distributed()


def test_csv_reference_and_start_offset(tmp_path):
    from qpmpc import SampledReference
    from qpmpc.run.sweep_run import _reference, _start

    t = np.arange(0.0, 6.0, 0.05)
    SampledReference.from_twists(t, 0.2 + 0 * t, 0.1 + 0 * t, (1.0, 2.0, 0.5)).to_csv(
        tmp_path / "ref.csv"
    )
    conf = tmp_path / "c.json"
    conf.write_text(
        json.dumps(
            {"axes": {"reference": ["ref.csv"], "start_distance": [0.3], "start_heading": [0.2]}}
        )
    )
    spec = expand_runs(load_config(conf))[0]
    assert spec["reference"] == str(tmp_path / "ref.csv")
    ref, _, pose0, dur, t0 = _reference(spec)
    x, y, th = _start(spec, ref, pose0, t0)
    # 0.3 m to the left of (1, 2) heading 0.5 rad, heading offset by 0.2 rad
    assert (x, y) == pytest.approx((1.0 - 0.3 * math.sin(0.5), 2.0 + 0.3 * math.cos(0.5)))
    assert th == pytest.approx(0.7)
    row = execute_run(spec, 3.0, 0.05, 5)["row"]
    assert row["error"] == "" and row["max_position_error"] >= 0.29


def _quick(**axes):
    """A cheap campaign: kinematic plant, 1 s runs."""
    axes = {"reference": ["circle"], "plant": ["kinematic"], **axes}
    return parse_config({"name": "quick", "seed": 5, "duration": 1.0, "axes": axes})


def test_rows_are_in_run_order_whatever_order_the_log_holds(tmp_path):
    """Workers finish in any order: a resumed campaign whose runs.jsonl holds its finished runs
    shuffled writes the same table as an uninterrupted one, rows by run id."""
    import random

    cfg = _quick(noise=[0.0, 0.01, 0.02], start_distance=[0.0, 0.1])  # 6 runs
    full = run_campaign(cfg, tmp_path / "full", workers=0, plots=False)
    part = tmp_path / "part"
    run_campaign(cfg, part, workers=0, plots=False, stop_after=1)  # the campaign's files
    lines = (tmp_path / "full" / "runs.jsonl").read_text().splitlines()
    kept = [lines[i] for i in (4, 1, 5, 2)]  # runs 0 and 3 not finished, the others shuffled
    random.Random(0).shuffle(kept)
    (part / "runs.jsonl").write_text("\n".join(kept) + "\n")
    resumed = run_campaign(cfg, part, workers=0, plots=False)
    assert resumed.executed == 2
    assert [r["run_id"] for r in resumed.rows] == list(range(6))
    assert _table(resumed.paths["results"]) == _table(full.paths["results"])
    assert resumed.summary["overall"] == full.summary["overall"]


def test_terminal_builds_count_the_sets_built(tmp_path, monkeypatch):
    """``terminal_builds`` is the number of certified-set cells the runs built: every build is
    one file in an empty store, a later run with the same twist shares the set (0), a fresh
    process with the store full builds none, and with the store off it builds them again."""
    import qpmpc.terminal.cache as tc

    cache = tmp_path / "cache"
    monkeypatch.setenv("QPMPC_CACHE_DIR", str(cache))
    monkeypatch.delenv("QPMPC_TERMINAL_CACHE", raising=False)
    monkeypatch.setattr(tc, "_SHARED", {})  # a fresh process
    cfg = _quick(noise=[0.0, 0.01])
    first = run_campaign(cfg, tmp_path / "a", workers=0, plots=False)
    files = list(cache.rglob("*.npz"))
    assert len(files) >= 1 and first.summary["terminal_builds"] == len(files)
    per_run = [json.loads(ln)["terminal_builds"] for ln in (tmp_path / "a" / "runs.jsonl").open()]
    assert per_run == [len(files), 0]
    monkeypatch.setattr(tc, "_SHARED", {})
    assert run_campaign(cfg, tmp_path / "b", workers=0, plots=False).summary["terminal_builds"] == 0
    monkeypatch.setenv("QPMPC_TERMINAL_CACHE", "off")
    monkeypatch.setattr(tc, "_SHARED", {})
    off = run_campaign(cfg, tmp_path / "c", workers=0, plots=False)
    assert off.summary["terminal_builds"] == len(files)

"""The campaign file format (:mod:`qpmpc.run.sweep_config`): every refusal with its whole
message, the edges of each numeric setting, CSV paths, the digest, the varied axes and the
expansion into runs (grid order against nested loops, random draws, per-run seeds). No run
is simulated here (the campaigns themselves are in ``test_sweep.py``)."""

from __future__ import annotations

import hashlib
import json
import math
import re

import pytest

from qpmpc.core.errors import ConfigError
from qpmpc.run.sweep import _prepare_dir
from qpmpc.run.sweep_checks import check_campaign
from qpmpc.run.sweep_config import (
    AXES,
    DEFAULTS,
    CampaignConfig,
    expand_runs,
    load_config,
    parse_config,
)


@pytest.mark.parametrize(
    ("doc", "message"),
    [
        ([1, 2], "a campaign file must hold a table of settings"),
        ({"bogus": 1, "alpha": 2}, "unknown campaign keys: alpha, bogus"),
        ({"mode": "sobol"}, "mode must be one of grid, random, got 'sobol'"),
        ({"axes": [1]}, "axes must be a table of axis = [values]"),
        (
            {"axes": {"wind": [1], "rain": [2]}},
            "unknown axes: rain, wind; known: " + ", ".join(AXES),
        ),
        (
            {"axes": {"noise": {"low": 0, "high": 1}}},
            "axes.noise: a {low, high} range needs mode = 'random' and a numeric axis",
        ),
        (
            {"mode": "random", "axes": {"plant": {"low": 0, "high": 1}}},
            "axes.plant: a {low, high} range needs mode = 'random' and a numeric axis",
        ),
        (
            {"mode": "random", "axes": {"noise": {"low": 0, "high": 1, "mid": 0.5}}},
            "axes.noise: a {low, high} range needs mode = 'random' and a numeric axis",
        ),
        (
            {"mode": "random", "axes": {"noise": {"low": 0.2, "high": 0.1}}},
            "axes.noise: high must be >= low",
        ),
        ({"axes": {"noise": []}}, "axes.noise must list at least one value"),
        ({"axes": {"noise": ["a"]}}, "axes.noise must be a number, got 'a'"),
        ({"axes": {"noise": [True]}}, "axes.noise must be a number, got True"),
        ({"axes": {"noise": [-0.1]}}, "axes.noise must be a finite number >= 0, got -0.1"),
        (
            {"axes": {"start_heading": [math.inf]}},
            "axes.start_heading must be a finite number, got inf",
        ),
        ({"axes": {"friction": [0.0]}}, "axes.friction must be > 0, got 0.0"),
        ({"axes": {"mass_scale": [0]}}, "axes.mass_scale must be > 0, got 0"),
        ({"axes": {"plant": [""]}}, "axes.plant values must be non-empty strings, got ''"),
        ({"axes": {"controller": [3]}}, "axes.controller values must be non-empty strings, got 3"),
        (
            {"axes": {"plant": ["tank"]}},
            "axes.plant: unknown plant 'tank'; choose from kinematic, dynamic, bullet, "
            "bullet-torque",
        ),
        (
            {"axes": {"reference_point": ["middle"]}},
            "axes.reference_point must be one of base, tracked, got 'middle'",
        ),
        ({"heatmap": "noise"}, "heatmap must name two different axes of " + ", ".join(AXES)),
        ({"heatmap": ["noise"]}, "heatmap must name two different axes of " + ", ".join(AXES)),
        (
            {"heatmap": ["noise", "wind"]},
            "heatmap must name two different axes of " + ", ".join(AXES),
        ),
        (
            {"heatmap": ["noise", "noise"]},
            "heatmap must name two different axes of " + ", ".join(AXES),
        ),
        ({"recalibrate": 1}, "recalibrate must be true or false, got 1"),
        ({"seed": -1}, "seed must be a finite number >= 0, got -1"),
        ({"seed": 1.5}, "seed must be an integer, got 1.5"),
        ({"samples": 0}, "samples must be a finite number >= 1, got 0"),
        ({"duration": 0}, "duration must be a finite number >= 1e-09, got 0"),
        ({"duration": math.nan}, "duration must be a finite number >= 1e-09, got nan"),
        ({"success_bound": -1e-12}, "success_bound must be a finite number >= 0, got -1e-12"),
        ({"max_fallbacks": 2.5}, "max_fallbacks must be an integer, got 2.5"),
        ({"max_fallbacks": -1}, "max_fallbacks must be a finite number >= 0, got -1"),
    ],
)
def test_every_refusal_names_its_setting_in_full(doc, message):
    with pytest.raises(ConfigError, match=f"^{re.escape(message)}$"):
        parse_config(doc)


def test_the_edges_of_each_setting_are_accepted():
    cfg = parse_config(
        {
            "seed": 0,
            "samples": 1,
            "duration": 1e-9,
            "success_bound": 0,
            "max_fallbacks": 0,
            "axes": {
                "noise": [0],
                "start_distance": [None, 0.0],
                "start_heading": [-3.0],
                "friction": [1e-12],
                "disturbance": 0.5,  # a scalar is a one-value axis
            },
        }
    )
    assert (cfg.seed, cfg.samples, cfg.duration, cfg.success_bound, cfg.max_fallbacks) == (
        0,
        1,
        1e-9,
        0.0,
        0,
    )
    assert type(cfg.seed) is int and type(cfg.samples) is int and type(cfg.max_fallbacks) is int
    assert cfg.axes["noise"] == [0.0] and type(cfg.axes["noise"][0]) is float
    assert cfg.axes["start_distance"] == [None, 0.0]
    assert cfg.axes["start_heading"] == [-3.0] and cfg.axes["friction"] == [1e-12]
    assert cfg.axes["disturbance"] == [0.5]
    # integers given as floats are integers; a range with low == high is one value
    assert parse_config({"seed": 4.0, "samples": 3.0}).seed == 4
    r = parse_config({"mode": "random", "axes": {"noise": {"low": 0.1, "high": 0.1}}})
    assert r.axes == {"noise": {"low": 0.1, "high": 0.1}}
    assert parse_config({"axes": {"reference_point": ["tracked"]}}).axes["reference_point"] == [
        "tracked"
    ]


def test_the_defaults_of_a_campaign():
    cfg = parse_config({})
    assert cfg == CampaignConfig()
    assert (cfg.name, cfg.mode, cfg.seed, cfg.samples, cfg.duration) == (
        "campaign",
        "grid",
        0,
        10,
        None,
    )
    assert (cfg.success_bound, cfg.max_fallbacks, cfg.heatmap, cfg.axes, cfg.recalibrate) == (
        0.05,
        5,
        None,
        {},
        False,
    )
    assert parse_config({"name": 7}).name == "7"
    h = parse_config({"heatmap": ["noise", "model_error"], "recalibrate": True})
    assert h.heatmap == ("noise", "model_error") and h.recalibrate is True


def test_csv_references_are_resolved_against_the_file_s_directory(tmp_path):
    doc = {"axes": {"reference": ["circle", "paths/a.csv", str(tmp_path / "abs.csv")]}}
    cfg = parse_config(doc, tmp_path / "sub")
    assert cfg.axes["reference"] == [
        "circle",
        str((tmp_path / "sub" / "paths" / "a.csv").resolve()),
        str((tmp_path / "abs.csv").resolve()),
    ]
    assert parse_config(doc).axes["reference"] == doc["axes"]["reference"]  # no base: as given


def test_load_config_reads_toml_and_json_and_refuses_the_rest(tmp_path):
    (tmp_path / "a.TOML").write_text('seed = 2\n[axes]\nreference = ["r.csv"]\n')
    (tmp_path / "b.Json").write_text(json.dumps({"seed": 2, "axes": {"reference": ["r.csv"]}}))
    a, b = load_config(tmp_path / "a.TOML"), load_config(str(tmp_path / "b.Json"))
    assert a == b and a.axes["reference"] == [str((tmp_path / "r.csv").resolve())]
    gone = tmp_path / "gone.json"
    msg = f"cannot read the campaign file {str(gone)!r}: No such file or directory"
    with pytest.raises(ConfigError, match=f"^{re.escape(msg)}$"):
        load_config(gone)
    (tmp_path / "c.yaml").write_text("seed: 1\n")
    with pytest.raises(
        ConfigError,
        match=re.escape(
            f"the campaign file must end in .toml or .json, got {str(tmp_path / 'c.yaml')!r}"
        ),
    ):
        load_config(tmp_path / "c.yaml")
    (tmp_path / "d.toml").write_text("seed = = 1\n")
    with pytest.raises(
        ConfigError, match=f"^{re.escape(str(tmp_path / 'd.toml'))}: invalid TOML: "
    ):
        load_config(tmp_path / "d.toml")
    (tmp_path / "e.json").write_text("{seed: 1}")
    with pytest.raises(
        ConfigError, match=f"^{re.escape(str(tmp_path / 'e.json'))}: invalid JSON: "
    ):
        load_config(tmp_path / "e.json")


def test_to_dict_and_digest_cover_every_field():
    base = parse_config({"heatmap": ["noise", "model_error"], "axes": {"noise": [0.0, 0.01]}})
    d = base.to_dict()
    assert d["heatmap"] == ["noise", "model_error"] and "recalibrate" not in d
    assert parse_config({}).to_dict()["heatmap"] is None
    assert parse_config({"recalibrate": True}).to_dict()["recalibrate"] is True
    assert re.fullmatch(r"[0-9a-f]{16}", base.digest())
    assert parse_config(json.loads(json.dumps(d))).digest() == base.digest()  # a round trip
    changed = [
        {"name": "other"},
        {"mode": "random"},
        {"seed": 1},
        {"samples": 11},
        {"duration": 3.0},
        {"success_bound": 0.06},
        {"max_fallbacks": 6},
        {"heatmap": ["model_error", "noise"]},
        {"axes": {"noise": [0.0, 0.02]}},
        {"recalibrate": True},
    ]
    doc = {"heatmap": ["noise", "model_error"], "axes": {"noise": [0.0, 0.01]}}
    digests = {parse_config({**doc, **c}).digest() for c in changed}
    assert len(digests) == len(changed) and base.digest() not in digests


def test_varied_names_the_axes_with_more_than_one_value():
    cfg = parse_config(
        {
            "mode": "random",
            "axes": {
                "noise": {"low": 0.0, "high": 0.0},
                "plant": ["dynamic"],
                "model_error": [0.7, 1.3],
                "controller": "mpc",
            },
        }
    )
    assert cfg.varied() == ["noise", "model_error"]
    assert parse_config({}).varied() == []


def test_grid_runs_are_the_nested_loops_in_axis_order_with_defaults_filled():
    axes = {
        "noise": [0.0, 0.01],
        "plant": ["kinematic", "dynamic", "bullet"],
        "model_error": [0.7, 1.3],
    }
    runs = expand_runs(parse_config({"seed": 5, "axes": axes}))
    expected = []
    for n in axes["noise"]:
        for p in axes["plant"]:
            for m in axes["model_error"]:
                expected.append((n, p, m))
    assert [(r["noise"], r["plant"], r["model_error"]) for r in runs] == expected
    assert [r["run_id"] for r in runs] == list(range(12))
    for r in runs:
        assert set(r) == set(AXES) | {"run_id", "seed"}
        assert all(r[k] == DEFAULTS[k] for k in AXES if k not in axes)
    (only,) = expand_runs(parse_config({}))  # no axis: one run of the defaults
    assert only == dict(
        DEFAULTS, run_id=0, seed=expand_runs(parse_config({"axes": {"noise": [0.0]}}))[0]["seed"]
    )


def test_a_run_s_seed_depends_only_on_the_campaign_seed_and_its_id():
    a = expand_runs(parse_config({"seed": 5, "axes": {"noise": [0.0, 0.01, 0.02]}}))
    b = expand_runs(parse_config({"seed": 5, "axes": {"plant": ["kinematic", "dynamic"] * 2}}))
    c = expand_runs(parse_config({"seed": 6, "axes": {"noise": [0.0, 0.01, 0.02]}}))
    assert [r["seed"] for r in a] == [r["seed"] for r in b[:3]]
    assert len({r["seed"] for r in a + b + c}) == 3 + 1 + 3
    assert all(isinstance(r["seed"], int) and 0 <= r["seed"] < 2**32 for r in a + c)


def test_random_runs_draw_each_axis_within_its_values():
    doc = {
        "mode": "random",
        "seed": 2,
        "samples": 400,
        "axes": {
            "model_error": {"low": 0.5, "high": 1.5},
            "plant": ["kinematic", "dynamic", "bullet"],
            "start_heading": {"low": -1.0, "high": -0.5},
        },
    }
    runs = expand_runs(parse_config(doc))
    assert [r["run_id"] for r in runs] == list(range(400))
    me = [r["model_error"] for r in runs]
    sh = [r["start_heading"] for r in runs]
    assert all(0.5 <= x <= 1.5 for x in me) and all(-1.0 <= x <= -0.5 for x in sh)
    assert all(type(x) is float for x in me)
    # uniform: the mean within 4 standard errors (std of U(0.5, 1.5) = 1/sqrt(12))
    assert abs(sum(me) / 400 - 1.0) < 4 / math.sqrt(12 * 400)
    counts = {p: sum(r["plant"] == p for r in runs) for p in doc["axes"]["plant"]}
    assert all(abs(c - 400 / 3) < 4 * math.sqrt(400 * (1 / 3) * (2 / 3)) for c in counts.values())
    assert all(r["noise"] == DEFAULTS["noise"] for r in runs)
    # the first runs of a longer campaign are the shorter campaign's runs
    fewer = expand_runs(parse_config({**doc, "samples": 10}))
    assert fewer == runs[:10]
    # each axis's draws are not another axis's in disguise
    assert len({(r["plant"], r["model_error"] > 1.0) for r in runs}) == 6


def test_axes_in_another_order_are_another_campaign(tmp_path):
    """The order of the axes orders the grid (and the random draws), so it decides which run an
    id is: two files listing the same axes in another order must not share a campaign directory
    (a resume would take the first file's rows for the second's runs). Axes in the order of
    ``AXES`` keep the digest they had before the order counted (sorted keys, no order entry)."""
    a = parse_config({"axes": {"plant": ["kinematic", "dynamic"], "noise": [0.0, 0.01]}})
    b = parse_config({"axes": {"noise": [0.0, 0.01], "plant": ["kinematic", "dynamic"]}})
    assert [r["plant"] for r in expand_runs(a)] != [r["plant"] for r in expand_runs(b)]
    assert a.digest() != b.digest()
    blob = json.dumps(a.to_dict(), sort_keys=True).encode()
    assert a.digest() == hashlib.sha256(blob).hexdigest()[:16]
    _prepare_dir(a, tmp_path / "out")
    with pytest.raises(ConfigError, match="holds another campaign"):
        check_campaign(b, tmp_path / "out")
    check_campaign(a, tmp_path / "out")  # the same campaign resumes

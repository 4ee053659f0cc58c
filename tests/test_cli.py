"""The qpmpc command line: outputs, the JSON contract, exit code 2 on bad input."""

import json
import subprocess
import sys

import numpy as np
import pytest

from qpmpc import ConstantTwist
from qpmpc.cli.main import main
from qpmpc.core.config import DEFAULT_LINEARIZATION

JSON_KEYS = {
    "scenario",
    "reference_file",
    "controller",
    "plant",
    "horizon",
    "dt",
    "steps",
    "v_max",
    "w_max",
    "t",
    "pose",
    "reference",
    "command",
    "error",
    "metrics",
    "timing_us",
}
METRIC_KEYS = {
    "cost",
    "rms_position_error",
    "max_position_error",
    "final_position_error",
    "final_heading_error",
    "max_input_violation",
    "fallbacks",
    "solver_failures",
    "deadline_misses",
}


def test_scenarios_lists_names(capsys):
    assert main(["scenarios"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    names = [ln.split("\t")[0] for ln in lines]
    assert names[:4] == ["paper-line", "paper-circle", "circle", "figure8"]
    assert all("\t" in ln and len(ln.split("\t")[1]) > 10 for ln in lines)


def test_simulate_circle_writes_json_and_plot(tmp_path, capsys):
    out, png = tmp_path / "run.json", tmp_path / "run.png"
    rc = main(
        [
            "simulate",
            "--scenario",
            "circle",
            "--duration",
            "20",
            "--json",
            str(out),
            "--plot",
            str(png),
            "--no-progress",
        ]
    )
    assert rc == 0
    text = capsys.readouterr().out
    assert "final position error" in text and "step time" in text
    doc = json.loads(out.read_text())
    assert JSON_KEYS <= set(doc) and METRIC_KEYS <= set(doc["metrics"])
    K = doc["steps"]
    assert K == 200 and doc["scenario"] == "circle" and doc["reference_file"] is None
    assert np.shape(doc["t"]) == (K,) and np.shape(doc["pose"]) == (K + 1, 3)
    assert np.shape(doc["reference"]) == (K + 1, 5) and np.shape(doc["command"]) == (K, 2)
    assert np.shape(doc["error"]) == (K + 1, 3)
    assert set(doc["timing_us"]["step"]) == {"p50", "p99", "max"}
    assert doc["metrics"]["final_position_error"] < 0.02
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    assert doc["linearization"] == DEFAULT_LINEARIZATION  # the default, echoed


def test_simulate_json_echoes_the_linearization_asked_for(tmp_path):
    """``--linearization`` runs the linearization asked for and says so; the two linearizations
    give different closed loops from the scenario's start."""
    docs = {}
    for lin in ("reference", "previous"):
        out = tmp_path / f"{lin}.json"
        argv = [
            "simulate",
            "--scenario",
            "circle",
            "--duration",
            "2",
            "--linearization",
            lin,
            "--json",
            str(out),
            "--no-progress",
        ]
        assert main(argv) == 0
        docs[lin] = json.loads(out.read_text())
    assert [docs[k]["linearization"] for k in docs] == ["reference", "previous"]
    assert docs["reference"]["metrics"]["cost"] != docs["previous"]["metrics"]["cost"]


def test_simulate_csv_reference_and_overrides(tmp_path, capsys):
    ct = ConstantTwist(0.25, -0.2, (1.0, 0.0, 0.5))
    t = np.linspace(0, 15, 151)
    rows = np.column_stack([t, ct.at(t)])
    csv = tmp_path / "ref.csv"
    np.savetxt(csv, rows, delimiter=",", header="t,x,y,theta,v,omega", comments="")
    out = tmp_path / "r.json"
    rc = main(
        [
            "simulate",
            "--reference",
            str(csv),
            "--initial-pose=0.8,-0.2,0.3",
            "--horizon",
            "15",
            "--dt",
            "0.05",
            "--controller",
            "lqr-law",
            "--json",
            str(out),
            "--no-progress",
        ]
    )
    assert rc == 0
    doc = json.loads(out.read_text())
    assert doc["reference_file"] == str(csv) and doc["controller"] == "lqr-law"
    assert doc["horizon"] == 15 and doc["dt"] == 0.05 and doc["steps"] == 300
    np.testing.assert_allclose(doc["pose"][0], [0.8, -0.2, 0.3])


@pytest.mark.parametrize(
    "argv,match",
    [
        (["simulate", "--scenario", "moon"], "unknown scenario 'moon'"),
        (["simulate"], "one of the arguments --scenario --reference is required"),
        (["simulate", "--scenario", "circle", "--reference", "x.csv"], "not allowed with"),
        (["simulate", "--scenario", "circle", "--initial-pose=1,2"], "three finite numbers"),
        (["simulate", "--scenario", "circle", "--initial-pose=1,nan,0"], "three finite numbers"),
        (["simulate", "--scenario", "circle", "--horizon", "0"], "--horizon must be >= 1"),
        (["simulate", "--scenario", "circle", "--dt", "abc"], "--dt must be a number"),
        (
            ["simulate", "--scenario", "circle", "--controller", "pid"],
            "--controller must be one of",
        ),
        (["simulate", "--scenario", "circle", "--terminal", "x"], "--terminal must be one of"),
        (["simulate", "--scenario", "circle", "--v-max", "0.1"], "leaves the input set U"),
        (["simulate", "--reference", "/nonexistent.csv"], "cannot read reference CSV"),
        (["frobnicate"], "invalid choice"),
    ],
)
def test_bad_arguments_exit_2_with_one_line(argv, match, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("qpmpc: error:") and match in err and "\n" not in err


def test_malformed_csv_names_the_row(tmp_path, capsys):
    csv = tmp_path / "bad.csv"
    csv.write_text("t,x,y,theta,v,omega\n0,0,0,0,0.1,0\n0.1,0,0,0,zz,0\n")
    assert main(["simulate", "--reference", str(csv)]) == 2
    assert "row 3: v='zz' is not a number" in capsys.readouterr().err


def test_console_script_entry_point():
    r = subprocess.run(
        [sys.executable, "-m", "qpmpc.cli.main", "simulate", "--scenario", "nope"],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and "unknown scenario" in r.stderr and "Traceback" not in r.stderr

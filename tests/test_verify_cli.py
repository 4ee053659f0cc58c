"""``qpmpc verify-terminal``: JSON keys of issue 3, exit codes, one-line errors."""

import json

import numpy as np
import pytest

from qpmpc.cli.main import EXTRA_COMMANDS, main

ISSUE_KEYS = {
    "mode",
    "v_r",
    "w_r",
    "v_max",
    "w_max",
    "dt",
    "Q",
    "P",
    "K",
    "P_f",
    "H",
    "h",
    "samples",
    "left_set",
    "input_violations",
    "decrease_violations",
    "certified",
}


def test_registered():
    assert "qpmpc.cli.verify" in EXTRA_COMMANDS


def test_lqr_mode_certifies_and_writes_the_issue_keys(tmp_path, capsys):
    out = tmp_path / "lqr.json"
    argv = [
        "verify-terminal",
        "--mode",
        "lqr",
        "--v-r",
        "0.3",
        "--w-r",
        "0.3",
        "--v-max",
        "0.5",
        "--w-max",
        "1",
        "--dt",
        "0.1",
        "--samples",
        "2000",
        "--json",
        str(out),
    ]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "certified: yes" in text and "within 10 s" in text
    doc = json.loads(out.read_text())
    assert ISSUE_KEYS <= set(doc)
    assert doc["mode"] == "lqr" and doc["certified"] is True
    assert doc["Q"] == [0.5, 0.5, 0.5] and doc["P"] == [0.2, 0.2]
    assert np.array(doc["K"]).shape == (2, 3) and np.array(doc["P_f"]).shape == (3, 3)
    H, h = np.array(doc["H"]), np.array(doc["h"])
    assert H.shape == (len(h), 3) and len(h) <= 64 and np.all(h > 0)
    assert doc["samples"] >= 2000
    assert doc["left_set"] == doc["input_violations"] == doc["decrease_violations"] == 0


def test_paper_mode_is_not_certified(tmp_path, capsys):
    out = tmp_path / "paper.json"
    argv = [
        "verify-terminal",
        "--mode",
        "paper",
        "--v-r",
        "0.015",
        "--w-r",
        "0",
        "--samples",
        "2000",
        "--json",
        str(out),
    ]
    assert main(argv) == 1  # a completed check that fails
    assert "certified: NO" in capsys.readouterr().out
    doc = json.loads(out.read_text())
    assert ISSUE_KEYS <= set(doc) and doc["certified"] is False
    assert doc["left_set"] == doc["samples"]  # every point leaves Omega within 10 s
    assert doc["input_violations"] == 0
    assert np.array(doc["H"]).shape == (5, 3) and set(doc["pieces"]) == {"++", "+-", "-+", "--"}
    assert np.array(doc["K"]).tolist() == [[-2.0, 0.0, 0.0], [0.0, 0.0, -1.0]]


@pytest.mark.parametrize(
    "argv,match",
    [
        (["--mode", "ellipsoid", "--v-r", "0.3", "--w-r", "0"], "--mode must be one of"),
        (["--v-r", "0.6", "--w-r", "0"], "must be inside U"),
        (["--v-r", "0.3", "--w-r", "1.2"], "must be inside U"),
        (["--v-r", "abc", "--w-r", "0"], "--v-r must be a number"),
        (["--v-r", "0.3", "--w-r", "0", "--samples", "0"], "--samples must be >= 1"),
        (["--v-r", "0.3", "--w-r", "0", "--dt", "-1"], "--dt must be > 0"),
        (["--w-r", "0"], "required"),
        (["--v-r", "0.0", "--w-r", "0"], "no certified terminal set"),
        (["--mode", "paper", "--v-r", "0.3", "--w-r", "0", "--dt", "nan"], "--dt must be finite"),
    ],
)
def test_bad_input_is_one_line_exit_2(argv, match, capsys):
    assert main(["verify-terminal", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("qpmpc: error:") and match in err and "\n" not in err


@pytest.mark.parametrize("dt,v_r,w_r", [(0.02, 0.35, 0.5), (0.01, 0.1, 0.0)])
def test_small_sample_times_certify(dt, v_r, w_r, capsys):
    """At 50 and 100 Hz a certified set exists (it used to be missing below dt 0.05)."""
    argv = [
        "verify-terminal",
        "--v-r",
        str(v_r),
        "--w-r",
        str(w_r),
        "--dt",
        str(dt),
        "--samples",
        "1000",
    ]
    assert main(argv) == 0
    assert "certified: yes" in capsys.readouterr().out

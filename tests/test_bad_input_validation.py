"""qpmpc.core.validation, atomic outputs (qpmpc.core.io_utils) and MPCConfig.from_dict on bad
input."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from qpmpc import MPCConfig
from qpmpc.core.config import SolverSettings
from qpmpc.core.errors import ConfigError, InputError
from qpmpc.core.io_utils import atomic_save, atomic_write, check_output_dir, check_output_file
from qpmpc.core.validation import (
    c_identifier,
    finite_array,
    finite_number,
    integer,
    non_negative,
    one_of,
    positive,
)
from qpmpc.run.report import write_json

NON_FINITE = [float("inf"), float("-inf"), float("nan"), "Inf", "-INF", "NaN", "nan", "1e999"]


@pytest.mark.parametrize("value", NON_FINITE)
def test_non_finite_values_are_refused_by_name(value):
    for check in (finite_number, positive, non_negative):
        with pytest.raises(ConfigError, match=r"^dt must be a finite number"):
            check("dt", value)


@pytest.mark.parametrize("value", [None, "abc", [1.0], True, np.bool_(False), object()])
def test_non_numbers_are_refused(value):
    with pytest.raises(ConfigError, match="must be a number"):
        positive("v_max", value)


def test_numbers_and_bounds():
    assert positive("a", "0.5") == 0.5 and positive("a", np.float32(2)) == 2.0
    assert non_negative("a", 0) == 0.0 and finite_number("a", -3) == -3.0
    with pytest.raises(ConfigError, match="> 0, got 0"):
        positive("a", 0)
    with pytest.raises(ConfigError, match=">= 0, got -1e-300"):
        non_negative("a", -1e-300)
    with pytest.raises(InputError, match="^t must be"):
        finite_number("t", "nan", error=InputError)


def test_integers():
    assert integer("N", np.int64(5), 1) == 5
    for bad, match in ((0, ">= 1"), (5.0, "integer"), (True, "integer"), ("5", "integer")):
        with pytest.raises(ConfigError, match=match):
            integer("N", bad, 1)
    with pytest.raises(ConfigError, match="<= 10"):
        integer("N", 11, 1, 10)


def test_arrays_and_choices():
    np.testing.assert_array_equal(finite_array("p", [1, 2, 3], (3,)), [1.0, 2.0, 3.0])
    assert finite_array("M", np.ones((4, 2)), (-1, 2)).shape == (4, 2)
    for bad, match in (([1, 2], r"shape \(3\)"), ([1, np.nan, 0], "finite"), ("x", "numeric")):
        with pytest.raises(ConfigError, match=match):
            finite_array("p", bad, (3,))
    with pytest.raises(ConfigError, match=r"shape \(n, 2\)"):
        finite_array("M", np.ones((4, 3)), (-1, 2))
    assert one_of("mode", "lqr", ("lqr", "paper")) == "lqr"
    with pytest.raises(ConfigError, match="mode must be one of lqr, paper, got 'x'"):
        one_of("mode", "x", ("lqr", "paper"))


@pytest.mark.parametrize("good", ["qpmpc", "_x1", "mpc_2", "A"])
def test_c_identifier_accepts(good):
    assert c_identifier("prefix", good) == good


@pytest.mark.parametrize(
    "bad,match",
    [
        ("1abc", "C identifier"),
        ("my-mpc", "C identifier"),
        ("", "C identifier"),
        ("a b", "C identifier"),
        ("mpc\n", "C identifier"),
        ("é", "C identifier"),
        (None, "C identifier"),
        ("int", "keyword"),
        ("while", "keyword"),
        ("_Bool", "keyword"),
    ],
)
def test_c_identifier_refuses(bad, match):
    with pytest.raises(ConfigError, match=match):
        c_identifier("--prefix", bad)


def test_atomic_write_replaces_and_failure_keeps_the_old_file(tmp_path):
    p = tmp_path / "sub" / "out.json"
    atomic_write(p, "old")
    assert p.read_text() == "old"

    def half_then_fail(tmp):
        tmp.write_text("half-writ")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        atomic_save(p, half_then_fail)
    assert p.read_text() == "old"
    assert sorted(os.listdir(p.parent)) == ["out.json"]  # no temporary left behind
    with pytest.raises(ValueError):  # NaN refused before anything is written
        write_json({"x": float("nan")}, p)
    assert p.read_text() == "old"
    write_json({"x": 1}, p)
    assert json.loads(p.read_text()) == {"x": 1}
    assert (p.stat().st_mode & 0o777) == (0o666 & ~_umask())


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m


def test_output_path_checks(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    check_output_file(tmp_path / "new" / "deeper" / "a.json", (".json",))  # parents created later
    assert not (tmp_path / "new").exists()
    for path, match in (
        (tmp_path / "a.txt", "must end in .json"),
        (tmp_path, "must end in .json"),
        (f / "a.json", "is a file"),
        (f / "x" / "a.json", "is a file"),
    ):
        with pytest.raises(InputError, match=match):
            check_output_file(path, (".json",), what="--json")
    (tmp_path / "d.json").mkdir()
    with pytest.raises(InputError, match="is a directory"):
        check_output_file(tmp_path / "d.json", (".json",))
    with pytest.raises(InputError, match="must be a directory"):
        check_output_dir(f, "--out")
    check_output_dir(tmp_path / "x" / "y", "--out")
    assert not (tmp_path / "x").exists()


def test_config_from_dict_validates():
    d = MPCConfig(horizon=7).to_dict()
    assert MPCConfig.from_dict(d).horizon == 7
    assert MPCConfig.from_dict({"dt": 0.05}).dt == 0.05
    cases = [
        ({**d, "horizn": 3}, "unknown config key.*horizn"),
        ({**d, "dt": "NaN"}, "dt must be a finite number"),
        ({**d, "horizon": 2.5}, "horizon must be an integer"),
        ({**d, "solver": {"eps_abs": -1}}, "solver.eps_abs must be a finite number > 0"),
        ({**d, "solver": {"max_iters": 3}}, "unknown solver key.*max_iters"),
        ({**d, "solver": {"polish": "yes"}}, "solver.polish must be True or False"),
        ({**d, "terminal_soft": "no"}, "terminal_soft must be True or False"),
        ({**d, "Q": [1, 2]}, "Q must have shape"),
        ([1, 2], "config must be a dict"),
    ]
    for doc, match in cases:
        with pytest.raises(ConfigError, match=match):
            MPCConfig.from_dict(doc)
    with pytest.raises(ConfigError, match="malformed"):
        MPCConfig.from_json("{not json")
    assert SolverSettings.from_dict(SolverSettings(max_iter=9).to_dict()).max_iter == 9

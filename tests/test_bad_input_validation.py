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


# ---------------------------------------------------------------- references built directly
# The constructors of SampledReference, PiecewiseTwist and Lemniscate check their arguments
# themselves (from_csv adds its own checks on top; these are the paths of a caller building a
# reference in code). Each case: ReferenceDataError with the whole message.

_NUM = r"(np\.float64\()?{}\)?"  # a numpy scalar's repr: 'nan' or 'np.float64(nan)'


def _cols(n=3, **over):
    cols = {k: np.zeros(n) for k in ("x", "y", "theta", "v", "omega")}
    cols["t"] = np.arange(float(n))
    cols.update(over)
    return cols


def _sampled(name="ref", row_offset=0, **over):
    from qpmpc import SampledReference

    c = _cols(**over)
    return SampledReference(
        c["t"], c["x"], c["y"], c["theta"], c["v"], c["omega"], name=name, row_offset=row_offset
    )


@pytest.mark.parametrize(
    "over,message",
    [
        ({"y": ["0", "1", "zz"]}, r"ref: column 'y' is not numeric: could not convert .*'zz'"),
        ({"v": [0.1, object(), 0.2]}, r"ref: column 'v' is not numeric: .*'object'"),
        ({"v": [0.1, None, 0.2]}, r"ref: row 1: v is not finite \((np\.float64\()?nan\)?\)"),
        ({"x": np.zeros((3, 1))}, r"ref: column 'x' must be 1-D, got shape \(3, 1\)"),
        ({"t": 0.0, "x": 0.0}, r"ref: column 't' must be 1-D, got shape \(\)"),
        ({"omega": np.zeros(2)}, r"ref: column 'omega' has 2 samples, expected 3 like 't'"),
        ({"theta": np.zeros(4)}, r"ref: column 'theta' has 4 samples, expected 3 like 't'"),
        (
            {k: np.zeros(0) for k in ("t", "x", "y", "theta", "v", "omega")},
            r"ref: a sampled reference needs at least one sample",
        ),
    ],
)
def test_sampled_reference_refuses_bad_columns(over, message):
    from qpmpc.core.errors import ReferenceDataError

    with pytest.raises(ReferenceDataError, match=f"^{message}$"):
        _sampled(**over)


@pytest.mark.parametrize("row_offset", [0, 2, 10])
@pytest.mark.parametrize(
    "key,values,row,shown",
    [
        ("t", [0.0, np.nan, 2.0], 1, "nan"),
        ("x", [0.0, 1.0, np.inf], 2, "inf"),
        ("theta", [-np.inf, 0.0, np.nan], 0, "-inf"),  # the first bad row is named
        ("omega", [0.0, np.nan, np.inf], 1, "nan"),
    ],
)
def test_sampled_reference_names_the_row_of_a_non_finite_sample(
    key, values, row, shown, row_offset
):
    from qpmpc.core.errors import ReferenceDataError

    msg = rf"^ref: row {row + row_offset}: {key} is not finite \({_NUM.format(shown)}\)$"
    with pytest.raises(ReferenceDataError, match=msg):
        _sampled(row_offset=row_offset, **{key: np.array(values)})


@pytest.mark.parametrize("row_offset", [0, 2])
def test_sampled_reference_refuses_decreasing_times_at_the_first_decrease(row_offset):
    from qpmpc.core.errors import ReferenceDataError

    t = np.array([0.0, 1.0, 0.5, 3.0, 2.0])  # decreases at samples 2 and 4: 2 is named
    msg = (
        rf"^ref: row {2 + row_offset}: t decreases \({_NUM.format('1.0')} -> "
        rf"{_NUM.format('0.5')}\); t must be non-decreasing$"
    )
    with pytest.raises(ReferenceDataError, match=msg):
        _sampled(row_offset=row_offset, **_cols(5, t=t))
    # Repeated times are allowed here (a step in the reference); one sample is enough.
    ref = _sampled(**_cols(3, t=np.array([0.0, 1.0, 1.0]), x=np.array([0.0, 1.0, 2.0])))
    assert ref.t_start == 0.0 and ref.t_end == 1.0
    one = _sampled(**_cols(1))
    np.testing.assert_array_equal(one.at(np.array([-1.0, 0.0])), np.zeros((2, 5)))


@pytest.mark.parametrize("row_offset,want", [(0, 1), (2, 3)])
def test_sampled_reference_out_of_bounds_twist_names_its_row(row_offset, want):
    from qpmpc.core.errors import ReferenceDataError

    ref = _sampled(row_offset=row_offset, v=np.array([0.1, 0.7, 0.9]))  # v_max = 0.5
    msg = (
        rf"^ref: row {want}: reference twist \(v=0\.7 m/s, omega=0 rad/s\) leaves the input set U "
        r"\(0 <= v <= 0\.5, \|w\| <= 1\); the tracking problem is infeasible$"
    )
    with pytest.raises(ReferenceDataError, match=msg):
        ref.check_input_bounds(0.5, 1.0)
    ref.check_input_bounds(0.9, 1.0)  # inside U (v = v_max on the last row)


@pytest.mark.parametrize(
    "args,message",
    [
        (((1.0, 2.0), (0.1,), (0.0, 0.0)), r"shapes \(2,\), \(1,\), \(2,\)"),
        (((), (), ()), r"shapes \(0,\), \(0,\), \(0,\)"),
        (
            (np.ones((2, 1)), np.ones((2, 1)), np.ones((2, 1))),
            r"shapes \(2, 1\), \(2, 1\), \(2, 1\)",
        ),
    ],
)
def test_piecewise_twist_refuses_bad_shapes(args, message):
    from qpmpc import PiecewiseTwist
    from qpmpc.core.errors import ReferenceDataError

    msg = rf"^pw: durations, v, w must be 1-D of one length >= 1, got {message}$"
    with pytest.raises(ReferenceDataError, match=msg):
        PiecewiseTwist(*args, name="pw")


@pytest.mark.parametrize(
    "durations,v,w,start",
    [
        ((1.0, np.nan), (0.1, 0.1), (0.0, 0.0), (0.0, 0.0, 0.0)),
        ((1.0, np.inf), (0.1, 0.1), (0.0, 0.0), (0.0, 0.0, 0.0)),
        ((1.0, 1.0), (0.1, -np.inf), (0.0, 0.0), (0.0, 0.0, 0.0)),
        ((1.0, 1.0), (0.1, 0.1), (np.nan, 0.0), (0.0, 0.0, 0.0)),
        ((1.0, 1.0), (0.1, 0.1), (0.0, 0.0), (0.0, np.nan, 0.0)),
        ((1.0, 1.0), (0.1, 0.1), (0.0, 0.0), (0.0, 0.0)),  # start of the wrong length
        ((1.0, 1.0), (0.1, 0.1), (0.0, 0.0), (0.0, 0.0, 0.0, 0.0)),
    ],
)
def test_piecewise_twist_refuses_non_finite_data_and_a_bad_start(durations, v, w, start):
    from qpmpc import PiecewiseTwist
    from qpmpc.core.errors import ReferenceDataError

    with pytest.raises(
        ReferenceDataError, match=r"^pw: durations, twists and start must be finite$"
    ):
        PiecewiseTwist(durations, v, w, start=start, name="pw")


@pytest.mark.parametrize("durations", [(1.0, 0.0), (0.0,), (2.0, -1e-12), (-3.0, 1.0)])
def test_piecewise_twist_refuses_durations_that_are_not_positive(durations):
    from qpmpc import PiecewiseTwist
    from qpmpc.core.errors import ReferenceDataError

    n = len(durations)
    with pytest.raises(ReferenceDataError, match=r"^pw: every duration must be > 0 s$"):
        PiecewiseTwist(durations, [0.1] * n, [0.0] * n, name="pw")


def test_piecewise_twist_scalars_and_its_out_of_bounds_segment():
    from qpmpc import PiecewiseTwist
    from qpmpc.core.errors import ReferenceDataError

    one = PiecewiseTwist(2.0, 0.3, 0.1)  # scalars: one segment
    assert one.t_end == 2.0 and one.v.shape == (1,)
    ref = PiecewiseTwist((1.5, 2.0, 1.0), (0.2, 0.3, 0.3), (0.0, -1.2, 0.5), name="pw")
    msg = (
        r"^pw: t=1\.5 s: reference twist \(v=0\.3 m/s, omega=-1\.2 rad/s\) leaves the input "
        r"set U \(0 <= v <= 0\.5, \|w\| <= 1\); the tracking problem is infeasible$"
    )
    with pytest.raises(ReferenceDataError, match=msg):  # the segment starting at 1.5 s
        ref.check_input_bounds(0.5, 1.0)
    ref.check_input_bounds(0.5, 1.2)  # |w| = w_max exactly is inside U


@pytest.mark.parametrize("bad", [0.0, -1.0, -1e-300, float("nan"), float("inf"), float("-inf")])
def test_lemniscate_refuses_a_period_or_speed_that_is_not_finite_and_positive(bad):
    from qpmpc import Lemniscate
    from qpmpc.core.errors import ReferenceDataError

    with pytest.raises(
        ReferenceDataError, match=rf"^lemniscate period must be > 0 s, got {bad!r}$"
    ):
        Lemniscate(period=bad)
    with pytest.raises(
        ReferenceDataError, match=rf"^lemniscate peak_speed must be > 0 m/s, got {bad!r}$"
    ):
        Lemniscate(peak_speed=bad)
    with pytest.raises(ReferenceDataError, match="^lemniscate period"):  # period checked first
        Lemniscate(period=bad, peak_speed=bad)
    assert Lemniscate(period=1e-3, peak_speed=1e-3).amplitude > 0  # tiny but positive: fine


@pytest.mark.parametrize(
    "kw, msg",
    [
        (dict(period="thirty"), "^lemniscate period must be a number, got 'thirty'$"),
        (dict(peak_speed=None), "^lemniscate peak_speed must be a number, got None$"),
        (dict(period=True), "^lemniscate period must be a number, got True$"),
        (dict(center=(float("nan"), 0.0)), "^lemniscate center must be finite"),
        (dict(center=(1.0, 2.0, 3.0)), "^lemniscate center must have shape"),
        (dict(center="origin"), "^lemniscate center must be numeric"),
        (dict(heading=float("inf")), "^lemniscate heading must be a finite number, got inf$"),
    ],
    ids=[
        "period-text",
        "speed-none",
        "period-bool",
        "center-nan",
        "center-3",
        "center-text",
        "heading-inf",
    ],
)
def test_lemniscate_refuses_a_center_or_heading_or_a_non_number_with_our_error(kw, msg):
    """Every field of the dataclass is checked at construction (a NaN centre used to pass and
    put NaN into every reference sample)."""
    from qpmpc import Lemniscate
    from qpmpc.core.errors import ReferenceDataError

    with pytest.raises(ReferenceDataError, match=msg):
        Lemniscate(**kw)
    ok = Lemniscate(period="30", center=[1, 2], heading=0)  # numbers in any numeric spelling
    assert (ok.period, ok.center, ok.heading) == (30.0, (1.0, 2.0), 0.0)
    assert np.all(np.isfinite(ok.at(np.linspace(0.0, 30.0, 7))))

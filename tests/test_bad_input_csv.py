"""Reference CSVs: what is accepted (BOM, blank lines, CRLF, any column order) and what is
refused, with the file line named, both from the library and from ``simulate --reference``."""

from __future__ import annotations

import numpy as np
import pytest

from qpmpc import ConstantTwist, SampledReference
from qpmpc.cli.main import main
from qpmpc.core.errors import ReferenceDataError

HEADER = "t,x,y,theta,v,omega"
GOOD_ROWS = ["0,0,0,0,0.1,0", "1,0.1,0,0,0.1,0", "2,0.2,0,0,0.1,0"]


def _write(tmp_path, data: str | bytes, name: str = "ref.csv"):
    p = tmp_path / name
    p.write_bytes(data.encode() if isinstance(data, str) else data)
    return p


def test_bom_crlf_and_blank_lines_are_accepted(tmp_path):
    plain = SampledReference.from_csv(_write(tmp_path, "\n".join([HEADER, *GOOD_ROWS]) + "\n"))
    text = "\r\n".join(["", HEADER, "", GOOD_ROWS[0], " , ,", GOOD_ROWS[1], "", GOOD_ROWS[2]])
    odd = SampledReference.from_csv(_write(tmp_path, b"\xef\xbb\xbf" + text.encode(), "b.csv"))
    t = np.linspace(-0.5, 3.0, 15)
    np.testing.assert_array_equal(odd.at(t), plain.at(t))
    assert (odd.t_start, odd.t_end) == (0.0, 2.0)


def test_roundtrip_of_to_csv_is_exact_to_12_digits(tmp_path):
    ct = ConstantTwist(0.2, 0.1, (1.0, -1.0, 0.3))
    t = np.linspace(0.0, 5.0, 51)
    ref = SampledReference(t, *ct.at(t).T)
    back = SampledReference.from_csv(ref.to_csv(tmp_path / "r.csv"))
    np.testing.assert_allclose(back.at(t), ref.at(t), rtol=1e-11, atol=1e-12)


@pytest.mark.parametrize("spelling", ["inf", "Inf", "-INF", "NaN", "nan", "-nan", "Infinity"])
def test_non_finite_cells_in_any_spelling(tmp_path, spelling):
    text = "\n".join([HEADER, GOOD_ROWS[0], f"1,0,{spelling},0,0.1,0"]) + "\n"
    with pytest.raises(ReferenceDataError, match=rf"row 3: y='{spelling}' is not finite"):
        SampledReference.from_csv(_write(tmp_path, text))


@pytest.mark.parametrize(
    "data,match",
    [
        # blank lines do not shift the row numbers: the bad cell is on file line 6
        (f"{HEADER}\n\n{GOOD_ROWS[0]}\n\n\n1,0,0,zz,0.1,0\n", "row 6: theta='zz' is not a number"),
        (f"{HEADER}\n{GOOD_ROWS[0]}\n\n0,0,0,0,0.1,0\n", "row 4: t repeats"),
        (f"{HEADER}\n{GOOD_ROWS[0]}\n2,0,0,0,0.1,0\n\n1,0,0,0,0.1,0\n", "row 5: t decreases"),
        (f"{HEADER}\n\n\n0,0,0\n", "row 4: 3 fields, expected 6"),
        (b"\xef\xbb\xbft,x,y,theta,v\n0,0,0,0,0\n", "missing column.*omega"),
        (b"t,x,y,theta,v,omega\n0,0,0,0,0.1,\xe9\n", "not UTF-8"),
        (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR", "binary data"),
        (b"\x00" * 64, "binary data"),
        ("\n\n  \n", "empty file"),
        (f"{HEADER}\n\n", "no data rows"),
        (f'{HEADER}\n"0,0,0,0,0.1,0\n', "row 2: .*fields"),
    ],
)
def test_refused_files_name_the_file_line(tmp_path, data, match):
    with pytest.raises(ReferenceDataError, match=match):
        SampledReference.from_csv(_write(tmp_path, data))


def test_input_bound_error_names_the_file_line_despite_blank_lines(tmp_path):
    text = "\n".join([HEADER, "", GOOD_ROWS[0], "", "", "1,0,0,0,0.9,0"]) + "\n"
    ref = SampledReference.from_csv(_write(tmp_path, text))
    with pytest.raises(ReferenceDataError, match="row 6: reference twist"):
        ref.check_input_bounds(0.5, 1.0)


def test_a_directory_is_not_readable(tmp_path):
    with pytest.raises(ReferenceDataError, match="cannot read reference CSV"):
        SampledReference.from_csv(tmp_path)


@pytest.mark.parametrize(
    "data,match",
    [
        (b"\xff\xfe" + "t,x\n".encode("utf-16-le"), "not a text CSV file"),
        (f"{HEADER}\n0,0,0,0,0.1,0\n0,1,0,0,0.1,0\n", "row 3: t repeats"),
        (f"{HEADER}\n0,0,0,0,0.1,0\n\n1,0,0,0,-INF,0\n", "row 4: v='-INF' is not finite"),
        (f"{HEADER}\n0,0,0,0,0.1,0\n1e9,0,0,0,0.1,0\n", "control steps"),
    ],
)
def test_simulate_reference_refuses_and_keeps_outputs(tmp_path, data, match, capsys):
    out = tmp_path / "prev.json"
    out.write_text("previous")
    argv = ["simulate", "--reference", str(_write(tmp_path, data)), "--json", str(out)]
    assert main([*argv, "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("qpmpc: error:") and "\n" not in err and match in err, err
    assert out.read_text() == "previous"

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
    text = "\n".join([HEADER, "", GOOD_ROWS[0], "", "", "1,0.5,0,0,0.9,0"]) + "\n"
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
        (f"{HEADER}\n0,0,0,0,0.1,0\n1e9,1e8,0,0,0.1,0\n", "control steps"),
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


# ------------------------------------------------------------------ poses against v, omega
def _profile(h: float = 0.1, duration: float = 6.0):
    """A smooth profile written as the project writes CSVs (``from_twists``): ``(t, data)``."""
    t = np.arange(0.0, duration + h / 2, h)
    ref = SampledReference.from_twists(
        t, 0.25 + 0.1 * np.sin(0.8 * t), 0.6 * np.sin(0.5 * t), (0.3, -0.2, 0.4)
    )
    return t, np.column_stack([t, ref.at(t)])


def _csv(tmp_path, data: np.ndarray, name: str = "ref.csv", blank_after: int | None = None):
    rows = [",".join(f"{x:.12g}" for x in r) for r in data]
    if blank_after is not None:  # a blank line, so that file lines and rows differ
        rows.insert(blank_after, "")
    return _write(tmp_path, "\n".join([HEADER, *rows]) + "\n", name)


def test_consistent_references_give_no_warning(tmp_path, recwarn):
    from qpmpc import Lemniscate

    _, data = _profile()
    SampledReference.from_csv(_csv(tmp_path, data), strict=True)
    for h in (0.1, 1.0):  # an analytic figure-eight, even sampled once a second
        t = np.arange(0.0, 30.0 + 1e-9, h)
        SampledReference.from_csv(
            _csv(tmp_path, np.column_stack([t, Lemniscate(30.0, 0.4).at(t)]), f"fig8_{h}.csv"),
            strict=True,
        )
    # written with 3 decimals (rounding moves the ends by up to ~1.5 mm / 1 mrad)
    text = "\n".join([HEADER, *(",".join(f"{x:.3f}" for x in r) for r in data)])
    SampledReference.from_csv(_write(tmp_path, text, "coarse.csv"), strict=True)
    assert not [w for w in recwarn if "does not follow" in str(w.message)]


def _contradictions(data):
    """Common mistakes, each from row index 20 on: ``{name: data}``."""
    out = {}
    for name, col, f in (
        ("omega negated", 5, -1.0),
        ("omega in deg/s", 5, 180 / np.pi),
        ("v in cm/s", 4, 100.0),
        ("v zero", 4, 0.0),
    ):
        d = data.copy()
        d[20:, col] *= f
        out[name] = d
    d = data.copy()
    d[20:, 1] += 0.05  # the path jumps 5 cm sideways between rows 19 and 20
    out["a jump"] = d
    return out


@pytest.mark.parametrize("mistake", list(_contradictions(_profile()[1])))
def test_poses_that_contradict_the_twists_warn_naming_the_first_bad_row(tmp_path, mistake):
    from qpmpc.core.errors import ReferenceDataWarning

    data = _contradictions(_profile()[1])[mistake]
    # the first bad interval is rows 19 -> 20 (a twist entering it is the mean of its two rows);
    # data row 20 is on file line 20 + 2 (header) + 1 (the blank line after row 9)
    line = 23
    path = _csv(tmp_path, data, blank_after=10)
    with pytest.warns(ReferenceDataWarning, match=rf"row {line}: the pose does not follow"):
        SampledReference.from_csv(path)
    with pytest.raises(ReferenceDataError, match=rf"row {line}: .*from row {line - 1} ends"):
        SampledReference.from_csv(path, strict=True)


def test_the_tolerance_is_two_mm_plus_a_tenth_of_the_step(tmp_path):
    """At rest a pose may creep by 2 mm + 10 % of its own step (up to 2.22 mm); on a straight
    step of 1 m driven at 1 m/s for 1 s the written end may lie from 0.898 m to 1.113 m (the
    step being the larger of the driven and the written one)."""
    from qpmpc.core.errors import ReferenceDataWarning

    def rows(x, v):
        return np.array([[0, 0, 0, 0, v, 0], [1, x, 0, 0, v, 0]], float)

    for ok in (rows(2.2e-3, 0.0), rows(1.113, 1.0), rows(0.899, 1.0)):
        SampledReference.from_csv(_csv(tmp_path, ok), strict=True)
    for bad in (rows(2.25e-3, 0.0), rows(1.114, 1.0), rows(0.897, 1.0)):
        with pytest.warns(ReferenceDataWarning, match="row 3: .* from row 2 ends"):
            SampledReference.from_csv(_csv(tmp_path, bad))


def test_a_position_gap_exactly_at_the_tolerance_passes_and_one_ulp_over_it_does_not():
    """At rest the gap is the written step ``dx`` itself, so the edge ``dx = 2e-3 + 0.1 dx`` is
    ``dx = 2e-3 / 0.9`` (exact in double precision, checked here): the tolerance is inclusive."""
    from qpmpc.model.reference_csv import POSE_ATOL, POSE_RTOL, twist_pose_mismatch

    edge = POSE_ATOL / (1 - POSE_RTOL)
    assert POSE_ATOL + POSE_RTOL * edge == edge
    for dx, bad in ((edge, False), (np.nextafter(edge, 1.0), True)):
        flags, gap_p, gap_th = twist_pose_mismatch(np.array([[0.0] * 6, [1.0, dx, 0, 0, 0, 0]]))
        assert flags.tolist() == [bad] and gap_p[0] == dx and gap_th[0] == 0.0


def test_simulate_warns_in_one_line_and_strict_refuses_before_any_work(tmp_path, capsys):
    data = _contradictions(_profile()[1])["omega negated"]
    path = _csv(tmp_path, data)
    out = tmp_path / "run.json"
    base = [
        "simulate",
        "--reference",
        str(path),
        "--no-progress",
        "--duration",
        "1",
        "--terminal",
        "none",
    ]  # no terminal sets to build: the check is what is tested
    assert main([*base, "--json", str(out)]) == 0
    cap = capsys.readouterr()
    warn = [ln for ln in cap.err.splitlines() if ln.startswith("qpmpc: warning:")]
    assert len(warn) == 1 and "row 22: the pose does not follow the v, omega columns" in warn[0]
    assert out.is_file()
    out.unlink()
    assert main([*base, "--json", str(out), "--strict"]) == 2
    cap = capsys.readouterr()
    err = cap.err.strip()
    assert err.startswith("qpmpc: error:") and "\n" not in err and "row 22:" in err
    assert cap.out == "" and not out.exists()


# ------------------------------------------------------------------ every message in full
@pytest.mark.parametrize(
    ("data", "message"),
    [
        ("", "{p}: empty file; expected header t,x,y,theta,v,omega"),
        (
            "t,x,y,v\n0,0,0,0\n",
            "{p}: missing column(s) theta, omega; header must contain "
            "t,x,y,theta,v,omega (got t,x,y,v)",
        ),
        (f"{HEADER}\n", "{p}: no data rows after the header"),
        (f"{HEADER}\n0,0,0\n", "{p}: row 2: 3 fields, expected 6"),
        (f"{HEADER}\n0,0,0,0,0.1,0\n\n1,0,zz,0,0.1,0\n", "{p}: row 4: y='zz' is not a number"),
        (f"{HEADER}\n0,0,0,0,0.1,0\n1,0,0,0,nan,0\n", "{p}: row 3: v='nan' is not finite"),
        (
            f"{HEADER}\n0,0,0,0,0,0\n1,0,0,0,0,0\n\n1,0,0,0,0,0\n",
            "{p}: row 5: t repeats (1.0 -> 1.0, row 3); t must be increasing",
        ),
        (
            f"{HEADER}\n0,0,0,0,0,0\n2,0,0,0,0,0\n1.5,0,0,0,0,0\n",
            "{p}: row 4: t decreases (2.0 -> 1.5, row 3); t must be increasing",
        ),
        (b"t,x\n0,1\n\xff\n", "{p}: not a text CSV file (not UTF-8: byte 8 on line 3)"),
        (b"t,x\n\x00", "{p}: not a text CSV file (binary data, NUL bytes)"),
        (
            f"{HEADER}\n" + "1" * 140_000 + ",0,0,0,0,0\n",
            "{p}: row 2: malformed CSV: field larger than field limit (131072)",
        ),
    ],
)
def test_every_refusal_names_the_file_and_line_in_full(tmp_path, data, message):
    path = _write(tmp_path, data)
    with pytest.raises(ReferenceDataError) as exc:
        SampledReference.from_csv(path)
    assert str(exc.value) == message.format(p=path)


def test_an_unreadable_path_says_why_in_words(tmp_path):
    with pytest.raises(ReferenceDataError) as exc:
        SampledReference.from_csv(tmp_path)
    assert str(exc.value) == f"{tmp_path}: cannot read reference CSV: Is a directory"


def test_files_beyond_the_first_read_and_the_size_limit(tmp_path, monkeypatch):
    """The file is read in a bounded first chunk (64 KiB) and then up to the limit: a file
    longer than the chunk is read whole, to its last byte; one byte over the limit is refused."""
    import qpmpc.model.reference_csv as rc

    rows = [f"{k},{0.1 * k:.1f},0,0,0.1,0" for k in range(5000)]  # ~130 KB
    text = HEADER + "\n" + "\n".join(rows)  # no final newline: the last byte is a digit
    assert len(text) > 1 << 16
    path = _write(tmp_path, text)
    ref = SampledReference.from_csv(path)
    assert ref.t_end == 4999.0 and ref.at([4999.0])[0, 0] == pytest.approx(499.9)
    monkeypatch.setattr(rc, "MAX_CSV_BYTES", len(text))
    assert SampledReference.from_csv(path).t_end == 4999.0  # exactly at the limit
    monkeypatch.setattr(rc, "MAX_CSV_BYTES", len(text) - 1)
    with pytest.raises(ReferenceDataError) as exc:
        SampledReference.from_csv(path)
    assert str(exc.value) == f"{path}: a reference CSV may hold at most {len(text) - 1} bytes"


def test_the_warning_names_the_caller_and_counts_the_other_rows(tmp_path):
    """The warning points at the first frame outside qpmpc (here this file; under a tool that
    wraps qpmpc's functions, such as mutmut, the wrapper), never into qpmpc; it says how many
    more intervals disagree; ``parse_reference_csv`` warns by default too."""
    from pathlib import Path

    import qpmpc
    from qpmpc.core.errors import ReferenceDataWarning
    from qpmpc.model.reference_csv import parse_reference_csv

    package = Path(qpmpc.__file__).resolve().parent

    data = _contradictions(_profile()[1])["v in cm/s"]  # every interval from 19 to 59 is off
    path = _csv(tmp_path, data)
    with pytest.warns(ReferenceDataWarning) as rec:
        SampledReference.from_csv(path)
    (w,) = rec
    assert not Path(w.filename).resolve().is_relative_to(package), w.filename
    # this file; under mutmut the first frame outside qpmpc is its wrapper (not the test)
    assert Path(w.filename).resolve() == Path(__file__).resolve() or "mutmut" in w.filename
    assert str(w.message).startswith(f"{path}: row 22: the pose does not follow")
    assert str(w.message).endswith("; 40 more rows disagree")
    with pytest.warns(ReferenceDataWarning) as rec:
        parse_reference_csv(path)
    assert not Path(rec[0].filename).resolve().is_relative_to(package)
    one = _csv(tmp_path, _contradictions(_profile()[1])["a jump"], "jump.csv")
    with pytest.warns(ReferenceDataWarning) as rec:
        SampledReference.from_csv(one)
    assert str(rec[0].message).endswith("omega [rad/s])")  # only the one interval


def test_on_an_arc_the_step_is_the_chord_not_the_turn(tmp_path):
    """Half a circle of radius 1/pi in one second (v = 1, omega = pi): the chord is 2/pi =
    0.64 m, the turn pi rad. A written end 0.1 m off the arc's end is more than 2 mm + 10 % of
    the chord (or of the written step) away: refused, although it is within 10 % of pi."""
    from qpmpc.core.errors import ReferenceDataWarning

    end = np.array([0.1, 2 / np.pi, np.pi])  # the arc ends at (0, 2/pi, pi)
    data = np.array([[0, 0, 0, 0, 1, np.pi], [1, *end, 1, np.pi]])
    with pytest.warns(ReferenceDataWarning, match="ends 0.1 m"):
        SampledReference.from_csv(_csv(tmp_path, data))
    data[1, 1] = 0.0
    SampledReference.from_csv(_csv(tmp_path, data), strict=True)


def _read_held_open(path, data: bytes, read):
    """``read(path)`` of a new FIFO ``path`` whose writer writes ``data`` and then holds the pipe
    open (up to 10 s): returns ``(what read returned or raised, whether it did so while the pipe
    was still open)``. A reader that wants more than it needs blocks until the writer gives up."""
    import os
    import threading

    os.mkfifo(path)
    done = threading.Event()
    held = []

    def writer():
        with open(path, "wb") as fh:
            fh.write(data)
            fh.flush()
            held.append(done.wait(10.0))

    th = threading.Thread(target=writer, daemon=True)
    th.start()
    try:
        out = read(path)
    except ReferenceDataError as exc:
        out = exc
    done.set()
    th.join()
    return out, held == [True]


@pytest.mark.skipif(not hasattr(__import__("os"), "mkfifo"), reason="needs os.mkfifo (POSIX)")
def test_a_stream_that_does_not_end_is_read_only_as_far_as_needed(tmp_path, monkeypatch):
    """Reads are bounded (safe on devices and pipes): NUL bytes in the first 64 KiB stop the read
    there; otherwise at most ``MAX_CSV_BYTES + 1`` bytes are read, enough to refuse the stream."""
    import qpmpc.model.reference_csv as rc

    binary = (HEADER + "\n").encode() + b"\x00" * ((1 << 16) - len(HEADER) - 1)
    assert len(binary) == 1 << 16
    fifo = tmp_path / "binary.csv"
    out, open_ = _read_held_open(fifo, binary, SampledReference.from_csv)
    assert open_ and str(out) == f"{fifo}: not a text CSV file (binary data, NUL bytes)"
    limit = 100_000
    monkeypatch.setattr(rc, "MAX_CSV_BYTES", limit)
    text = (HEADER + "\n" + "0,0,0,0,0,0\n" * 10_000).encode()[: limit + 1]
    fifo = tmp_path / "long.csv"
    out, open_ = _read_held_open(fifo, text, SampledReference.from_csv)
    assert open_ and str(out) == f"{fifo}: a reference CSV may hold at most {limit} bytes"

"""The examples in docs/ run, as the README's do (each ```python block, in a fresh namespace),
and print what the page says they print (the ```output block after them, see
``tests/doc_output.py``)."""

from pathlib import Path

import pytest
from doc_output import check_output, examples, half_unit, run_example

DOCS = Path(__file__).resolve().parents[1] / "docs"
#: A block that mentions one of these needs the optional extra that provides the module.
EXTRAS = {
    "NonlinearMPC": "casadi",
    "bullet": "pybullet",
    "sweep": "dask",
    "animate": "PIL",
    "codegen": "qpmpc.codegen",
}


def _blocks():
    for path in sorted(DOCS.glob("*.md")):
        for line, code, expected in examples(path.read_text()):
            yield pytest.param(code, expected, f"{path.name}:{line}", id=f"{path.name}:{line}")


@pytest.mark.parametrize(("block", "expected", "where"), list(_blocks()))
def test_docs_example_prints_its_documented_output(block, expected, where, tmp_path, monkeypatch):
    for word, module in EXTRAS.items():
        if word in block:
            pytest.importorskip(module)
    monkeypatch.chdir(tmp_path)  # examples that write files write them here
    out = run_example(block, where)
    if "print(" in block:
        assert expected is not None, f"{where}: a block that prints needs an ```output block"
    if expected is not None:
        check_output(out, expected)


@pytest.mark.parametrize(
    ("printed", "documented", "ok"),
    [
        ("0.00071678", "0.0007", True),
        ("0.00076", "0.0007", False),  # outside half a unit of the last digit
        ("[0.49999982 0.48336344] solved 35 False", "[0.5 0.483] solved ... False", True),
        ("[0.49999982 0.48436344] solved 35 False", "[0.5 0.483] solved ... False", False),
        ("[0.5 0.483] failed 35 False", "[0.5 0.483] solved ... False", False),
        ("1.2687e-07 0", "1e-07 0", True),
        ("1.6e-07 0", "1e-07 0", False),
        ("(21, 3)\n 465.07", "(21, 3) ...", True),
        ("(21, 4)", "(21, 3)", False),
        ("0.0 out/results.csv", "1.0 out/results.csv", False),
        ("{'ok': 99, 'late': 1}", "{'ok': 99, ...}", True),
    ],
)
def test_the_output_check_can_fail(printed, documented, ok):
    if ok:
        check_output(printed, documented)
    else:
        with pytest.raises(AssertionError):
            check_output(printed, documented)


def test_half_a_unit_of_the_last_written_digit():
    assert half_unit("35") == 0.5 and half_unit("0.0007") == pytest.approx(5e-5)
    assert half_unit("1e-07") == pytest.approx(5e-8) and half_unit("-1.25") == pytest.approx(5e-3)

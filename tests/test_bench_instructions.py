"""Instruction counts of ``python -m bench --instructions`` on a short run (needs valgrind).

Checked, not timed: the split by function group sums to the total; each OSQP root group equals
the inclusive cost of its functions computed independently from callgrind's call arcs (the split
is exact); counts are deterministic (the C driver run twice more: equal to the instruction);
the figures are plausible (the C and the Python step take the same OSQP iterations and end at
the same pose, OSQP's triangular solves cost about the same in both builds, instructions per
ADMM iteration in a sane range). The callgrind parser is checked on a small C program whose
split is known by construction.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from bench import callgrind as cg  # noqa: E402
from bench import case_instructions as ci  # noqa: E402

pytestmark = pytest.mark.skipif(ci.unavailable() is not None, reason=str(ci.unavailable()))

STEPS, WARMUP = 8, 3
CIRCLE_START = (-0.3, -0.3, -0.5)


def _sums(row: dict) -> None:
    split = row["split_per_step"]
    assert set(split) == set(cg.GROUPS)
    assert sum(split.values()) == pytest.approx(row["instructions_per_step"], rel=1e-12)
    assert row["exact_split"] is True


@pytest.fixture(scope="module")
def suite(tmp_path_factory):
    """One short ``--instructions`` run: circle, default terminal, C and Python step."""
    if shutil.which("cc") is None and shutil.which("gcc") is None:
        pytest.skip("no C compiler")
    out, work = tmp_path_factory.mktemp("out"), tmp_path_factory.mktemp("work")
    cmd = [
        sys.executable,
        "-m",
        "bench",
        "--instructions",
        "--instr-steps",
        str(STEPS),
        "--instr-warmup",
        str(WARMUP),
        "--instr-scenarios",
        "circle",
        "--instr-terminals",
        "default",
        "--instr-work",
        str(work),
        "--name",
        "instr",
        "--out",
        str(out),
    ]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads((out / "instr.json").read_text()), out, work


def test_the_flag_writes_json_and_markdown(suite):
    doc, out, _ = suite
    d = doc["instructions"]
    assert d["steps"] == STEPS and d["warmup"] == WARMUP and d["groups"] == list(cg.GROUPS)
    (case,) = d["cases"]
    assert (case["scenario"], case["terminal"]) == ("circle", "default")
    assert "## Instructions per step" in (out / "instr.md").read_text()


def test_c_step_split_sums_and_is_deterministic(suite):
    c = suite[0]["instructions"]["cases"][0]["c_step"]
    _sums(c)
    assert c["fallbacks"] == 0 and c["iterations_per_step"] > 1
    sp = c["split_per_step"]
    assert sp["osqp_solves"] > 0 and sp["osqp_termination"] > 0 and sp["ours"] > 0
    # A step of a 167-variable QP: between 5 k and 500 k instructions per ADMM iteration.
    assert 5e3 < c["instructions_per_step"] / c["iterations_per_step"] < 5e5
    d = suite[2] / "c-circle-default"  # the -g driver the case built, run twice more
    runs = [
        ci._driver_split(
            d / f"{ci.PREFIX}_driver_g",
            d / "ref.bin",
            STEPS,
            CIRCLE_START,
            d / f"again{i}",
            str(d / "src"),
        )
        for i in range(2)
    ]
    assert runs[0]["total"] == runs[1]["total"] > 0  # exact counts
    assert runs[0]["groups"] == runs[1]["groups"]


def test_python_step_split_and_agreement_with_c(suite):
    case = suite[0]["instructions"]["cases"][0]
    py, c = case["python_step"], case["c_step"]
    _sums(py)
    assert py["iterations_per_step"] == c["iterations_per_step"]  # the same QPs
    ratio = py["split_per_step"]["osqp_solves"] / c["split_per_step"]["osqp_solves"]
    assert 0.5 < ratio < 2.0  # the same QDLDL solves, two builds of OSQP
    assert py["split_per_step"]["interpreter"] > 0 and py["split_per_step"]["numpy"] > 0
    assert 0 < py["switching_per_step"] < 0.05 * py["instructions_per_step"]
    assert py["final_pose"] == pytest.approx(c["final_pose"], abs=1e-8)
    assert py["wall_p50_us"] > 0 and c["wall_p50_us"] > 0


def test_parser_splits_a_known_program(tmp_path):
    """``scale_data`` (a root of :data:`~bench.callgrind.ROOTS`) runs ``light`` twice, ``main``
    once more: the root group holds everything below it (~2/3), equal to its inclusive cost
    from the arcs."""
    src = tmp_path / "p.c"
    src.write_text(
        "#include <stdio.h>\n"
        "__attribute__((noinline)) double light(int n) { volatile double s = 0; "
        "for (int i = 0; i < n; i++) s += i; return s; }\n"
        "__attribute__((noinline)) double scale_data(int n) { return light(n) + light(n); }\n"
        'int main(void) { printf("%g\\n", scale_data(100000) + light(100000)); return 0; }\n'
    )
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler")
    exe = tmp_path / "p"
    subprocess.run([cc, "-O1", "-g", str(src), "-o", str(exe)], check=True)
    out = tmp_path / "p.cg"
    res = cg.run([str(exe)], out, extra=["--toggle-collect=main"])
    assert res.returncode == 0, res.stderr[-1000:]
    s = cg.split(cg.parse(out), osqp_sources="/nonexistent")
    assert sum(s["groups"].values()) == s["total"] > 0
    attributed, inclusive = s["root_check"]["osqp_scaling"]
    assert attributed == inclusive
    assert 0.6 < s["groups"]["osqp_scaling"] / s["total"] < 0.7
    assert s["groups"]["ours"] > 0


def test_instruction_terminals_are_the_configs_they_name():
    from qpmpc import MPCConfig, get_scenario

    kw = dict(get_scenario("figure8").config)
    default, grid = ci.terminal_config("default", kw), ci.terminal_config("grid", kw)
    same = lambda a, b: a.to_dict() == b.to_dict()  # noqa: E731 (array fields: no ==)
    assert same(default, MPCConfig(**kw)) and default.terminal_twists == "reference"
    # "grid" is the default with the twists `qpmpc codegen` emits by default, nothing else.
    assert grid.terminal_twists == "grid"
    assert same(grid.replace(terminal_twists="reference"), default)
    assert same(ci.terminal_config("none", kw), MPCConfig.from_terminal("none", **kw))
    assert not same(ci.terminal_config("none", kw), default)
    assert set(ci.TERMINALS) == {"default", "grid", "none"}

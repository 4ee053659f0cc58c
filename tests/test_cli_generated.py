"""``qpmpc simulate --controller generated --generated DIR``: a prebuilt C controller run on a
path it was not generated from, through the CLI; builds that do not match the command are refused
with one line (exit 2) before any work. One figure8 grid build (``qpmpc codegen``) for the
module (~10 s with the grid in the session's store, ~25 s cold)."""

import json
import shutil

import numpy as np
import pytest

from qpmpc import SampledReference
from qpmpc.cli.main import main

pytestmark = pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")


@pytest.fixture(scope="module")
def build_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("prebuilt") / "c"
    assert main(["codegen", "--scenario", "figure8", "--out", str(out), "--no-progress"]) == 0
    return out


@pytest.fixture(scope="module")
def s_curve_csv(tmp_path_factory):
    t = np.arange(0.0, 30.0, 0.05)
    ref = SampledReference.from_twists(t, 0.3 + 0.05 * np.cos(0.2 * t), 0.6 * np.sin(0.25 * t))
    path = tmp_path_factory.mktemp("ref") / "s.csv"
    ref.to_csv(path)
    return path


def _run(argv, capsys) -> tuple[int, str, str]:
    rc = main(argv)
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def test_prebuilt_controller_runs_another_path_as_the_python_grid_controller(
    build_dir, s_curve_csv, tmp_path, capsys
):
    """The figure8 build on an S-curve CSV (built on first use: codegen ran without --build):
    the commands of the Python grid controller within 1e-6, same iterations, and the JSON
    ``terminal`` object counts the certified steps (all of them here) and the uncertified."""
    c_json, py_json = tmp_path / "c.json", tmp_path / "py.json"
    common = ["--reference", str(s_curve_csv), "--no-progress", "--duration", "20"]
    rc, out, err = _run(
        [
            "simulate",
            "--controller",
            "generated",
            "--generated",
            str(build_dir),
            *common,
            "--json",
            str(c_json),
        ],
        capsys,
    )
    assert rc == 0, err
    assert (build_dir / "libqpmpc.so").is_file()
    # the build's linearization (codegen's default, reference), not simulate's (RTI)
    rc, _, err = _run(
        [
            "simulate",
            "--terminal-twists",
            "grid",
            "--linearization",
            "reference",
            *common,
            "--json",
            str(py_json),
        ],
        capsys,
    )
    assert rc == 0, err
    c, py = json.loads(c_json.read_text()), json.loads(py_json.read_text())
    np.testing.assert_allclose(c["command"], py["command"], rtol=0, atol=1e-6)
    assert c["iterations"] == py["iterations"]
    t = c["terminal"]
    assert t["mode"] == "lqr" and t["terminal_set"] and t["steps"] == 200
    assert t["steps_certified"] == 200 and t["steps_uncertified"] == 0
    assert t["cells"] == py["terminal"]["cells"]
    assert "certified 200/200 steps" in out


def test_prebuilt_controller_counts_uncertified_steps(build_dir, tmp_path, capsys):
    """A path that slows below the grid's minimum speed (0.1 v_max) for its second half: those
    steps are counted uncertified in the JSON and the stderr warning says so."""
    t = np.arange(0.0, 12.0, 0.05)
    ref = SampledReference.from_twists(t, np.where(t < 6.0, 0.3, 0.03), 0.2 * np.ones_like(t))
    csv, js = tmp_path / "slow.csv", tmp_path / "slow.json"
    ref.to_csv(csv)
    argv = [
        "simulate",
        "--controller",
        "generated",
        "--generated",
        str(build_dir),
        "--reference",
        str(csv),
        "--no-progress",
        "--json",
        str(js),
    ]
    rc, _, err = _run(argv, capsys)
    assert rc == 0, err
    term = json.loads(js.read_text())["terminal"]
    # Horizon-end twists: slow from t = 6 - N dt = 4 s on, i.e. 79 of the 119 steps.
    assert 70 <= term["steps_uncertified"] <= 85, term
    assert term["steps_certified"] + term["steps_uncertified"] == term["steps"] == 119  # 11.95 s
    assert "no certified terminal set for the horizon-end twist on 79 of 119 steps" in err


@pytest.mark.parametrize(
    "flags,words",
    [
        (["--horizon", "15"], ["horizon 20 (command 15)"]),
        (["--dt", "0.05", "--v-max", "0.4"], ["dt 0.1 (command 0.05)", "v_max 0.5 (command 0.4)"]),
        (["--w-max", "0.8"], ["w_max 1 (command 0.8)"]),
        (["--terminal", "none"], ["terminal_set 'lqr' (command 'none')"]),
        (["--terminal-twists", "reference"], ["terminal_twists 'grid'"]),
        (["--linearization", "previous"], ["linearization 'reference'"]),
    ],
)
def test_a_build_that_differs_from_the_command_is_refused(
    build_dir, flags, words, tmp_path, capsys
):
    js = tmp_path / "x.json"
    argv = [
        "simulate",
        "--controller",
        "generated",
        "--generated",
        str(build_dir),
        "--scenario",
        "circle",
        "--json",
        str(js),
        *flags,
    ]
    rc, out, err = _run(argv, capsys)
    assert rc == 2 and out == ""
    line = err.strip()
    assert "\n" not in line and line.startswith("qpmpc: error: --generated")
    for w in words:
        assert w in line, line
    assert not js.exists()


def test_weights_that_differ_are_refused(build_dir, tmp_path, capsys):
    """Q of the build changed in its manifest (a build made with other weights): refused."""
    other = tmp_path / "other"
    shutil.copytree(build_dir, other)
    man = json.loads((other / "qpmpc_codegen.json").read_text())
    man["config"]["Q"][0][0] *= 2.0
    (other / "qpmpc_codegen.json").write_text(json.dumps(man))
    rc, _, err = _run(
        [
            "simulate",
            "--controller",
            "generated",
            "--generated",
            str(other),
            "--scenario",
            "figure8",
        ],
        capsys,
    )
    assert rc == 2 and "Q [[" in err and err.count("\n") == 1


def test_a_prebuilt_controller_keeps_its_weights_on_the_husky(build_dir, tmp_path, capsys):
    """``--plant bullet`` builds the MPC with the Husky's weights, but a prebuilt controller runs
    with the weights it was generated with (the paper's here): accepted, and the JSON's config
    is the build's. About 12 s (the Husky's calibration, a 1 s run)."""
    pytest.importorskip("pybullet")
    out = tmp_path / "run.json"
    argv = ["simulate", "--controller", "generated", "--generated", str(build_dir)]
    argv += ["--scenario", "circle", "--plant", "bullet", "--duration", "1", "--no-progress"]
    rc, _, err = _run([*argv, "--json", str(out)], capsys)
    assert rc == 0, err
    built = json.loads((build_dir / "qpmpc_codegen.json").read_text())["config"]
    doc = json.loads(out.read_text())
    assert doc["config"]["Q"] == built["Q"] and np.diag(doc["config"]["Q"]).tolist() == [0.5] * 3


@pytest.mark.parametrize("case", ["no-controller", "missing", "not-json"])
def test_bad_generated_flag_is_one_line(case, build_dir, tmp_path, capsys):
    d = tmp_path / "d"
    d.mkdir()
    if case == "not-json":
        (d / "qpmpc_codegen.json").write_text("{not json")
    argv = [
        "simulate",
        "--scenario",
        "circle",
        "--generated",
        str(build_dir if case == "no-controller" else d),
    ]
    if case != "no-controller":
        argv += ["--controller", "generated"]
    rc, _, err = _run(argv, capsys)
    want = {
        "no-controller": "--generated needs --controller generated",
        "missing": "is not a generated project",
        "not-json": "cannot read",
    }[case]
    assert rc == 2 and want in err and err.count("\n") == 1

"""The generated C controller: closed-loop commands equal the Python controller's, the C driver
runs clean under sanitizers and valgrind with bad poses and failing solves, and bad generator
input is refused. Each project is generated and compiled once per module."""

import shutil
import socket
import subprocess

import numpy as np
import pytest

from qpmpc import (
    ConstantTwist,
    Lemniscate,
    MPCConfig,
    SampledReference,
    SolverSettings,
    TrackingMPC,
    simulate,
)
from qpmpc.cli.main import main as cli_main
from qpmpc.codegen import CodegenError, build, generate, load
from qpmpc.codegen.driver import run_driver, write_reference_bin

pytestmark = pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")

DURATION = 20.0


def _csv_reference(tmp_path_factory):
    """Piecewise-constant twists (steps inside stages), written to CSV and read back."""
    t = np.arange(0.0, 30.0 + 1e-9, 0.05)
    v = np.where(t < 10.0, 0.25, np.where(t < 20.0, 0.4, 0.15))
    w = np.where(t < 7.0, 0.0, np.where(t < 17.0, 0.5, -0.3))
    path = tmp_path_factory.mktemp("csv") / "ref.csv"
    SampledReference.from_twists(t, v, w, start=(0.0, 0.0, 0.2)).to_csv(path)
    return SampledReference.from_csv(path)


CASES = {
    "circle": (lambda tpf: ConstantTwist(0.3, 0.3), (-0.3, -0.3, -0.5)),
    "figure8": (lambda tpf: Lemniscate(period=30.0, peak_speed=0.4), (-0.2, 0.2, 0.3)),
    "csv": (_csv_reference, (-0.1, 0.1, 0.0)),
}


#: (case, terminal, linearization): both terminals around the reference on every case, RTI
#: (``linearization="previous"``) with the default terminal on every case and with none once,
#: and once the QP in a fixed Ruiz scaling (``lqr-scaled``: ``SolverSettings(scaling=10)``;
#: the default, 0, solves the QP as posed and the C skips the scaling arithmetic).
BUILDS = (
    [(c, t, "reference") for c in CASES for t in ("lqr", "none")]
    + [(c, "lqr", "previous") for c in CASES]
    + [("figure8", "none", "previous"), ("figure8", "lqr-scaled", "reference")]
)


def _config(term: str) -> MPCConfig:
    if term == "lqr-scaled":
        return MPCConfig.from_terminal("lqr", solver=SolverSettings(scaling=10))
    return MPCConfig.from_terminal(term)


@pytest.fixture(scope="module", params=BUILDS, ids=lambda p: "-".join(p).replace("-reference", ""))
def built(request, tmp_path_factory):
    case, term, lin = request.param
    make_ref, pose0 = CASES[case]
    ref = make_ref(tmp_path_factory)
    cfg = _config(term)
    # Terminal sets only for the twists of the run (built by generate); the test session's
    # terminal-set cache starts empty.
    mpc = TrackingMPC(cfg.replace(linearization=lin), ref, prepare_terminal=False)
    project = generate(
        mpc, tmp_path_factory.mktemp(f"{case}_{term}_{lin}"), prefix="tmpc", duration=DURATION
    )
    build(project)
    return case, term, lin, cfg, ref, pose0, project


def test_generated_commands_equal_python_controller(built):
    """Whole closed-loop runs: same commands within 1e-6 (C follows the Python step's order of
    OSQP calls, so the runs agree to rounding), same fallbacks, same iterations."""
    case, term, lin, cfg, ref, pose0, project = built
    # OSQP's "vectors" mode (fixed matrices) exactly where the matrices never change.
    fixed = case == "circle" and term == "none" and lin == "reference"
    assert project.manifest["osqp_parameters"] == ("vectors" if fixed else "matrices")
    assert project.manifest["scaled"] is (term == "lqr-scaled")
    # The Python QP with the generated one's terminal rows (the most of any tabulated set).
    rows = project.manifest["terminal_rows"]
    ctl = TrackingMPC(
        cfg.replace(linearization=lin), ref, prepare_terminal=False, terminal_rows=rows
    )
    py = simulate(ctl, pose0=pose0, duration=DURATION)
    gen = load(project, cfg, ref)
    c = simulate(gen, pose0=pose0, duration=DURATION)
    np.testing.assert_allclose(c.command, py.command, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(c.fallback, py.fallback)
    np.testing.assert_array_equal(c.iterations, py.iterations)
    assert np.all(c.command[:, 0] >= 0) and np.all(c.command[:, 0] <= cfg.v_max)
    assert np.all(np.abs(c.command[:, 1]) <= cfg.w_max)
    # A second run after reset() (the solver keeps its internal state in both).
    py2 = simulate(ctl, pose0=pose0, duration=3.0)
    c2 = simulate(gen, pose0=pose0, duration=3.0)
    np.testing.assert_allclose(c2.command, py2.command, rtol=0, atol=1e-6)


@pytest.mark.parametrize(
    "built", [("circle", "lqr", "reference")], indirect=True, ids=["circle-lqr"]
)
def test_generated_step_result_fields(built):
    import time

    case, term, lin, cfg, ref, pose0, project = built
    rows = project.manifest["terminal_rows"]
    py = TrackingMPC(
        cfg.replace(linearization=lin), ref, prepare_terminal=False, terminal_rows=rows
    )
    gen = load(project, cfg, ref)
    assert gen.project is project and gen.timing
    a = py.step(pose0, 0.0)
    t0 = time.perf_counter_ns()
    b = gen.step(pose0, 0.0)
    wall_us = (time.perf_counter_ns() - t0) * 1e-3
    # The C stages are measured (timing on) and add up to the C total, which the whole call
    # from Python (measured around it here too) contains.
    tm = b.timings_us
    c_stages = [tm[k] for k in ("reference", "linearize", "qp_update", "solve", "post")]
    assert tm["solve"] > 0 and tm["c_total"] == pytest.approx(sum(c_stages), rel=1e-9)
    assert 0 < tm["c_total"] < tm["total"] <= wall_us  # the call holds the C step and more
    np.testing.assert_allclose(b.error, a.error, atol=1e-15)
    np.testing.assert_allclose(b.predicted_states, a.predicted_states, atol=1e-6)
    np.testing.assert_allclose(b.predicted_inputs, a.predicted_inputs, atol=1e-6)
    assert b.cost == pytest.approx(a.cost, rel=1e-6, abs=1e-9)
    assert b.status == a.status and not b.fallback
    assert set(b.timings_us) >= {"reference", "linearize", "qp_update", "solve", "post"}
    with pytest.raises(Exception, match="finite"):
        gen.step((np.nan, 0.0, 0.0), 0.1)
    u, src = gen.fallback_command(0.1, (np.nan, 0.0, 0.0))
    u_py, src_py = py.fallback_command(0.1, (np.nan, 0.0, 0.0))
    assert src == src_py
    np.testing.assert_allclose(u, u_py, atol=1e-6)


@pytest.fixture(
    scope="module",
    params=[("lqr", "reference"), ("lqr", "previous"), ("none", "reference")],
    ids=["lqr", "lqr-rti", "none-vectors"],
)
def sanitized(request, tmp_path_factory):
    """The circle project's driver built with ASan + UBSan, and a plain one: certified set with
    both linearizations (RTI runs its cold start after every failed solve), and no terminal
    set (OSQP's "vectors" mode)."""
    ref = ConstantTwist(0.3, 0.3)
    term, lin = request.param
    cfg = MPCConfig.from_terminal(term)
    mpc = TrackingMPC(cfg.replace(linearization=lin), ref)
    project = generate(mpc, tmp_path_factory.mktemp("san"), prefix="san")
    flags = ("-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-g")
    exe = build(project, driver=True, extra_flags=flags, output=project.directory / "drv_san")
    plain = build(project, driver=True, output=project.directory / "drv_plain")
    steps = 3000
    ref_bin = write_reference_bin(ref, cfg.dt, steps + cfg.horizon + 1, project.directory / "r.bin")
    return cfg, exe, plain, ref_bin, steps


def test_driver_under_sanitizers_with_nan_poses_and_failing_solver(sanitized):
    cfg, exe, _, ref_bin, steps = sanitized
    env = {"ASAN_OPTIONS": "detect_leaks=1:abort_on_error=0", "UBSAN_OPTIONS": "print_stacktrace=1"}
    ok = run_driver(exe, ref_bin, steps, (-0.3, -0.3, -0.5), nan_every=17, env=env)
    assert ok["returncode"] == 0, ok["stderr"][-2000:]
    assert "runtime error" not in ok["stderr"] and "ERROR: AddressSanitizer" not in ok["stderr"]
    assert ok["out_of_U"] == 0 and ok["bad_pose"] == steps // 17
    assert ok["fallbacks"] >= ok["bad_pose"]
    # Between the bad poses it tracks: the robot ends on the unit circle of the reference.
    assert abs(np.hypot(ok["final"][0], ok["final"][1] - 1.0) - 1.0) < 0.05
    failing = run_driver(exe, ref_bin, steps, (-0.3, -0.3, -0.5), nan_every=0, max_iter=1, env=env)
    assert failing["returncode"] == 0, failing["stderr"][-2000:]
    assert failing["out_of_U"] == 0
    assert failing["fallbacks"] > 0.5 * steps  # one ADMM iteration rarely meets the tolerance
    assert failing["shifted"] > 0 and failing["lqr_law"] > 0
    # NaN rows in the reference window: no solve on those steps, commands stay in U.
    data = np.fromfile(ref_bin, dtype="<f8", offset=4).reshape(-1, 5)
    data[500:503, 1] = np.nan
    data[1200, 4] = np.inf
    bad_ref = ref_bin.with_name("bad.bin")
    with bad_ref.open("wb") as f:
        f.write(np.int32(len(data)).tobytes() + data.tobytes())
    bad = run_driver(exe, bad_ref, steps, (-0.3, -0.3, -0.5), env=env)
    assert bad["returncode"] == 0, bad["stderr"][-2000:]
    # Windows holding a bad row: (3 + N) steps for rows 500-502, (1 + N) for row 1200.
    assert bad["out_of_U"] == 0 and bad["fallbacks"] >= (3 + cfg.horizon) + (1 + cfg.horizon)


@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind not installed")
def test_driver_under_valgrind(sanitized):
    cfg, _, plain, ref_bin, _ = sanitized
    res = run_driver(
        plain,
        ref_bin,
        400,
        (-0.3, -0.3, -0.5),
        nan_every=13,
        wrapper=["valgrind", "--error-exitcode=9", "--leak-check=full", "-q"],
    )
    assert res["returncode"] == 0, res["stderr"][-3000:]
    assert res["out_of_U"] == 0


@pytest.fixture(scope="module")
def small_mpc():
    return TrackingMPC(MPCConfig.from_terminal("none"), ConstantTwist(0.3, 0.3))


@pytest.mark.parametrize("prefix", ["1abc", "a-b", "int", "", "x" * 41, "a b"])
def test_bad_prefix_refused(small_mpc, tmp_path, prefix):
    with pytest.raises(CodegenError, match="prefix"):
        generate(small_mpc, tmp_path, prefix=prefix)


def test_unwritable_output_refused(small_mpc, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(CodegenError, match="cannot write"):
        generate(small_mpc, blocker / "sub", prefix="ok")


def test_cli_refuses_bad_prefix_and_output(tmp_path, capsys):
    assert (
        cli_main(["codegen", "--scenario", "circle", "--out", str(tmp_path), "--prefix", "9x"]) == 2
    )
    err = capsys.readouterr().err
    assert err.startswith("qpmpc: error:") and "prefix" in err and err.count("\n") == 1
    blocker = tmp_path / "f"
    blocker.write_text("")
    assert cli_main(["codegen", "--scenario", "circle", "--out", str(blocker / "d")]) == 2
    assert "cannot write" in capsys.readouterr().err


@pytest.mark.parametrize("bad", ["0", "-3", "1.5", "many"])
def test_cli_refuses_a_bad_iteration_cap(tmp_path, capsys, bad):
    out = tmp_path / "c"
    assert cli_main(["codegen", "--scenario", "circle", "--out", str(out), "--max-iter", bad]) == 2
    err = capsys.readouterr().err
    assert "--max-iter" in err and err.count("\n") == 1
    assert not out.exists()  # refused before any work


def test_generate_refuses_a_bad_iteration_cap(small_mpc, tmp_path):
    with pytest.raises(CodegenError, match="max_iter must be an integer >= 1"):
        generate(small_mpc, tmp_path / "p", max_iter=0)
    with pytest.raises(CodegenError, match="max_iter must be an integer"):
        generate(small_mpc, tmp_path / "p", max_iter=2.5)
    assert not (tmp_path / "p").exists()


def test_generate_and_build_use_no_network_and_no_shell(small_mpc, tmp_path, monkeypatch):
    calls = []
    real_run = subprocess.run

    def spy(cmd, *a, **k):
        assert isinstance(cmd, list) and all(isinstance(x, str) for x in cmd)
        assert not k.get("shell", False)
        calls.append(cmd)
        return real_run(cmd, *a, **k)

    def no_net(*a, **k):
        raise AssertionError("network access during codegen")

    monkeypatch.setattr(subprocess, "run", spy)
    monkeypatch.setattr(socket.socket, "connect", no_net)
    monkeypatch.setenv("QPMPC_CACHE_DIR", str(tmp_path / "cache"))  # no reuse of cached objects
    project = generate(small_mpc, tmp_path / "p", prefix="nonet")
    build(project)
    assert project.library.is_file() and len(calls) >= 3
    if shutil.which("nm"):  # no dynamic allocation anywhere in the library
        undefined = real_run(["nm", "-u", str(project.library)], capture_output=True, text=True)
        names = {line.split()[-1].split("@")[0] for line in undefined.stdout.splitlines()}
        assert not names & {"malloc", "calloc", "realloc", "free", "aligned_alloc"}


@pytest.mark.parametrize(
    "built", [("circle", "lqr", "reference")], indirect=True, ids=["circle-lqr"]
)
def test_twist_outside_the_tables_gets_cost_only_ingredients(built):
    """A reference the tables were not generated for: the C controller says so, imposes no
    terminal rows, and still tracks within U."""
    case, term, lin, cfg, ref, pose0, project = built
    other = ConstantTwist(0.2, -0.4)
    gen = load(project, cfg, other)
    res = [gen.step((0.0, 0.0, 0.0), 0.0)]
    assert res[0].terminal == "outside_tables"
    assert res[0].terminal_certified is False and res[0].terminal_imposed is False
    run = simulate(gen, pose0=(-0.1, 0.1, 0.1), duration=10.0)
    assert not run.fallback.any()
    assert np.all(run.command[:, 0] >= 0) and np.all(run.command[:, 0] <= cfg.v_max)
    assert np.all(np.abs(run.command[:, 1]) <= cfg.w_max)
    assert np.hypot(*run.error[-1, :2]) < 0.01


def test_simulate_generated_controller_from_the_cli(tmp_path, monkeypatch, capsys):
    """``qpmpc simulate --controller generated``: generated, built into the cache, run; a
    second run reuses the cached build."""
    monkeypatch.setenv("QPMPC_CACHE_DIR", str(tmp_path))
    out = tmp_path / "run.json"
    args = ["simulate", "--scenario", "circle", "--controller", "generated", "--duration", "3"]
    assert cli_main([*args, "--no-progress", "--json", str(out)]) == 0
    builds = sorted(p.name for p in (tmp_path / "codegen").iterdir() if p.is_dir())
    assert cli_main([*args, "--no-progress"]) == 0
    assert sorted(p.name for p in (tmp_path / "codegen").iterdir() if p.is_dir()) == builds
    assert '"controller": "generated"' in out.read_text().replace(": ", ": ")


@pytest.mark.skipif(shutil.which("make") is None, reason="make not installed")
def test_generated_makefile_builds_offline(small_mpc, tmp_path):
    """The project's own Makefile (our sources with -Werror) builds library and driver."""
    project = generate(small_mpc, tmp_path / "mk", prefix="mk")
    res = subprocess.run(["make", "-j2"], cwd=project.directory, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-2000:]
    for name in ("libmk.a", "libmk.so", "mk_driver"):
        assert (project.directory / name).is_file()


@pytest.mark.parametrize(
    "make",
    [
        lambda: TrackingMPC(MPCConfig.from_terminal("paper"), ConstantTwist(0.3, 0.3)),
        lambda: TrackingMPC(
            MPCConfig.from_terminal("none").replace(
                linearization="previous", relinearization="zoh"
            ),
            ConstantTwist(0.3, 0.3),
        ),
        lambda: TrackingMPC(
            MPCConfig.from_terminal("none", solver=SolverSettings(rescue="clarabel")),
            ConstantTwist(0.3, 0.3),
        ),
    ],
    ids=["paper-region", "rti-zoh", "rescue"],
)
def test_unsupported_controller_options_refused(make, tmp_path):
    with pytest.raises(CodegenError, match="supported|supports|no C counterpart"):
        generate(make(), tmp_path, prefix="nope")


def test_rti_is_generated_from_both_cli_commands(tmp_path, monkeypatch):
    """``--linearization previous`` reaches the generator from ``codegen`` and from
    ``simulate --controller generated``; the run equals the Python RTI controller's."""
    import json

    monkeypatch.setenv("QPMPC_CACHE_DIR", str(tmp_path / "cache"))
    out = tmp_path / "c"
    assert (
        cli_main(
            [
                "codegen",
                "--scenario",
                "circle",
                "--linearization",
                "previous",
                "--horizon",
                "8",
                "--out",
                str(out),
                "--prefix",
                "rti",
            ]
        )
        == 0
    )
    manifest = json.loads((out / "qpmpc_codegen.json").read_text())
    assert manifest["linearization"] == "previous" and manifest["horizon"] == 8
    assert "#define RTI_LIN_PREVIOUS 1" in (out / "rti_data.h").read_text()
    runs = {}
    for ctl in ("generated", "mpc"):
        path = tmp_path / f"{ctl}.json"
        args = [
            "simulate",
            "--scenario",
            "circle",
            "--controller",
            ctl,
            "--duration",
            "3",
            "--linearization",
            "previous",
            "--no-progress",
            "--json",
            str(path),
        ]
        assert cli_main(args) == 0
        runs[ctl] = json.loads(path.read_text())
    assert runs["generated"]["controller"] == "generated"
    np.testing.assert_allclose(
        runs["generated"]["command"], runs["mpc"]["command"], rtol=0, atol=1e-6
    )


def test_readme_c_example_compiles_against_a_generated_project(tmp_path):
    """The README's C snippet (a robot program calling the generated step) compiles as written
    against ``qpmpc codegen ... --prefix robot``'s header (warnings are errors)."""
    import re
    from pathlib import Path

    from qpmpc.codegen.build import compiler

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    (block,) = re.findall(r"```c\n(.*?)```", readme, flags=re.S)
    assert "--prefix robot" in readme
    project = generate(
        TrackingMPC(MPCConfig.from_terminal("none", horizon=5), ConstantTwist(0.3, 0.3)),
        tmp_path / "robot_c",
        prefix="robot",
    )
    head = [ln for ln in block.splitlines() if ln.startswith("#include")]
    body = [ln for ln in block.splitlines() if not ln.startswith("#include")]
    src = "\n".join(
        [
            *head,
            "int main(void) {",
            "double t = 0.0, pose[3] = {0.0, 0.0, 0.0};",
            *body,
            "return 0;",
            "}",
            "",
        ]
    )
    (tmp_path / "robot_main.c").write_text(src)
    cmd = [
        compiler(),
        "-std=c99",
        "-Wall",
        "-Wextra",
        "-Werror",
        "-fsyntax-only",
        "-I",
        str(project.directory),
        str(tmp_path / "robot_main.c"),
    ]
    res = subprocess.run(cmd, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-2000:]


@pytest.mark.parametrize(
    "built", [("circle", "none", "reference")], indirect=True, ids=["circle-none"]
)
def test_vectors_build_refuses_a_window_it_was_not_generated_for(built):
    """The fixed-matrix ("vectors") controller on another twist: every step is refused with a
    precise error (the binding) and a safe command in U (the C step's fallback), never a solve
    of the wrong model; the fixed-rate loop counts it and goes on."""
    from qpmpc import FixedRateLoop, InputError
    from qpmpc.model.metrics import input_violation

    case, term, lin, cfg, ref, pose0, project = built
    other = ConstantTwist(0.2, -0.4)
    gen = load(project, cfg, other)
    with pytest.raises(InputError, match="not the one this controller was generated for"):
        gen.step((0.0, 0.0, 0.0), 0.0)
    res = FixedRateLoop(gen).run((0.0, 0.0, 0.0), steps=20)
    assert res.events["bad_measurement"] == 20
    assert input_violation(res.command, cfg.v_max, cfg.w_max) == 0.0
    # On its own reference it solves again (the refused steps left its state alone).
    again = load(project, cfg, ref)
    assert not again.step(pose0, 0.0).fallback


@pytest.mark.parametrize(
    "make, why",
    [
        (
            lambda: TrackingMPC(
                MPCConfig.from_terminal("lqr", linearization="reference"), ConstantTwist(0.3, 0.3)
            ),
            "rows",
        ),
        (
            lambda: TrackingMPC(
                MPCConfig.from_terminal("none", linearization="reference"), Lemniscate(30.0, 0.4)
            ),
            "twist",
        ),
        (
            lambda: TrackingMPC(
                MPCConfig.from_terminal("none").replace(linearization="previous"),
                ConstantTwist(0.3, 0.3),
            ),
            "every step",
        ),
        (
            lambda: TrackingMPC(
                MPCConfig.from_terminal("lqr-cost", linearization="reference"),
                ConstantTwist(0.3, 0.3),
            ),
            "terminal cost",
        ),
    ],
    ids=["terminal-rows", "varying-twist", "rti", "dare-cost"],
)
def test_vectors_refused_where_the_matrices_change(make, why, tmp_path):
    mpc = make()
    with pytest.raises(CodegenError, match=f"'vectors' does not fit.*{why}"):
        generate(mpc, tmp_path, prefix="vec", duration=5.0, parameters="vectors")
    assert generate(mpc, tmp_path, prefix="vec", duration=5.0).manifest["osqp_parameters"] == (
        "matrices"
    )
    with pytest.raises(CodegenError, match="parameters must be one of"):
        generate(mpc, tmp_path, prefix="vec", parameters="both")

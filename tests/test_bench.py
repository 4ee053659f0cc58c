"""The benchmark suite (``python -m bench``) in a tiny mode, and its plain-OSQP baseline.

No timing is asserted: the suite's figures are measurements. What is checked: the JSON contract
(keys and shapes other tools read), that the plots are real PNG images, the ``qpmpc bench``
entry point (results outside the tracked tree, the suite loaded without touching ``sys.path``,
one line and exit 2 from an install without the checkout), and that the baseline solves the QP
it says it solves (its model against ``scipy.linalg.expm`` and an exact simulation, its optimum
against an independent solver) and that this is the QP of ``mpc`` (same commands and
iterations in closed loop).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
import scipy.sparse as sp

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from bench.plain_osqp import PlainOSQPController, robot_frame_error, zoh  # noqa: E402
from qpmpc import ConstantTwist, Lemniscate, MPCConfig, TrackingMPC, get_scenario  # noqa: E402
from qpmpc.cli.main import main as qpmpc_main  # noqa: E402
from qpmpc.model.models import unicycle_step  # noqa: E402

CONTRACT_CONTROLLERS = {
    "mpc",
    "mpc-default",
    "mpc-previous",
    "nmpc",
    "plain-osqp",
    "generated",
    "generated-c",
    "plain-osqp-precomputed",
    "nmpc-plain",
}
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory) -> tuple[dict, Path, subprocess.CompletedProcess]:
    out = tmp_path_factory.mktemp("bench")
    cmd = [
        sys.executable,
        "-m",
        "bench",
        "--cases",
        "reference,controllers,horizon",
        "--controllers",
        "mpc,plain-osqp-precomputed",
        "--scenario",
        "circle",
        "--steps",
        "300",
        "--warmup",
        "20",
        "--horizons",
        "10,20",
        "--name",
        "tiny",
        "--out",
        str(out),
        "--json",
        str(out / "copy" / "contract.json"),
    ]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads((out / "tiny.json").read_text()), out, proc


def test_json_contract_keys(tiny_run):
    doc, out, _ = tiny_run
    m = doc["machine"]
    for key in ("cpu_model", "cores", "python", "versions", "load_before", "load_after"):
        assert key in m
    assert m["versions"]["numpy"] == np.__version__
    assert set(doc["controllers"]) == CONTRACT_CONTROLLERS
    for name, row in doc["controllers"].items():
        assert {"p50_us", "p99_us", "max_us"} <= set(row), name
    for name in ("mpc", "plain-osqp", "plain-osqp-precomputed"):  # measured, over the asked steps
        row = doc["controllers"][name]
        assert 0 < row["p50_us"] <= row["p99_us"] <= row["max_us"]
        assert row["steps_timed"] == 300
        assert row["cpu_p50_us"] > 0
        assert row["p50_over_plain_osqp"] == pytest.approx(
            row["p50_us"] / doc["controllers"]["plain-osqp"]["p50_us"]
        )
    agree = doc["controllers"]["plain-osqp"]["agreement"]  # the same QP as mpc, posed
    assert agree["versus"] == "mpc" and agree["steps"] == 320
    # mpc poses it with its fixed scaling (OSQP's off), the plain loop lets OSQP scale: both
    # solve it to eps 1e-5, so commands agree to OSQP's resolution (measured 3.3e-7 on figure8,
    # 4.5e-6 here), not bitwise, and the iterations differ on part or nearly all of the steps.
    assert agree["max_command_difference"] < 2e-3
    assert 0.0 <= agree["iterations_equal_fraction"] <= 1.0
    assert doc["controllers"]["nmpc"]["p50_us"] is None  # not selected: present, empty
    assert [r["horizon"] for r in doc["horizon_scaling"]] == [10, 20]
    for r in doc["horizon_scaling"]:
        assert {"horizon", "p50_us", "p99_us"} <= set(r)
        assert 0 < r["p50_us"] <= r["p99_us"]
    assert {t["target"] for t in doc["targets"]}  # every target listed, measured or not
    # --json writes the same document.
    assert json.loads((out / "copy" / "contract.json").read_text()) == doc
    assert (out / "tiny.md").read_text().startswith("# qpmpc benchmark `tiny`")


def test_plots_are_png_images(tiny_run):
    import matplotlib.image

    doc, out, _ = tiny_run
    plots = [Path(p) for p in doc["plots"]]
    assert {p.name for p in plots} == {"tiny_stages.png", "tiny_horizon.png", "tiny_cost_time.png"}
    for p in plots:
        assert p.read_bytes()[:8] == PNG_MAGIC
        img = matplotlib.image.imread(p)
        assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100
        assert np.ptp(img[..., :3]) > 0  # something is drawn


def test_bad_options_one_line_exit_2(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "bench", "--cases", "nope", "--out", str(tmp_path)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "unknown case" in proc.stderr


@pytest.mark.parametrize(
    "flags,match",
    [
        (["--instructions", "--instr-scenarios", "nope"], "unknown --instr-scenarios"),
        (["--instructions", "--instr-terminals", "lqr"], "unknown --instr-terminals"),
        (["--instructions", "--instr-kinds", "fortran"], "unknown --instr-kinds"),
        (["--instructions", "--instr-steps", "0"], "--instr-steps must be >= 1"),
        (["--instructions", "--instr-warmup", "-1"], "--instr-warmup must be >= 0"),
    ],
)
def test_bad_instruction_options_one_line_exit_2(tmp_path, capsys, flags, match):
    from bench.__main__ import main as bench_main

    assert bench_main([*flags, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.strip().count("\n") == 0 and match in err
    assert not list(tmp_path.glob("*.json"))  # nothing ran


@pytest.mark.skipif(not hasattr(os, "sched_getaffinity"), reason="no CPU affinity on this OS")
def test_timed_cases_run_pinned_to_one_usable_cpu_and_restore_the_affinity(tmp_path, capsys):
    from bench.__main__ import main as bench_main
    from bench.machine import pin_target, pinned

    usable = sorted(os.sched_getaffinity(0))
    assert pin_target(usable[-1]) == usable[-1] and pin_target(usable[0]) == usable[0]
    assert pin_target(None) is None and pin_target(-1) is None  # not pinned by default
    with pinned(usable[0]):
        assert os.sched_getaffinity(0) == {usable[0]}
    assert sorted(os.sched_getaffinity(0)) == usable
    with pytest.raises(RuntimeError), pinned(usable[-1]):
        raise RuntimeError("a failing case")
    assert sorted(os.sched_getaffinity(0)) == usable  # restored on the way out too
    bad = max(usable) + 1
    assert bench_main(["--cases", "controllers", "--cpu", str(bad), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.strip().count("\n") == 0 and f"--cpu {bad} is not one of" in err
    assert not list(tmp_path.glob("*.json"))


def test_instruction_case_without_valgrind_says_so_in_one_line(monkeypatch):
    from bench import callgrind, case_instructions

    monkeypatch.setattr(callgrind, "callgrind", lambda: None)
    lines = []
    doc = case_instructions.run(10, 2, log=lines.append)
    assert set(doc) == {"skipped"} and "valgrind is not installed" in doc["skipped"]
    assert len(lines) == 1 and "\n" not in lines[0]


def test_qpmpc_bench_without_checkout_says_how(monkeypatch, capsys):
    import qpmpc.cli.bench as cli_bench

    assert cli_bench.find_suite() == ROOT  # the editable checkout is found
    monkeypatch.setattr(cli_bench, "find_suite", lambda: None)
    assert qpmpc_main(["bench", "--quick"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "python -m bench" in err


def test_qpmpc_bench_loads_the_suite_without_touching_sys_path(monkeypatch):
    import qpmpc.cli.bench as cli_bench

    monkeypatch.delitem(sys.modules, "bench", raising=False)
    monkeypatch.delitem(sys.modules, "bench.options", raising=False)
    before = list(sys.path)
    monkeypatch.setattr(sys, "path", [p for p in before if Path(p or ".").resolve() != ROOT])
    path = list(sys.path)
    mod = cli_bench.load_suite(ROOT, "options")
    assert Path(mod.__file__).resolve() == ROOT / "bench" / "options.py"
    assert sys.path == path


def test_an_installed_package_without_the_checkout_says_what_it_needs(tmp_path):
    """qpmpc copied alone (as a wheel installs it) into an unrelated directory that has a
    foreign ``bench/``: ``qpmpc bench`` runs nothing of it and says what it needs."""
    import shutil

    site = tmp_path / "site"
    shutil.copytree(
        ROOT / "qpmpc", site / "qpmpc", symlinks=True, ignore=shutil.ignore_patterns("__pycache__")
    )
    work = tmp_path / "work"
    (work / "bench").mkdir(parents=True)
    (work / "bench" / "__init__.py").write_text("")
    (work / "bench" / "__main__.py").write_text("raise SystemExit('foreign suite ran')\n")
    (work / "bench" / "options.py").write_text("raise SystemExit('foreign suite ran')\n")
    code = "import sys; from qpmpc.cli.main import main; sys.exit(main(sys.argv[1:]))"
    env = {**__import__("os").environ, "PYTHONPATH": str(site)}
    proc = subprocess.run(
        [sys.executable, "-c", code, "bench", "--quick"],
        cwd=work,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stderr
    err = proc.stderr.strip()
    assert err.count("\n") == 0 and "source checkout" in err and "foreign" not in err


def _git_state() -> str | None:
    try:
        out = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=all"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=60,
        )
    except OSError:
        return None
    return out.stdout if out.returncode == 0 else None


def test_qpmpc_bench_writes_outside_the_tracked_tree(tmp_path):
    """Default ``--out``: ``./bench-results`` of the working directory (git-ignored in the
    checkout); nothing of the checkout changes, whatever the working directory."""
    before = _git_state()
    if before is None:
        pytest.skip("not a git checkout (or no git): cannot compare the tracked tree")
    mtimes = {p: p.stat().st_mtime_ns for p in (ROOT / "bench" / "results").glob("quick.*")}
    code = "import sys; from qpmpc.cli.main import main; sys.exit(main(sys.argv[1:]))"
    mine = ROOT / "bench-results"  # a developer's own results there are kept as they were
    had_dir = mine.is_dir()
    saved = {p: p.read_bytes() for p in mine.glob("quick.*")} if had_dir else {}
    try:
        for cwd in (tmp_path, ROOT):
            proc = subprocess.run(
                [
                    sys.executable,
                    "-c",
                    code,
                    "bench",
                    "--quick",
                    "--cases",
                    "reference",
                    "--no-plots",
                ],
                cwd=cwd,
                capture_output=True,
                text=True,
                timeout=300,
            )
            assert proc.returncode == 0, proc.stderr[-2000:]
            doc = json.loads((cwd / "bench-results" / "quick.json").read_text())
            assert doc["reference_window"]
        assert _git_state() == before
    finally:
        if had_dir:
            for p in mine.glob("quick.*"):
                p.unlink()
            for p, data in saved.items():
                p.write_bytes(data)
        else:
            __import__("shutil").rmtree(mine, ignore_errors=True)
    assert {p: p.stat().st_mtime_ns for p in mtimes} == mtimes


def test_baseline_zoh_matches_expm():
    v = np.array([0.3, 0.0, 0.45, 0.2, 0.1])
    w = np.array([0.3, 0.0, -1.0, 1e-9, 5e-5])
    dt = 0.1
    A, B = zoh(v, w, dt)
    for k in range(v.size):
        Ac = np.array([[0.0, w[k], 0.0], [-w[k], 0.0, v[k]], [0.0, 0.0, 0.0]])
        Bc = np.array([[-1.0, 0.0], [0.0, 0.0], [0.0, -1.0]])
        M = np.zeros((5, 5))
        M[:3, :3], M[:3, 3:] = Ac * dt, Bc * dt
        E = scipy.linalg.expm(M)
        np.testing.assert_allclose(A[k], E[:3, :3], atol=1e-13)
        np.testing.assert_allclose(B[k], E[:3, 3:], atol=1e-13)


def _held_and_model(reference, t, N, dt, v_max, w_max):
    """The stated model, independently: held twists from the SE(2) logarithm of the reference's
    relative poses (``scipy.linalg.logm``), ``A_k, B_k`` by ``expm`` and ``c_k`` by simulating
    the robot with the held twist from zero error (the exact unicycle and the reference poses)."""
    ref = reference.horizon(t, dt, N)

    def hom(q):
        c, s = np.cos(q[2]), np.sin(q[2])
        return np.array([[c, -s, q[0]], [s, c, q[1]], [0.0, 0.0, 1.0]])

    held, As, Bs, cs = [], [], [], []
    for k in range(N):
        L = np.real(scipy.linalg.logm(np.linalg.solve(hom(ref[k]), hom(ref[k + 1])))) / dt
        v, w = np.clip(L[0, 2], 0.0, v_max), np.clip(L[1, 0], -w_max, w_max)
        held.append((v, w))
        Ac = np.array([[0.0, w, 0.0], [-w, 0.0, v], [0.0, 0.0, 0.0]])
        M = np.zeros((5, 5))
        M[:3, :3], M[:3, 3:] = Ac * dt, np.array([[-1, 0], [0, 0], [0, -1.0]]) * dt
        E = scipy.linalg.expm(M)
        As.append(E[:3, :3])
        Bs.append(E[:3, 3:])
        q1 = unicycle_step(ref[k, :3], np.array([v, w]), dt)  # robot on the reference at t_k
        cs.append(robot_frame_error(q1, ref[k + 1]))
    return ref, np.array(held), As, Bs, cs


@pytest.mark.parametrize("reference", [ConstantTwist(0.3, 0.3), Lemniscate(30.0, 0.4)])
def test_baseline_solves_its_stated_qp(reference):
    """Its optimum matches Clarabel on its own QP data, and that QP is the stated one: the plan
    follows the expm model at the logm held twists plus the simulated residual from the measured
    error, and the objective is the stated cost of that plan."""
    import qpsolvers

    cfg = MPCConfig.from_terminal("none", horizon=12)
    ctl = PlainOSQPController(cfg, reference)
    pose, t = np.array([-0.2, 0.25, 0.4]), 1.3
    res = ctl.step(pose, t)
    assert res.status_val == 1 and not res.fallback
    P, q, A, lo, hi = ctl.qp_data()
    N, dt, nx = cfg.horizon, cfg.dt, ctl.nx
    eq = lo == hi
    Pf = P.toarray()
    Pf = Pf + Pf.T - np.diag(Pf.diagonal())  # full symmetric from the upper triangle
    Ad = A.toarray()
    z = qpsolvers.solve_qp(
        sp.csc_matrix(Pf),
        q,
        G=sp.csc_matrix(np.vstack([Ad[~eq], -Ad[~eq]])),
        h=np.concatenate([hi[~eq], -lo[~eq]]),
        A=sp.csc_matrix(Ad[eq]),
        b=lo[eq],
        solver="clarabel",
    )
    x_osqp = np.array(ctl.solver._solver.solution.x)
    # OSQP at eps 1e-5 against an interior point: the inputs agree to its resolution.
    np.testing.assert_allclose(x_osqp[nx : nx + 2], z[nx : nx + 2], atol=2e-3)
    ref, held, As, Bs, cs = _held_and_model(reference, t, N, dt, cfg.v_max, cfg.w_max)
    p = z[:nx].reshape(N + 1, 3)
    du = z[nx:].reshape(N, 2)
    np.testing.assert_allclose(p[0], robot_frame_error(pose, ref[0]), atol=1e-9)
    for k in range(N):
        np.testing.assert_allclose(p[k + 1], As[k] @ p[k] + Bs[k] @ du[k] + cs[k], atol=1e-8)
    # The box is U exactly: u = held + du.
    assert np.all(held + du >= [0.0 - 1e-7, -cfg.w_max - 1e-7])
    assert np.all(held + du <= [cfg.v_max + 1e-7, cfg.w_max + 1e-7])
    Q, R = np.asarray(cfg.Q), np.asarray(cfg.P)
    d = ref[:-1, 3:5] - held  # the twist sampled at the stage start, minus the held one
    cost = sum(dt * (p[k] @ Q @ p[k] + (du[k] - d[k]) @ R @ (du[k] - d[k])) for k in range(N))
    cost += 0.5 * p[N] @ p[N]
    const = dt * sum(d[k] @ R @ d[k] for k in range(N))
    assert 0.5 * z @ Pf @ z + q @ z + const == pytest.approx(cost, rel=1e-9)
    # The command is the first planned input, inside U.
    assert 0.0 <= res.u[0] <= cfg.v_max and abs(res.u[1]) <= cfg.w_max


def _same_qp_data(mpc, plain) -> bool:
    """Whether the controller holds its QP exactly as the plain loop states it (same variables,
    rows and numbers to rounding) and runs OSQP with the same settings."""
    a, b = mpc.qp.matrices(), plain.qp_data()
    if a[2].shape != b[2].shape:
        return False
    same = all(abs(x - y).max() <= 1e-12 for x, y in ((a[0], b[0]), (a[2], b[2])))
    same = same and all(np.abs(a[i] - b[i]).max() <= 1e-12 for i in (1, 3, 4))  # q, l, u
    sa, sb = mpc.qp.solver._solver.get_settings(), plain.solver._solver.get_settings()
    keys = ("scaling", "eps_abs", "eps_rel", "check_termination", "adaptive_rho")  # rho adapts
    return same and all(getattr(sa, k) == getattr(sb, k) for k in keys)


@pytest.mark.parametrize("scenario", ["figure8", "circle"])
@pytest.mark.parametrize("precomputed", [0, 200])
def test_baseline_is_the_qp_of_mpc_with_terminal_none(scenario, precomputed):
    """The plain loop steps along ``TrackingMPC``'s (``--terminal none``) closed loop. While the
    controller holds the QP as the plain loop states it, with the same OSQP settings, the
    commands are equal to rounding with the same iterations (measured 2e-15); a controller that
    poses the QP otherwise (e.g. its own fixed scaling, OSQP's off) must still solve the same
    problem: commands within OSQP's resolution at eps 1e-5."""
    sc = get_scenario(scenario)
    cfg = MPCConfig.from_terminal("none", **sc.config)
    ref = sc.reference()
    mpc = TrackingMPC(cfg.replace(linearization="reference"), ref)  # the bench's `mpc`
    plain = PlainOSQPController(cfg, ref, precomputed=precomputed)
    q = np.array(sc.pose0, float)
    du, same_iters, identical = [], [], None
    for k in range(150):
        a, b = mpc.step(q, k * cfg.dt), plain.step(q, k * cfg.dt)
        if identical is None:
            identical = _same_qp_data(mpc, plain)
        du.append(np.abs(a.u - b.u).max())
        same_iters.append(a.iterations == b.iterations)
        q = unicycle_step(q, a.u, cfg.dt)
    if identical:  # ADMM from bitwise-close data: differences stay at rounding level
        assert max(du) < 1e-9
        assert all(same_iters)
    else:  # two encodings of one QP, each solved to eps 1e-5: commands agree to ~1e-4
        assert max(du) < 2e-3


@pytest.mark.parametrize("scenario,terminal", [("circle", "default"), ("figure8", "none")])
def test_plain_nmpc_solves_the_problem_of_the_project_nmpc(scenario, terminal):
    """The CasADi baseline (own model, stage data and shift) and ``NonlinearMPC`` on the same
    closed loop: same commands to IPOPT's resolution (tol 1e-8; measured 4e-8 on figure8), with
    the certified terminal set (circle: one twist cell, a cheap set) and without."""
    pytest.importorskip("casadi")
    from bench.plain_nmpc import PlainCasadiNMPC
    from qpmpc import NonlinearMPC

    sc = get_scenario(scenario)
    kw = dict(sc.config)
    cfg = MPCConfig(**kw) if terminal == "default" else MPCConfig.from_terminal(terminal, **kw)
    ref = sc.reference()
    loops = {}
    for name, ctl in (("project", NonlinearMPC(cfg, ref)), ("plain", PlainCasadiNMPC(cfg, ref))):
        q, u = np.array(sc.pose0, float), []
        for k in range(30):
            r = ctl.step(q, k * cfg.dt)
            assert not r.fallback, (name, k)
            u.append(r.u)
            q = unicycle_step(q, r.u, cfg.dt)
        loops[name] = np.array(u)
    assert np.abs(loops["plain"] - loops["project"]).max() < 1e-6

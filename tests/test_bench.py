"""The benchmark suite (``python -m bench``) in a tiny mode, and its plain-OSQP baseline.

No timing is asserted: the suite's figures are measurements. What is checked: the JSON contract
(keys and shapes other tools read), that the plots are real PNG images, the ``qpmpc bench``
entry point, and that the baseline solves the QP it says it solves (its model against
``scipy.linalg.expm``, its optimum against an independent solver).
"""

from __future__ import annotations

import json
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
from qpmpc import ConstantTwist, Lemniscate, MPCConfig  # noqa: E402
from qpmpc.cli.main import main as qpmpc_main  # noqa: E402

CONTRACT_CONTROLLERS = {
    "mpc",
    "mpc-default",
    "mpc-previous",
    "nmpc",
    "plain-osqp",
    "generated",
    "generated-c",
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
        "mpc",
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
    for name in ("mpc", "plain-osqp"):  # measured: numbers, ordered, over the asked steps
        row = doc["controllers"][name]
        assert 0 < row["p50_us"] <= row["p99_us"] <= row["max_us"]
        assert row["steps_timed"] == 300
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


def test_qpmpc_bench_without_checkout_says_how(monkeypatch, capsys):
    import qpmpc.cli.bench as cli_bench

    assert cli_bench.find_suite() == ROOT  # the editable checkout is found
    monkeypatch.setattr(cli_bench, "find_suite", lambda: None)
    assert qpmpc_main(["bench", "--quick"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "python -m bench" in err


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


@pytest.mark.parametrize("reference", [ConstantTwist(0.3, 0.3), Lemniscate(30.0, 0.4)])
def test_baseline_solves_its_stated_qp(reference):
    """Its optimum matches Clarabel on its own QP data, and that QP is the stated one: the plan
    follows the expm-discretized model from the measured error, and the objective is the stated
    cost of that plan."""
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
    # OSQP at eps 1e-4 against an interior point: the inputs agree to its resolution.
    np.testing.assert_allclose(x_osqp[nx : nx + 2], z[nx : nx + 2], atol=2e-3)
    # The stated model, independently: expm per stage on the mean end twists.
    ref = reference.horizon(t, dt, N)
    twist = 0.5 * (ref[:-1, 3:5] + ref[1:, 3:5])
    p = z[:nx].reshape(N + 1, 3)
    du = z[nx:].reshape(N, 2)
    np.testing.assert_allclose(p[0], robot_frame_error(pose, ref[0]), atol=1e-9)
    for k in range(N):
        Ac = np.array([[0, twist[k, 1], 0], [-twist[k, 1], 0, twist[k, 0]], [0, 0, 0.0]])
        M = np.zeros((5, 5))
        M[:3, :3], M[:3, 3:] = Ac * dt, np.array([[-1, 0], [0, 0], [0, -1.0]]) * dt
        E = scipy.linalg.expm(M)
        np.testing.assert_allclose(p[k + 1], E[:3, :3] @ p[k] + E[:3, 3:] @ du[k], atol=1e-8)
    Q, R = np.asarray(cfg.Q), np.asarray(cfg.P)
    cost = sum(dt * (p[k] @ Q @ p[k] + du[k] @ R @ du[k]) for k in range(N)) + 0.5 * p[N] @ p[N]
    assert 0.5 * z @ Pf @ z == pytest.approx(cost, rel=1e-9)
    # The command is the first planned input, inside U.
    assert 0.0 <= res.u[0] <= cfg.v_max and abs(res.u[1]) <= cfg.w_max

"""The generated C controller with the terminal grid (``terminal_twists="grid"``, the codegen
default): one figure8 build run on references it was not generated from equals the Python grid
controller (commands, iterations, fallbacks, terminal reports), and has the certified set on the
steps of any path whose twist stays in the grid's box (counted from the C step's info). The
default grid is built once for the module (cold in the suite's temporary store: ~15-30 s)."""

import shutil

import numpy as np
import pytest

from qpmpc import Lemniscate, MPCConfig, SampledReference, TrackingMPC, simulate
from qpmpc.codegen import build, generate, load
from qpmpc.terminal.grid_layout import GridParams

pytestmark = pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")

CFG = MPCConfig(terminal_twists="grid")


def s_curve() -> SampledReference:
    """v 0.25-0.35 m/s, |w| <= 0.6 rad/s, 40 s (the issue's S-curve: 51 % certified on the
    reference-mode figure8 build)."""
    t = np.arange(0.0, 40.0, 0.05)
    return SampledReference.from_twists(t, 0.3 + 0.05 * np.cos(0.2 * t), 0.6 * np.sin(0.25 * t))


def wavy_csv(path, seed: int = 5, duration: float = 30.0) -> SampledReference:
    """A random smooth reference (v about 0.2-0.4, |w| <= 0.8), written to CSV and read back."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration, 0.05)
    v = 0.3 + sum(0.045 * np.sin(rng.uniform(0.1, 0.5) * t + rng.uniform(0, 6)) for _ in range(3))
    w = sum(0.27 * np.sin(rng.uniform(0.1, 0.6) * t + rng.uniform(0, 6)) for _ in range(3))
    SampledReference.from_twists(t, v, w, start=(0.0, 0.0, 0.3)).to_csv(path)
    return SampledReference.from_csv(path)


def sweep(duration: float = 90.0) -> SampledReference:
    """A path that sweeps the whole covered box: v from 0.1 v_max to 0.97 v_max and back,
    w over +-0.97 w_max faster (a Lissajous over the box)."""
    t = np.arange(0.0, duration, 0.05)
    lo, hi = 0.1 * CFG.v_max, 0.97 * CFG.v_max
    v = lo + (hi - lo) * 0.5 * (1.0 - np.cos(2 * np.pi * t / 45.0))
    w = 0.97 * CFG.w_max * np.sin(2 * np.pi * t / 7.3)
    return SampledReference.from_twists(t, v, w)


@pytest.fixture(scope="module")
def project(tmp_path_factory):
    """The figure8 build with the grid (20 s run), compiled."""
    mpc = TrackingMPC(CFG, Lemniscate(period=30.0, peak_speed=0.4), prepare_terminal=False)
    proj = generate(mpc, tmp_path_factory.mktemp("grid_figure8"), prefix="gtmpc", duration=20.0)
    build(proj)
    return proj


def test_manifest_reports_the_grid_and_packed_tables(project):
    m = project.manifest
    assert m["terminal_mode"] == "certified-grid" and m["terminal_twists"] == "grid"
    # Every set of the grid is tabulated, whatever the generation-time reference.
    mpc = TrackingMPC(CFG, Lemniscate(period=30.0, peak_speed=0.4), prepare_terminal=False)
    grid = mpc.terminal.grid
    assert m["terminal_sets"] == len({id(s) for s in grid.entries.values() if s is not None}) // (
        2 if grid.mirrored else 1
    )
    assert m["terminal_rows"] == min(4, mpc.terminal.max_set_rows) == 4  # slot rows
    tb = m["table_bytes"]
    # Packed rows: H is 3 reals per stored row, h one; no padding, no H / h beside them.
    rows = tb["set_h"] // 8
    assert tb["set_H"] == 24 * rows and "set_Hh" not in tb and "set_m" not in tb
    assert rows == sum(len(s.h) for s in grid.certified_sets()) // (2 if grid.mirrored else 1)
    assert tb["total"] == sum(v for k, v in tb.items() if k != "total")


@pytest.mark.parametrize("which", ["s-curve", "csv"])
def test_grid_build_on_another_reference_equals_python(project, which, tmp_path):
    """A reference not used at generation: same commands within 1e-6 (observed ~1e-15), same
    iterations and fallbacks, same per-step terminal report (set found, rows imposed)."""
    ref = s_curve() if which == "s-curve" else wavy_csv(tmp_path / "ref.csv")
    pose0, duration = (0.05, -0.05, 0.1), 30.0
    rows = project.manifest["terminal_rows"]
    py_ctl = TrackingMPC(CFG, ref, prepare_terminal=False, terminal_rows=rows)
    py = simulate(py_ctl, pose0=pose0, duration=duration)
    c = simulate(load(project, CFG, ref), pose0=pose0, duration=duration)
    np.testing.assert_allclose(c.command, py.command, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(c.iterations, py.iterations)
    np.testing.assert_array_equal(c.fallback, py.fallback)
    for key in ("steps", "steps_certified", "steps_imposed", "steps_uncertified"):
        assert c.terminal[key] == py.terminal[key], (key, c.terminal, py.terminal)
    assert c.terminal["steps_imposed"] > 0  # the rows were really in the QP


def test_fallback_law_is_the_grid_law_in_python_and_c(project):
    """The fallback law (no plan: the LQR law at the reference twist) from the interpolated
    grid gains, equal in C and Python at twists off every node, both signs of w and below the
    gains' speed floor."""
    ref = s_curve()
    rows = project.manifest["terminal_rows"]
    py = TrackingMPC(CFG, ref, prepare_terminal=False, terminal_rows=rows)
    gen = load(project, CFG, ref)
    assert type(py.safe.lqr).__name__ == "LQRGrid" and py.safe.lqr is py.terminal.fallback_lqr
    rng = np.random.default_rng(3)
    for t in rng.uniform(0.0, 39.0, 25):
        pose = ref.at([t])[0, :3] + rng.normal(0, 0.05, 3)
        a, sa = py.fallback_command(t, pose)
        b, sb = gen.fallback_command(t, pose)
        assert sa == sb
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-12)


def test_certified_set_on_every_step_of_paths_in_the_box(project, tmp_path):
    """Coverage target: >= 99 % of steps with the certified set for references whose twist
    stays in the covered box (v_r >= 0.1 v_max), counted from the C step's info; a path below
    the minimum speed is reported uncertified, with the cost-only ingredients."""
    lay_v_lo = GridParams().v_min_frac * CFG.v_max
    for ref, duration in (
        (s_curve(), 39.0),
        (wavy_csv(tmp_path / "w.csv", 9, 60.0), 58.0),
        (sweep(), 88.0),
    ):
        twists = ref.at(np.arange(0.0, duration + 3.0, CFG.dt))[:, 3:5]
        assert twists[:, 0].min() >= lay_v_lo
        gen = load(project, CFG, ref, timing=False)
        pose = ref.at([0.0])[0, :3]
        n = int(duration / CFG.dt)
        kinds = []
        for k in range(n):
            res = gen.step(pose, k * CFG.dt)
            kinds.append(res.terminal)
            pose = simulate_unicycle(pose, res.u, CFG.dt)
        share = kinds.count("certified_set") / n
        assert share >= 0.99, (ref.name, share, {s: kinds.count(s) for s in set(kinds)})
    slow = SampledReference.from_twists(
        np.arange(0.0, 10.0, 0.05), 0.03 * np.ones(200), 0.1 * np.ones(200)
    )
    gen = load(project, CFG, slow, timing=False)
    assert gen.step(slow.at([0.0])[0, :3], 0.0).terminal == "uncertified"


def simulate_unicycle(pose, u, dt: float) -> np.ndarray:
    """Exact unicycle step of ``dt`` [s] with the command ``u = (v, w)``."""
    x, y, th = pose
    v, w = u
    if abs(w) < 1e-9:
        return np.array([x + v * dt * np.cos(th), y + v * dt * np.sin(th), th])
    th1 = th + w * dt
    return np.array(
        [x + v / w * (np.sin(th1) - np.sin(th)), y - v / w * (np.cos(th1) - np.cos(th)), th1]
    )


def test_single_precision_grid_build_tracks_like_double(project, tmp_path):
    """``--precision single`` with the grid (issue 18 item 4 on the new default): on the S-curve
    the float build's commands are within 1e-3 of the double build's (measured 1.2e-6), with no
    more fallbacks, the certified set on the same steps and a final error under 2 mm."""
    mpc = TrackingMPC(CFG, Lemniscate(period=30.0, peak_speed=0.4), prepare_terminal=False)
    single = generate(mpc, tmp_path / "single", prefix="gsmpc", duration=20.0, precision="single")
    build(single)
    ref = s_curve()
    runs = {
        k: simulate(load(p, CFG, ref), pose0=(0.05, -0.05, 0.1), duration=20.0)
        for k, p in (("double", project), ("single", single))
    }
    d, s = runs["double"], runs["single"]
    np.testing.assert_allclose(s.command, d.command, rtol=0, atol=1e-3)
    assert s.fallback.sum() <= d.fallback.sum()
    assert s.terminal["steps_certified"] == d.terminal["steps_certified"] == 200
    assert np.hypot(*(s.pose[-1, :2] - ref.at([20.0])[0, :2])) < 2e-3


def test_build_cap_is_the_derived_default_and_binds_as_in_python(project):
    """The build's iteration cap is codegen's derived default (96, qpmpc.codegen.iteration_cap),
    not the configuration's 400: in the manifest, the public header and the binding. On the
    whole-box sweep (one step needs 204 iterations) the C step and a Python controller given the
    same cap agree step for step: that step stops at 96 in both, and is accepted as OSQP's
    "solved inaccurate"."""
    from qpmpc.codegen.iteration_cap import EMBEDDED_MAX_ITER
    from qpmpc.core.config import SolverSettings

    assert CFG.solver.max_iter == 400 and EMBEDDED_MAX_ITER == 96
    assert project.manifest["max_iter"] == EMBEDDED_MAX_ITER
    header = (project.directory / "gtmpc.h").read_text()
    assert "#define GTMPC_MAX_ITER_DEFAULT 96" in header
    ref, duration = sweep(), 3.0  # the 204-iteration step is step 15
    gen = load(project, CFG, ref)
    assert gen.max_iter_default == 96
    rows = project.manifest["terminal_rows"]
    capped = MPCConfig(terminal_twists="grid", solver=SolverSettings(max_iter=96))
    pose0 = tuple(ref.at([0.0])[0, :3])
    py = simulate(
        TrackingMPC(capped, ref, prepare_terminal=False, terminal_rows=rows),
        pose0=pose0,
        duration=duration,
    )
    c = simulate(gen, pose0=pose0, duration=duration)
    assert py.iterations.max() == 96 and not py.fallback.any()
    np.testing.assert_array_equal(c.iterations, py.iterations)
    np.testing.assert_array_equal(c.fallback, py.fallback)
    np.testing.assert_allclose(c.command, py.command, rtol=0, atol=1e-6)

"""The generated controller as bare-metal firmware: compiled with arm-none-eabi-gcc (Cortex-M7,
double-precision FPU, -Os, newlib-nano, no POSIX, no heap), run in QEMU's mps2-an500 with
semihosting output, its commands equal the Python controller's at the poses it met (<= 1e-9,
same OSQP iterations); under injected faults every command stays finite and in U. The figure8
build of the issue's size targets (N 20, dt 0.1, default terminal) is built once (~3 s) and run
for 300 steps (~3 s in QEMU)."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest
from codegen_replay import replay

from qpmpc import Lemniscate, MPCConfig, TrackingMPC
from qpmpc.cli.main import main as cli_main
from qpmpc.codegen import generate
from qpmpc.codegen.firmware import (
    build_firmware,
    firmware_size,
    missing_tools,
    run_firmware,
    write_firmware,
)

_MISSING = missing_tools()
pytestmark = pytest.mark.skipif(_MISSING is not None, reason=str(_MISSING))

REF = Lemniscate(period=30.0, peak_speed=0.4)
POSE0 = (-0.2, 0.2, 0.3)
STEPS = 300


@pytest.fixture(scope="module")
def figure8(tmp_path_factory):
    # The codegen default: the terminal grid (certified sets for any path at run time).
    cfg = MPCConfig(terminal_twists="grid")
    mpc = TrackingMPC(cfg, REF, prepare_terminal=False)
    project = generate(mpc, tmp_path_factory.mktemp("fw"), prefix="robot", duration=30.0)
    fw = write_firmware(project, REF, STEPS, POSE0)
    build_firmware(fw)
    return cfg, project, fw


def _replay_firmware(cfg, project, run: dict, steps: int, **kw) -> float:
    """The largest difference between the firmware's run on ``REF`` and the Python controller
    replayed on its poses (``codegen_replay.replay``, tolerance 1e-9, the build's rows)."""
    rows = REF.at(cfg.dt * np.arange(steps + cfg.horizon + 1))
    return replay(
        cfg,
        rows,
        run["t"],
        run["pose"],
        run["command"],
        run["iterations"],
        1e-9,
        terminal_rows=project.manifest["terminal_rows"],
        **kw,
    )


def test_firmware_in_qemu_equals_the_python_controller(figure8):
    cfg, project, fw = figure8
    run = run_firmware(fw, icount=True)
    assert run["summary"]["steps"] == STEPS and run["summary"]["fallbacks"] == 0
    # Under -icount shift=0 the 25 MHz timer ticks once per 40 instructions.
    assert run["instructions_per_tick"] == pytest.approx(40.0, rel=1e-3)
    worst = _replay_firmware(cfg, project, run, STEPS)
    assert worst <= 1e-9
    # The firmware's own plant (the exact unicycle in C) moved the robot as Python's would.
    from qpmpc.model.models import unicycle_step

    for k in range(0, STEPS - 1, 37):
        q1 = unicycle_step(run["pose"][k], run["command"][k], cfg.dt)
        np.testing.assert_allclose(run["pose"][k + 1], q1, rtol=0, atol=1e-12)
    # It tracks: at the end the robot is on the figure eight.
    assert np.hypot(*(run["summary"]["final"][:2] - REF.at([STEPS * cfg.dt])[0, :2])) < 0.02


def test_firmware_has_no_heap_and_a_small_stack(figure8):
    """No allocator is linked (nothing calls malloc; the linker script gives sbrk no `end`), and
    the painted stack shows how deep the step went."""
    cfg, project, fw = figure8
    nm = subprocess.run(["arm-none-eabi-nm", str(fw.elf)], capture_output=True, text=True)
    names = {ln.split()[-1] for ln in nm.stdout.splitlines()}
    assert not names & {"malloc", "_malloc_r", "free", "_free_r", "calloc", "realloc", "_sbrk"}
    run = run_firmware(fw)  # without -icount: the same program, faster
    size = firmware_size(fw.elf)
    # The reservation (mps2.ld: 2 KB) keeps more than twice the painted need.
    assert size["stack"] == 2048
    assert 0 < 2 * run["summary"]["stack_bytes"] <= size["stack"], run["summary"]["stack_bytes"]
    assert (
        size["flash"] == size["text"] + size["data"] and size["ram"] == size["data"] + size["bss"]
    )
    assert size["ram_total"] == size["ram"] + size["stack"]


def test_firmware_meets_the_size_targets(figure8):
    """Issue 18's size targets for this build (figure8, N 20, dt 0.1, default terminal, grid
    coverage), from plain arm-none-eabi-size: <= 160 KB flash and <= 48 KB RAM (its data + bss,
    which counts the 2 KB stack reservation) in double (docs/codegen.md, "Size on a
    Cortex-M7"). The RAM is met by OSQP's scratch arrays sharing one block, the QP's data and
    the warm start living in OSQP's own arrays: checked in the symbol table."""
    cfg, project, fw = figure8
    size = firmware_size(fw.elf)
    berkeley = subprocess.run(
        ["arm-none-eabi-size", str(fw.elf)], capture_output=True, text=True, check=True
    ).stdout.splitlines()
    text, data, bss = (int(v) for v in berkeley[1].split()[:3])
    assert (text, data, bss) == (size["text"], size["data"], size["bss"] + size["stack"])
    assert text + data <= 160 * 1024, size
    assert data + bss <= 48 * 1024, size
    nm = subprocess.run(
        ["arm-none-eabi-nm", "-S", "-t", "d", str(fw.elf)],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    syms = {ln.split()[-1]: int(ln.split()[1]) for ln in nm.splitlines() if len(ln.split()) == 4}
    # Our workspace holds no copy of the QP's data or solution (PREFIX_SHARED_QP): 2.9 KB, plus
    # in this RTI build the SQP iterate kept for the step budget beyond the plan it overlays
    # (x from p_N on, y and 3 reals, less the plan's 5 N + 3).
    assert project.manifest["config"]["solver"]["scaling"] == 0
    n, m, N = project.manifest["n_var"], project.manifest["n_con"], cfg.horizon
    kept = 8 * ((n - 3 * N + m + 3) - (5 * N + 3))
    assert cfg.linearization == "previous"
    assert syms["work"] < 3 * 1024 + kept, (syms["work"], kept)
    # The pooled arrays have no storage of their own; the pool is the largest group (the
    # iteration's temporaries: 3 (n + m) + 2 n + m reals), not their sum.
    for gone in ("linsys_iwork", "linsys_D", "work_xz_tilde_val", "sol_prim_inf_cert", "x_sol"):
        assert f"robot_osqp_{gone}" not in syms, gone
    assert syms["robot_osqp_pool"] == 8 * (3 * (n + m) + 2 * n + m)
    tb = project.manifest["table_bytes"]
    assert project.manifest["terminal_twists"] == "grid" and tb["total"] < 64 * 1024


def test_firmware_under_faults_keeps_every_command_in_U(figure8, tmp_path):
    """NaN and infinite poses, a teleport, NaN/inf in the window, a solve capped at one
    iteration, every 7th step: bad input is refused without a solve, the rest solves or falls
    back, every command is finite and in U."""
    cfg, project, _ = figure8
    fw = write_firmware(project, REF, 140, POSE0, fault_every=7, log="full")
    build_firmware(fw)
    run = run_firmware(fw)
    k = np.arange(140)
    kind = np.where(k % 7 == 6, (k // 7) % 5, -1)
    assert run["summary"]["faults"] == np.count_nonzero(kind >= 0)
    assert np.all(run["fallback_reason"][np.isin(kind, (0, 1))] == 4)
    assert np.all(run["fallback_reason"][kind == 3] == 5)
    u = run["command"]
    assert np.all(np.isfinite(u))
    assert np.all((u[:, 0] >= 0) & (u[:, 0] <= cfg.v_max) & (np.abs(u[:, 1]) <= cfg.w_max))
    # The fallback paths fit the 2 KB stack (mps2.ld) with the same margin as the step's.
    assert 0 < 2 * run["summary"]["stack_bytes"] <= 2048, run["summary"]["stack_bytes"]


def test_cli_builds_the_firmware_and_prints_its_size(tmp_path, capsys):
    out = tmp_path / "c"
    args = [
        "codegen",
        "--scenario",
        "circle",
        "--terminal",
        "none",
        "--horizon",
        "8",
        "--out",
        str(out),
        "--prefix",
        "cfw",
        "--firmware",
        "mps2-an500",
        "--firmware-steps",
        "20",
        "--no-progress",
    ]
    assert cli_main(args) == 0
    text = capsys.readouterr().out
    assert "flash" in text and "qemu-system-arm -M mps2-an500" in text
    size = json.loads((out / "firmware" / "size.json").read_text())
    assert size["flash"] > 0 and (out / "firmware" / "cfw_fw.elf").is_file()
    # The Makefile written beside it builds the same firmware.
    res = subprocess.run(
        ["make", "-C", str(out / "firmware"), "-s"], capture_output=True, text=True
    )
    assert res.returncode == 0, res.stderr[-2000:]


def test_cli_refuses_an_unknown_board(tmp_path, capsys):
    args = ["codegen", "--scenario", "circle", "--out", str(tmp_path), "--firmware", "uno"]
    assert cli_main(args) == 2
    err = capsys.readouterr().err
    assert "--firmware must be one of" in err and err.count("\n") == 1
    assert not any(tmp_path.iterdir())  # refused before any work


def test_an_rti_firmware_with_a_step_budget_equals_python_under_the_same_budget(tmp_path):
    """RTI build (several QP solves on a cold step), step budget 18 set in the firmware: the
    cold first step (its first solve needs 36), warm steps cut at 18 that fall back and the
    cold starts after them run in QEMU as in the Python controller with the same budget (same
    iterations, commands <= 1e-9), and no step takes more than 18 OSQP iterations (measured:
    13 fallbacks in the 60 steps)."""
    budget, steps = 18, 60
    cfg = MPCConfig(terminal_twists="grid", linearization="previous")
    mpc = TrackingMPC(cfg, REF, prepare_terminal=False)
    project = generate(mpc, tmp_path, prefix="rtifw", duration=10.0)
    fw = write_firmware(project, REF, steps, POSE0, step_budget=budget)
    build_firmware(fw)
    run = run_firmware(fw)
    assert run["summary"]["steps"] == steps
    assert np.max(run["iterations"]) <= budget
    assert 0 < run["summary"]["fallbacks"] < steps  # the budget binds, and not on every step
    worst = _replay_firmware(cfg, project, run, steps, step_budget=budget)
    assert worst <= 1e-9

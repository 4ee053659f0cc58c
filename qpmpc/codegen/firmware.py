"""The generated controller as bare-metal firmware for QEMU's MPS2 boards (Cortex-M7 / M4F).

:func:`write_firmware` adds a ``firmware/`` folder to a generated project: the start-up code and
linker script shipped in ``codegen/firmware/``, a ``main.c`` rendered for the prefix (closed loop
on the exact unicycle, output through the ARM semihosting calls of ``startup.c``), the reference
as a table ``fw_ref.c`` and a Makefile. :func:`build_firmware` compiles it with
``arm-none-eabi-gcc`` against newlib-nano (``--specs=nano.specs``, libm; no POSIX, no system
calls, no heap: newlib's rdimon is not used, its stdio start-up allocates),
:func:`firmware_size` reads ``arm-none-eabi-size``, :func:`run_firmware` runs it in
``qemu-system-arm`` (optionally with ``-icount shift=0``, where the step's timer ticks count
instructions) and parses its log.
Argument lists only, no shell, no network.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import CodegenError
from .generate import GeneratedProject, _num, _render, template_dir


@dataclass(frozen=True)
class Board:
    """A QEMU machine and the compiler flags of its core."""

    machine: str
    cpu_flags: tuple[str, ...]
    double_fpu: bool


BOARDS = {
    "mps2-an500": Board(
        "mps2-an500", ("-mcpu=cortex-m7", "-mfpu=fpv5-d16", "-mfloat-abi=hard", "-mthumb"), True
    ),
    "mps2-an386": Board(
        "mps2-an386", ("-mcpu=cortex-m4", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard", "-mthumb"), False
    ),
}
#: Flags of every firmware compile (the controller's own sources add -Wall -Wextra -Werror).
CFLAGS = ("-std=c99", "-Os", "-ffunction-sections", "-fdata-sections")
WARN = ("-Wall", "-Wextra", "-Werror")
LDFLAGS = ("--specs=nano.specs", "-nostartfiles", "-Wl,--gc-sections")
#: The 25 MHz timer under ``-icount shift=0`` (1 ns per instruction): instructions per tick.
INSTRUCTIONS_PER_TICK = 40
LOG_LEVELS = {"none": 0, "counts": 1, "full": 2}


@dataclass
class FirmwareProject:
    """A firmware folder: ``directory``, ``board``, ``prefix``, ``steps``, ``elf`` (once built)."""

    directory: Path
    board: Board
    prefix: str
    steps: int
    elf: Path = field(init=False)

    def __post_init__(self) -> None:
        self.elf = self.directory / f"{self.prefix}_fw.elf"


def arm_tools() -> tuple[str, str] | None:
    """``(arm-none-eabi-gcc, arm-none-eabi-size)`` with newlib-nano, or ``None``."""
    gcc, size = shutil.which("arm-none-eabi-gcc"), shutil.which("arm-none-eabi-size")
    if gcc is None or size is None:
        return None
    nano = subprocess.run([gcc, "-print-file-name=nano.specs"], capture_output=True, text=True)
    if not Path(nano.stdout.strip()).is_file():
        return None
    return gcc, size


def missing_tools() -> str | None:
    """Why the firmware cannot be built and run here (one line), or ``None``."""
    if arm_tools() is None:
        return (
            "arm-none-eabi-gcc with newlib-nano missing (packages gcc-arm-none-eabi, "
            "libnewlib-arm-none-eabi)"
        )
    if shutil.which("qemu-system-arm") is None:
        return "qemu-system-arm missing (package qemu-system-arm)"
    return None


def _reference_rows(reference, dt: float, rows: int) -> np.ndarray:
    return np.ascontiguousarray(reference.at(dt * np.arange(rows)), dtype=float)


def write_firmware(
    project: GeneratedProject,
    reference,
    steps: int,
    pose0,
    board: str = "mps2-an500",
    fault_every: int = 0,
    max_iter: int = 0,
    log: str = "full",
    period_rows: int = 0,
    step_budget: int = 0,
) -> FirmwareProject:
    """Write ``project.directory / "firmware"`` for ``steps`` closed-loop steps from ``pose0``.

    ``period_rows > 0``: the reference repeats every that many samples (e.g. 300 for figure8,
    period 30 s, dt 0.1 s) and the table holds one period (windows wrap), so a long run needs a
    small table; else the table holds ``steps + N + 1`` rows. ``max_iter > 0``:
    ``PREFIX_set_max_iter`` after init; ``step_budget > 0``: ``PREFIX_set_step_iteration_budget``
    after init (0: none, the default). ``log``: ``"full"`` (per step the
    integers and the bit patterns of t, pose, command), ``"counts"`` (integers), ``"none"``.
    """
    if board not in BOARDS:
        raise CodegenError(f"board must be one of {sorted(BOARDS)}, got {board!r}")
    if log not in LOG_LEVELS:
        raise CodegenError(f"log must be one of {sorted(LOG_LEVELS)}, got {log!r}")
    steps = int(steps)
    if steps < 1:
        raise CodegenError(f"steps must be >= 1, got {steps}")
    man = project.manifest
    N, dt = int(man["horizon"]), float(man["dt"])
    single = man.get("precision", "double") == "single"
    real = "float" if single else "double"
    rows = int(period_rows) if period_rows else steps + N + 1
    data = _reference_rows(reference, dt, rows)
    fw = project.directory / "firmware"
    fw.mkdir(exist_ok=True)
    src = template_dir() / "firmware"
    for name in ("startup.c", "mps2.ld"):
        shutil.copyfile(src / name, fw / name)
    subs = {"prefix": project.prefix, "PREFIX": project.prefix.upper()}
    (fw / "main.c").write_text(_render((src / "main.c.in").read_text(), subs))
    lit = (lambda x: _num(x) + "f") if single else _num
    x0, y0, th0 = (float(v) for v in pose0)
    cfg = [
        "/* Settings of the test firmware (generated by qpmpc; do not edit). */",
        "#ifndef FW_CONFIG_H",
        "#define FW_CONFIG_H",
        "#include <math.h>",
        f"#define FW_REAL {real}",
        f"#define FW_SIN {'sinf' if single else 'sin'}",
        f"#define FW_COS {'cosf' if single else 'cos'}",
        f"#define FW_STEPS {steps}",
        f"#define FW_PERIOD {int(period_rows)}",
        f"#define FW_FAULT_EVERY {int(fault_every)}",
        f"#define FW_MAX_ITER {int(max_iter)}",
        f"#define FW_STEP_BUDGET {int(step_budget)}",
        f"#define FW_LOG {LOG_LEVELS[log]}",
        f"#define FW_X0 {lit(x0)}",
        f"#define FW_Y0 {lit(y0)}",
        f"#define FW_TH0 {lit(th0)}",
        f"extern const FW_REAL fw_ref[{rows}][5];",
        "#endif",
        "",
    ]
    (fw / "fw_config.h").write_text("\n".join(cfg))
    body = ",\n".join("    {" + ", ".join(lit(v) for v in row) + "}" for row in data)
    (fw / "fw_ref.c").write_text(
        '/* Reference samples at t = i dt (generated by qpmpc). */\n#include "fw_config.h"\n'
        f"const FW_REAL fw_ref[{rows}][5] = {{\n{body}\n}};\n"
    )
    out = FirmwareProject(fw, BOARDS[board], project.prefix, steps)
    (fw / "Makefile").write_text(_makefile(out))
    return out


def _units(fw: FirmwareProject) -> tuple[list[Path], list[Path], list[Path]]:
    """``(OSQP's sources, the controller's own, the firmware's)``."""
    d, p = fw.directory.parent, fw.prefix
    osqp = sorted((d / "src").glob("*.c")) + [d / f"{p}_osqp_workspace.c"]
    ours = [d / f"{p}_data.c", d / f"{p}_step.c"]
    firmware = [fw.directory / n for n in ("main.c", "startup.c", "fw_ref.c")]
    return osqp, ours, firmware


def _includes(fw: FirmwareProject) -> list[str]:
    d = fw.directory.parent
    return [
        "-I",
        str(d / "inc" / "public"),
        "-I",
        str(d / "inc" / "private"),
        "-I",
        str(d),
        "-I",
        str(fw.directory),
    ]


def _makefile(fw: FirmwareProject) -> str:
    """A Makefile with the same commands as :func:`build_firmware` (paths relative to it)."""
    osqp, ours, firmware = _units(fw)
    rel = lambda ps: " ".join(os.path.relpath(p, fw.directory) for p in ps)  # noqa: E731
    flags = " ".join((*fw.board.cpu_flags, *CFLAGS))
    return "\n".join(
        [
            f"# Test firmware of {fw.prefix} for QEMU {fw.board.machine} (generated by qpmpc).",
            f"#   make        -> {fw.elf.name}",
            f"#   make run    -> qemu-system-arm -M {fw.board.machine} (semihosting output)",
            "CC = arm-none-eabi-gcc",
            f"CFLAGS = {flags}",
            "INCLUDES = -I../inc/public -I../inc/private -I.. -I.",
            f"OSQP_SRCS = {rel(osqp)}",
            f"OUR_SRCS = {rel(ours)}",
            f"FW_SRCS = {rel(firmware)}",
            "",
            ".PHONY: all run clean",
            f"all: {fw.elf.name}",
            f"{fw.elf.name}: $(OSQP_SRCS) $(OUR_SRCS) $(FW_SRCS) mps2.ld",
            "\t$(CC) $(CFLAGS) -w $(INCLUDES) -c $(OSQP_SRCS)",
            f"\t$(CC) $(CFLAGS) {' '.join(WARN)} $(INCLUDES) -c $(OUR_SRCS) $(FW_SRCS)",
            f"\t$(CC) $(CFLAGS) {' '.join(LDFLAGS)} -T mps2.ld -o $@ *.o -lm",
            "run: " + fw.elf.name,
            f"\tqemu-system-arm -M {fw.board.machine} -nographic -monitor none -serial none "
            f"-semihosting-config enable=on,target=native -kernel {fw.elf.name}",
            "clean:",
            f"\trm -f *.o {fw.elf.name}",
            "",
        ]
    )


def _run(cmd: list[str], cwd: Path) -> None:
    res = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, check=False)
    if res.returncode != 0:
        tail = (res.stderr or res.stdout).strip().splitlines()[-20:]
        raise CodegenError("firmware build failed:\n" + "\n".join(tail))


def build_firmware(fw: FirmwareProject, extra_flags: tuple[str, ...] = ()) -> Path:
    """Compile and link the firmware (``fw.elf``); ``extra_flags`` go to every compile."""
    tools = arm_tools()
    if tools is None:
        raise CodegenError(str(missing_tools()))
    gcc = tools[0]
    osqp, ours, firmware = _units(fw)
    base = [gcc, *fw.board.cpu_flags, *CFLAGS, *extra_flags, *_includes(fw)]
    objdir = fw.directory / "obj"
    shutil.rmtree(objdir, ignore_errors=True)
    objdir.mkdir()
    _run([*base, "-w", "-c", *map(str, osqp)], objdir)
    _run([*base, *WARN, "-c", *map(str, ours + firmware)], objdir)
    objs = sorted(str(p) for p in objdir.glob("*.o"))
    link = [gcc, *fw.board.cpu_flags, *CFLAGS, *extra_flags, *LDFLAGS]
    _run([*link, "-T", str(fw.directory / "mps2.ld"), "-o", str(fw.elf), *objs, "-lm"], objdir)
    return fw.elf


def firmware_size(elf: str | os.PathLike) -> dict:
    """``arm-none-eabi-size`` of ``elf``: ``text``, ``data``, ``bss`` [bytes], ``flash`` (text +
    data: code, constants and the initial values of data), ``ram`` (data + bss, without the
    stack), ``stack`` (the linker script's reservation; the run reports the part used as
    ``stack_bytes``) and ``ram_total`` (ram + stack: plain ``arm-none-eabi-size``'s data + bss,
    which counts the NOLOAD ``.stack`` in its bss)."""
    tools = arm_tools()
    if tools is None:
        raise CodegenError(str(missing_tools()))
    res = subprocess.run([tools[1], "-A", str(elf)], capture_output=True, text=True, check=True)
    sec = {}
    for line in res.stdout.splitlines():
        parts = line.split()
        if len(parts) >= 3 and parts[1].isdigit():
            sec[parts[0]] = int(parts[1])
    text = sum(sec.get(s, 0) for s in (".text", ".ARM.extab", ".ARM.exidx"))
    data, bss, stack = sec.get(".data", 0), sec.get(".bss", 0), sec.get(".stack", 0)
    return {
        "text": text,
        "data": data,
        "bss": bss,
        "flash": text + data,
        "ram": data + bss,
        "stack": stack,
        "ram_total": data + bss + stack,
    }


def qemu_command(fw: FirmwareProject, icount: bool = False) -> list[str]:
    """The ``qemu-system-arm`` command line that runs the firmware (semihosting on stdout)."""
    cmd = [
        "qemu-system-arm",
        "-M",
        fw.board.machine,
        "-nographic",
        "-monitor",
        "none",
        "-serial",
        "none",
        "-semihosting-config",
        "enable=on,target=native",
    ]
    if icount:
        cmd += ["-icount", "shift=0"]
    return [*cmd, "-kernel", str(fw.elf)]


def _bits(tokens: list[str], single: bool) -> np.ndarray:
    ints = np.array([int(t, 16) for t in tokens], dtype=np.uint32 if single else np.uint64)
    return ints.view(np.float32 if single else np.float64).astype(float)


def run_firmware(fw: FirmwareProject, icount: bool = False, timeout: float = 600.0) -> dict:
    """Run the firmware in QEMU; returns ``summary`` (the end line's numbers),
    ``instructions_per_tick`` (measured), ``ticks (K,)`` and, with the full log, ``t``, ``pose
    (K, 3)``, ``command (K, 2)``, ``status_val``, ``iterations``, ``fallback``,
    ``fallback_reason``, ``fallback_source`` per step."""
    if shutil.which("qemu-system-arm") is None:
        raise CodegenError("qemu-system-arm not found")
    try:
        res = subprocess.run(
            qemu_command(fw, icount), capture_output=True, text=True, timeout=timeout, check=False
        )
    except subprocess.TimeoutExpired:
        raise CodegenError(f"firmware did not finish in {timeout:g} s") from None
    # QEMU writes the semihosting console to stderr (no chardev given).
    lines = (res.stdout + "\n" + res.stderr).splitlines()
    end = [ln for ln in lines if ln.startswith("end ")]
    if res.returncode != 0 or not end:
        raise CodegenError(
            f"firmware failed (exit {res.returncode}): {(res.stderr or res.stdout)[-1500:]}"
        )
    single = "float" in (fw.directory / "fw_config.h").read_text().split("FW_REAL", 1)[1][:8]
    tok = end[-1].split()[1:]
    summary: dict = {tok[i]: int(tok[i + 1]) for i in range(0, tok.index("final"), 2)}
    summary["final"] = _bits(tok[tok.index("final") + 1 :], single)
    cal = next(ln.split() for ln in lines if ln.startswith("calibrate "))
    out: dict = {"summary": summary, "instructions_per_tick": int(cal[2]) / max(int(cal[1]), 1)}
    steps = [ln.split()[1:] for ln in lines if ln.startswith("s ")]
    if steps:
        ints = np.array([[int(x) for x in s[:7]] for s in steps])
        out["ticks"] = ints[:, 1]
        names = ("status_val", "iterations", "fallback", "fallback_reason", "fallback_source")
        for i, name in enumerate(names, start=2):
            out[name] = ints[:, i]
        if len(steps[0]) > 7:
            vals = np.array([_bits(s[7:13], single) for s in steps])
            out["t"], out["pose"], out["command"] = vals[:, 0], vals[:, 1:4], vals[:, 4:6]
    return out

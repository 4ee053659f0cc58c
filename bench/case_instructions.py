"""Instruction counts per control step under callgrind, split by function group, next to wall
times (``python -m bench --instructions``).

Per scenario (``figure8``, ``circle``) and terminal (``default``: the default certified set,
sets for the reference's twists; ``grid``: the same with ``terminal_twists="grid"``, what
``qpmpc codegen`` emits by default; ``none``):

* ``c_step``: the generated C controller in its generated driver's closed loop (exact
  unicycle), counted with ``--toggle-collect=<prefix>_step`` (only instructions executed inside
  the step function and its callees). Two driver runs, ``warmup`` and ``warmup + steps`` steps
  long; their difference divided by ``steps`` is the exact mean over steps
  ``warmup..warmup+steps-1``. The driver is built with ``-g`` (which leaves the machine code
  unchanged) so that OSQP's code is told from ours by source file.
* ``python_step``: ``TrackingMPC.step`` in a closed loop in a subprocess
  (:mod:`bench.instr_python_step`): collection is switched on just before and off just after
  each ``step`` over the same steps, through two callgrind client requests; the cost of the
  switching (an equal number of empty on/off pairs, counted separately) is subtracted.
* ``plain_osqp`` (terminal ``none`` only): the plain loop of :mod:`bench.plain_osqp` the same
  way (same QP, same iterations).

Groups (:data:`bench.callgrind.GROUPS`): OSQP's data scaling (``scale_data``/``unscale_data``),
factorization (KKT update + QDLDL factor), triangular solves, ``update_info`` +
``check_termination``, the rest of OSQP, our C, the Python interpreter (our Python code runs
there), numpy, libm, other. Wall times: the same runs without valgrind (the driver's own p50;
the subprocess' p50 around ``step``).
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import sysconfig
import tempfile
from pathlib import Path

from . import callgrind as cg

HERE = Path(__file__).resolve().parent
SCENARIOS = ("figure8", "circle")
TERMINALS = ("default", "grid", "none")
PREFIX = "binstr"
SHIM_C = r"""
#include <valgrind/callgrind.h>
void qpmpc_bench_start(void) { CALLGRIND_START_INSTRUMENTATION; }
void qpmpc_bench_toggle(void) { CALLGRIND_TOGGLE_COLLECT; }
void qpmpc_bench_dump(void) { CALLGRIND_DUMP_STATS_AT("steps"); }
"""


def unavailable() -> str | None:
    """``None`` if the case can run here, else why not (one line)."""
    if cg.callgrind() is None:
        return "valgrind is not installed (apt-get install valgrind): instruction counts skipped"
    return None


def terminal_config(terminal: str, kw: dict):
    """The :class:`~qpmpc.MPCConfig` of an instruction case's ``terminal`` (:data:`TERMINALS`,
    or a :meth:`~qpmpc.MPCConfig.from_terminal` preset) with the scenario's ``kw``."""
    from qpmpc import MPCConfig

    if terminal == "default":
        return MPCConfig(**kw)
    if terminal == "grid":
        return MPCConfig(**kw, terminal_twists="grid")
    return MPCConfig.from_terminal(terminal, **kw)


def _config(scenario: str, terminal: str):
    from qpmpc import get_scenario

    sc = get_scenario(scenario)
    return sc, terminal_config(terminal, dict(sc.config))


def _per_step(a: dict | None, b: dict, steps: int) -> dict:
    """Mean per step of the difference ``b - a`` of two splits (``a`` ``None``: ``b`` alone)."""
    groups = {g: (b["groups"][g] - (a["groups"][g] if a else 0)) / steps for g in b["groups"]}
    total = (b["total"] - (a["total"] if a else 0)) / steps
    return {"instructions_per_step": total, "split_per_step": groups}


def _checked(split: dict) -> bool:
    return all(x == y for x, y in split["root_check"].values())


def _driver_split(exe: Path, ref_bin: Path, steps: int, pose0, out: Path, src: str) -> dict:
    from qpmpc.codegen.driver import run_driver

    wrapper = [
        cg.callgrind(),
        "--tool=callgrind",
        f"--callgrind-out-file={out}",
        f"--toggle-collect={PREFIX}_step",
        f"--separate-callers={cg.SEPARATE_CALLERS}",
    ]
    res = run_driver(exe, ref_bin, steps, pose0, wrapper=wrapper)
    s = cg.split(cg.parse(out), osqp_sources=src, prefix=PREFIX)
    s["iterations"], s["fallbacks"] = res["iterations"], res["fallbacks"]
    s["final"] = res.get("final")
    return s


def c_step(
    scenario: str, terminal: str, steps: int, warmup: int, work: Path, lin: str = "reference"
) -> dict:
    """The generated C step (see the module docstring); ``lin``: its linearization."""
    from qpmpc import TrackingMPC
    from qpmpc.codegen import build, generate
    from qpmpc.codegen.driver import run_driver, write_reference_bin

    sc, cfg = _config(scenario, terminal)
    ref = sc.reference()
    total = warmup + steps
    d = work / (f"c-{scenario}-{terminal}" + ("" if lin == "reference" else f"-{lin}"))
    proj = generate(
        TrackingMPC(cfg.replace(linearization=lin), ref),
        d,
        prefix=PREFIX,
        duration=(total + 1) * cfg.dt,
    )
    build(proj, driver=True)
    exe = build(proj, driver=True, extra_flags=("-g",), output=d / f"{PREFIX}_driver_g")
    ref_bin = write_reference_bin(ref, cfg.dt, total + cfg.horizon + 2, d / "ref.bin")
    native = run_driver(proj.driver, ref_bin, total, sc.pose0)
    src = str(proj.directory / "src")
    b = _driver_split(exe, ref_bin, total, sc.pose0, d / "cg.long", src)
    a = _driver_split(exe, ref_bin, warmup, sc.pose0, d / "cg.short", src) if warmup else None
    row = _per_step(a, b, steps)
    row["iterations_per_step"] = (b["iterations"] - (a["iterations"] if a else 0)) / steps
    row["fallbacks"] = b["fallbacks"]
    row["exact_split"] = _checked(b) and (a is None or _checked(a))
    row["osqp_parameters"] = proj.manifest["osqp_parameters"]
    row["final_pose"] = b["final"]
    row["wall_p50_us"] = native["p50_us"]
    row["cpu_p50_us"] = native.get("cpu_p50_us")
    row["wall_note"] = f"the driver's own timing, {total} steps, no valgrind"
    return row


def build_shim(work: Path) -> Path | str:
    """The client-request library (``Path``), or why it cannot be built (``str``)."""
    from qpmpc.codegen.build import compiler

    inc = Path(sysconfig.get_config_var("INCLUDEDIR") or "/usr/include")
    if not any((p / "valgrind" / "callgrind.h").is_file() for p in (inc, Path("/usr/include"))):
        return "valgrind/callgrind.h not found (the valgrind headers): Python step skipped"
    try:
        cc = compiler()
    except Exception as exc:
        return f"no C compiler for the client-request shim: {exc}"
    src, lib = work / "shim.c", work / "qpmpc_bench_shim.so"
    src.write_text(SHIM_C)
    res = subprocess.run(
        [cc, "-O1", "-shared", "-fPIC", str(src), "-o", str(lib)],
        capture_output=True,
        text=True,
        check=False,
    )
    return lib if res.returncode == 0 else f"shim did not compile: {res.stderr.strip()[-300:]}"


def _subprocess_env() -> dict:
    """The environment of the subprocess: this qpmpc first on the path, fixed hash seed."""
    import qpmpc

    env = dict(os.environ)
    pkg_root = str(Path(qpmpc.__file__).resolve().parents[1])
    env["PYTHONPATH"] = os.pathsep.join([pkg_root, env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env["PYTHONHASHSEED"] = "0"
    env.setdefault("OPENBLAS_NUM_THREADS", "1")
    return env


def _python_run(args: list[str], wrapper: list[str], timeout: float) -> dict:
    script = str(HERE / "instr_python_step.py")
    cmd = [*wrapper, sys.executable, script, *args, "--bench-root", str(HERE.parent)]
    res = subprocess.run(
        cmd, capture_output=True, text=True, check=False, env=_subprocess_env(), timeout=timeout
    )
    line = next((x for x in res.stdout.splitlines() if x.startswith("RESULT ")), None)
    if res.returncode != 0 or line is None:
        raise RuntimeError(f"{args[0]} loop failed (exit {res.returncode}): {res.stderr[-800:]}")
    return json.loads(line[7:])


def python_step(
    name: str,
    scenario: str,
    terminal: str,
    steps: int,
    warmup: int,
    shim: Path,
    work: Path,
    timeout: float = 1800.0,
) -> dict:
    """A Python controller's step (see the module docstring)."""
    out = work / f"py-{name}-{scenario}-{terminal}.cg"
    for f in out.parent.glob(out.name + "*"):
        f.unlink()
    args = [name, scenario, terminal, str(steps), str(warmup)]
    wrapper = [
        cg.callgrind(),
        "--tool=callgrind",
        f"--callgrind-out-file={out}",
        "--instr-atstart=no",
        "--collect-atstart=no",
        f"--separate-callers={cg.SEPARATE_CALLERS}",
    ]
    res = _python_run([*args, str(shim)], wrapper, timeout)
    parts = {}
    for f in out.parent.glob(out.name + "*"):
        trigger = next(
            (
                x
                for x in f.read_text(errors="replace").splitlines()[:30]
                if x.startswith("desc: Trigger")
            ),
            "",
        )
        parts["steps" if "steps" in trigger else "switching"] = cg.split(cg.parse(f))
    row = _per_step(parts["switching"], parts["steps"], steps)
    row["switching_per_step"] = parts["switching"]["total"] / steps
    row["iterations_per_step"] = res["iterations"] / steps
    row["exact_split"] = _checked(parts["steps"])
    row["final_pose"] = res["final"]
    native = _python_run([*args, "-"], [], timeout)
    row["wall_p50_us"] = native["wall_p50_us"]
    row["wall_note"] = f"p50 around step() over the same {steps} steps, no valgrind"
    if native["final"] != res["final"]:
        row["note"] = "the run under valgrind ended at another pose than the native run"
    return row


def run(
    steps: int,
    warmup: int,
    scenarios=SCENARIOS,
    terminals=TERMINALS,
    log=print,
    work: Path | None = None,
    kinds=("c", "python"),
) -> dict:
    """Every case (``kinds``: which steps, ``"c"`` and/or ``"python"``); ``{"skipped":
    reason}`` without valgrind."""
    why = unavailable()
    if why is not None:
        log(f"  {why}")
        return {"skipped": why}
    if work is None:
        with tempfile.TemporaryDirectory(prefix="qpmpc-bench-instr-") as tmp:
            return run(steps, warmup, scenarios, terminals, log, Path(tmp), kinds)
    work.mkdir(parents=True, exist_ok=True)
    shim = build_shim(work) if "python" in kinds else "Python step not selected"
    codegen = "c" in kinds and importlib.util.find_spec("qpmpc.codegen") is not None
    doc = {
        "tool": _valgrind_version(),
        "steps": steps,
        "warmup": warmup,
        "groups": list(cg.GROUPS),
        "method": "exact counts: mean over steps warmup..warmup+steps-1 of the closed loop",
        "cases": [],
    }
    if isinstance(shim, str):
        doc["python_skipped"] = shim
        log(f"  {shim}")
    if "c" not in kinds:
        doc["c_skipped"] = "C step not selected"
    for scenario in scenarios:
        for terminal in terminals:
            doc["cases"].append(_case(scenario, terminal, steps, warmup, shim, codegen, work, log))
    return doc


def _case(scenario, terminal, steps, warmup, shim, codegen: bool, work: Path, log) -> dict:
    """One scenario and terminal: the C step, the Python step (and the plain loop)."""
    row = {"scenario": scenario, "terminal": terminal}
    if codegen:
        log(f"  {scenario}, terminal {terminal}: C step under callgrind ...")
        row["c_step"] = _guard(lambda: c_step(scenario, terminal, steps, warmup, work))
    if isinstance(shim, str):
        return row
    for name in ["mpc"] + (["plain-osqp"] if terminal == "none" else []):
        log(f"  {scenario}, terminal {terminal}: {name} step under callgrind ...")
        key = "python_step" if name == "mpc" else name.replace("-", "_")
        row[key] = _guard(
            lambda n=name: python_step(n, scenario, terminal, steps, warmup, shim, work)
        )
    return row


def _guard(fn) -> dict:
    try:
        return fn()
    except Exception as exc:  # one failed measurement does not lose the others
        return {"error": f"{type(exc).__name__}: {exc}"[:1000]}


def _valgrind_version() -> str:
    try:
        out = subprocess.run([cg.callgrind(), "--version"], capture_output=True, text=True)
        return out.stdout.strip() + " --tool=callgrind"
    except OSError:
        return "valgrind"

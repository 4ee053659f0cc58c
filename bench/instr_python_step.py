"""A closed loop of one Python controller, for instruction counts under callgrind (run as a
script, in its own process, by :mod:`bench.case_instructions`).

    python bench/instr_python_step.py CONTROLLER SCENARIO TERMINAL STEPS WARMUP SHIM \
        [--bench-root R]

``CONTROLLER``: ``mpc`` (``TrackingMPC``, reference linearization), ``mpc-previous`` (RTI),
``plain-osqp``, ``nmpc`` or ``nmpc-plain``. The loop
runs ``WARMUP`` untimed steps, then ``STEPS`` steps with callgrind's collection switched on just
before and off just after each ``step`` call, through ``SHIM`` (a tiny shared library whose two
functions issue callgrind's client requests), then as many empty on/off pairs (the cost of the
switching itself, which the caller subtracts). ``SHIM`` may be ``-`` (no valgrind: wall times
only). Prints one JSON line: iterations, commands digest, wall time per step (p50) and the final
pose.
"""

from __future__ import annotations

import ctypes
import json
import sys
import time
from pathlib import Path


def _controller(name: str, scenario: str, terminal: str, steps: int, root: str | None):
    if root is not None:
        sys.path.insert(0, root)  # the suite's modules (this script runs by path)
    from bench.case_instructions import terminal_config
    from qpmpc import TrackingMPC, get_scenario

    sc = get_scenario(scenario)
    cfg = terminal_config(terminal, dict(sc.config))
    ref = sc.reference()
    if name == "mpc":
        return TrackingMPC(cfg.replace(linearization="reference"), ref), cfg, sc
    if name == "mpc-previous":  # RTI: the project's default linearization
        return TrackingMPC(cfg.replace(linearization="previous"), ref), cfg, sc
    if name == "nmpc":
        from qpmpc import NonlinearMPC

        return NonlinearMPC(cfg, ref), cfg, sc
    if name == "plain-osqp":
        from bench.plain_osqp import PlainOSQPController

        return PlainOSQPController(cfg, ref), cfg, sc
    if name == "nmpc-plain":
        from bench.plain_nmpc import PlainCasadiNMPC

        return PlainCasadiNMPC(cfg, ref), cfg, sc
    raise SystemExit(f"unknown controller {name!r}")


def main(argv: list[str]) -> int:
    name, scenario, terminal = argv[0], argv[1], argv[2]
    steps, warmup, shim = int(argv[3]), int(argv[4]), argv[5]
    root = argv[argv.index("--bench-root") + 1] if "--bench-root" in argv else None
    import numpy as np

    from qpmpc.model.models import unicycle_step

    ctl, cfg, sc = _controller(name, scenario, terminal, steps, root)
    if shim != "-":
        lib = ctypes.CDLL(shim)
        toggle = lib.qpmpc_bench_toggle
        toggle.restype = None
        start = lib.qpmpc_bench_start
        start.restype = None
    else:
        toggle = start = None
    dt = cfg.dt
    q = np.array(sc.pose0, dtype=float)
    wall = []
    iters = 0
    cmds = np.empty((steps, 2))
    ns = time.perf_counter_ns
    for k in range(warmup + steps):
        t = k * dt
        if k == warmup and toggle is not None:
            start()  # instrumentation from here (the imports and set-up ran uninstrumented)
        if k < warmup:
            r = ctl.step(q, t)
        elif toggle is not None:
            toggle()
            r = ctl.step(q, t)
            toggle()
        else:
            t0 = ns()
            r = ctl.step(q, t)
            wall.append((ns() - t0) * 1e-3)
        if k >= warmup:
            iters += int(r.iterations)
            cmds[k - warmup] = r.u
        q = unicycle_step(q, r.u, dt)
    if toggle is not None:
        lib.qpmpc_bench_dump()  # the steps: one part; the switching below: the final part
        for _ in range(steps):  # the switching alone, subtracted by the caller
            toggle()
            toggle()
    out = {
        "steps": steps,
        "warmup": warmup,
        "iterations": iters,
        "final": q.tolist(),
        "commands_sum": float(np.abs(cmds).sum()),
        "wall_p50_us": float(np.median(wall)) if wall else None,
    }
    print("RESULT " + json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    sys.path[:] = [p for p in sys.path if Path(p).resolve() != Path(__file__).resolve().parent]
    sys.exit(main(sys.argv[1:]))

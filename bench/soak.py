"""Long runs of the controller: memory and step time must not grow.

Runs ``TrackingMPC.step`` in closed loop with the exact unicycle for many steps, and measures

- RSS (``/proc/self/statm``) at the end of the first three quarters and in the last block
  (before the last traced window);
- Python heap growth with :mod:`tracemalloc`, traced only inside a window at the start of the
  first and at the end of the last quarter (tracing everything would slow the run several-fold):
  the net bytes a window leaves allocated, per step;
- CPU time per step (``time.thread_time_ns``): the ratio of the medians of the last and the
  first block, and, since even CPU time per step rises with the machine's load (shared caches and
  cores), the ratio over a fresh twin controller stepped interleaved in the last block.

``python bench/soak.py`` runs the cheap configuration of ``tests/test_soak.py`` and the default
one (N = 20, certified terminal set, the default linearization: RTI) on the figure-eight, and
writes ``bench/results/soak.json``.
The test imports :func:`soak` from this file.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

from qpmpc import ConstantTwist, Lemniscate, MPCConfig, TrackingMPC
from qpmpc.core.io_utils import atomic_write

_PAGE = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096


def rss_bytes() -> int:
    """Resident set size of this process [bytes] (Linux ``/proc``; 0 elsewhere)."""
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * _PAGE
    except OSError:
        return 0


def _advance(pose: np.ndarray, v: float, w: float, dt: float) -> None:
    """Exact unicycle arc in place (scalar arithmetic: the plant must cost little next to the
    controller); heading wrapped to [-pi, pi]."""
    phi = w * dt
    if abs(phi) > 1e-2:
        s1, c1 = math.sin(phi) / phi, (1.0 - math.cos(phi)) / phi
    else:  # series (the closed forms cancel badly), truncation below 1e-17
        p2 = phi * phi
        s1 = 1.0 - p2 / 6.0 * (1.0 - p2 / 20.0 * (1.0 - p2 / 42.0))
        c1 = phi * (0.5 - p2 / 24.0 * (1.0 - p2 / 30.0 * (1.0 - p2 / 56.0)))
    th = float(pose[2])
    ct, st = math.cos(th), math.sin(th)
    d = v * dt
    pose[0] += d * (ct * s1 - st * c1)
    pose[1] += d * (st * s1 + ct * c1)
    pose[2] = math.remainder(th + phi, 2.0 * math.pi)


def soak(
    controller,
    pose0,
    steps: int,
    dt: float,
    window: int = 500,
    warmup: int = 500,
    block: int = 5000,
    twin=None,
) -> dict:
    """Run ``steps`` closed-loop steps of ``controller`` on the exact unicycle.

    Returns a dict: ``rss`` (bytes at the end of each quarter), ``heap_first``/``heap_last``
    (net bytes left allocated by the first/last ``window`` traced steps), ``cpu_us_first`` /
    ``cpu_us_last`` (median CPU time per step of the first block after ``warmup`` and of the
    last block [us]), ``time_ratio``, ``fallbacks``, ``max_violation`` of U, ``final_error``.

    ``twin``: a fresh controller of the same configuration, stepped at the same poses and times
    during the warm-up and the last block; ``twin_ratio`` is the soaked controller's median CPU
    time over the twin's in that block, measured interleaved so that the machine's load affects
    both alike.
    """
    pose = np.asarray(pose0, dtype=float).copy()
    cpu = np.full(steps, np.nan)  # touched now: filling it later must not count as RSS growth
    quarter = steps // 4
    rss, heap = [], {}
    fallbacks, viol = 0, 0.0
    v_max, w_max = controller.config.v_max, controller.config.w_max
    windows = {warmup: "first", steps - window: "last"}  # start step -> tag
    tag, end, base = None, -1, 0
    last0, last1 = steps - window - block, steps - window
    twin_cpu = np.full(steps, np.nan)
    res = None
    for k in range(steps):
        if k in windows:
            tracemalloc.start()
            tag, end, base = windows[k], k + window, tracemalloc.get_traced_memory()[0]
        c0 = time.thread_time_ns()
        res = controller.step(pose, k * dt)
        cpu[k] = time.thread_time_ns() - c0
        if twin is not None and (k < warmup or last0 <= k < last1):
            c0 = time.thread_time_ns()
            twin.step(pose, k * dt)
            twin_cpu[k] = time.thread_time_ns() - c0
        u = res.u
        fallbacks += bool(res.fallback)
        viol = max(viol, -u[0], u[0] - v_max, abs(u[1]) - w_max)
        _advance(pose, float(u[0]), float(u[1]), dt)
        if k + 1 == end:
            heap[tag] = tracemalloc.get_traced_memory()[0] - base
            tracemalloc.stop()
        # RSS at the end of each quarter; the last one just before the last traced window,
        # whose tracemalloc bookkeeping would otherwise count as growth.
        if ((k + 1) % quarter == 0 and k + 1 < steps) or k + 1 == last1:
            rss.append(rss_bytes())
    first = np.median(cpu[warmup + window : warmup + window + block]) / 1e3
    last = np.median(cpu[last0:last1]) / 1e3
    twin_ratio = None
    if twin is not None:
        twin_ratio = float(last / (np.median(twin_cpu[last0:last1]) / 1e3))
    return {
        "steps": steps,
        "dt": dt,
        "rss": rss,
        "rss_growth": rss[-1] - rss[0],
        "heap_first": heap.get("first"),
        "heap_last": heap.get("last"),
        "window": window,
        "cpu_us_first": float(first),
        "cpu_us_last": float(last),
        "time_ratio": float(last / first),
        "twin_ratio": twin_ratio,
        "fallbacks": fallbacks,
        "max_violation": float(viol),
        "final_error": [float(x) for x in res.error],
    }


def cheap_case() -> tuple[TrackingMPC, TrackingMPC, tuple[float, float, float], float]:
    """N = 5, no terminal set, a constant-twist circle: the configuration of the test.
    Returns the controller, its twin, the robot's start and dt."""
    cfg = MPCConfig.from_terminal("none", horizon=5, dt=0.1)
    ref = ConstantTwist(0.3, 0.3)
    return TrackingMPC(cfg, ref), TrackingMPC(cfg, ref), (-0.3, -0.3, -0.5), cfg.dt


def full_case() -> tuple[TrackingMPC, TrackingMPC, tuple[float, float, float], float]:
    """Default configuration (N = 20, certified terminal set, the default linearization:
    RTI) on the figure-eight."""
    cfg = MPCConfig()
    ref = Lemniscate(30.0, 0.4)
    return TrackingMPC(cfg, ref), TrackingMPC(cfg, ref), (-0.2, 0.2, 0.3), cfg.dt


def generated_case(
    workdir: Path, horizon: int = 20, terminal: str = "lqr"
) -> tuple[object, object, tuple[float, float, float], float]:
    """The generated C step (circle, ``horizon``, ``terminal`` preset), generated and compiled
    into ``workdir``, through its binding; the twin opens its own copy of the library."""
    from qpmpc.codegen import build, generate, load

    cfg = MPCConfig.from_terminal(terminal, horizon=horizon, dt=0.1)
    ref = ConstantTwist(0.3, 0.3)
    mpc = TrackingMPC(cfg, ref, prepare_terminal=False)
    project = generate(mpc, Path(workdir), prefix="soak", duration=60.0)
    build(project)
    return load(project, cfg, ref), load(project, cfg, ref), (-0.3, -0.3, -0.5), cfg.dt


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="soak: memory and step time over long runs")
    ap.add_argument("--steps", type=int, default=200_000, help="steps per case (default 2e5)")
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "soak.json")
    ap.add_argument(
        "--generated",
        action="store_true",
        help="soak the generated C step (circle, N = 20, certified set) instead",
    )
    args = ap.parse_args(argv)
    doc = {
        "date": time.strftime("%Y-%m-%d"),
        "machine": f"{platform.machine()} {os.cpu_count()} cpu, Python {platform.python_version()}",
        "cases": {},
        "linearization": "the default (RTI) unless the case names another; the generated C "
        "step: qpmpc codegen's default (reference)",
    }
    cases = (
        (("cheap N=5 none circle", cheap_case), ("default N=20 lqr figure8", full_case))
        if not args.generated
        else (("generated C N=20 lqr circle", None),)
    )
    if args.generated and args.out == ap.get_default("out"):
        args.out = args.out.with_name("soak_generated.json")
    tmp = tempfile.TemporaryDirectory(prefix="qpmpc-soak-")
    for name, make in cases:
        ctl, twin, pose0, dt = make() if make is not None else generated_case(Path(tmp.name))
        t0 = time.monotonic()
        r = soak(ctl, pose0, args.steps, dt, twin=twin)
        r["wall_s"] = round(time.monotonic() - t0, 1)
        doc["cases"][name] = r
        print(
            f"{name}: {args.steps} steps in {r['wall_s']} s; RSS growth "
            f"{r['rss_growth'] / 2**20:.2f} MiB; heap left by {r['window']} traced steps "
            f"first/last {r['heap_first']}/{r['heap_last']} B; CPU/step median "
            f"{r['cpu_us_first']:.0f} -> {r['cpu_us_last']:.0f} us (ratio {r['time_ratio']:.3f}; "
            f"over a fresh twin {r['twin_ratio']:.3f}); "
            f"fallbacks {r['fallbacks']}",
            flush=True,
        )
    tmp.cleanup()
    atomic_write(args.out, json.dumps(doc, indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Per-step time of the generated C controller against the Python step and OSQP's own generated
solver, in one run, for a constant-twist (circle) and a time-varying (figure8) reference.

Measured per reference (N, terminal preset as given; default N 20, certified terminal set):

* ``python``: :meth:`TrackingMPC.step` in a closed loop on the exact unicycle;
* ``binding``: the generated controller called from Python (:class:`GeneratedController.step`,
  whole call: reference sampling, ctypes, C step, result object), same closed loop;
  both timed per step by wall clock and by thread CPU time (robust to a loaded machine);
* ``c_step``: the C step timed in C by the generated driver's loop (closed loop in C);
* ``osqp_generated``: OSQP's generated solver alone (the same generated code, no step around
  it) replaying the QP sequence the Python controller sent to OSQP: the updates, warm start
  and solve of every step, timed in C.

    python bench/bench_codegen.py [--horizon 20] [--terminal lqr] [--duration 60] [--json F]
        [--linearization reference|previous] [--osqp-parameters auto|matrices|vectors]
        [--terminal-twists grid|reference]

``--terminal-twists`` (default ``grid``, ``qpmpc codegen``'s default): where the certified sets
of the tables exist (``MPCConfig.terminal_twists``).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import struct
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from qpmpc import ConstantTwist, Lemniscate, MPCConfig, TrackingMPC, simulate
from qpmpc.codegen import build, generate, load
from qpmpc.codegen.build import CFLAGS, OSQP_CFLAGS, _includes, _run, compiler
from qpmpc.codegen.driver import run_driver, write_reference_bin
from qpmpc.model.models import unicycle_step

REFERENCES = {
    "circle": (ConstantTwist(0.3, 0.3), (-0.3, -0.3, -0.5)),
    "figure8": (Lemniscate(period=30.0, peak_speed=0.4), (-0.2, 0.2, 0.3)),
}

REPLAY_C = r"""
/* Replays a logged QP sequence on OSQP's generated solver; prints the p50/p99 of
   update + warm start + solve per step [us]. Log: per step int32 flags (1 vectors, 2 hessian,
   4 constraint matrix, 8 warm start), then q, l, u / Px / Ax / x, y as flagged. */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "osqp.h"
#include "@P@_osqp_workspace.h"
#define S (&@P@_osqp_solver)
static double q[@NV@], l[@NC@], u[@NC@], Px[@NP@], Ax[@NA@], x[@NV@], y[@NC@];
static double t_us[200000], c_us[200000];
static int cmp(const void *a, const void *b) {
    double d = *(const double *)a - *(const double *)b; return (d > 0) - (d < 0);
}
static double clk(clockid_t id) {
    struct timespec ts; clock_gettime(id, &ts);
    return ts.tv_sec * 1e6 + ts.tv_nsec * 1e-3;
}
/* One logged step: the updates, warm start and solve (a function of its own, so that
   callgrind can count it alone: --toggle-collect=replay_step). */
__attribute__((noinline)) void replay_step(int flags) {
    if (flags & 1) osqp_update_data_vec(S, q, l, u);
#if OSQP_EMBEDDED_MODE != 1 /* "vectors": the solver holds the run's one model already */
    if (flags & 6) osqp_update_data_mat(S, (flags & 2) ? Px : OSQP_NULL, OSQP_NULL,
                                        (flags & 2) ? @NP@ : 0, (flags & 4) ? Ax : OSQP_NULL,
                                        OSQP_NULL, (flags & 4) ? @NA@ : 0);
#endif
    if (flags & 8) osqp_warm_start(S, x, y); /* after the updates, as the controller */
    osqp_solve(S);
}
#define RD(p, n) if (fread(p, sizeof(double), n, f) != (size_t)(n)) return 2
int main(int argc, char **argv) {
    FILE *f = fopen(argv[1], "rb"); int flags, k = 0; long iters = 0;
    (void)argc;
    if (!f) return 2;
    while (fread(&flags, sizeof flags, 1, f) == 1) {
        double t0, c0;
        if (flags & 1) { RD(q, @NV@); RD(l, @NC@); RD(u, @NC@); }
        if (flags & 2) { RD(Px, @NP@); }
        if (flags & 4) { RD(Ax, @NA@); }
        if (flags & 8) { RD(x, @NV@); RD(y, @NC@); }
        t0 = clk(CLOCK_MONOTONIC);
        c0 = clk(CLOCK_THREAD_CPUTIME_ID);
        replay_step(flags);
        c_us[k] = clk(CLOCK_THREAD_CPUTIME_ID) - c0;
        t_us[k++] = clk(CLOCK_MONOTONIC) - t0;
        iters += S->info->iter;
    }
    qsort(t_us, k, sizeof(double), cmp);
    qsort(c_us, k, sizeof(double), cmp);
    printf("steps %d p50_us %.3f p99_us %.3f cpu_p50_us %.3f cpu_p99_us %.3f iterations %ld\n",
           k, t_us[k / 2], t_us[(int)(0.99 * (k - 1))], c_us[k / 2], c_us[(int)(0.99 * (k - 1))],
           iters);
    return 0;
}
"""


class _Recorder:
    """Wraps a TrackingQP's direct OSQP calls and logs what the controller sends."""

    def __init__(self, qp, path: Path) -> None:
        self.d = qp.direct
        self.f = path.open("wb")
        self.pending: dict = {}
        real = {
            n: getattr(self.d, n)
            for n in ("update_vectors", "update_matrices", "warm_start", "solve")
        }
        self.real = real

        def vec(qv, lo, hi):
            self.pending["vec"] = (qp.qvec.copy(), qp.lower.copy(), qp.upper.copy())
            return real["update_vectors"](qv, lo, hi)

        def mat(hx, ax):
            if hx is not None:
                self.pending["P"] = hx.copy()
            if ax is not None:
                self.pending["A"] = ax.copy()
            return real["update_matrices"](hx, ax)

        def warm(x, y):
            self.pending["W"] = (x.copy(), y.copy())
            return real["warm_start"](x, y)

        def solve():
            p = self.pending
            flags = (1 if "vec" in p else 0) | (2 if "P" in p else 0) | (4 if "A" in p else 0)
            flags |= 8 if "W" in p else 0
            self.f.write(struct.pack("<i", flags))
            for key in ("vec", "P", "A", "W"):
                if key in p:
                    for arr in p[key] if isinstance(p[key], tuple) else (p[key],):
                        self.f.write(np.ascontiguousarray(arr, "<f8").tobytes())
            self.pending = {}
            return real["solve"]()

        self.d.update_vectors, self.d.update_matrices = vec, mat
        self.d.warm_start, self.d.solve = warm, solve

    def close(self) -> None:
        self.f.close()


def _stats(x) -> dict:
    x = np.asarray(x, float)
    return {"p50": float(np.median(x)), "p99": float(np.percentile(x, 99)), "max": float(x.max())}


def _closed_loop(ctl, pose0, steps: int, dt: float) -> dict:
    """Closed loop on the exact unicycle; wall and thread-CPU time of every ``step`` [us]."""
    q = np.array(pose0, float)
    wall, cpu = np.empty(steps), np.empty(steps)
    cmd, iters, fallbacks = np.empty((steps, 2)), 0, 0
    ctl.reset()
    for k in range(steps):
        t0, c0 = time.perf_counter_ns(), time.thread_time_ns()
        r = ctl.step(q, k * dt)
        cpu[k] = (time.thread_time_ns() - c0) * 1e-3
        wall[k] = (time.perf_counter_ns() - t0) * 1e-3
        cmd[k] = r.u
        iters += r.iterations
        fallbacks += r.fallback
        q = unicycle_step(q, r.u, dt)
    return {"wall": wall, "cpu": cpu, "command": cmd, "iterations": iters, "fallbacks": fallbacks}


def _both(wall, cpu) -> dict:
    return {"wall": _stats(wall), "cpu": _stats(cpu)}


def record_qp_sequence(ctl, pose0, steps: int, path: Path) -> Path:
    """Log the QP sequence ``ctl`` sends to OSQP over a closed loop of ``steps`` steps."""
    rec = _Recorder(ctl.qp, path)
    _closed_loop(ctl, pose0, steps, ctl.config.dt)
    rec.close()
    return path


def build_replay(project, layout, extra_flags: tuple[str, ...] = ()) -> Path:
    """The replay program of :data:`REPLAY_C` on ``project``'s generated OSQP solver (built
    with :func:`qpmpc.codegen.build` and the same ``extra_flags`` before); ``layout``: the QP
    layout of the logged sequence."""
    p = project.prefix
    src = (
        REPLAY_C.replace("@P@", p)
        .replace("@NV@", str(layout.n))
        .replace("@NC@", str(layout.n_con))
        .replace("@NP@", str(layout.hess_x0.size))
        .replace("@NA@", str(layout.Ax0.size))
    )
    tag = "-g" if extra_flags else ""
    replay_c = project.directory / f"replay{tag}.c"
    replay_c.write_text(src)
    objdir = project.directory / "build"
    if extra_flags:  # where build() put the objects of these flags
        objdir = objdir.with_name(
            "build-" + hashlib.sha1(" ".join(extra_flags).encode()).hexdigest()[:8]
        )
    osqp_objs = [
        str(o) for o in objdir.glob("*.o") if not o.name.startswith(f"{p}_") or "osqp" in o.name
    ]
    exe = project.directory / f"replay{tag}"
    _run(
        [compiler(), *CFLAGS[:2], *extra_flags, *_includes(project), str(replay_c), *osqp_objs]
        + ["-o", str(exe), "-lm"],
        objdir,
    )
    return exe


def run_replay(exe: Path, qplog: Path, wrapper: list[str] = ()) -> dict:
    """Run a replay program on a QP log; its summary (``steps``, ``p50_us``, ...)."""
    out = subprocess.run(
        [*wrapper, str(exe), str(qplog)], capture_output=True, text=True, check=True
    ).stdout.split()
    return dict(zip(out[::2], map(float, out[1::2]), strict=True))


def run_one(
    name: str,
    horizon: int,
    terminal: str,
    duration: float,
    work: Path,
    lin: str = "reference",
    parameters: str = "auto",
    twists: str = "grid",
) -> dict:
    ref, pose0 = REFERENCES[name]
    cfg = MPCConfig.from_terminal(
        terminal, horizon=horizon, linearization=lin, terminal_twists=twists
    )
    mpc = TrackingMPC(cfg, ref)
    project = generate(mpc, work / name, prefix="bmpc", duration=duration, parameters=parameters)
    build(project, driver=True)
    steps = int(round(duration / cfg.dt))
    # The QP sequence the Python controller sends to OSQP (a separate, untimed run).
    rec_ctl = TrackingMPC(cfg, ref)
    record_qp_sequence(rec_ctl, pose0, steps, work / f"{name}.qplog")
    # Python step and the generated controller from Python, same closed loop.
    py = _closed_loop(TrackingMPC(cfg, ref), pose0, steps, cfg.dt)
    g = _closed_loop(load(project, cfg, ref, timing=False), pose0, steps, cfg.dt)
    # The C step in C (closed loop in the driver).
    ref_bin = write_reference_bin(ref, cfg.dt, steps + horizon + 2, work / f"{name}.bin")
    drv = run_driver(project.driver, ref_bin, steps, pose0)
    # OSQP's own generated solver on the Python controller's QP sequence.
    exe = build_replay(project, rec_ctl.qp.layout)
    replay = run_replay(exe, work / f"{name}.qplog")
    row = {
        "steps": steps,
        "osqp_parameters": project.manifest["osqp_parameters"],
        "library_bytes": project.library.stat().st_size,
        "python_step_us": _both(py["wall"], py["cpu"]),
        "binding_step_us": _both(g["wall"], g["cpu"]),
        "c_step_us": {
            "wall": {"p50": drv["p50_us"], "p99": drv["p99_us"], "max": drv["max_us"]},
            "cpu": {"p50": drv["cpu_p50_us"], "p99": drv["cpu_p99_us"]},
        },
        "osqp_generated_us": {
            "wall": {"p50": replay["p50_us"], "p99": replay["p99_us"]},
            "cpu": {"p50": replay["cpu_p50_us"], "p99": replay["cpu_p99_us"]},
        },
        "iterations": {
            "python": int(py["iterations"]),
            "generated": int(g["iterations"]),
            "c_driver": int(drv["iterations"]),
            "osqp_replay": int(replay["iterations"]),
        },
        "max_command_difference": float(np.abs(g["command"] - py["command"]).max()),
        "fallbacks": {"python": int(py["fallbacks"]), "generated": int(g["fallbacks"])},
    }
    row["ratios"] = {}
    for clock in ("wall", "cpu"):
        p50 = {k: row[k][clock]["p50"] for k in row if k.endswith("_us")}
        row["ratios"][clock] = {
            "c_step_over_osqp_generated": p50["c_step_us"] / p50["osqp_generated_us"],
            "python_over_binding": p50["python_step_us"] / p50["binding_step_us"],
            "python_over_c_step": p50["python_step_us"] / p50["c_step_us"],
        }
    return row


def call_path_ab(duration: float, repeats: int = 3) -> dict:
    """Python step p50 [us] with OSQP called directly (the default) and through the public
    ``osqp.OSQP`` wrapper (``TrackingQP(direct=False)``), alternating runs on figure8."""
    ref, pose0 = REFERENCES["figure8"]
    cfg = MPCConfig()
    out: dict = {"direct": [], "wrapper": [], "solve_direct": [], "solve_wrapper": []}
    for _ in range(repeats):
        for mode in ("direct", "wrapper"):
            ctl = TrackingMPC(cfg, ref)
            if mode == "wrapper":
                ctl.qp.direct = None
            r = simulate(ctl, pose0=pose0, duration=duration)
            out[mode].append(float(np.median(r.step_us)))
            out["solve_" + mode].append(float(np.median(r.stage_us["solve"])))
    return {k: float(np.median(v)) for k, v in out.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizon", type=int, default=20)
    ap.add_argument("--terminal", default="lqr")
    ap.add_argument("--linearization", choices=("reference", "previous"), default="reference")
    ap.add_argument("--osqp-parameters", choices=("auto", "matrices", "vectors"), default="auto")
    ap.add_argument("--terminal-twists", choices=("grid", "reference"), default="grid")
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--references", nargs="+", default=list(REFERENCES))
    ap.add_argument("--json")
    a = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="qpmpc-bench-codegen-"))
    res = {
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
        "date": time.strftime("%Y-%m-%d %H:%M"),
        "load_average": os.getloadavg(),
        "horizon": a.horizon,
        "terminal": a.terminal,
        "linearization": a.linearization,
        "terminal_twists": a.terminal_twists,
        "flags": {"ours": list(CFLAGS), "osqp": list(OSQP_CFLAGS)},
        "references": {
            n: run_one(
                n,
                a.horizon,
                a.terminal,
                a.duration,
                work,
                a.linearization,
                a.osqp_parameters,
                a.terminal_twists,
            )
            for n in a.references
        },
        "osqp_call_path_python_step_us": call_path_ab(a.duration),
    }
    print(
        f"generated C controller, N {a.horizon}, --terminal {a.terminal}, --linearization "
        f"{a.linearization}, --terminal-twists {a.terminal_twists}, {res['machine']}, "
        f"load {res['load_average'][0]:.1f}, {res['date']}"
    )
    print("p50 / p99 per step [us], wall clock | thread CPU time")
    for n, row in res["references"].items():
        print(f"  {n} (OSQP {row['osqp_parameters']}, library {row['library_bytes']} bytes):")
        for k in ("python_step_us", "binding_step_us", "c_step_us", "osqp_generated_us"):
            w, c = row[k]["wall"], row[k]["cpu"]
            wall = f"{w['p50']:8.1f} / {w['p99']:8.1f}"
            print(f"    {k:>20}: {wall} | {c['p50']:8.1f} / {c['p99']:8.1f}")
        for clock in ("wall", "cpu"):
            r = row["ratios"][clock]
            print(
                f"    {clock:>4}: C step / OSQP generated {r['c_step_over_osqp_generated']:.2f}x; "
                f"Python / binding {r['python_over_binding']:.1f}x; "
                f"Python / C step {r['python_over_c_step']:.1f}x"
            )
        print(
            f"    max |du| vs Python {row['max_command_difference']:.1e}; iterations "
            f"{row['iterations']}"
        )
    ab = res["osqp_call_path_python_step_us"]
    print(
        f"  Python step p50, figure8: OSQP called directly {ab['direct']:.1f} us (solve stage "
        f"{ab['solve_direct']:.1f}), through the osqp.OSQP wrapper {ab['wrapper']:.1f} us "
        f"(solve stage {ab['solve_wrapper']:.1f})"
    )
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1) + "\n")


if __name__ == "__main__":
    main()

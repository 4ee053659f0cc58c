"""The generated C step against OSQP's own generated solver on the plain problem, in callgrind
instructions per step (split by group) and in wall time of the same programs, one run.

* ``c_step``: the generated controller (certified terminal set; ``--linearization``, default
  ``reference``, and ``--terminal-twists``, default ``grid``: both ``qpmpc codegen``'s
  defaults) in its driver's closed loop, ``--toggle-collect=<prefix>_step``: steps
  ``0..steps-1``.
* ``osqp_generated``: OSQP's generated solver of the plain problem (``--terminal none``, the
  project's OSQP settings) replaying the QP sequence the Python controller (same
  linearization) sent to OSQP in the same closed loop (:data:`bench.bench_codegen.REPLAY_C`,
  ``--toggle-collect=replay_step``: the updates, the warm start and the solve of each step,
  nothing else).

Wall: ``rounds`` alternating native runs of both programs (no valgrind), p50 of each run's
per-step times, median over rounds. ``--cpu K`` pins both programs to CPU ``K``
(:func:`bench.machine.pinned`; default: not pinned). The rounds move by up to ~1.4x with the
machine's other load, pinned or not (e.g. 50-72 us for one program within one run): read the
median of many rounds, and instructions first.

    python bench/instr_replay.py [--scenario figure8] [--steps 600] [--rounds 7]
        [--linearization reference|previous] [--terminal-twists grid|reference] [--cpu K]
        [--dt S] [--reference-csv F] [--json F]

``--dt`` replaces the scenario's sample time (N stays 20); ``--reference-csv`` replaces its
reference by a CSV (``t,x,y,theta,v,omega``; the scenario's start pose and bounds kept).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench import callgrind as cg  # noqa: E402
from bench.bench_codegen import build_replay, record_qp_sequence, run_replay  # noqa: E402
from bench.case_instructions import PREFIX, _checked, _config, _driver_split  # noqa: E402

GFLAGS = ("-g",)


def _replay_split(exe: Path, qplog: Path, out: Path, src: str) -> dict:
    wrapper = [
        cg.callgrind(),
        "--tool=callgrind",
        f"--callgrind-out-file={out}",
        "--toggle-collect=replay_step",
        f"--separate-callers={cg.SEPARATE_CALLERS}",
    ]
    res = run_replay(exe, qplog, wrapper=wrapper)
    s = cg.split(cg.parse(out), osqp_sources=src, prefix=PREFIX)
    s["iterations"] = res["iterations"]
    return s


def _row(s: dict, steps: int) -> dict:
    return {
        "instructions_per_step": s["total"] / steps,
        "split_per_step": {g: v / steps for g, v in s["groups"].items() if v},
        "iterations_per_step": s["iterations"] / steps,
        "exact_split": _checked(s),
    }


def run(
    scenario: str,
    steps: int,
    rounds: int,
    work: Path,
    lin: str = "reference",
    twists: str = "grid",
    cpu: int = -1,
    dt: float | None = None,
    csv: str | None = None,
) -> dict:
    from qpmpc import TrackingMPC
    from qpmpc.codegen import build, generate
    from qpmpc.codegen.driver import run_driver, write_reference_bin

    out: dict = {
        "scenario": scenario,
        "steps": steps,
        "linearization": lin,
        "terminal_twists": twists,
        "cpu": cpu,
        "dt": dt,
        "reference_csv": csv,
        "load_before": os.getloadavg(),
    }
    sc, cfg = _config(scenario, "default")
    _, cfg_plain = _config(scenario, "none")
    cfg = cfg.replace(linearization=lin, terminal_twists=twists)
    cfg_plain = cfg_plain.replace(linearization=lin)
    if dt is not None:
        cfg, cfg_plain = cfg.replace(dt=dt), cfg_plain.replace(dt=dt)
    if csv is not None:
        from qpmpc import SampledReference

        ref = SampledReference.from_csv(csv)
    else:
        ref = sc.reference()
    # The C step (certified set).
    d = work / "step"
    proj = generate(TrackingMPC(cfg, ref), d, prefix=PREFIX, duration=(steps + 1) * cfg.dt)
    build(proj, driver=True)
    exe_g = build(proj, driver=True, extra_flags=GFLAGS, output=d / f"{PREFIX}_driver_g")
    ref_bin = write_reference_bin(ref, cfg.dt, steps + cfg.horizon + 2, d / "ref.bin")
    s = _driver_split(exe_g, ref_bin, steps, sc.pose0, d / "cg.out", str(proj.directory / "src"))
    out["c_step"] = _row(s, steps)
    out["c_step"]["fallbacks"] = s["fallbacks"]
    # OSQP's generated solver of the plain problem, on the plain controller's QP sequence.
    d2 = work / "plain"
    plain = TrackingMPC(cfg_plain, ref)
    proj2 = generate(plain, d2, prefix=PREFIX, duration=(steps + 1) * cfg.dt)
    build(proj2, driver=True)
    build(proj2, driver=True, extra_flags=GFLAGS, output=d2 / f"{PREFIX}_driver_g")
    rec = TrackingMPC(cfg_plain, ref)
    qplog = record_qp_sequence(rec, sc.pose0, steps, d2 / "plain.qplog")
    rep = build_replay(proj2, rec.qp.layout)
    rep_g = build_replay(proj2, rec.qp.layout, extra_flags=GFLAGS)
    s2 = _replay_split(rep_g, qplog, d2 / "cg.out", str(proj2.directory / "src"))
    out["osqp_generated"] = _row(s2, steps)
    step_qp = TrackingMPC(cfg, ref).qp.layout
    out["sizes"] = {
        "c_step": {"n": step_qp.n, "m": step_qp.n_con},
        "osqp_generated": {"n": rec.qp.layout.n, "m": rec.qp.layout.n_con},
    }
    # Wall time, alternating native runs (children inherit the affinity).
    walls: dict = {"c_step": [], "osqp_generated": []}
    saved = os.sched_getaffinity(0)
    if cpu >= 0:
        os.sched_setaffinity(0, {cpu})
    try:
        for _ in range(rounds):
            walls["c_step"].append(run_driver(proj.driver, ref_bin, steps, sc.pose0)["p50_us"])
            walls["osqp_generated"].append(run_replay(rep, qplog)["p50_us"])
    finally:
        os.sched_setaffinity(0, saved)
    for k, v in walls.items():
        out[k]["wall_p50_us_rounds"] = v
        out[k]["wall_p50_us"] = float(np.median(v))
    out["ratio_instructions"] = (
        out["c_step"]["instructions_per_step"] / out["osqp_generated"]["instructions_per_step"]
    )
    out["ratio_wall_p50"] = out["c_step"]["wall_p50_us"] / out["osqp_generated"]["wall_p50_us"]
    out["load_after"] = os.getloadavg()
    out["date"] = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="figure8")
    ap.add_argument("--steps", type=int, default=600)
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--linearization", choices=("reference", "previous"), default="reference")
    ap.add_argument("--terminal-twists", choices=("grid", "reference"), default="grid")
    ap.add_argument("--cpu", type=int, default=-1, help="pin the wall rounds to this CPU")
    ap.add_argument("--dt", type=float, help="sample time [s] instead of the scenario's")
    ap.add_argument("--reference-csv", help="reference CSV instead of the scenario's")
    ap.add_argument("--json")
    a = ap.parse_args()
    if cg.callgrind() is None:
        sys.exit("instr_replay: valgrind is not installed")
    work = Path(tempfile.mkdtemp(prefix="qpmpc-replay-"))
    if a.cpu >= 0 and a.cpu not in os.sched_getaffinity(0):
        sys.exit(f"instr_replay: --cpu {a.cpu} is not one of {sorted(os.sched_getaffinity(0))}")
    res = run(
        a.scenario,
        a.steps,
        a.rounds,
        work,
        a.linearization,
        a.terminal_twists,
        a.cpu,
        a.dt,
        a.reference_csv,
    )
    print(
        f"{a.scenario}, {a.linearization} linearization, {a.terminal_twists} twists, "
        f"dt {a.dt or 'of the scenario'}, reference {a.reference_csv or 'of the scenario'}, "
        f"{a.steps} steps, {res['date']}, load {res['load_before'][0]:.2f}, "
        + (f"wall pinned to CPU {a.cpu}" if a.cpu >= 0 else "wall not pinned")
    )
    for k in ("c_step", "osqp_generated"):
        r = res[k]
        split = ", ".join(f"{g} {v / 1e3:.0f} k" for g, v in r["split_per_step"].items())
        print(
            f"  {k:>15}: {r['instructions_per_step'] / 1e3:.0f} k/step ({split}); "
            f"{r['iterations_per_step']:.2f} iters/step; wall p50 {r['wall_p50_us']:.1f} us "
            f"(rounds {', '.join(f'{x:.1f}' for x in r['wall_p50_us_rounds'])}); "
            f"exact {r['exact_split']}"
        )
    print(
        f"  C step / OSQP generated: {res['ratio_instructions']:.3f}x instructions, "
        f"{res['ratio_wall_p50']:.3f}x wall p50; sizes {res['sizes']}"
    )
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()

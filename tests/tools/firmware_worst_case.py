"""Instructions per generated-C step on the Cortex-M7 (QEMU mps2-an500, -icount shift=0: the
step's timer ticks x 40), over a long closed loop with injected faults.

    python tests/tools/firmware_worst_case.py --steps 100000 --fault-every 50 [--max-iter N]
        [--linearization reference|previous] [--step-budget N] [--json out.json]

figure8 (period 30 s: the firmware's table holds one period, windows wrap), N 20, dt 0.1, the
default terminal set (the terminal grid unless --terminal-twists reference); faults in turn
every FAULT_EVERY steps: NaN pose, infinite pose, teleport (2 m, a quarter turn), NaN/inf in the
window, a solve capped at one iteration. Prints p50, p99, max instructions per step, the max /
p50 ratio, the iteration distribution and the worst steps.
Not part of the test run (a 10^5-step run takes ~15-45 min of QEMU, with the load).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time

import numpy as np

from qpmpc import Lemniscate, MPCConfig, TrackingMPC
from qpmpc.codegen import generate
from qpmpc.codegen.firmware import build_firmware, run_firmware, write_firmware


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=100_000)
    ap.add_argument("--fault-every", type=int, default=50)
    ap.add_argument(
        "--max-iter",
        type=int,
        default=0,
        help="PREFIX_set_max_iter after init; 0: the generated default (96, "
        "qpmpc.codegen.iteration_cap)",
    )
    ap.add_argument("--linearization", default="reference")
    ap.add_argument(
        "--step-budget",
        type=int,
        default=0,
        help="PREFIX_set_step_iteration_budget after init (a cap on a whole step's iterations, "
        "RTI's cold start included); 0: none",
    )
    ap.add_argument(
        "--terminal-twists",
        default="grid",
        choices=("grid", "reference"),
        help="the tables' terminal sets (default grid, the codegen default)",
    )
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    ref = Lemniscate(period=30.0, peak_speed=0.4)
    cfg = MPCConfig(terminal_twists=args.terminal_twists, linearization=args.linearization)
    mpc = TrackingMPC(cfg, ref, prepare_terminal=False)
    with tempfile.TemporaryDirectory() as d:
        project = generate(mpc, d, prefix="robot", duration=30.0)
        fw = write_firmware(
            project,
            ref,
            args.steps,
            (-0.2, 0.2, 0.3),
            fault_every=args.fault_every,
            max_iter=args.max_iter,
            log="counts",
            period_rows=300,
            step_budget=args.step_budget,
        )
        build_firmware(fw)
        t0 = time.time()
        run = run_firmware(fw, icount=True, timeout=7200)
        wall = time.time() - t0
    ins = run["ticks"] * run["instructions_per_tick"]
    it = run["iterations"]
    p50, p99, mx = (float(np.percentile(ins, q)) for q in (50, 99, 100))
    values, counts = np.unique(it, return_counts=True)
    worst = [
        {
            "k": int(k),
            "instructions": float(ins[k]),
            "iterations": int(it[k]),
            "status": int(run["status_val"][k]),
            "reason": int(run["fallback_reason"][k]),
        }
        for k in np.argsort(ins)[-5:][::-1]
    ]
    # Cost model over the steps that solved: instructions = a + b * iterations; and the steps
    # that fell back after a capped solve (status not accepted), to see what the fallback adds.
    solved = run["fallback"] == 0
    b, a = np.polyfit(it[solved], ins[solved], 1)
    capped = (run["fallback_reason"] == 1) & (it > 0)
    fallback = {
        int(n): {
            "steps": int(np.count_nonzero(capped & (it == n))),
            "instructions_median": float(np.median(ins[capped & (it == n)])),
            "above_the_model": float(np.median(ins[capped & (it == n)]) - (a + b * n)),
        }
        for n in np.unique(it[capped])
    }
    out = {
        "steps": args.steps,
        "fault_every": args.fault_every,
        "max_iter": args.max_iter,
        "cap_in_force": int(run["summary"]["max_iter"]),
        "linearization": args.linearization,
        "step_budget": args.step_budget,
        "terminal_twists": args.terminal_twists,
        "instructions": {"p50": p50, "p99": p99, "max": mx, "max_over_p50": mx / p50},
        "iterations": {
            "p50": float(np.percentile(it, 50)),
            "p99": float(np.percentile(it, 99)),
            "p999": float(np.percentile(it, 99.9)),
            "max": int(it.max()),
            "histogram": {int(k): int(v) for k, v in zip(values, counts, strict=True)},
        },
        "fallbacks": int(run["fallback"].sum()),
        "cost_model": {"per_step": float(a), "per_iteration": float(b)},
        "capped_fallback_steps": fallback,
        "worst_steps": worst,
        "qemu_wall_s": wall,
    }
    print(json.dumps(out, indent=1))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

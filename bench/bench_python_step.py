"""Before/after timing of the Python step of :class:`qpmpc.TrackingMPC`, in one process.

``python -m bench.bench_python_step --baseline DIR`` times, on ``figure8`` at N 20, the plain OSQP
loop (:mod:`bench.plain_osqp`) and ``mpc`` (``--terminal none``) / ``mpc-default`` (certified
terminal set) twice: once from the working tree ("after") and once from a copy of the working
tree in which the files found in ``DIR`` (at their paths inside the package, e.g.
``mpc/controller.py``, ``model/stage.py`` as they were before a change) replace their current
versions ("before"), imported as a separate package. Only those files differ between the two, so
other work in the tree does not blur the comparison. All controllers take turns in blocks of
steps (:func:`bench.closed_loop.interleave`), so that host noise is spread over all of them;
ratios to ``plain-osqp`` within the run are the figures to read. ``--cpu K`` pins them to
CPU ``K`` (default: not pinned; :func:`bench.machine.pinned`).

Without ``--baseline`` only the working tree is timed. ``--profile`` adds a cProfile of
``mpc-default`` (own time, top entries). With ``--rounds R`` the interleaved runs are repeated;
besides the pooled figures, each controller's p50 over ``plain-osqp``'s is reported per round
(median and range over the rounds), with its p99 and max per round (medians), and
``--json F`` writes it all.
"""

from __future__ import annotations

import argparse
import cProfile
import importlib
import io
import json
import pstats
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

import qpmpc

from .closed_loop import Run, interleave
from .machine import pin_target, pinned
from .plain_osqp import PlainOSQPController

POSE0 = (-0.2, 0.2, 0.3)


def baseline_package(baseline: Path, tmp: Path):
    """The working tree's ``qpmpc`` with the files of ``baseline`` swapped in, as ``qpmpc_base``."""
    src = Path(qpmpc.__file__).resolve().parent
    dst = tmp / "qpmpc_base"
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("__pycache__"))
    for f in sorted(baseline.rglob("*.py")):  # subfolders as in the package: model/stage.py
        shutil.copy(f, dst / f.relative_to(baseline))
    sys.path.insert(0, str(tmp))
    return importlib.import_module("qpmpc_base")


def _makers(pkg, tag: str) -> dict:
    ref = pkg.Lemniscate(period=30.0, peak_speed=0.4)
    # The reference linearization, named (the project's default is RTI since issue 17 item 6):
    # the rows keep their meaning, and a baseline tree without the field is left as it was.
    pin = {"linearization": "reference"} if hasattr(pkg.MPCConfig(), "linearization") else {}
    return {
        f"mpc{tag}": lambda: pkg.TrackingMPC(
            pkg.MPCConfig.from_terminal("none", horizon=20, **pin), ref
        ),
        f"mpc-default{tag}": lambda: pkg.TrackingMPC(pkg.MPCConfig(horizon=20, **pin), ref),
        **(
            {  # RTI (the default linearization), named
                f"mpc-previous{tag}": lambda: pkg.TrackingMPC(
                    pkg.MPCConfig(horizon=20, linearization="previous"), ref
                )
            }
            if pin
            else {}
        ),
    }


def _p(a: np.ndarray, q: float) -> float:
    return float(np.percentile(a, q))


def _per_round(step_us: dict, args) -> dict:
    """Per-round p50 ratios to ``plain-osqp`` (median, min, max over rounds), p99 and max."""
    import os

    doc: dict = {
        "steps": args.steps,
        "warmup": args.warmup,
        "rounds": args.rounds,
        "block": args.block,
        "load": os.getloadavg(),
        "controllers": {},
    }
    plain = [float(np.median(s)) for s in step_us["plain-osqp"]]
    print(f"\nper round ({args.rounds}): p50 / plain-osqp p50 median [min, max]; p99, max medians")
    for name, runs in step_us.items():
        if not runs:
            continue
        p50 = [float(np.median(s)) for s in runs]
        ratio = [a / b for a, b in zip(p50, plain, strict=True)]
        row = {
            "p50_us": float(np.median(p50)),
            "p99_us": float(np.median([_p(s, 99) for s in runs])),
            "max_us": float(np.median([float(s.max()) for s in runs])),
            "over_plain_median": float(np.median(ratio)),
            "over_plain_min": min(ratio),
            "over_plain_max": max(ratio),
            "over_plain_rounds": ratio,
        }
        doc["controllers"][name] = row
        print(
            f"{name:22s} {row['over_plain_median']:6.3f} [{row['over_plain_min']:.3f}, "
            f"{row['over_plain_max']:.3f}]  p50 {row['p50_us']:7.1f}  p99 {row['p99_us']:7.1f}"
            f"  max {row['max_us']:8.1f}"
        )
    return doc


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", type=Path, help="directory with the 'before' module files")
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--warmup", type=int, default=100)
    ap.add_argument("--rounds", type=int, default=1, help="repeat the interleaved runs")
    ap.add_argument("--block", type=int, default=50)
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--cpu", type=int, help="pin to this CPU (default: not pinned)")
    ap.add_argument("--json", type=Path, help="write the figures here")
    args = ap.parse_args(argv)

    makers = {"plain-osqp": lambda: PlainOSQPController(qpmpc.MPCConfig(horizon=20), ref)}
    ref = qpmpc.Lemniscate(period=30.0, peak_speed=0.4)
    makers.update(_makers(qpmpc, ""))
    tmp = tempfile.TemporaryDirectory()
    if args.baseline is not None:
        makers.update(_makers(baseline_package(args.baseline, Path(tmp.name)), "-before"))
    K, W = args.steps + args.warmup, args.warmup
    step_us: dict[str, list] = {k: [] for k in makers}
    outside: dict[str, list] = {k: [] for k in makers}
    stages: dict[str, dict] = {k: {} for k in makers}
    try:
        cpu = pin_target(args.cpu)
    except ValueError as exc:
        ap.error(str(exc))
    print(f"interleaved on CPU {cpu}" if cpu is not None else "interleaved, not pinned")
    for _ in range(args.rounds):
        runs = [Run(name, make, K, POSE0) for name, make in makers.items()]
        with pinned(cpu):
            interleave(runs, 0.1, block=args.block)
        for r in runs:
            if r.error:
                print(f"{r.name}: {r.error}")
                continue
            step_us[r.name].append(r.step_us[W:])
            outside[r.name].append(1.0 - r.osqp_us[W:] / r.step_us[W:])
            for st, arr in r.stage_us.items():
                stages[r.name].setdefault(st, []).append(arr[W:])
    base = np.median(np.concatenate(step_us["plain-osqp"]))
    print(f"{'controller':22s} {'p50 us':>8s} {'p99 us':>8s} {'/plain':>7s} {'outside OSQP':>12s}")
    for name in makers:
        if not step_us[name]:
            continue
        s, o = np.concatenate(step_us[name]), np.concatenate(outside[name])
        print(
            f"{name:22s} {_p(s, 50):8.1f} {_p(s, 99):8.1f} {_p(s, 50) / base:7.3f}"
            f" {100 * float(np.median(o)):11.1f}%"
        )
    doc = _per_round(step_us, args)
    names = [n for n in makers if n != "plain-osqp" and "reference" in stages[n]]
    keys = [
        k
        for k in ("reference", "linearize", "qp_update", "solve", "post")
        if k in stages[names[-1]]
    ]
    print("\nstage p50 [us]        " + " ".join(f"{k:>9s}" for k in keys))
    for name in names:
        row = " ".join(f"{np.median(np.concatenate(stages[name][k])):9.1f}" for k in keys)
        print(f"{name:22s} {row}")
    if args.json is not None:
        doc["cpu"] = cpu
        doc["stages_p50_us"] = {
            n: {k: float(np.median(np.concatenate(stages[n][k]))) for k in keys} for n in names
        }
        args.json.write_text(json.dumps(doc, indent=1))
    if args.profile:
        mpc = _makers(qpmpc, "")["mpc-default"]()
        run = Run("profile", lambda: mpc, K, POSE0)
        run.start()
        run.advance(W, 0.1)
        prof = cProfile.Profile()
        prof.enable()
        run.advance(args.steps, 0.1)
        prof.disable()
        buf = io.StringIO()
        pstats.Stats(prof, stream=buf).sort_stats("tottime").print_stats(25)
        print(buf.getvalue())
    tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())

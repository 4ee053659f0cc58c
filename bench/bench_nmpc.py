"""Linearized MPC against the full NMPC: closed-loop cost ratio and step time, in the same run.

For each scenario (``circle``, ``figure8``, a CSV reference written to a temp dir, ``piecewise``:
lines and arcs whose twist switches between samples) and start
(gentle: 0.1 m off, 0.2 rad turned; hard: 0.5 m off, 1.2 rad turned) the robot starts from
``--directions`` directions around the reference pose, turned each way; every controller runs the
same ``--duration`` s closed loop on the kinematic plant. Reported per (controller, scenario,
start): closed-loop cost ratio to the CasADi NMPC (mean and range over the starts) and the step
time (median, p99 over all steps) [us]. The SciPy NMPC backend is timed on one start per scenario
(``--scipy-runs``), as it is ~20x slower. ``--independent`` adds the independent NMPC of the tests
(``tests/independent_nmpc.py``: own error ODE by RK4, stage cost at the sample-time twist,
``V_f = 0.5|p|^2``; meaningful with ``--terminal none``), timed in its own closed loop.

    python bench/bench_nmpc.py [--directions 8] [--duration 10] [--terminal none] [--independent]
                               [--json out.json]

Run it with ``OPENBLAS_NUM_THREADS=1``: a step works on tiny matrices, where BLAS threads only add
synchronization (it distorts the frozen-ZOH model's ``expm`` most).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from qpmpc import (
    ConstantTwist,
    Lemniscate,
    MPCConfig,
    NonlinearMPC,
    PiecewiseTwist,
    SampledReference,
    TrackingMPC,
    simulate,
)

STARTS = {"gentle": (0.1, 0.2), "hard": (0.5, 1.2)}

#: (label, controller, linearization, factory(cfg, ref))
VARIANTS = [
    ("nmpc", "NonlinearMPC (casadi)", "exact NLP", lambda c, r: NonlinearMPC(c, r)),
    # Named: the default linearization is RTI since 2026-12-20.
    (
        "reference",
        "TrackingMPC",
        "reference",
        lambda c, r: TrackingMPC(c.replace(linearization="reference"), r),
    ),
    (
        "previous",
        "TrackingMPC",
        "previous (RTI, 1 QP/step)",
        lambda c, r: TrackingMPC(c.replace(linearization="previous"), r),
    ),
    (
        "previous-zoh",
        "TrackingMPC",
        "previous, frozen-ZOH model",
        lambda c, r: TrackingMPC(c.replace(linearization="previous", relinearization="zoh"), r),
    ),
    (
        "previous-sqp3",
        "TrackingMPC",
        "previous, 3 SQP iterations/step",
        lambda c, r: TrackingMPC(c.replace(linearization="previous", sqp_iterations=3), r),
    ),
]


def wavy_reference(duration: float = 40.0, h: float = 0.05) -> SampledReference:
    """The CSV reference of the tests (v and w both vary), round-tripped through a CSV file."""
    t = np.arange(0.0, duration + h / 2, h)
    ref = SampledReference.from_twists(
        t, 0.25 + 0.1 * np.sin(0.4 * t), 0.5 * np.sin(0.3 * t), (0.5, -0.2, 0.3)
    )
    with tempfile.TemporaryDirectory() as tmp:
        return SampledReference.from_csv(ref.to_csv(Path(tmp) / "wavy.csv"))


#: Segments (duration [s], v [m/s], w [rad/s]) of the piecewise reference (as the tests').
PIECEWISE = (
    (1.233, 2.071, 1.707, 2.561, 1.383, 2.189, 1.937, 3.0),
    (0.3, 0.2, 0.4, 0.15, 0.35, 0.25, 0.3, 0.2),
    (0.0, 0.8, -0.4, 0.8, 0.0, -0.8, 0.4, 0.0),
)


def independent_run(ref, breaks, pose, duration: float) -> tuple[float, np.ndarray]:
    """Closed-loop metric and step times [us] of the tests' independent NMPC."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from independent_nmpc import IndependentNMPC

    from qpmpc.model.metrics import stage_costs
    from qpmpc.model.models import tracking_error, unicycle_step

    ctl = IndependentNMPC(ref, breaks=breaks)
    cfg, K = ctl.config, int(round(duration / 0.1))
    t = cfg.dt * np.arange(K)
    q = np.empty((K + 1, 3))
    u = np.empty((K, 2))
    us = np.empty(K)
    q[0] = pose
    for k in range(K):  # the closed loop
        t0 = time.perf_counter()
        u[k] = ctl.step(q[k], t[k]).u
        us[k] = (time.perf_counter() - t0) * 1e6
        q[k + 1] = unicycle_step(q[k], u[k], cfg.dt)
    r = ref.at(t)
    cost = stage_costs(tracking_error(q[:-1], r), u, r, cfg.Q, cfg.P, cfg.dt).sum()
    return float(cost), us


def start_poses(ref, start: str, n_dir: int) -> list[tuple[float, float, float]]:
    """``n_dir`` offset directions (from behind-left round), each turned +/- the start's angle."""
    r0 = ref.at([0.0])[0]
    dist, dth = STARTS[start]
    poses = []
    for ang in 135.0 + 360.0 * np.arange(n_dir) / n_dir:
        a = r0[2] + np.deg2rad(ang)
        for sgn in (1.0, -1.0):
            poses.append((r0[0] + dist * np.cos(a), r0[1] + dist * np.sin(a), r0[2] + sgn * dth))
    return poses


def run(
    n_dir: int,
    duration: float,
    scipy_runs: int,
    refs: dict,
    terminal: str,
    independent: bool = False,
    breaks: dict | None = None,
) -> list[dict]:
    cfg = MPCConfig.from_terminal(terminal)
    rows = []
    labels = [(k, c, lin) for k, c, lin, _ in VARIANTS]
    if independent:
        labels.append(("independent", "independent NMPC (tests)", "exact ODE, RK4"))
    for name, ref in refs.items():
        for start in STARTS:
            poses = start_poses(ref, start, n_dir)
            costs = {k: [] for k, *_ in labels}
            steps = {k: [] for k, *_ in labels}
            for pose in poses:
                for key, _, _, make in VARIANTS:
                    res = simulate(make(cfg, ref), ref, pose, duration)
                    costs[key].append(res.metrics["cost"])
                    steps[key].append(res.step_us)
                if independent:
                    cost, us = independent_run(ref, (breaks or {}).get(name, ()), pose, duration)
                    costs["independent"].append(cost)
                    steps["independent"].append(us)
            base = np.array(costs["nmpc"])
            for key, ctl, lin in labels:
                ratio = np.array(costs[key]) / base
                us = np.concatenate(steps[key])
                rows.append(
                    dict(
                        scenario=name,
                        start=start,
                        variant=key,
                        controller=ctl,
                        linearization=lin,
                        ratio_mean=float(ratio.mean()),
                        ratio_min=float(ratio.min()),
                        ratio_max=float(ratio.max()),
                        step_p50_us=float(np.median(us)),
                        step_p99_us=float(np.percentile(us, 99)),
                        runs=len(poses),
                    )
                )
            if scipy_runs:
                us, ratios = [], []
                for i, pose in enumerate(poses[:scipy_runs]):
                    res = simulate(NonlinearMPC(cfg, ref, backend="scipy"), ref, pose, duration)
                    us.append(res.step_us)
                    ratios.append(res.metrics["cost"] / base[i])
                us = np.concatenate(us)
                rows.append(
                    dict(
                        scenario=name,
                        start=start,
                        variant="nmpc-scipy",
                        controller="NonlinearMPC (scipy)",
                        linearization="exact NLP",
                        ratio_mean=float(np.mean(ratios)),
                        ratio_min=float(np.min(ratios)),
                        ratio_max=float(np.max(ratios)),
                        step_p50_us=float(np.median(us)),
                        step_p99_us=float(np.percentile(us, 99)),
                        runs=len(ratios),
                    )
                )
    return rows


def machine() -> dict:
    import casadi
    import osqp
    import scipy

    return {
        "date": dt.date.today().isoformat(),
        "machine": platform.machine(),
        "processor": platform.processor() or platform.uname().machine,
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "osqp": getattr(osqp, "__version__", "?"),
        "casadi": casadi.__version__,
    }


def table(rows: list[dict]) -> str:
    head = (
        "| scenario | start | controller | linearization | cost ratio to NMPC: mean [min, max] "
        "| step p50 [us] | step p99 [us] |\n|---|---|---|---|---|---:|---:|"
    )
    lines = [head]
    for r in rows:
        lines.append(
            f"| {r['scenario']} | {r['start']} | {r['controller']} | {r['linearization']} | "
            f"{r['ratio_mean']:.4f} [{r['ratio_min']:.4f}, {r['ratio_max']:.4f}] | "
            f"{r['step_p50_us']:.0f} | {r['step_p99_us']:.0f} |"
        )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--directions", type=int, default=8, help="offset directions per start")
    ap.add_argument("--duration", type=float, default=10.0, help="closed-loop run length [s]")
    ap.add_argument("--scipy-runs", type=int, default=1, help="runs of the SciPy NMPC per case")
    ap.add_argument("--terminal", default="none", help="terminal preset (as the CLI's --terminal)")
    ap.add_argument(
        "--independent", action="store_true", help="add the tests' independent NMPC (CasADi)"
    )
    ap.add_argument("--json", help="write the rows and machine info here")
    a = ap.parse_args()
    if a.directions < 1 or a.duration <= 0 or a.scipy_runs < 0:
        ap.error("--directions >= 1, --duration > 0 and --scipy-runs >= 0 required")
    refs = {
        "circle": ConstantTwist(0.3, 0.3),
        "figure8": Lemniscate(30.0, 0.4),
        "csv": wavy_reference(),
        "piecewise": PiecewiseTwist(*PIECEWISE),
    }
    breaks = {"piecewise": np.cumsum(PIECEWISE[0])}
    rows = run(a.directions, a.duration, a.scipy_runs, refs, a.terminal, a.independent, breaks)
    info = machine()
    print(
        f"# {info['date']}, {info['processor']} x{info['cpus']}, python {info['python']}, "
        f"osqp {info['osqp']}, casadi {info['casadi']}; {2 * a.directions} starts per row, "
        f"{a.duration:g} s each, terminal preset {a.terminal!r}"
    )
    print(table(rows))
    if a.json:
        Path(a.json).write_text(json.dumps({"machine": info, "rows": rows}, indent=2))
        print(f"wrote {a.json}")


if __name__ == "__main__":
    main()

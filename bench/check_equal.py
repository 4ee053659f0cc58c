"""Closed-loop results of :class:`qpmpc.TrackingMPC` before/after a speed change: must be equal.

``python -m bench.check_equal --save /tmp/qpmpc_equal.npz`` stores the reference results;
``python -m bench.check_equal --check /tmp/qpmpc_equal.npz`` reruns and compares them (exit code 1
on a difference above ``--tol``, default 1e-9). Cases: ``figure8``, ``circle`` and a sampled
reference read back from a CSV (run past its end), each with both linearizations and the
terminal presets ``none`` and ``lqr`` (default). Compared per run: the cost metric, every
command, the predicted inputs and states of each step, iteration counts and fallback flags.
The runs use a fresh, empty set store whatever ``QPMPC_CACHE_DIR`` says: a populated one
warm-starts the certified sets' search and so changes the sets.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

import qpmpc
from qpmpc import MPCConfig, SampledReference, TrackingMPC
from qpmpc.run.scenarios import get_scenario

DURATION = 30.0


def _sampled(tmp: Path) -> SampledReference:
    """A twist profile through a CSV file, 25 s long (the run goes past its end)."""
    t = np.arange(0.0, 25.0 + 1e-9, 0.05)
    v = 0.3 + 0.1 * np.sin(0.3 * t)
    w = 0.5 * np.sin(0.2 * t) + 0.1 * np.cos(0.7 * t)
    ref = SampledReference.from_twists(t, v, w, start=(0.1, -0.2, 0.4))
    path = tmp / "profile.csv"
    ref.to_csv(path)
    return SampledReference.from_csv(path)


def _cases(tmp: Path):
    f8, ci = get_scenario("figure8"), get_scenario("circle")
    refs = {
        "figure8": (f8.reference, f8.pose0),
        "circle": (ci.reference, ci.pose0),
        "csv": (lambda: _sampled(tmp), (0.0, 0.0, 0.0)),
    }
    for name, (make, pose0) in refs.items():
        for lin in ("reference", "previous"):
            for term in ("none", "lqr"):
                yield f"{name}/{lin}/{term}", make, pose0, lin, term


def _observe(step):
    """Wrap ``step`` to record every StepResult field that must not change."""
    log: dict[str, list] = {k: [] for k in ("u", "inputs", "states", "iters", "fb", "cost")}

    def wrapped(pose, t):
        r = step(pose, t)
        log["u"].append(np.array(r.u, float))
        pi = r.predicted_inputs
        log["inputs"].append(np.full((0, 2), np.nan) if pi is None else np.array(pi))
        ps = r.predicted_states
        log["states"].append(np.full((0, 3), np.nan) if ps is None else np.array(ps))
        log["iters"].append(r.iterations)
        log["fb"].append(bool(r.fallback))
        log["cost"].append(np.nan if r.cost is None else float(r.cost))
        return r

    return wrapped, log


def run_all() -> dict[str, np.ndarray]:
    """Every case's arrays, keyed ``case:field``."""
    out: dict[str, np.ndarray] = {}
    saved = os.environ.get("QPMPC_CACHE_DIR")
    with tempfile.TemporaryDirectory() as d:
        # A populated set store warm-starts the certified sets' search, which changes the sets
        # (docs/terminal.md): the comparison must not depend on what was cached before it.
        os.environ["QPMPC_CACHE_DIR"] = str(Path(d) / "cache")
        try:
            _run_cases(Path(d), out)
        finally:
            if saved is None:
                os.environ.pop("QPMPC_CACHE_DIR", None)
            else:
                os.environ["QPMPC_CACHE_DIR"] = saved
    return out


def _run_cases(tmp: Path, out: dict[str, np.ndarray]) -> None:
    """Run every case on ``tmp``'s files and store its arrays in ``out``."""
    for key, make, pose0, lin, term in _cases(tmp):
        ref = make()
        mpc = TrackingMPC(MPCConfig.from_terminal(term, horizon=20, linearization=lin), ref)
        mpc.step, log = _observe(mpc.step)
        run = qpmpc.simulate(mpc, pose0=pose0, duration=DURATION)
        out[f"{key}:metric_cost"] = np.array([run.metrics["cost"]])
        out[f"{key}:command"] = run.command
        out[f"{key}:u"] = np.array(log["u"])
        out[f"{key}:inputs"] = np.concatenate(log["inputs"])
        out[f"{key}:states"] = np.concatenate(log["states"])
        out[f"{key}:iters"] = np.array(log["iters"], float)
        out[f"{key}:fallback"] = np.array(log["fb"], float)
        out[f"{key}:step_cost"] = np.array(log["cost"])
        print(f"{key:28s} cost {run.metrics['cost']:.12g}", flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--save", type=Path)
    g.add_argument("--check", type=Path)
    ap.add_argument("--tol", type=float, default=1e-9)
    args = ap.parse_args(argv)
    res = run_all()
    if args.save:
        np.savez(args.save, **res)
        print(f"saved {len(res)} arrays to {args.save}")
        return 0
    ref = dict(np.load(args.check))
    bad, worst = 0, 0.0
    for k in sorted(ref):
        a, b = ref[k], res.get(k)
        if b is None or a.shape != b.shape:
            print(f"DIFF {k}: shape {a.shape} vs {None if b is None else b.shape}")
            bad += 1
            continue
        same_nan = np.isnan(a) == np.isnan(b)
        d = np.where(np.isnan(a) & np.isnan(b), 0.0, np.abs(a - b))
        dmax = float(np.max(d)) if d.size else 0.0
        worst = max(worst, dmax)
        if not np.all(same_nan) or dmax > args.tol:
            print(f"DIFF {k}: max |diff| {dmax:.3g}")
            bad += 1
    verdict = "EQUAL" if not bad else f"{bad} arrays differ"
    print(f"{verdict} (tol {args.tol:g}, {len(ref)} arrays, largest difference {worst:.3g})")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())

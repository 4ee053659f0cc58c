"""The default controller against the full NMPC from starts nobody tuned for (issue 17 item 6).

Closed-loop cost (the reported metric, 20 s runs, exact unicycle, N 20, dt 0.1) of
``TrackingMPC`` with each linearization and of the project's NMPC, all with the same
``MPCConfig()`` (the certified terminal set), divided by the NMPC's; also the NMPC without
terminal ingredients (``--terminal none``). References: the bench's ``figure8`` and ``circle``
scenarios, the CSV reference of the tests (``csv``: ``v = 0.25 + 0.1 sin 0.4t``,
``w = 0.5 sin 0.3t`` through ``SampledReference.from_csv``), an S-curve (``v = 0.3``,
``w = 0.6 sin(2 pi t / 12)``) and the lines and arcs of ``tests/test_compare_exact.py``; starts:
the scenario's, large heading errors (2 and 3 rad), 1 m to the left, 1 m to the right turned by
1 rad, 1 m behind, 1 m ahead facing backwards.

    OPENBLAS_NUM_THREADS=1 python bench/bench_default_quality.py [--duration 20] [--json F]
        [--variants reference,previous,previous-cs1,nmpc-none,nmpc]
"""

from __future__ import annotations

import argparse
import json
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


def references(tmp: Path) -> dict:
    """``{name: (reference, scenario start or None)}``."""
    h = 0.05
    t = np.arange(0.0, 25.0 + h / 2, h)
    wavy = SampledReference.from_twists(
        t, 0.25 + 0.1 * np.sin(0.4 * t), 0.5 * np.sin(0.3 * t), (0.5, -0.2, 0.3)
    )
    ts = np.arange(0.0, 30.0 + h / 2, h)
    scurve = SampledReference.from_twists(
        ts, 0.3 + 0.0 * ts, 0.6 * np.sin(2 * np.pi * ts / 12.0), name="s-curve"
    )
    piecewise = PiecewiseTwist(
        (1.233, 2.071, 1.707, 2.561, 1.383, 2.189, 1.937, 3.0),
        (0.3, 0.2, 0.4, 0.15, 0.35, 0.25, 0.3, 0.2),
        (0.0, 0.8, -0.4, 0.8, 0.0, -0.8, 0.4, 0.0),
    )
    return {
        "figure8": (Lemniscate(30.0, 0.4), (-0.2, 0.2, 0.3)),
        "circle": (ConstantTwist(0.3, 0.3), (-0.3, -0.3, -0.5)),
        "csv": (SampledReference.from_csv(wavy.to_csv(tmp / "wavy.csv")), (0.4, -0.1, 0.2)),
        "scurve": (scurve, None),
        "piecewise": (piecewise, None),
    }


def start(ref, kind: str, given) -> tuple[float, float, float]:
    """A start pose relative to the reference's pose at t = 0 (``kind``; see the docstring)."""
    x, y, th = ref.at([0.0])[0][:3]
    c, s = np.cos(th), np.sin(th)
    poses = {
        "scenario": given,
        "heading2": (x, y, th + 2.0),
        "heading3": (x - 0.1 * s, y + 0.1 * c, th - 3.0),
        "left1m": (x - s, y + c, th),
        "right1m_h1": (x + s, y - c, th + 1.0),
        "behind1m": (x - c, y - s, th),
        "ahead1m_rev": (x + c, y + s, th + np.pi),
    }
    return tuple(float(a) for a in poses[kind])


CASES = [
    ("figure8", "scenario"),
    ("circle", "scenario"),
    ("csv", "scenario"),
    ("figure8", "heading2"),
    ("figure8", "heading3"),
    ("figure8", "left1m"),
    ("figure8", "right1m_h1"),
    ("circle", "heading3"),
    ("circle", "left1m"),
    ("csv", "heading2"),
    ("csv", "behind1m"),
    ("scurve", "heading3"),
    ("scurve", "left1m"),
    ("scurve", "ahead1m_rev"),
    ("piecewise", "heading2"),
    ("piecewise", "right1m_h1"),
]

VARIANTS = {
    "default": lambda cfg, ref: TrackingMPC(cfg, ref),
    "reference": lambda cfg, ref: TrackingMPC(cfg.replace(linearization="reference"), ref),
    "previous": lambda cfg, ref: TrackingMPC(cfg.replace(linearization="previous"), ref),
    "previous-cs1": lambda cfg, ref: TrackingMPC(
        cfg, ref, linearization="previous", cold_start_iterations=1
    ),
    "nmpc-none": lambda cfg, ref: NonlinearMPC(MPCConfig.from_terminal("none"), ref),
    "nmpc": lambda cfg, ref: NonlinearMPC(cfg, ref),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--variants", default="default,reference,previous-cs1,nmpc-none,nmpc")
    ap.add_argument("--json")
    a = ap.parse_args()
    names = a.variants.split(",")
    if "nmpc" not in names:
        names.append("nmpc")
    refs = references(Path(tempfile.mkdtemp(prefix="qpmpc-bench-default-")))
    out: dict = {"duration": a.duration, "date": time.strftime("%Y-%m-%d %H:%M"), "cases": {}}
    for rn, kind in CASES:
        ref, given = refs[rn]
        p0 = start(ref, kind, given)
        row: dict = {"pose0": p0}
        for v in names:
            r = simulate(VARIANTS[v](MPCConfig(), ref), pose0=p0, duration=a.duration)
            row[v] = {"cost": float(r.metrics["cost"]), "fallbacks": int(r.metrics["fallbacks"])}
        for v in names:
            row[v]["over_nmpc"] = row[v]["cost"] / row["nmpc"]["cost"]
        out["cases"][f"{rn}/{kind}"] = row
        ratios = "  ".join(f"{v} {row[v]['over_nmpc']:.4f}" for v in names if v != "nmpc")
        print(f"{rn:>10} {kind:<12} nmpc {row['nmpc']['cost']:.5f}  {ratios}", flush=True)
    for v in names:
        worst = max(c[v]["over_nmpc"] for c in out["cases"].values())
        print(f"worst {v}: {worst:.4f}")
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()

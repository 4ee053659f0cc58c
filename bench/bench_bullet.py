"""The Husky in PyBullet: tracking figures of both actuation modes, the ablation of what the
calibration contributes, and the plant's speed.

For ``circle`` (30 s), ``figure8`` (60 s) and a smooth CSV reference (the comparison tests'
wavy twist profile, 25 s, robot started 0.3 m to the left of it) with the MPC at 10 Hz and the
physics at 240 Hz, it prints the rms position error after the 5 s start transient, the final
error, the closed-loop cost against the same controller on the ideal kinematic plant, the
largest lateral slip and wheel torque. The ablation runs ``figure8`` in velocity mode with the
naive differential-drive mapping, the calibrated feed-forward alone, feed-forward + PI with the
base origin as tracked point, and the full plant. Usage::

    python bench/bench_bullet.py [--json bench/results/bullet.json]

Wall times depend on the machine and its load; they are measurements, never assertions.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from qpmpc import MPCConfig, SampledReference, get_scenario
from qpmpc.plants.bullet import BulletPlant
from qpmpc.run.factory import build_controller
from qpmpc.run.simulation import simulate

SETTLE = 5.0


def _smooth(tmp: Path):
    t = np.arange(0.0, 25.0 + 0.025, 0.05)
    ref = SampledReference.from_twists(
        t, 0.25 + 0.1 * np.sin(0.4 * t), 0.5 * np.sin(0.3 * t), (0.5, -0.2, 0.3)
    )
    ref = SampledReference.from_csv(ref.to_csv(tmp / "wavy.csv"))
    x, y, th = ref.at([0.0])[0][:3]
    return ref, {}, (x - 0.3 * np.sin(th), y + 0.3 * np.cos(th), th), 25.0


def _case(name: str, tmp: Path):
    if name == "smooth-csv":
        return _smooth(tmp)
    s = get_scenario(name)
    return s.reference(), dict(s.config), s.pose0, s.duration


def _run(ref, cfg_kw, pose0, duration, plant):
    cfg = MPCConfig(**cfg_kw)
    t0 = time.perf_counter()
    res = simulate(build_controller("mpc", cfg, ref, {}), ref, pose0, duration, plant=plant)
    wall = time.perf_counter() - t0
    pos = np.hypot(res.error[:, 0], res.error[:, 1])
    k = int(round(SETTLE / res.dt))
    return res, {
        "rms_after_transient_cm": 100 * float(np.sqrt(np.mean(pos[k:] ** 2))),
        "final_cm": 100 * float(pos[-1]),
        "cost": res.metrics["cost"],
        "fallbacks": res.metrics["fallbacks"],
        "max_input_violation": res.metrics["max_input_violation"],
        "wall_s": wall,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", metavar="OUT.json")
    args = ap.parse_args(argv)
    out: dict = {"tracking": {}, "ablation": {}}
    t0 = time.perf_counter()
    BulletPlant()  # calibration + tracked-point identification, once per process
    BulletPlant(actuation="torque")
    out["calibration_s"] = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        for case in ("circle", "figure8", "smooth-csv"):
            ref, cfg_kw, pose0, dur = _case(case, tmp)
            _, kin = _run(ref, cfg_kw, pose0, dur, None)
            out["tracking"][case] = {"kinematic": kin}
            for act in ("velocity", "torque"):
                plant = BulletPlant(actuation=act)
                res, m = _run(ref, cfg_kw, pose0, dur, plant)
                m["cost_ratio_to_kinematic"] = m["cost"] / kin["cost"]
                m["max_slip"] = res.metrics["max_slip"]
                m["max_wheel_torque"] = res.metrics["max_wheel_torque"]
                m["physics_steps_per_s"] = res.steps * 24 / m["wall_s"]
                m["ref_offset"] = plant.ref_offset
                out["tracking"][case][act] = m
                plant.close()
                print(f"{case:<11} {act:<8} rms after 5 s {m['rms_after_transient_cm']:6.2f} cm"
                      f"  final {m['final_cm']:6.2f} cm  cost x{m['cost_ratio_to_kinematic']:.2f}"
                      f" of kinematic  max slip {m['max_slip']:.3f} m/s  max wheel torque"
                      f" {m['max_wheel_torque']:.1f} N m  ({m['wall_s']:.1f} s)")  # fmt: skip
        ref, cfg_kw, pose0, dur = _case("figure8", tmp)
        variants = {
            "naive differential-drive mapping": {"feedforward": False, "bandwidth": 0.0,
                                                 "ref_offset": 0.0},
            "calibrated feed-forward only": {"bandwidth": 0.0, "ref_offset": 0.0},
            "feed-forward + PI, base origin tracked": {"ref_offset": 0.0},
            "feed-forward + PI + calibrated point (default)": {},
        }  # fmt: skip
        kin_cost = out["tracking"]["figure8"]["kinematic"]["cost"]
        for label, kw in variants.items():
            _, m = _run(ref, cfg_kw, pose0, dur, BulletPlant(**kw))
            m["cost_ratio_to_kinematic"] = m["cost"] / kin_cost
            out["ablation"][label] = m
            print(f"figure8 velocity, {label:<48} rms after {SETTLE:g} s "
                  f"{m['rms_after_transient_cm']:7.2f} cm  final {m['final_cm']:6.2f} cm  "
                  f"cost x{m['cost_ratio_to_kinematic']:.2f}")  # fmt: skip
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

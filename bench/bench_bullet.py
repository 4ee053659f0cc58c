"""The Husky in PyBullet: issue 19's targets, measured on the base origin (the robot's centre),
on references it was tuned on and on ones it was not, plus the ablation of the drive.

Every run: the MPC (N = 20 at 10 Hz, the Husky's weights ``Q = diag(2, 2, 0.5)``, ``P = 0.2 I``,
the default linearization, RTI) tracks the tracked point's reference built from the given
reference of the base (``controller_reference``), physics at 240 Hz; figures are of the base
origin against the given reference: ``rms after 5 s`` (settled_rms_position_error), the base's
cross-track distance to the path after 5 s (rms and max), the final error, the closed-loop cost
against the same controller on the ideal kinematic plant (on the base: positions of the given
reference, heading and twist the robot needs), the share of holds with a wheel at its torque
limit, the largest rim speed and the share of holds with wheel spin (a rim more than
0.2 m/s + 50 % of the ground speed under it away from it). Cases:

* ``figure8``, ``circle``, the smooth CSV (robot started 0.3 m to the left): both actuations;
* stop, turn in place 90 degrees (left, and right at a faster turn), go: the base's overshoot
  past the corner along the incoming direction and its largest distance to the path;
* not tuned for: an S-curve, a seeded random smooth CSV, figure8 at 480 Hz physics (a second
  physics world: the calibration is redone for the rate);
* robustness, uncalibrated: floor friction 0.5, mass x 1.5 (figure8); a 400 N lateral push
  for 0.5 s (circle: the base error 5 s after the push's end, and the worst after that);
* the reference describing the tracked point instead (``reference_point="tracked"``: what the
  base did before);
* the ablation of the velocity drive on figure8.

Usage::

    python bench/bench_bullet.py [--json bench/results/bullet.json] [--quick]

Wall times depend on the machine and its load; they are measurements, never assertions.
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
import time
from pathlib import Path

import numpy as np

from qpmpc import MPCConfig, SampledReference, get_scenario
from qpmpc.core.config import DEFAULT_LINEARIZATION
from qpmpc.model.metrics import distance_to_path
from qpmpc.model.references import PiecewiseTwist
from qpmpc.plants.bullet import BulletPlant
from qpmpc.plants.bullet_tuning import HUSKY_Q, husky_config
from qpmpc.run.factory import build_controller
from qpmpc.run.simulation import controller_reference, simulate
from qpmpc.run.sweep_checks import code_revision

PUSH = (10.0, 0.5, 400.0)  # t0 [s], duration [s], force [N] (on circle)


def _wavy(tmp: Path):
    t = np.arange(0.0, 25.0 + 0.025, 0.05)
    ref = SampledReference.from_twists(
        t, 0.25 + 0.1 * np.sin(0.4 * t), 0.5 * np.sin(0.3 * t), (0.5, -0.2, 0.3)
    )
    ref = SampledReference.from_csv(ref.to_csv(tmp / "wavy.csv"))
    x, y, th = ref.at([0.0])[0][:3]
    return ref, (x - 0.3 * np.sin(th), y + 0.3 * np.cos(th), th), 25.0


def _random_smooth(tmp: Path, seed: int = 11):
    """A seeded random smooth twist profile (sums of sinusoids), 40 s, through a CSV file."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, 40.0 + 0.025, 0.05)
    f = rng.uniform(0.05, 0.35, (2, 3))
    ph = rng.uniform(0, 2 * np.pi, (2, 3))
    v = 0.27 + 0.04 * np.sin(2 * np.pi * f[0, :, None] * t + ph[0, :, None]).sum(0)
    w = 0.18 * np.sin(2 * np.pi * f[1, :, None] * t + ph[1, :, None]).sum(0)
    ref = SampledReference.from_twists(t, v, w, (0.0, 0.0, 0.0), name="random-smooth")
    ref = SampledReference.from_csv(ref.to_csv(tmp / "random.csv"))
    return ref, (0.0, 0.0, 0.0), 40.0


def _stop_turn_go(turn_deg: float, rate: float):
    """1.5 m at 0.3 m/s, stop and turn in place by ``turn_deg`` at ``rate`` rad/s, 1.8 m on."""
    dur = math.radians(abs(turn_deg)) / rate
    w = math.copysign(rate, turn_deg)
    ref = PiecewiseTwist([5.0, dur, 6.0], [0.3, 0.0, 0.3], [0.0, w, 0.0], name="stop-turn-go")
    return ref, (0.0, 0.0, 0.0), 11.0 + dur + 3.0


def _s_curve():
    ref = PiecewiseTwist(
        [3.0, 6.0, 6.0, 6.0, 3.0], [0.3] * 5, [0.0, 0.5, -0.5, 0.5, 0.0], name="s-curve"
    )
    return ref, (0.0, 0.0, 0.0), 24.0


def case(name: str, tmp: Path):
    """``(reference, MPCConfig kwargs, start pose, duration)`` of a named case; the MPC's
    weights are the Husky's (:func:`~qpmpc.plants.bullet_tuning.husky_config`), on the ideal
    kinematic plant too, so that the cost ratio compares one controller on two plants."""
    if name in ("circle", "figure8"):
        s = get_scenario(name)
        return s.reference(), husky_config(dict(s.config)), s.pose0, s.duration
    makers = {
        "smooth-csv": lambda: _wavy(tmp),
        "random-csv": lambda: _random_smooth(tmp),
        "s-curve": _s_curve,
        "stop-turn-go-left": lambda: _stop_turn_go(90.0, 0.5),
        "stop-turn-go-right": lambda: _stop_turn_go(-90.0, 0.8),
    }
    ref, pose0, dur = makers[name]()
    return ref, husky_config({}), pose0, dur


def corner_figures(res, ref) -> dict:
    """The base's overshoot past the corner (along the incoming direction) and its largest
    distance to the path within 3 s of leaving the corner [cm]."""
    corner = ref.at([5.0])[0]
    h1 = np.array([math.cos(corner[2]), math.sin(corner[2])])
    base = res.extras["base_pose"][:, :2]
    over = float(np.max((base - corner[:2]) @ h1))
    tp = np.append(res.t, res.t[-1] + res.dt)
    path = ref.at(np.arange(0.0, tp[-1] + 0.5, 0.05))[:, :2]
    near = (tp > 4.0) & (tp < ref.t_end - 3.0)
    return {
        "corner_overshoot_cm": 100 * max(over, 0.0),
        "corner_cross_track_max_cm": 100 * float(distance_to_path(base[near], path).max()),
    }


def run(ref, cfg_kw, pose0, duration, plant=None) -> tuple[object, dict]:
    """One closed-loop run; the figures of the module docstring."""
    cfg = MPCConfig(**cfg_kw)
    t0 = time.perf_counter()
    tracked = controller_reference(ref, plant, cfg, 0.0, duration) if plant else ref
    res = simulate(build_controller("mpc", cfg, tracked, {}), ref, pose0, duration, plant=plant)
    m = res.metrics
    out = {
        "linearization": cfg.linearization,  # the default (RTI) unless the case names one
        "rms_after_5s_cm": 100 * m["settled_rms_position_error"],
        "cross_track_rms_cm": 100 * m["base_cross_track_rms"],
        "cross_track_max_cm": 100 * m["base_cross_track_max"],
        "final_cm": 100 * m["final_position_error"],
        "cost": m["cost"],
        "fallbacks": m["fallbacks"],
        "wall_s": time.perf_counter() - t0,
    }
    for key in (
        "torque_limit_fraction",
        "max_rim_speed",
        "wheel_spin_fraction",
        "max_wheel_torque",
        "max_slip",
    ):
        if key in m:
            out[key] = m[key]
    if plant is not None:
        out["tracked_point_offset_m"] = plant.tracked_point_offset_m
        out["lateness_s"] = getattr(tracked, "lateness", lambda: 0.0)()
    return res, out


def _line(label: str, m: dict) -> str:
    s = (
        f"{label:<44} rms after 5 s {m['rms_after_5s_cm']:6.2f} cm  cross-track "
        f"{m['cross_track_rms_cm']:5.2f}/{m['cross_track_max_cm']:5.2f} cm  final "
        f"{m['final_cm']:5.2f} cm"
    )
    if "cost_ratio" in m:
        s += f"  cost x{m['cost_ratio']:.2f}"
    if "torque_limit_fraction" in m:
        s += (
            f"  at limit {100 * m['torque_limit_fraction']:4.1f} %  rim max "
            f"{m['max_rim_speed']:.2f} m/s  spin {100 * m['wheel_spin_fraction']:4.1f} %"
        )
    if "corner_overshoot_cm" in m:
        s += (
            f"  corner overshoot {m['corner_overshoot_cm']:.1f} cm, off path "
            f"{m['corner_cross_track_max_cm']:.1f} cm"
        )
    return s + f"  ({m['wall_s']:.1f} s)"


def _husky(out: dict, key: str, label: str, ref_case, kin_cost: float | None, **kw):
    ref, cfg_kw, pose0, dur = ref_case
    plant = BulletPlant(**kw)
    try:
        res, m = run(ref, cfg_kw, pose0, dur, plant)
    finally:
        plant.close()
    if kin_cost and kin_cost > 1e-6:  # a reference the kinematic plant tracks exactly: no ratio
        m["cost_ratio"] = m["cost"] / kin_cost
    if "stop-turn-go" in key:
        m.update(corner_figures(res, ref))
    if kw.get("push"):
        err = np.hypot(*res.error[:, :2].T)
        end = int(round((PUSH[0] + PUSH[1]) / res.dt))
        m["push_peak_cm"] = 100 * float(err[end - 5 :].max())
        m["push_error_5s_after_cm"] = 100 * float(err[end + 50])
        m["push_max_after_5s_cm"] = 100 * float(err[end + 50 :].max())
        label += (
            f" [peak {m['push_peak_cm']:.1f} cm, 5 s after {m['push_error_5s_after_cm']:.1f}"
            f" cm, worst later {m['push_max_after_5s_cm']:.1f} cm]"
        )
    out[key] = m
    print(_line(label, m), flush=True)
    return m


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", metavar="OUT.json")
    ap.add_argument("--quick", action="store_true", help="figure8 and the corner only")
    args = ap.parse_args(argv)
    out: dict = {
        "runs": {},
        "kinematic": {},
        "code": code_revision(),
        "linearization": DEFAULT_LINEARIZATION,
        "Q": list(HUSKY_Q),
    }
    t0 = time.perf_counter()
    BulletPlant().close()  # calibration + tracked-point identification, once per process
    BulletPlant(actuation="torque").close()
    out["calibration_s"] = time.perf_counter() - t0
    runs = out["runs"]
    base_cases = (
        ["figure8", "stop-turn-go-left"]
        if args.quick
        else [
            "figure8",
            "circle",
            "smooth-csv",
            "stop-turn-go-left",
            "stop-turn-go-right",
            "s-curve",
            "random-csv",
        ]
    )
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        for name in base_cases:
            c = case(name, tmp)
            _, kin = run(*c)
            out["kinematic"][name] = kin
            for act in ("velocity", "torque"):
                _husky(runs, f"{name}/{act}", f"{name} {act}", c, kin["cost"], actuation=act)
        if args.quick:
            return _finish(out, args)
        f8 = case("figure8", tmp)
        kin = out["kinematic"]["figure8"]["cost"]
        for act in ("velocity", "torque"):
            for label, kw in (
                ("friction 0.5, uncalibrated", {"friction": 0.5}),
                ("mass x1.5, uncalibrated", {"mass_scale": 1.5}),
                ("reference of the tracked point", {"reference_point": "tracked"}),
                ("physics at 480 Hz", {"physics_rate": 480.0}),
            ):
                key = f"figure8/{act}/{label}"
                _husky(runs, key, f"figure8 {act}, {label}", f8, kin, actuation=act, **kw)
        circle = case("circle", tmp)
        for act in ("velocity", "torque"):
            _husky(
                runs,
                f"circle/{act}/push",
                f"circle {act}, 400 N push at 10 s",
                circle,
                out["kinematic"]["circle"]["cost"],
                actuation=act,
                push=PUSH,
            )
        variants = {
            "naive differential-drive mapping, base tracked": {
                "feedforward": False,
                "bandwidth": 0.0,
                "ref_offset": 0.0,
            },
            "calibrated feed-forward only, base tracked": {"bandwidth": 0.0, "ref_offset": 0.0},
            "feed-forward + PI, base tracked": {"ref_offset": 0.0},
            "feed-forward + PI + tracked point (default)": {},
        }
        for label, kw in variants.items():
            _husky(runs, f"ablation/{label}", f"figure8 velocity, {label}", f8, kin, **kw)
    return _finish(out, args)


def _finish(out: dict, args) -> int:
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""JSON reports of closed-loop runs and the summary table the CLI prints."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ..core.io_utils import atomic_write


def _plain(x):
    """Convert numpy values to JSON-safe Python (non-finite floats become None)."""
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return _plain(x.tolist())
    if isinstance(x, (np.bool_, bool)):
        return bool(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        f = float(x)
        return f if math.isfinite(f) else None
    return x


def run_to_dict(
    result,
    *,
    scenario: str | None,
    reference_file: str | None,
    controller: str,
    plant: str,
    horizon: int,
) -> dict:
    """The run's JSON document (keys fixed by the CLI contract; ``extras`` appended)."""
    doc = {
        "scenario": scenario,
        "reference_file": reference_file,
        "controller": controller,
        "plant": plant,
        "horizon": horizon,
        "dt": result.dt,
        "steps": result.steps,
        "v_max": result.v_max,
        "w_max": result.w_max,
        "t": result.t,
        "pose": result.pose,
        "reference": result.reference,
        "command": result.command,
        "error": result.error,
        "metrics": result.metrics,
        "timing_us": result.timing_us,
        "fallback": result.fallback,
        "iterations": result.iterations,
    }
    if result.terminal:
        doc["terminal"] = result.terminal
    for k, v in result.extras.items():
        doc.setdefault(k, v)
    return _plain(doc)


def write_json(doc: dict, path: str | Path) -> Path:
    """Write ``doc`` as JSON to ``path`` atomically (temporary file + ``os.replace``).

    The document is serialized before anything is written, so an unserializable document leaves
    an existing file untouched.
    """
    text = json.dumps(doc, indent=1, allow_nan=False)
    return atomic_write(path, text)


def summary_table(rows: list[tuple[str, str]]) -> str:
    """Two-column text table."""
    w = max(len(k) for k, _ in rows)
    return "\n".join(f"  {k:<{w}}  {v}" for k, v in rows)


def terminal_line(term: dict) -> str:
    """One line of the ``terminal`` object of a run."""
    if not term["terminal_set"]:
        return f"{term['mode']}: no terminal set (cost only)"
    line = (
        f"{term['mode']}: certified {term['steps_certified']}/{term['steps']} steps, imposed "
        f"{term['steps_imposed']}, slack active {term['steps_slack_active']}, uncertified "
        f"{term['steps_uncertified']}, {term['cells']} cells"
    )
    if term.get("cut_rounds"):  # the slot rows' cutting planes ran (the set bound)
        line += (
            f", {term['cut_rounds']} cut rounds on {term['steps_cut']} steps "
            f"({term['steps_cuts_exhausted']} left violated)"
        )
    return line


def terminal_warning(term: dict) -> str | None:
    """The one-line warning when the certified default was unavailable for part of a run."""
    if term.get("mode") != "lqr" or not term.get("steps_uncertified"):
        return None
    return (
        f"qpmpc: warning: no certified terminal set for the horizon-end twist on "
        f"{term['steps_uncertified']} of {term['steps']} steps (LQR cost only on those steps)"
    )


_POINT_NAMES = {
    "pose": "the robot's pose",
    "base": "the base origin (the robot's centre)",
    "tracked": "the tracked point",
}


def _point_rows(result) -> list[tuple[str, str]]:
    """Which point the figures are of, and the settled and base metrics."""
    m, ex = result.metrics, result.extras
    point = ex.get("metrics_point", "pose")
    rows = [("errors are of", _POINT_NAMES.get(point, point))]
    desc = ex.get("bullet_plant")
    if desc is not None:
        rows.append(
            (
                "tracked point",
                f"{desc['tracked_point_offset_m']:+.3f} m along the body x "
                "axis from the base (the pose the controller measures)",
            )
        )
    if desc is not None and "base_cross_track_max" in m:
        rows.append(("base rms error (whole run)", f"{m['base_position_error_rms'] * 100:.3f} cm"))
        rows.append(
            (
                f"base cross-track rms / max after {m['settle_s']:g} s",
                f"{m['base_cross_track_rms'] * 100:.3f} / {m['base_cross_track_max'] * 100:.3f} cm",
            )
        )
    return rows


def _settled_rows(m: dict) -> list[tuple[str, str]]:
    """The settled rms row (the README's figure) when the run's metrics carry it:
    ``settled_rms_position_error`` [m] after ``settle_s`` [s]."""
    if m.get("settled_rms_position_error") is None:
        return []
    after = f" after {m['settle_s']:g} s" if m.get("settle_s") is not None else ""
    return [
        ("rms position error, settled", f"{m['settled_rms_position_error'] * 100:.3f} cm{after}")
    ]


def run_summary(result, label: str) -> str:
    m, tm = result.metrics, result.timing_us["step"]
    rows = [
        ("run", label),
        ("steps", f"{result.steps} x {result.dt:g} s"),
        *_point_rows(result),
        ("closed-loop cost", f"{m['cost']:.6g}"),
        ("rms position error", f"{m['rms_position_error'] * 100:.3f} cm (whole run)"),
        *_settled_rows(m),
        ("max position error", f"{m['max_position_error'] * 100:.3f} cm"),
        ("final position error", f"{m['final_position_error'] * 100:.3f} cm"),
        ("final heading error", f"{math.degrees(m['final_heading_error']):.3f} deg"),
        ("max input violation", f"{m['max_input_violation']:.3g}"),
        ("fallbacks / solver failures", f"{m['fallbacks']} / {m['solver_failures']}"),
        ("deadline misses", f"{m['deadline_misses']}"),
        ("step time p50/p99/max", f"{tm['p50']:.0f} / {tm['p99']:.0f} / {tm['max']:.0f} us"),
    ]
    if result.terminal:
        rows.append(("terminal", terminal_line(result.terminal)))
    for key in (
        "max_velocity_tracking_error",
        "torque_limit_fraction",
        "max_rim_speed",
        "wheel_spin_fraction",
    ):
        if key in m:
            rows.append((key.replace("_", " "), f"{m[key]:.3g}"))
    return summary_table(rows)

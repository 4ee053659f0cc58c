"""PNG figures of closed-loop runs (needs the ``plot`` extra: matplotlib)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core.errors import QpmpcError
from ..core.io_utils import atomic_save


def finish_path_axes(ax, ref, pose) -> None:
    """Start markers, equal aspect, labels, grid and legend of an x-y path plot."""
    ax.plot(pose[0, 0], pose[0, 1], "C0o", ms=6, label="robot start")
    ax.plot(ref[0, 0], ref[0, 1], "ks", ms=5, label="reference start")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")


def _pyplot():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise QpmpcError(
            "plotting needs matplotlib: pip install 'qpmpc[plot]' (or omit --plot)"
        ) from None
    return plt


def _robot_paths(ax, result) -> np.ndarray:
    """The robot's path (on the Husky: the base origin, the tracked point the controller
    measured, and the body outline at the end with the tracked point marked); returns the poses
    of the drawn path."""
    from .animate import body_outline, robot_points

    draw = robot_points(result)
    body = draw["body"]
    ax.plot(body[:, 0], body[:, 1], "C0", lw=1.6, label=draw["label"])
    if draw["tracked"] is not None:
        tp = draw["tracked"]
        ax.plot(tp[:, 0], tp[:, 1], "C3", lw=0.8, alpha=0.7, label="tracked point")
        o = body_outline(body[-1], draw["size"])
        ax.plot(o[:, 0], o[:, 1], "C0", lw=0.8, alpha=0.6)
        ax.plot(tp[-1, 0], tp[-1, 1], "C3o", ms=4)
    return body


def plot_run(result, path: str | Path, title: str = "") -> Path:
    """Path vs reference, the three errors, and the commands against their bounds, as a PNG.

    ``title`` heads the figure (the CLI names the scenario, the controller and the plant); a
    second line gives the run's length and its headline metrics.
    """
    plt = _pyplot()
    path = Path(path)
    fig = plt.figure(figsize=(12, 7.5), layout="constrained")
    m = result.metrics
    facts = (
        f"{result.steps} steps x {result.dt:g} s, closed-loop cost {m['cost']:.4g}, "
        f"rms position error {100 * m['rms_position_error']:.2f} cm, final "
        f"{100 * m['final_position_error']:.2f} cm, {m['fallbacks']} fallbacks"
    )
    fig.suptitle(f"{title}\n{facts}" if title else facts, fontsize=11)
    gs = fig.add_gridspec(3, 2, width_ratios=[1.1, 1])
    ax = fig.add_subplot(gs[:, 0])
    ref, pose = result.reference, result.pose
    ax.plot(ref[:, 0], ref[:, 1], "k--", lw=1.2, label="reference")
    pose = _robot_paths(ax, result)
    finish_path_axes(ax, ref, pose)
    ax.set_title("path in the plane")

    tp = np.append(result.t, result.t[-1] + result.dt)
    ax1 = fig.add_subplot(gs[0, 1])
    ax1.plot(tp, result.error[:, 0], label="$x_e$ [m]")
    ax1.plot(tp, result.error[:, 1], label="$y_e$ [m]")
    ax1.plot(tp, result.error[:, 2], label=r"$\theta_e$ [rad]")
    ax1.axhline(0, color="k", lw=0.5)
    ax1.set_ylabel(f"error of {result.extras.get('metrics_point', 'pose')}")
    ax1.legend(fontsize=8, ncol=3)
    ax1.grid(alpha=0.3)

    for row, (j, name, lo, hi, unit) in enumerate(
        [(0, "v", 0.0, result.v_max, "m/s"), (1, r"\omega", -result.w_max, result.w_max, "rad/s")]
    ):
        a = fig.add_subplot(gs[row + 1, 1], sharex=ax1)
        a.step(result.t, result.command[:, j], where="post", label=f"${name}$ command")
        a.plot(tp, result.reference[:, 3 + j], "k--", lw=1, label=f"${name}_r$")
        a.axhline(lo, color="r", lw=0.8, ls=":")
        a.axhline(hi, color="r", lw=0.8, ls=":", label="bounds")
        a.set_ylabel(f"${name}$ [{unit}]")
        a.grid(alpha=0.3)
        a.legend(fontsize=8, ncol=3)
    a.set_xlabel("t [s]")
    try:
        atomic_save(path, lambda tmp: fig.savefig(tmp, dpi=110))
    finally:
        plt.close(fig)
    return path

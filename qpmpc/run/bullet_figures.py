"""The extra figure of a Husky run (``simulate --plant bullet --plot OUT.png``): wheel speeds,
side torques and lateral slip against time, written next to the main figure as
``OUT_wheels.png``."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .plotting import _pyplot


def wheels_path(plot_path: str | Path) -> Path:
    """``OUT.png`` -> ``OUT_wheels.png``."""
    p = Path(plot_path)
    return p.with_name(f"{p.stem}_wheels{p.suffix}")


def plot_wheels(result, plot_path: str | Path) -> Path:
    """Wheel speeds (right, left) [rad/s], mean side torques with their peaks [N m] and the
    tracked point's lateral slip [m/s] of ``result`` (a run on
    :class:`~qpmpc.plants.bullet.BulletPlant`), next to ``plot_path``."""
    plt = _pyplot()
    ex = result.extras
    tp = np.append(result.t, result.t[-1] + result.dt)
    fig, axs = plt.subplots(3, 1, figsize=(9, 7), sharex=True, layout="constrained")
    ws = ex["wheel_speed"]
    axs[0].plot(tp, ws[:, 0], label="right")
    axs[0].plot(tp, ws[:, 1], label="left")
    axs[0].set_ylabel("wheel speed [rad/s]")
    tau, peak = ex["torque"], ex["torque_peak"]
    for j, (name, c) in enumerate((("right", "C0"), ("left", "C1"))):
        axs[1].step(result.t, tau[:, j], where="post", color=c, label=f"{name} (mean)")
        axs[1].step(result.t, peak[:, j], where="post", color=c, ls=":", lw=0.8,
                    label=f"{name} |peak|")  # fmt: skip
    desc = ex["bullet_plant"]
    lim = len(desc["geometry"]["left"]) * desc["tau_max"]
    axs[1].axhline(lim, color="r", lw=0.8, ls="--", label="side limit")
    axs[1].axhline(-lim, color="r", lw=0.8, ls="--")
    axs[1].set_ylabel("side torque [N m]")
    axs[2].plot(tp, ex["slip"], "C2")
    axs[2].set_ylabel("lateral slip [m/s]")
    axs[2].set_xlabel("t [s]")
    for a in axs:
        a.grid(alpha=0.3)
    axs[0].legend(fontsize=8)
    axs[1].legend(fontsize=8, ncol=4)
    path = wheels_path(plot_path)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


__all__ = ["plot_wheels", "wheels_path"]

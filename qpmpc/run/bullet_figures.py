"""The extra figure of a Husky run (``simulate --plant bullet --plot OUT.png``): rim speeds
against the top speed, wheel torques against the motor limit (with every hold at the limit
marked), and lateral slip against time, written next to the main figure as
``OUT_wheels.png``."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .plotting import _pyplot


def wheels_path(plot_path: str | Path) -> Path:
    """``OUT.png`` -> ``OUT_wheels.png``."""
    p = Path(plot_path)
    return p.with_name(f"{p.stem}_wheels{p.suffix}")


def _limit_marks(ax, t, hit, level, label) -> None:
    """Red crosses at ``level`` over the holds where ``hit (K,)`` is true."""
    if np.any(hit):
        ax.plot(
            t[hit],
            np.full(int(np.count_nonzero(hit)), level),
            "rx",
            ms=4,
            label=f"{label} ({np.count_nonzero(hit)} of {hit.size} holds)",
        )


def plot_wheels(result, plot_path: str | Path) -> Path:
    """Rim speeds (right, left, and each hold's peak) [m/s] against the top speed, wheel
    torques (mean per side and each hold's single-wheel peak) [N m] against ``tau_max`` with the
    holds at the limit marked, and the tracked point's lateral slip [m/s] of ``result`` (a run
    on :class:`~qpmpc.plants.bullet.BulletPlant`), next to ``plot_path``."""
    plt = _pyplot()
    ex = result.extras
    desc = ex["bullet_plant"]
    tp = np.append(result.t, result.t[-1] + result.dt)
    fig, axs = plt.subplots(3, 1, figsize=(9, 8), sharex=True, layout="constrained")
    r = desc["geometry"]["wheel_radius"]
    top = desc["limits"]["wheel_speed_max"]
    ws = ex["wheel_speed"] * r
    axs[0].plot(tp, ws[:, 0], "C0", label="right (mean)")
    axs[0].plot(tp, ws[:, 1], "C1", label="left (mean)")
    axs[0].step(
        result.t,
        ex["rim_speed_peak"],
        where="post",
        color="C2",
        lw=0.8,
        label="|rim| peak, any wheel",
    )
    for s in (1, -1):
        axs[0].axhline(s * top, color="r", lw=0.8, ls="--", label="top speed" if s > 0 else None)
    axs[0].set_ylabel("rim speed [m/s]")
    per = len(desc["geometry"]["left"])
    tau, wpeak = ex["torque"] / per, ex["wheel_torque_peak"]
    for j, (name, c) in enumerate((("right", "C0"), ("left", "C1"))):
        axs[1].step(result.t, tau[:, j], where="post", color=c, label=f"{name} (mean per wheel)")
        axs[1].step(
            result.t,
            wpeak[:, j],
            where="post",
            color=c,
            ls=":",
            lw=0.8,
            label=f"{name} |peak| of one wheel",
        )
    lim = desc["tau_max"]
    axs[1].axhline(lim, color="r", lw=0.8, ls="--", label="motor limit")
    axs[1].axhline(-lim, color="r", lw=0.8, ls="--")
    _limit_marks(
        axs[1], result.t, np.asarray(ex["torque_at_limit"], bool), 1.08 * lim, "at the limit"
    )
    axs[1].set_ylim(-1.2 * lim, 1.2 * lim)
    axs[1].set_ylabel("wheel torque [N m]")
    axs[2].plot(tp, ex["slip"], "C2")
    axs[2].set_ylabel("lateral slip of the tracked point [m/s]")
    axs[2].set_xlabel("t [s]")
    for a in axs:
        a.grid(alpha=0.3)
    axs[0].legend(fontsize=8, ncol=4)
    axs[1].legend(fontsize=8, ncol=3)
    path = wheels_path(plot_path)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


__all__ = ["plot_wheels", "wheels_path"]

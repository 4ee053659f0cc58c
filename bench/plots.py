"""PNG plots of a suite run: stage latency histograms, horizon scaling, cost against step time."""

from __future__ import annotations

from pathlib import Path

import numpy as np

STAGES = ("reference", "linearize", "qp_update", "solve", "post", "total")


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def stage_histograms(
    runs: dict, warmup: int, path: Path, names=("mpc-default", "mpc", "plain-osqp", "generated")
) -> Path:
    """Histogram of each stage's latency [µs] (log-spaced bins) for the named runs."""
    plt = _plt()
    fig, axes = plt.subplots(2, 3, figsize=(13, 7))
    for ax, stage in zip(axes.ravel(), STAGES, strict=True):
        for name in names:
            r = runs.get(name)
            if r is None or stage not in r.stage_us:
                continue
            x = r.stage_us[stage][warmup : r.k]
            x = x[np.isfinite(x) & (x > 0)]
            if x.size:
                bins = np.geomspace(max(x.min(), 0.5), x.max() * 1.01, 60)
                ax.hist(x, bins=bins, histtype="step", label=name)
                ax.axvline(
                    np.median(x),
                    ls=":",
                    lw=0.8,
                    color=ax.lines[-1].get_color() if ax.lines else "k",
                )
        ax.set_xscale("log")
        ax.set_title(stage)
        ax.set_xlabel("µs")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("Per-stage latency (after warm-up)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def horizon_scaling(rows: list[dict], path: Path) -> Path:
    """Step p50 and p99 [µs] against the horizon N (log-log)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 4.5))
    N = [r["horizon"] for r in rows if r.get("p50_us") is not None]
    p50 = [r["p50_us"] for r in rows if r.get("p50_us") is not None]
    p99 = [r["p99_us"] for r in rows if r.get("p50_us") is not None]
    ax.loglog(N, p50, "o-", label="p50")
    ax.loglog(N, p99, "s--", label="p99")
    if N:
        ax.loglog(N, p50[0] * np.array(N) / N[0], ":", color="gray", label="linear in N")
    ax.set_xlabel("horizon N")
    ax.set_ylabel("step [µs]")
    ax.set_title("Horizon scaling (mpc-default)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def cost_vs_time(controllers: dict, path: Path) -> Path:
    """Closed-loop cost against step p50 (bars: p50 to p99) per controller."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    shown = [(n, r) for n, r in controllers.items() if r.get("p50_us") is not None]
    for i, (name, row) in enumerate(shown):
        if row.get("closed_loop_cost") is None:
            continue
        x, c = row["p50_us"], row["closed_loop_cost"]
        ax.errorbar([x], [c], xerr=[[0.0], [row["p99_us"] - x]], fmt="o", capsize=3)
        dy = 6 if i % 2 == 0 else -12  # alternate so that neighbours do not overlap
        ax.annotate(name, (x, c), textcoords="offset points", xytext=(4, dy), fontsize=8)
    ax.set_xscale("log")
    ax.set_xlabel("step time p50 (bar to p99) [µs]")
    ax.set_ylabel("closed-loop cost")
    ax.set_title("Cost against time per controller")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path

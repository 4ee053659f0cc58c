"""Campaign figures: the success-rate heat map over two axes and the cost / error distributions
per controller and plant (PNG, matplotlib)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..core.errors import QpmpcError


def _pyplot():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise QpmpcError("campaign plots need matplotlib: pip install 'qpmpc[plot]'") from None
    return plt


def _levels(values: list, max_bins: int = 6) -> tuple[list[str], list[int]]:
    """Category labels and the index of each value: the distinct values, or quantile bins when
    there are more than ``max_bins`` distinct numbers (random campaigns)."""
    uniq = sorted({v for v in values}, key=lambda v: (v is None, v if v is not None else 0))
    numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in uniq)
    if len(uniq) <= max_bins or not numeric:
        labels = ["start" if v is None else (f"{v:g}" if numeric else str(v)) for v in uniq]
        return labels, [uniq.index(v) for v in values]
    a = np.asarray(values, dtype=float)
    edges = np.unique(np.quantile(a, np.linspace(0, 1, max_bins + 1)))
    idx = np.clip(np.searchsorted(edges, a, side="right") - 1, 0, len(edges) - 2)
    labels = [f"{edges[i]:.3g}-{edges[i + 1]:.3g}" for i in range(len(edges) - 1)]
    return labels, idx.tolist()


def success_grid(rows: list[dict], axes: tuple[str, str]):
    """``(x_labels, y_labels, rate (ny, nx), count (ny, nx))`` of the success rate of ``rows``
    over ``axes`` (x, y)."""
    xl, xi = _levels([r[axes[0]] for r in rows])
    yl, yi = _levels([r[axes[1]] for r in rows])
    cnt = np.zeros((len(yl), len(xl)))
    ok = np.zeros_like(cnt)
    for r, i, j in zip(rows, xi, yi, strict=True):
        cnt[j, i] += 1
        ok[j, i] += bool(r["success"])
    with np.errstate(invalid="ignore"):
        rate = np.where(cnt > 0, ok / np.maximum(cnt, 1), np.nan)
    return xl, yl, rate, cnt


def plot_heatmap(rows: list[dict], axes: tuple[str, str], path: Path, cfg=None) -> Path:
    """Success rate of ``rows`` over ``axes`` (x, y), each cell annotated with its rate and run
    count, written to ``path``; ``cfg`` (optional) gives the success bound for the title."""
    plt = _pyplot()
    xl, yl, rate, cnt = success_grid(rows, axes)
    fig, ax = plt.subplots(figsize=(1.2 * len(xl) + 3, 0.8 * len(yl) + 2.5), layout="constrained")
    im = ax.imshow(rate, origin="lower", cmap="RdYlGn", vmin=0, vmax=1, aspect="auto")
    for j in range(len(yl)):
        for i in range(len(xl)):
            if cnt[j, i] > 0:
                ax.text(i, j, f"{100 * rate[j, i]:.0f}%\n(n={int(cnt[j, i])})",
                        ha="center", va="center", fontsize=8)  # fmt: skip
    ax.set_xticks(range(len(xl)), xl)
    ax.set_yticks(range(len(yl)), yl)
    ax.set_xlabel(axes[0])
    ax.set_ylabel(axes[1])
    bound = f" (final error < {100 * cfg.success_bound:g} cm)" if cfg is not None else ""
    ax.set_title(f"success rate{bound}")
    fig.colorbar(im, ax=ax, label="success rate")
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_distributions(rows: list[dict], path: Path) -> Path:
    """Box plots of the closed-loop cost and the final position error of ``rows`` per
    controller / plant, written to ``path``."""
    plt = _pyplot()
    groups: dict[str, list[dict]] = {}
    for r in rows:
        groups.setdefault(f"{r['controller']}\n{r['plant']}", []).append(r)
    names = sorted(groups)
    fig, axs = plt.subplots(1, 2, figsize=(max(6, 1.6 * len(names) + 3), 4), layout="constrained")
    for ax, key, label in (
        (axs[0], "cost", "closed-loop cost"),
        (axs[1], "final_position_error", "final position error [m]"),
    ):
        data = []
        for n in names:
            v = [r.get(key) for r in groups[n]]
            data.append([x for x in v if x is not None and math.isfinite(x)] or [np.nan])
        ax.boxplot(data, tick_labels=names)
        ax.set_yscale("log")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.tick_params(axis="x", labelsize=8)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


__all__ = ["plot_distributions", "plot_heatmap", "success_grid"]

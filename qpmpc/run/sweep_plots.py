"""Campaign figures: the success-rate heat map over two axes and the cost / error distributions
per controller and plant (PNG, matplotlib)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..core.errors import QpmpcError
from .sweep_config import AXES

#: Axis labels of the campaign figures, with units (see :mod:`qpmpc.run.sweep_run` for how each
#: axis acts on each plant).
AXIS_LABELS = {
    "reference": "reference",
    "plant": "plant",
    "controller": "controller",
    "terminal": "terminal ingredients",
    "start_distance": "start offset to the left of the reference start [m]",
    "start_heading": "start heading offset [rad]",
    "model_error": "model error: nominal mass and inertia scale [x true]",
    "disturbance": "disturbance scale [x the plant's nominal amplitude]",
    "noise": "pose noise std [m for x, y; rad for theta]",
}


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


def pooled_axes(rows: list[dict], axes: tuple[str, str]) -> list[tuple[str, int]]:
    """The axes a heat-map cell pools over: every other axis that takes more than one value in
    ``rows``, with its number of values."""
    out = []
    for a in AXES:
        if a in axes:
            continue
        values = {repr(r.get(a)) for r in rows}
        if len(values) > 1:
            out.append((a, len(values)))
    return out


def plot_heatmap(rows: list[dict], axes: tuple[str, str], path: Path, cfg=None) -> Path:
    """Success rate of ``rows`` over ``axes`` (x, y), each cell annotated with its rate and run
    count, written to ``path``; ``cfg`` (optional) gives the success rule for the title. The
    axis labels carry units, and the subtitle says what each cell pools."""
    plt = _pyplot()
    xl, yl, rate, cnt = success_grid(rows, axes)
    fig, ax = plt.subplots(figsize=(1.2 * len(xl) + 4, 0.8 * len(yl) + 3), layout="constrained")
    im = ax.imshow(rate, origin="lower", cmap="RdYlGn", vmin=0, vmax=1, aspect="auto")
    for j in range(len(yl)):
        for i in range(len(xl)):
            if cnt[j, i] > 0:
                ax.text(
                    i,
                    j,
                    f"{100 * rate[j, i]:.0f}%\n(n={int(cnt[j, i])})",
                    ha="center",
                    va="center",
                    fontsize=8,
                )
    ax.set_xticks(range(len(xl)), xl)
    ax.set_yticks(range(len(yl)), yl)
    ax.set_xlabel(AXIS_LABELS.get(axes[0], axes[0]))
    ax.set_ylabel(AXIS_LABELS.get(axes[1], axes[1]))
    rule = ""
    if cfg is not None:
        rule = (
            f": final position error < {100 * cfg.success_bound:g} cm and at most "
            f"{cfg.max_fallbacks} fallbacks"
        )
    pooled = pooled_axes(rows, axes)
    over = ", ".join(f"{a} ({n} values)" for a, n in pooled) or "nothing else (one run each)"
    ax.set_title(
        f"success rate{rule}\neach cell pools the runs at its two values over {over}",
        fontsize=9,
    )
    fig.colorbar(im, ax=ax, label="success rate (fraction of the cell's runs)")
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


__all__ = ["AXIS_LABELS", "plot_distributions", "plot_heatmap", "pooled_axes", "success_grid"]

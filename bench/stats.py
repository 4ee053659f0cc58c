"""Timing statistics: median, p99 and max [µs] of a sample after its warm-up."""

from __future__ import annotations

import numpy as np


def summary(samples_us, warmup: int = 0) -> dict:
    """``{"p50_us", "p99_us", "max_us", "n"}`` of ``samples_us[warmup:]`` (NaN-free part).

    Values are ``None`` when nothing is left.
    """
    s = np.asarray(samples_us, dtype=float)[warmup:]
    s = s[np.isfinite(s)]
    if s.size == 0:
        return {"p50_us": None, "p99_us": None, "max_us": None, "n": 0}
    return {
        "p50_us": float(np.median(s)),
        "p99_us": float(np.percentile(s, 99)),
        "max_us": float(s.max()),
        "n": int(s.size),
    }


def ratio(a: float | None, b: float | None) -> float | None:
    """``a / b``, ``None`` if either is missing or ``b`` is not positive."""
    if a is None or b is None or not b > 0:
        return None
    return float(a) / float(b)


def fmt_us(row: dict | None) -> str:
    """``"p50 / p99 / max"`` in whole µs (or ``"–"``)."""
    if not row or row.get("p50_us") is None:
        return "–"
    return f"{row['p50_us']:.0f} / {row['p99_us']:.0f} / {row['max_us']:.0f}"

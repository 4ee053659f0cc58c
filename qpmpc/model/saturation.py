"""Projection of a command onto the input set ``U = {0 <= v <= v_max, |w| <= w_max}``."""

from __future__ import annotations

import numpy as np

# ``clip_into(x, lo, hi, out=x)``: the ufunc behind :func:`numpy.clip` (same results, without
# its Python-level dispatch, which costs more than the clipping on horizon-sized arrays).
try:  # NumPy >= 2 (the stubs do not declare the ufunc)
    from numpy._core.umath import clip as clip_into  # type: ignore[attr-defined]
except ImportError:  # pragma: no cover - NumPy 1.x
    from numpy.core.umath import clip as clip_into  # type: ignore[no-redef]  # noqa: F401


def saturate(u: np.ndarray, v_max: float, w_max: float) -> np.ndarray:
    """Project ``u = (v, w)`` (2,) onto ``U = {0 <= v <= v_max, |w| <= w_max}`` in place; NaN
    becomes 0, so the result is in ``U``."""
    v, w = float(u[0]), float(u[1])
    u[0] = min(max(v, 0.0), v_max) if v == v else 0.0
    u[1] = min(max(w, -w_max), w_max) if w == w else 0.0
    return u

"""Validation of what a controller step is given: the measured pose, the time, the reference."""

from __future__ import annotations

import math

import numpy as np

from ..core.errors import InputError
from .references import Reference

_F64 = np.dtype(np.float64)


def validate_pose(pose) -> np.ndarray:
    """Return ``pose`` as a float array ``(3,)`` or raise :class:`InputError`."""
    try:
        q = np.asarray(pose, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"pose must be numeric (x, y, theta), got {pose!r}") from None
    if q.shape != (3,):
        raise InputError(f"pose must have shape (3,) = (x, y, theta), got shape {q.shape}")
    if not np.all(np.isfinite(q)):
        raise InputError(f"pose must be finite, got {q.tolist()}")
    return q


def validate_time(t) -> float:
    """Return ``t`` [s] as a finite float or raise :class:`InputError`."""
    try:
        tf = float(t)
    except (TypeError, ValueError):
        raise InputError(f"t must be a number [s], got {t!r}") from None
    if not math.isfinite(tf):
        raise InputError(f"t must be finite, got {t!r}")
    return tf


def sample_reference(
    reference: Reference, pose, t, dt: float, N: int, out: np.ndarray
) -> tuple[np.ndarray, float, np.ndarray]:
    """Validated ``pose (3,)`` and ``t`` [s], and the reference over the horizon written into
    ``out (N+1, 5)``; :class:`InputError` on bad input or a non-finite reference sample."""
    if type(pose) is np.ndarray and pose.dtype == _F64 and pose.shape == (3,):
        q = pose  # what np.asarray(pose, float) returns
        x, y, th = q.tolist()
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(th)):
            q = validate_pose(pose)  # raises the precise error
    else:
        q = validate_pose(pose)
    t = t if type(t) is float and math.isfinite(t) else validate_time(t)
    ref = reference.horizon(t, dt, N, out=out)
    if np.count_nonzero(np.isfinite(ref)) != ref.size:  # np.all, cheaper than a reduction
        raise InputError(f"reference is not finite at t={t:g} s")
    return q, t, ref


def reference_at(reference: Reference, t: float) -> np.ndarray:
    """The reference sample ``(5,)`` at ``t`` [s] (validated time)."""
    return reference.at(np.array([validate_time(t)]))[0]


def finite_pose_or_none(pose) -> np.ndarray | None:
    """``pose`` as ``(3,)`` floats if it is a finite pose, else ``None`` (for fallbacks)."""
    if pose is None:
        return None
    try:
        q = np.asarray(pose, dtype=float)
    except (TypeError, ValueError):
        return None
    return q if q.shape == (3,) and np.all(np.isfinite(q)) else None

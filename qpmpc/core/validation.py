"""Checks of parameter values, shared by every module: each raises a :mod:`qpmpc.core.errors` class
naming the parameter, and returns the value converted (``float``, ``int``, ``ndarray``).

``error`` selects the exception class (default :class:`~qpmpc.core.errors.ConfigError`); pass
:class:`~qpmpc.core.errors.InputError` for run-time arguments.
"""

from __future__ import annotations

import keyword
import math
import re

import numpy as np

from .errors import ConfigError, QpmpcError

_C_KEYWORDS = frozenset(
    "auto break case char const continue default do double else enum extern float for goto if "
    "inline int long register restrict return short signed sizeof static struct switch typedef "
    "union unsigned void volatile while _Bool _Complex _Imaginary".split()
)
_C_IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")


def number(name: str, value, error: type[QpmpcError] = ConfigError) -> float:
    """``value`` as a ``float``, not necessarily finite (bools and non-numbers refused)."""
    if isinstance(value, (bool, np.bool_)):
        raise error(f"{name} must be a number, got {value!r}")
    try:
        return float(value)
    except (TypeError, ValueError):
        raise error(f"{name} must be a number, got {value!r}") from None


def finite_number(name: str, value, error: type[QpmpcError] = ConfigError) -> float:
    """``value`` as a finite ``float`` (bools and non-numbers refused)."""
    v = number(name, value, error)
    if not math.isfinite(v):
        raise error(f"{name} must be a finite number, got {value!r}")
    return v


def positive(name: str, value, error: type[QpmpcError] = ConfigError) -> float:
    """``value`` as a finite ``float > 0``."""
    v = number(name, value, error)
    if not math.isfinite(v) or v <= 0:
        raise error(f"{name} must be a finite number > 0, got {value!r}")
    return v


def non_negative(name: str, value, error: type[QpmpcError] = ConfigError) -> float:
    """``value`` as a finite ``float >= 0``."""
    v = number(name, value, error)
    if not math.isfinite(v) or v < 0:
        raise error(f"{name} must be a finite number >= 0, got {value!r}")
    return v


def integer(
    name: str,
    value,
    minimum: int | None = None,
    maximum: int | None = None,
    error: type[QpmpcError] = ConfigError,
) -> int:
    """``value`` as an ``int`` in ``[minimum, maximum]`` (bools and floats refused)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise error(f"{name} must be an integer, got {value!r}")
    v = int(value)
    if minimum is not None and v < minimum:
        raise error(f"{name} must be an integer >= {minimum}, got {v}")
    if maximum is not None and v > maximum:
        raise error(f"{name} must be an integer <= {maximum}, got {v}")
    return v


def finite_array(
    name: str, value, shape: tuple[int, ...] | None = None, error: type[QpmpcError] = ConfigError
) -> np.ndarray:
    """``value`` as a finite float array, of ``shape`` when given (``-1`` matches any length)."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise error(f"{name} must be numeric, got {value!r}") from None
    if shape is not None and (
        arr.ndim != len(shape)
        or any(s not in (-1, a) for s, a in zip(shape, arr.shape, strict=True))
    ):
        want = "(" + ", ".join("n" if s == -1 else str(s) for s in shape) + ")"
        raise error(f"{name} must have shape {want}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise error(f"{name} must be finite, got {arr.tolist()}")
    return arr


def one_of(name: str, value, choices, error: type[QpmpcError] = ConfigError):
    """``value`` if it is one of ``choices``."""
    if value not in choices:
        raise error(f"{name} must be one of {', '.join(map(str, choices))}, got {value!r}")
    return value


def c_identifier(name: str, value, error: type[QpmpcError] = ConfigError) -> str:
    """``value`` if it is a valid C identifier that is not a C (or Python) keyword.

    Used for prefixes of generated C symbols and file names.
    """
    if not isinstance(value, str) or not _C_IDENT.match(value):
        raise error(
            f"{name} must be a C identifier (letters, digits, '_', not starting with a digit), "
            f"got {value!r}"
        )
    if value in _C_KEYWORDS or keyword.iskeyword(value):
        raise error(f"{name} must not be a C keyword, got {value!r}")
    return value


__all__ = [
    "c_identifier",
    "finite_array",
    "finite_number",
    "integer",
    "non_negative",
    "one_of",
    "positive",
]

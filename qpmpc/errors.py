"""Exceptions raised by qpmpc. All derive from ``ValueError`` so callers can catch bad input broadly."""

from __future__ import annotations


class QpmpcError(ValueError):
    """Base class for every error qpmpc raises on bad input or settings."""


class ConfigError(QpmpcError):
    """A configuration value is invalid (wrong shape, non-finite, out of range, infeasible)."""


class ReferenceDataError(QpmpcError):
    """A reference trajectory is malformed (bad CSV, shapes, non-finite) or leaves the input set U."""


class InputError(QpmpcError):
    """A run-time argument (pose, time) is malformed."""


__all__ = ["QpmpcError", "ConfigError", "ReferenceDataError", "InputError"]

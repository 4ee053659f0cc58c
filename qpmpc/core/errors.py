"""Exceptions raised by qpmpc; all derive from ``ValueError`` so bad input is caught broadly."""

from __future__ import annotations


class QpmpcError(ValueError):
    """Base class for every error qpmpc raises on bad input or settings."""


class ConfigError(QpmpcError):
    """A configuration value is invalid (wrong shape, non-finite, out of range, infeasible)."""


class ReferenceDataError(QpmpcError):
    """A reference is malformed (bad CSV, shapes, non-finite values) or leaves the input set U."""


class InputError(QpmpcError):
    """A run-time argument (pose, time) is malformed."""


class ReferenceDataWarning(UserWarning):
    """A reference that parses but contradicts itself (poses that do not follow its ``v``,
    ``omega`` columns); an error (:class:`ReferenceDataError`) when asked to be strict."""


__all__ = ["QpmpcError", "ConfigError", "ReferenceDataError", "InputError", "ReferenceDataWarning"]

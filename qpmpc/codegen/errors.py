"""Errors of the C generator."""

from __future__ import annotations

from ..core.errors import QpmpcError


class CodegenError(QpmpcError):
    """Generation or build of the C controller was refused or failed (bad prefix, unwritable
    output directory, unsupported controller options, compiler error)."""

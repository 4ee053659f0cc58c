"""Certified polyhedral terminal sets for the LQR terminal law (design.md §5): the public names.

This module only gathers the names of the pieces, each in its own module:
:mod:`qpmpc.terminal_geometry` (polytopes, vertices, maximal admissible sets, sampling, volume),
:mod:`qpmpc.terminal_certify` (the checks: law in ``U``, invariance, decrease on the nonlinear
map; exact linear checks), :mod:`qpmpc.terminal_search` (the construction of one cell's set:
shape polytope and box search), :mod:`qpmpc.terminal_cell` (``TwistCell``, ``SetParams``,
``CertifiedSet``), :mod:`qpmpc.terminal_cache` (the in-memory twist-cell cache) and
:mod:`qpmpc.terminal_store` (the on-disk store). See ``docs/terminal.md``.
"""

from __future__ import annotations

from .terminal_cache import CacheStats, CertifiedSetCache, shared_cache
from .terminal_cell import CertifiedSet, SetParams, TwistCell
from .terminal_certify import MEMBERSHIP_RTOL, LawChecks, law_checks, linear_checks, lqr_law
from .terminal_geometry import (
    maximal_admissible_set,
    maximal_admissible_set_lp,
    polytope_from_rows,
    polytope_volume,
    remove_redundant_rows_lp,
    sample_boundary,
    sample_polytope,
)
from .terminal_search import build_certified_set
from .terminal_store import TerminalSetStore, default_cache_root

__all__ = [
    "MEMBERSHIP_RTOL",
    "CacheStats",
    "CertifiedSet",
    "CertifiedSetCache",
    "LawChecks",
    "SetParams",
    "TerminalSetStore",
    "TwistCell",
    "build_certified_set",
    "default_cache_root",
    "law_checks",
    "linear_checks",
    "lqr_law",
    "maximal_admissible_set",
    "maximal_admissible_set_lp",
    "polytope_from_rows",
    "polytope_volume",
    "remove_redundant_rows_lp",
    "sample_boundary",
    "sample_polytope",
    "shared_cache",
]

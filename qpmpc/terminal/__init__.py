"""Terminal ingredients: the certified polyhedral sets (geometry, certification checks, the
box search, the in-memory and on-disk caches), the paper's region, the providers that hand the
QP its terminal cost and rows, and the independent verifier.

May import: :mod:`qpmpc.core`, :mod:`qpmpc.model`.
"""

from .cache import CacheStats, CertifiedSetCache, shared_cache
from .cell import CertifiedSet, SetParams, TwistCell
from .certify import MEMBERSHIP_RTOL, LawChecks, law_checks, linear_checks, lqr_law
from .choose import make_terminal_provider
from .geometry import (
    maximal_admissible_set,
    maximal_admissible_set_lp,
    polytope_from_rows,
    polytope_volume,
    remove_redundant_rows_lp,
    sample_boundary,
    sample_polytope,
)
from .providers import (
    CertifiedTerminalProvider,
    PaperRegionProvider,
    TerminalIngredients,
    TerminalProvider,
)
from .search import build_certified_set
from .store import TerminalSetStore, default_cache_root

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
    "CertifiedTerminalProvider",
    "PaperRegionProvider",
    "TerminalIngredients",
    "TerminalProvider",
    "make_terminal_provider",
]

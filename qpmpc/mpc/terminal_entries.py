"""The QP's entries of terminal ingredients, made once per set (the hot path of
:meth:`qpmpc.mpc.qp.TrackingQP.set_terminal`).

A terminal provider hands out the same :class:`~qpmpc.terminal.providers.TerminalIngredients`
object for the same set and activation, and never modifies it. Keyed by that object, the
QP's entries (the terminal cost's Hessian entries, the set's rows filled to the QP's row count)
are made once, and kept *canonical*: one array per content, so that the QP can tell whether
its entries change by identity instead of comparing arrays.
"""

from __future__ import annotations

import numpy as np

#: Entries kept at most (one per set and activation; then everything is made again).
MAX_ENTRIES = 1024


class TerminalEntries:
    """Memo of a QP layout's terminal entries, and which canonical entries it last wrote.

    ``pf_written`` / ``H_written``: the canonical arrays the QP's Hessian / constraint entries
    last received, ``None`` when unknown (written from other arrays, restored, cleared).
    """

    def __init__(self, layout) -> None:
        self.layout = layout
        self._memo: dict[tuple, tuple] = {}
        self._canonical: dict[tuple, np.ndarray] = {}
        self.pf_written: np.ndarray | None = None
        self.H_written: np.ndarray | None = None

    def forget_written(self) -> None:
        """The QP's entries were written by something else (a restore)."""
        self.pf_written = self.H_written = None

    def get(self, P_f, H, h, rows, imposed: bool, key: object) -> tuple:
        """``(P_f's Hessian entries (6,), H's rows in the QP's order (m, 3), h's (m,),
        canonical)`` (``H``'s and ``h``'s ``None`` when not imposed or without rows). With a
        ``key``: made once per key (kept referenced, so that its id stays its own) and
        canonical: equal contents (``np.array_equal``), one array. Without: made now, not
        canonical."""
        memo = (id(key), rows, imposed) if key is not None else None
        hit = self._memo.get(memo) if memo is not None else None
        if hit is not None:
            return hit[0]
        lay = self.layout
        H_fill = h_fill = None
        if imposed and lay.m:
            fill = lay.padded_rows(H.shape[0] if rows is None else int(rows))
            H_fill, h_fill = H[fill], h[fill]
        pf = lay.terminal_cost_data(P_f)
        if memo is None:
            return pf, H_fill, h_fill, False
        if len(self._memo) >= MAX_ENTRIES:
            self._memo.clear()
            self._canonical.clear()
            self.forget_written()  # identities from before mean nothing now
        out = (self._canonical_array(pf), self._canonical_array(H_fill), h_fill, True)
        self._memo[memo] = (out, key)
        return out

    def __len__(self) -> int:
        return len(self._memo)

    def _canonical_array(self, a: np.ndarray | None) -> np.ndarray | None:
        """The one stored array equal to ``a`` (``+ 0.0``: -0 and 0 are equal, as in
        ``np.array_equal``), stored if new."""
        if a is None:
            return None
        return self._canonical.setdefault((a.shape, (a + 0.0).tobytes()), a)


def write_entries(target: np.ndarray, idx, new: np.ndarray, written, canon: bool) -> tuple:
    """Write ``new`` into ``target[idx]`` unless those entries already hold it: ``(changed,
    written)``, ``written`` being what the caller records as last written (``new`` when
    canonical, else ``None``). A canonical ``new`` that is not the array last written differs
    from it (one array per content), so only non-canonical entries are compared."""
    if new is written:
        return False, written
    changed = (canon and written is not None) or not np.array_equal(target[idx], new)
    if changed:
        target[idx] = new
    return changed, (new if canon else None)

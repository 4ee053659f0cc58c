"""Progress on stderr for the phases of a subcommand that can take more than ~2 s.

* :class:`Progress`: a bar for a counted phase (``progress(k, total)`` callbacks of the run
  layer: steps, twists, frames, campaign runs); appears once the phase has lasted ``after`` s;
  the ETA comes from the rate since the first call, so a slow set-up before the first
  count (a cold terminal-set build) does not inflate it.
* :class:`Phase`: a context manager for a phase without a count (a figure being written, one
  terminal set being built); says what it is doing once it has lasted ``after`` s, and how long
  it took.
* :func:`prepare_terminal_sets`: the certified-set build of a controller before its run, with a
  bar and the number of cells built or loaded.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable


class Progress:
    """A progress bar on stderr that appears only once a phase has lasted ``after`` seconds.

    ``detail()``, if given, is appended to the bar (e.g. a count of cells built).
    """

    def __init__(
        self,
        label: str,
        enabled: bool = True,
        after: float = 2.0,
        detail: Callable[[], str] | None = None,
    ) -> None:
        self.label, self.enabled, self.after, self.detail = label, enabled, after, detail
        self.t0 = time.monotonic()
        self.shown = False
        self._last = 0.0
        self._first: tuple[float, int] | None = None  # (time, k) of the first call
        self.tty = sys.stderr.isatty()

    def eta(self, now: float, k: int, total: int) -> float | None:
        """Seconds left at count ``k`` of ``total`` from the rate since the first call [s]
        (None before a rate exists)."""
        if self._first is None or k <= self._first[1]:
            return None
        t1, k1 = self._first
        return (now - t1) / (k - k1) * (total - k)

    def __call__(self, k: int, total: int) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if self._first is None:
            self._first = (now, k)
        if now - self.t0 < self.after or (
            now - self._last < (0.1 if self.tty else 5.0) and k < total
        ):
            return
        self._last = now
        self.shown = True
        frac = k / total if total > 0 else 1.0
        eta = self.eta(now, k, total)
        left = "eta    ? s" if eta is None else f"eta {eta:6.1f} s"
        if k >= total:
            left = f"{now - self.t0:.1f} s"
        bar = "#" * int(30 * frac)
        msg = f"{self.label} [{bar:<30}] {k}/{total} ({100 * frac:3.0f}%, {left})"
        if self.detail is not None:
            msg += f", {self.detail()}"
        sys.stderr.write(("\r" + msg) if self.tty else (msg + "\n"))
        if k >= total and self.tty:
            sys.stderr.write("\n")
        sys.stderr.flush()


class Phase:
    """``with Phase("writing the plot"):`` prints ``writing the plot ...`` on stderr if the
    block is still running after ``after`` s, and ``... done in 3.1 s`` when it ends."""

    def __init__(self, label: str, enabled: bool = True, after: float = 2.0) -> None:
        self.label, self.enabled, self.after = label, enabled, after
        self.shown = False
        self._lock = threading.Lock()
        self._timer: threading.Timer | None = None
        self.t0 = 0.0

    def _announce(self) -> None:
        with self._lock:
            if self._timer is None:  # the block has already ended
                return
            self.shown = True
            sys.stderr.write(f"{self.label} ...\n")
            sys.stderr.flush()

    def __enter__(self) -> Phase:
        self.t0 = time.monotonic()
        if self.enabled:
            self._timer = threading.Timer(self.after, self._announce)
            self._timer.daemon = True
            self._timer.start()
        return self

    def __exit__(self, *exc) -> None:
        with self._lock:
            timer, self._timer = self._timer, None
        if timer is not None:
            timer.cancel()
        if self.shown:
            sys.stderr.write(f"{self.label}: done in {time.monotonic() - self.t0:.1f} s\n")
            sys.stderr.flush()


def prepare_terminal_sets(controller, reference, enabled: bool = True, after: float = 2.0) -> None:
    """Build (or load) the certified terminal sets ``controller`` needs for ``reference``
    before its run, with a bar over the reference's twists and the cells built / loaded
    (shown once the build has lasted ``after`` s).

    Does nothing for a controller without a terminal provider that prepares sets.
    """
    terminal = getattr(controller, "terminal", None)
    prepare = getattr(terminal, "prepare", None)
    if prepare is None:
        return
    stats = getattr(terminal, "cell_stats", None)
    start = (getattr(stats, "builds", 0), getattr(stats, "disk_loaded", 0))

    def detail() -> str:
        built = getattr(stats, "builds", 0) - start[0]
        loaded = getattr(stats, "disk_loaded", 0) - start[1]
        return f"{built} cells built, {loaded} loaded"

    bar = Progress(
        "certified terminal sets (twists)",
        enabled=enabled,
        after=after,
        detail=detail if stats is not None else None,
    )
    prepare(reference.twist_samples(), progress=bar)


__all__ = ["Phase", "Progress", "prepare_terminal_sets"]

"""What a benchmark ran on: CPU model, cores, Python and library versions, load average."""

from __future__ import annotations

import contextlib
import importlib.metadata
import os
import platform
import time
from collections.abc import Iterator

#: Distributions whose versions are recorded when installed.
LIBRARIES = (
    "numpy",
    "scipy",
    "osqp",
    "qpsolvers",
    "casadi",
    "clarabel",
    "daqp",
    "proxsuite",
    "piqp",
    "quadprog",
    "qpalm",
    "highspy",
    "matplotlib",
    "qpmpc",
)


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), else what :mod:`platform` knows."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def load_average() -> list[float] | None:
    """The 1, 5 and 15 minute load averages, or ``None`` where the OS has none."""
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def versions() -> dict[str, str | None]:
    """Installed version of each of :data:`LIBRARIES` (``None``: not installed)."""
    out: dict[str, str | None] = {}
    for name in LIBRARIES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = None
    return out


def pin_target(cpu: int | None) -> int | None:
    """The CPU a timed case is pinned to: ``cpu`` if this process may use it; ``None`` (not
    pinned) for ``None``, a negative ``cpu`` or where the OS cannot pin. ``ValueError`` for a
    CPU this process may not use."""
    if cpu is None or cpu < 0 or not hasattr(os, "sched_getaffinity"):
        return None
    usable = sorted(os.sched_getaffinity(0))
    if cpu not in usable:
        raise ValueError(f"--cpu {cpu} is not one of this process's CPUs {usable}")
    return cpu


@contextlib.contextmanager
def pinned(cpu: int | None) -> Iterator[None]:
    """Run the block on CPU ``cpu`` only (``None``: as it is), then restore the affinity.

    Not the default: on this 2-core machine pinning did not make the Python ratios steadier
    (2026-12-21 03:20 UTC, ``python -m bench.bench_python_step --rounds 21``: ``mpc`` over the
    plain loop 0.967 [0.819, 1.062] unpinned, 0.993 [0.956, 1.181] pinned to CPU 1, every step
    ~7 % slower pinned), and the native C rounds of ``bench/instr_replay.py`` stay bimodal
    pinned too. It is there to rule the scheduler out when a figure looks odd.
    """
    if cpu is None:
        yield
        return
    saved = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {cpu})
    try:
        yield
    finally:
        os.sched_setaffinity(0, saved)


def machine_info() -> dict:
    """The ``machine`` record of a run (``load_after`` is filled in by :func:`finish`)."""
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count()
    return {
        "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        "cpu_model": cpu_model(),
        "cores": os.cpu_count(),
        "usable_cores": usable,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "versions": versions(),
        "load_before": load_average(),
        "load_after": None,
    }


def finish(info: dict) -> dict:
    """Record the load average at the end of the run into ``info``; returns it."""
    info["load_after"] = load_average()
    return info

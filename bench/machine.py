"""What a benchmark ran on: CPU model, cores, Python and library versions, load average."""

from __future__ import annotations

import importlib.metadata
import os
import platform
import time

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

"""Build cache of generated controllers: keyed by the digest of every generated file."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

from .binding import GeneratedController
from .build import build, cache_dir
from .generate import GeneratedProject, copy_project, generate


def cached_controller(
    mpc, prefix: str = "qpmpc", duration: float | None = None, timing: bool = True
) -> GeneratedController:
    """Generate the C controller of ``mpc``, build it unless an identical build is cached, and
    load it. The cache entry is ``cache_dir() / <digest[:20]>``."""
    root = cache_dir()
    root.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix="gen-", dir=root))
    try:
        project = generate(mpc, tmp, prefix=prefix, duration=duration)
        dest = root / project.digest[:20]
        if not (dest / f"lib{prefix}.so").is_file():
            staged = copy_project(project, Path(tempfile.mkdtemp(prefix="build-", dir=root)))
            build(staged)
            shutil.rmtree(dest, ignore_errors=True)
            os.replace(staged.directory, dest)
        final = GeneratedProject(dest, prefix, project.digest, project.manifest)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return GeneratedController(
        final, mpc.config, mpc.reference, timing=timing, terminal=mpc.terminal
    )


def controller_for(config, reference, options: dict | None = None) -> GeneratedController:
    """Factory builder of ``--controller generated``: a TrackingMPC from ``config``,
    ``reference`` and ``options["mpc"]`` (config fields to change), generated, built (cached)
    and loaded."""
    from ..mpc.controller import TrackingMPC

    kw = dict((options or {}).get("mpc", {}))
    kw.pop("prepare_terminal", None)  # the tables need the sets
    rows = kw.pop("terminal_rows", None)
    mpc = TrackingMPC(config.with_options(kw), reference, terminal_rows=rows)
    return cached_controller(mpc, duration=(options or {}).get("duration"))

"""Embedded C for the tracking MPC, in three visible steps (as acados_template does).

>>> project = qpmpc.codegen.generate(mpc, "out/c", prefix="robot")    # doctest: +SKIP
>>> qpmpc.codegen.build(project)                                      # doctest: +SKIP
>>> ctl = qpmpc.codegen.load(project, mpc.config, mpc.reference)      # doctest: +SKIP

:func:`generate` writes a self-contained C99 project (OSQP's generated solver plus our step),
:func:`build` compiles it with the system compiler, :func:`load` opens it as a
:class:`GeneratedController` with the ``step``/``reset`` API of :class:`~qpmpc.TrackingMPC`.
:func:`cached_controller` does all three with a build cache keyed by the generated sources.


Owns the generator, the build (system C compiler, no network) and the ctypes binding; the C
templates are package data. May import: :mod:`qpmpc.core`, :mod:`qpmpc.model`,
:mod:`qpmpc.terminal`, :mod:`qpmpc.mpc`.
"""

from __future__ import annotations

from .binding import GeneratedController
from .build import build
from .cache import cache_dir, cached_controller
from .errors import CodegenError
from .generate import GeneratedProject, generate, open_project


def load(
    project: GeneratedProject, config, reference, timing: bool = True, terminal=None
) -> GeneratedController:
    """Open a built project as a :class:`GeneratedController` (see its parameters)."""
    return GeneratedController(project, config, reference, timing=timing, terminal=terminal)


__all__ = [
    "CodegenError",
    "GeneratedController",
    "GeneratedProject",
    "build",
    "cache_dir",
    "cached_controller",
    "generate",
    "load",
    "open_project",
]

"""Step 3 of 3 (load): the built C controller as a Python controller, through ctypes.

:class:`GeneratedController` has the ``step(pose, t) -> StepResult`` / ``reset()`` /
``fallback_command(t, pose)`` / ``set_max_iter(n)`` API of :class:`~qpmpc.TrackingMPC`, so
:func:`~qpmpc.simulate` and :class:`~qpmpc.run.loop.FixedRateLoop` run it. Python samples the
reference window into a preallocated buffer and calls the C step; the C library's workspace is
a global of the generated solver, so every controller opens a private copy of the library.
"""

from __future__ import annotations

import ctypes
import math
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from ..core.config import MPCConfig
from ..core.errors import InputError
from ..core.result import FallbackReason, FallbackSource, StepResult
from ..core.validation import integer
from ..model.measurement import finite_pose_or_none, reference_at, validate_pose, validate_time
from ..model.references import Reference
from ..mpc.qp import osqp_outcome, osqp_status_name
from .errors import CodegenError
from .generate import GeneratedProject

_dptr = ctypes.POINTER(ctypes.c_double)
_fptr = ctypes.POINTER(ctypes.c_float)

#: C reason / source / terminal codes (see the generated header) -> Python values.
REASONS = {
    1: FallbackReason.SOLVER_STATUS,
    2: FallbackReason.NON_FINITE,
    3: FallbackReason.INPUT_BOX,
    4: FallbackReason.BAD_INPUT,
    5: FallbackReason.BAD_INPUT,
    6: FallbackReason.BAD_INPUT,
}
SOURCES = {1: FallbackSource.SHIFTED, 2: FallbackSource.LQR_LAW, 3: FallbackSource.FEEDFORWARD}
TERMINAL = {0: "cost_only", 1: "certified_set", 2: "uncertified", 3: "outside_tables"}
_STAGES = ("reference", "linearize", "qp_update", "solve", "post", "total")


def _info_fields(real) -> list:
    return [
        ("status_val", ctypes.c_int),
        ("iterations", ctypes.c_int),
        ("qp_solves", ctypes.c_int),
        ("fallback", ctypes.c_int),
        ("fallback_reason", ctypes.c_int),
        ("fallback_source", ctypes.c_int),
        ("terminal", ctypes.c_int),
        ("terminal_imposed", ctypes.c_int),
        ("slack_active", ctypes.c_int),
        ("slack_max", real),
        ("cost", real),
        ("error", real * 3),
        ("t_us", real * 6),
        ("terminal_cut_rounds", ctypes.c_int),
        ("terminal_cuts_exhausted", ctypes.c_int),
    ]


class CInfo(ctypes.Structure):
    """Mirror of ``PREFIX_info`` (checked against the library's ``sizeof``)."""

    _fields_ = _info_fields(ctypes.c_double)


class CInfoSingle(ctypes.Structure):
    """Mirror of ``PREFIX_info`` of a ``precision="single"`` build (its reals are float)."""

    _fields_ = _info_fields(ctypes.c_float)


class TablesTerminal:
    """What a run report needs of the terminal ingredients of a build opened without its Python
    provider: ``n_rows`` (the QP's terminal rows), ``cells`` (certified twist cells the tables
    hold; the manifest's ``certified_cells``)."""

    def __init__(self, manifest: dict) -> None:
        self.n_rows = int(manifest.get("terminal_rows", 0))
        self.cells = int(manifest.get("certified_cells", manifest.get("terminal_sets", 0)))


def _private_copy(lib_path: Path) -> ctypes.CDLL:
    """Open a private copy of the library: the generated solver's workspace is a global, and
    the dynamic loader shares one instance per path, so every controller loads its own file
    (deleted again once loaded)."""
    fd, tmp = tempfile.mkstemp(prefix=lib_path.stem + "-", suffix=".so", dir=lib_path.parent)
    os.close(fd)
    try:
        shutil.copyfile(lib_path, tmp)
        return ctypes.CDLL(tmp)
    finally:
        os.unlink(tmp)


class GeneratedController:
    """A built C controller with the :class:`~qpmpc.TrackingMPC` step API.

    Parameters
    ----------
    project : GeneratedProject
        A generated and built project (:func:`~qpmpc.codegen.generate`,
        :func:`~qpmpc.codegen.build`).
    config : MPCConfig
        The configuration it was generated from (sizes are checked against the library).
    reference : Reference
        The reference to sample the window from.
    terminal : TerminalProvider, optional
        The Python provider the C tables were taken from (reports read it; the C controller
        never calls it).
    timing : bool
        Measure per-stage times in C (``timings_us`` then holds the C stages and ``"c_total"``);
        ``timings_us["total"]`` is always the wall time of the whole call from Python.
    """

    def __init__(
        self,
        project: GeneratedProject,
        config: MPCConfig,
        reference: Reference,
        timing: bool = True,
        terminal=None,
    ) -> None:
        lib_path = Path(project.library)
        if not lib_path.is_file():
            raise CodegenError(f"{lib_path} not built (call qpmpc.codegen.build first)")
        self.project = project
        self.config = config
        self.reference = reference
        self._lib = lib = _private_copy(lib_path)
        p = project.prefix
        sizes = (ctypes.c_int * 3)()
        getattr(lib, f"{p}_sizes")(sizes)
        N = config.horizon
        #: "double" or "single" (float tables, arithmetic and API reals).
        self.precision = project.manifest.get("precision", "double")
        single = self.precision == "single"
        info_t, real, ptr = (
            (CInfoSingle, ctypes.c_float, _fptr) if single else (CInfo, ctypes.c_double, _dptr)
        )
        self._dtype = np.float32 if single else np.float64
        if sizes[2] != N or sizes[1] != ctypes.sizeof(info_t):
            raise CodegenError(
                f"library {lib_path.name} does not match the config (N {sizes[2]} vs {N}, "
                f"info {sizes[1]} vs {ctypes.sizeof(info_t)} bytes)"
            )
        self._work = ctypes.create_string_buffer(sizes[0])
        self._info = info_t()
        dt = self._dtype
        self._ref = np.empty((N + 1, 5), dtype=dt)
        self._pose = np.empty(3, dtype=dt)
        self._cmd = np.empty(2, dtype=dt)
        self._plan_u = np.empty((N, 2), dtype=dt)
        self._plan_x = np.empty((N + 1, 3), dtype=dt)
        self._ptr = ptr
        self._ref_p = self._ref.ctypes.data_as(ptr)
        self._pose_p = self._pose.ctypes.data_as(ptr)
        self._cmd_p = self._cmd.ctypes.data_as(ptr)
        self._plan_u_p = self._plan_u.ctypes.data_as(ptr)
        self._plan_x_p = self._plan_x.ctypes.data_as(ptr)
        self._info_p = ctypes.byref(self._info)
        step = getattr(lib, f"{p}_step")
        step.argtypes = [ctypes.c_void_p, real, ptr, ptr, ptr, ctypes.c_void_p]
        step.restype = ctypes.c_int
        self._c_step = step
        fb = getattr(lib, f"{p}_fallback")
        fb.argtypes = [ctypes.c_void_p, real, ptr, ptr, ptr]
        fb.restype = ctypes.c_int
        self._c_fallback = fb
        self._c_plan = getattr(lib, f"{p}_plan")
        self._c_max_iter = getattr(lib, f"{p}_set_max_iter")
        self._c_max_iter.argtypes = [ctypes.c_void_p, ctypes.c_int]
        self._c_step_budget = getattr(lib, f"{p}_set_step_iteration_budget")
        self._c_step_budget.argtypes = [ctypes.c_void_p, ctypes.c_int]
        getattr(lib, f"{p}_init")(self._work)
        getattr(lib, f"{p}_set_timing")(self._work, int(bool(timing)))
        self._c_reset = getattr(lib, f"{p}_reset")
        self.timing = bool(timing)
        #: The terminal ingredients live in the C tables; without the Python provider they came
        #: from, a description of the tables (for the run's ``terminal`` report).
        self.terminal = terminal if terminal is not None else TablesTerminal(project.manifest)
        #: :meth:`set_max_iter` bounds OSQP's work in C.
        self.iteration_cap = True
        #: The build's iteration cap per QP solve (``manifest["max_iter"]``, the C default).
        self.max_iter_default = int(project.manifest.get("max_iter", config.solver.max_iter))

    @property
    def horizon(self) -> int:
        return self.config.horizon

    def reset(self) -> None:
        """Forget the warm start, the stored plan and the terminal-set state."""
        self._c_reset(self._work)

    def set_max_iter(self, max_iter: int) -> None:
        """OSQP's iteration cap (an integer >= 1)."""
        n = integer("max_iter", max_iter, minimum=1, error=InputError)  # as TrackingMPC
        self._c_max_iter(self._work, n)

    def set_step_iteration_budget(self, iterations: int | None) -> None:
        """Cap OSQP's iterations summed over all the QP solves of one step (``None``: no such
        cap), in C, with :meth:`qpmpc.TrackingMPC.set_step_iteration_budget`'s semantics."""
        n = None if iterations is None else integer("iterations", iterations, minimum=1,
                                                    error=InputError)  # fmt: skip
        # C's int: a budget beyond it is never reached (iterations of a step are ints too).
        self._c_step_budget(self._work, 0 if n is None else min(n, 2**31 - 1))

    def step(self, pose, t: float) -> StepResult:
        """Command for ``pose (3,)`` = (x [m], y [m], theta [rad]) at ``t`` [s] (see
        :meth:`qpmpc.TrackingMPC.step`; raises :class:`~qpmpc.core.errors.InputError` likewise)."""
        t0 = time.perf_counter_ns()
        cfg = self.config
        self._load_pose(pose)
        t = validate_time(t)
        # The C step checks the window's finiteness (and reports it: no solve then).
        self.reference.horizon(t, cfg.dt, cfg.horizon, out=self._ref)
        self._c_step(self._work, t, self._pose_p, self._ref_p, self._cmd_p, self._info_p)
        info = self._info
        if info.fallback_reason == 5:
            raise InputError(f"reference is not finite at t={t:g} s")
        if info.fallback_reason == 6:
            raise InputError(
                f"the reference's twist at t={t:g} s is not the one this controller was generated "
                "for (OSQP 'vectors' build: fixed matrices; generate with "
                "parameters='matrices' for a reference whose twist changes)"
            )
        u = self._cmd.astype(float)
        status_val = info.status_val
        res = StepResult(
            u=u,
            status=osqp_status_name(status_val),
            status_val=status_val,
            iterations=info.iterations,
            error=np.array(info.error[:]),
            cost=info.cost,
            slack_active=bool(info.slack_active),
            slack_max=info.slack_max,
            terminal_certified=info.terminal == 1 and cfg.terminal_cost == "lqr",
            terminal_imposed=bool(info.terminal_imposed) and cfg.terminal_cost == "lqr",
            solver_status=osqp_outcome(status_val),
            terminal_cut_rounds=info.terminal_cut_rounds,
            terminal_cuts_exhausted=bool(info.terminal_cuts_exhausted),
        )
        if info.fallback:
            res.fallback = True
            res.fallback_reason = REASONS.get(info.fallback_reason)
            res.fallback_source = SOURCES.get(info.fallback_source)
        else:
            self._c_plan(self._work, self._plan_u_p, self._plan_x_p)
            res.predicted_inputs = self._plan_u.astype(float)
            res.predicted_states = self._plan_x.astype(float)
        if self.timing:
            res.timings_us = dict(zip(_STAGES, info.t_us[:], strict=True))
            res.timings_us["c_total"] = res.timings_us["total"]
        # "total": the whole call from Python (sampling, ctypes, C step, this result).
        res.timings_us["total"] = (time.perf_counter_ns() - t0) * 1e-3
        res.terminal = TERMINAL.get(info.terminal)  # type: ignore[attr-defined]
        return res

    def _load_pose(self, pose) -> None:
        """``pose`` into the pose buffer, or :class:`InputError` (as ``validate_pose``)."""
        if isinstance(pose, np.ndarray) and pose.shape != (3,):
            validate_pose(pose)  # raises the precise error
        try:
            x, y, th = pose
            x, y, th = float(x), float(y), float(th)
        except (TypeError, ValueError):
            validate_pose(pose)  # raises the precise error
            raise InputError(f"pose must be (x, y, theta), got {pose!r}") from None
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(th)):
            validate_pose(pose)
        buf = self._pose
        buf[0], buf[1], buf[2] = x, y, th

    def fallback_command(self, t: float, pose=None) -> tuple[np.ndarray, FallbackSource]:
        """A safe command in ``U`` without solving: ``(u (2,), source)`` (as
        :meth:`qpmpc.TrackingMPC.fallback_command`)."""
        t = validate_time(t)
        ref0 = np.ascontiguousarray(reference_at(self.reference, t), dtype=self._dtype)
        q = finite_pose_or_none(pose)
        pose_c = None if q is None else np.ascontiguousarray(q, dtype=self._dtype)
        qp = None if pose_c is None else pose_c.ctypes.data_as(self._ptr)
        cmd = np.empty(2, dtype=self._dtype)
        src = self._c_fallback(
            self._work, t, qp, ref0.ctypes.data_as(self._ptr), cmd.ctypes.data_as(self._ptr)
        )
        return cmd.astype(float), SOURCES[src]

"""Which OSQP embedded mode the generated solver uses, and the fixed model of ``"vectors"``.

OSQP generates two embedded modes: ``parameters="matrices"`` (mode 2: vectors and matrices can
be updated; a matrix update refactorizes the KKT system) and ``parameters="vectors"`` (mode 1:
only ``q``, ``l``, ``u``; the factorization is a constant of the generated code, no
factorization code is compiled). ``"vectors"`` fits a controller whose constraint matrix and
cost matrix never change: linearized around the reference with one QP per step, a reference
whose held twists stay within :data:`~qpmpc.mpc.linearization.TWIST_REUSE_TOL` of the first
window's over the whole run of the given duration (without one: a :class:`ConstantTwist`),
and no terminal rows (they switch between inequality and free rows, and OSQP's mode 1 does not
update its per-row step sizes when a row changes type) with the constant terminal cost of
``--terminal none``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.references import ConstantTwist
from ..model.stage import StageData
from ..mpc.linearization import TWIST_REUSE_TOL, ReferenceLinearization
from .errors import CodegenError

PARAMETERS = ("auto", "matrices", "vectors")
#: Windows checked for a ConstantTwist without a run duration.
DEFAULT_WINDOWS = 100


@dataclass
class FixedModel:
    """The model a ``"vectors"`` solver is set up with: ``held (N, 2)`` twists it is built
    for, ``A (N, 3, 3)``, ``B (N, 3, 2)``."""

    held: np.ndarray
    A: np.ndarray
    B: np.ndarray


def _fixed_model(mpc, duration: float | None) -> tuple[FixedModel | None, str]:
    """The one model of every window of the run, or ``(None, why not)``."""
    cfg, st = mpc.config, mpc.settings
    if st.linearization != "reference" or st.sqp_iterations != 1:
        return None, "the model changes every step (linearization around the previous plan)"
    if mpc.terminal.n_rows:
        return None, "terminal rows switch type when the set is imposed or dropped"
    if cfg.terminal_cost != "paper":
        return None, "the terminal cost is looked up per horizon-end twist"
    if duration is None and not isinstance(mpc.reference, ConstantTwist):
        return None, "without a run duration only a ConstantTwist is known to keep its twist"
    N, dt = cfg.horizon, cfg.dt
    n = DEFAULT_WINDOWS if duration is None else int(np.ceil(duration / dt)) + 1
    windows = mpc.reference.at(dt * np.arange(n + N))
    stage = StageData(N, dt, cfg.v_max, cfg.w_max)
    stage.update(windows[: N + 1])
    held0 = stage.held.copy()
    for k in range(1, n):
        stage.update(windows[k : k + N + 1])
        if not np.max(np.abs(stage.held - held0)) <= TWIST_REUSE_TOL:
            return None, f"the reference's held twist changes (first at t = {k * dt:g} s)"
    first = StageData(N, dt, cfg.v_max, cfg.w_max).update(windows[: N + 1].copy())
    model = ReferenceLinearization(N, dt, cfg.P).linearize(first)
    return FixedModel(held0, model.A.copy(), model.B.copy()), ""


def choose(mpc, duration: float | None, requested: str) -> tuple[str, FixedModel | None]:
    """``(mode, fixed model or None)`` for ``requested`` in :data:`PARAMETERS`: ``"auto"`` is
    ``"vectors"`` where it fits, else ``"matrices"``; ``"vectors"`` where it does not fit is a
    :class:`CodegenError` saying why."""
    if requested not in PARAMETERS:
        raise CodegenError(f"parameters must be one of {PARAMETERS}, got {requested!r}")
    if requested == "matrices":
        return "matrices", None
    fixed, why = _fixed_model(mpc, duration)
    if fixed is not None:
        return "vectors", fixed
    if requested == "vectors":
        raise CodegenError(f"parameters='vectors' does not fit this controller: {why}")
    return "matrices", None

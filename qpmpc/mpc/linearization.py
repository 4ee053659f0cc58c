"""The QP data of one linearization, and the linearization around the reference (docs/design.md §3).

Both linearizations (around the reference, here, and around the shifted previous plan,
:mod:`qpmpc.mpc.relinearize`) return a :class:`LinearModel`; only the controller writes it into the
QP, so one object owns what the QP holds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# The linearization options are MPCConfig's; these names stay importable from here.
from ..core.config import (  # noqa: F401
    DEFAULT_LINEARIZATION,
    LINEARIZATIONS,
    RELINEARIZATIONS,
    LinearizationSettings,
)
from ..model.discretization import discretize_into, entry_views
from ..model.stage import StageData, residual_into, stage_residual

# np.einsum's C function without the Python wrapper (the same sum), and the bare count.
try:  # NumPy >= 2
    from numpy._core.multiarray import c_einsum as _einsum
    from numpy._core.multiarray import count_nonzero as _count
except ImportError:  # pragma: no cover - NumPy 1.x
    from numpy.core.multiarray import c_einsum as _einsum  # type: ignore[no-redef]
    from numpy.core.multiarray import count_nonzero as _count  # type: ignore[no-redef]


def diagonal_per_stage(P: np.ndarray, N: int) -> np.ndarray | None:
    """``P``'s diagonal repeated per stage ``(N, 2)`` when ``P (2, 2)`` is diagonal (then
    ``d P`` of rows ``d`` is an elementwise product with it, the same numbers: the off-diagonal
    terms are exact zeros), else ``None``. Same-shape operands: the product is one flat loop."""
    if np.any(P - np.diag(np.diag(P))):
        return None
    return np.tile(np.diag(P), (N, 1))


#: Held twists closer than this [m/s, rad/s] to the ones the current ``A_k``, ``B_k`` were built
#: for reuse them (a constant-twist reference reproduces its twist only to rounding).
TWIST_REUSE_TOL = 1e-12


@dataclass
class LinearModel:
    """Linear model and cost terms of the QP in ``du = u - held``.

    ``A (N, 3, 3)``, ``B (N, 3, 2)``, affine ``c (N, 3)``: ``p_{k+1} = A_k p_k + B_k du_k + c_k``;
    linear cost ``q_p (N+1, 3)`` on the errors and ``q_du (N, 2)`` on the inputs; ``const``: QP
    objective + ``const`` is the quadratic model of the cost ``J``. ``held (N, 2)``: the offset of
    ``du``. ``dynamics_changed``/``cost_changed``: whether ``A, B`` / ``q`` differ from the model
    returned before (``c`` is always sent).
    """

    A: np.ndarray
    B: np.ndarray
    c: np.ndarray
    q_p: np.ndarray
    q_du: np.ndarray
    const: float = 0.0
    dynamics_changed: bool = True
    cost_changed: bool = True

    @classmethod
    def zeros(cls, N: int) -> LinearModel:
        """A model with every array preallocated (zeros) for horizon ``N``."""
        return cls(
            np.zeros((N, 3, 3)),
            np.zeros((N, 3, 2)),
            np.zeros((N, 3)),
            np.zeros((N + 1, 3)),
            np.zeros((N, 2)),
        )


class ReferenceLinearization:
    """Linearization around the reference: closed-form ZOH at the held twists, the stage
    residual as affine term, and the linear cost of the sample-time twist.

    With ``u_e ~ u_ref - u = -(du - offset)``, ``offset = cost_twist - held`` (``offset_k`` in
    docs/design.md), the stage input cost ``dt |du - offset|_P^2`` gives ``q_du = -2 dt P
    offset`` and ``const = dt sum offset' P offset``. ``A, B`` are
    recomputed only when a held twist moves by more than :data:`TWIST_REUSE_TOL`, and the
    residual and the box are then taken at the twists they were built for, so the model stays
    exact at zero deviation.
    """

    def __init__(self, N: int, dt: float, P: np.ndarray) -> None:
        self.N, self.dt = N, float(dt)
        self.P = np.asarray(P, dtype=float)
        self._P_diag = diagonal_per_stage(self.P, N)
        self.model = LinearModel.zeros(N)
        self.held = np.full((N, 2), np.nan)  # twists the current A, B were built for
        self._offset_built = np.full((N, 2), np.nan)  # offsets the current q was built for
        self._offset = np.empty((N, 2))
        self._valid = False  # whether held/_offset_built describe a model built (not NaN)
        self._dh = np.empty((N, 2))
        self._within = np.empty((N, 2), dtype=bool)
        self._held_dt = np.empty((N, 2))  # (v dt, w dt): one multiply for both columns
        self._vdt, self._phi = self._held_dt[:, 0], self._held_dt[:, 1]
        mdl = self.model
        # Constant entries of A_k, B_k, written once (only linearize() writes the model).
        mdl.A[:, 2, 2] = 1.0
        mdl.B[:, 2, 1] = -self.dt
        # Views of the own buffers, made once (a view costs as much as a small ufunc).
        self._views = entry_views(mdl.A, mdl.B)
        self._cv = (mdl.c[:, 0], mdl.c[:, 1], mdl.c[:, 2])

    def invalidate(self) -> None:
        """Forget the cached ``A, B`` (the QP was given another model meanwhile)."""
        if self._valid:  # once forgotten, nothing is cached until the next linearize
            self.held.fill(np.nan)
            self._offset_built.fill(np.nan)
            self._valid = False

    def linearize(self, stage: StageData) -> LinearModel:
        """The :class:`LinearModel` for ``stage`` (owned by this object, reused each call)."""
        mdl, dt = self.model, self.dt
        held = self.held
        self._valid = True
        dh = np.subtract(stage.held, held, out=self._dh)
        # max |dh| <= tol as a count of a comparison (a max reduction costs several times as
        # much on N floats); NaN (invalidated) compares false: changed.
        within = np.less_equal(np.abs(dh, out=dh), TWIST_REUSE_TOL, out=self._within)
        mdl.dynamics_changed = _count(within) != within.size
        if mdl.dynamics_changed:
            held[...] = stage.held
            self._discretize_with_residual(stage)
        else:
            stage_residual(stage.motion, held, dt, out=mdl.c, trig=stage.trig)
        offset = np.subtract(stage.cost_twist, held, out=self._offset)
        # np.array_equal without its wrapper; NaN (invalidated) compares unequal: changed.
        same = np.equal(offset, self._offset_built, out=self._within)
        mdl.cost_changed = _count(same) != same.size
        if mdl.cost_changed:
            self._offset_built[...] = offset
            if self._P_diag is None:
                np.matmul(offset, self.P, out=mdl.q_du)
            else:  # the same numbers: the off-diagonal terms are exact zeros
                np.multiply(offset, self._P_diag, out=mdl.q_du)
            mdl.const = dt * float(_einsum("ni,ni->", mdl.q_du, offset))
            mdl.q_du *= -2.0 * dt
        return mdl

    def _discretize_with_residual(self, stage: StageData) -> None:
        """``A, B`` (:func:`~qpmpc.model.discretization.discretize_reference`) and ``c``
        (:func:`~qpmpc.model.stage.stage_residual`) at ``self.held`` (= ``stage.held``), on the
        views made once, with the trig factors the stage computed and the rotation and arc of
        ``A`` reused by the residual."""
        np.multiply(self.held, self.dt, out=self._held_dt)
        vdt, phi = self._vdt, self._phi
        discretize_into(vdt, phi, self.dt, stage.trig, self._views)
        a00, a01, a02, _, _, a12 = self._views[:6]
        residual_into(stage.motion_cols, phi, (a00, a01), (a12, a02), self._cv)

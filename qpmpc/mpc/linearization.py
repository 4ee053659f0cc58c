"""The QP data of one linearization, and the linearization around the reference (design.md §3).

Both linearizations (around the reference, here, and around the shifted previous plan,
:mod:`qpmpc.mpc.relinearize`) return a :class:`LinearModel`; only the controller writes it into the
QP, so one object owns what the QP holds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.validation import integer, one_of
from ..model.stage import StageData, stage_residual

LINEARIZATIONS = ("reference", "previous")
#: The default linearization, in one place. ``"previous"`` (RTI, cold-started from the reference
#: linearization) is within 0.05 % of the full NMPC's closed-loop cost from every start measured,
#: where ``"reference"`` loses up to 47 % from large initial errors (docs/nmpc.md, issue 17 item
#: 6); switching this value also needs the tests that rely on the reference linearization through
#: the default to name it (docs/nmpc.md lists them).
DEFAULT_LINEARIZATION = "reference"
RELINEARIZATIONS = ("exact", "zoh")


@dataclass(frozen=True)
class LinearizationSettings:
    """How :class:`~qpmpc.TrackingMPC` linearizes (validated at construction).

    ``linearization``: ``"reference"`` (around the reference) or ``"previous"`` (RTI: around the
    shifted previous plan); ``sqp_iterations`` >= 1: QP solves per step; ``relinearization``:
    ``"exact"`` (Jacobians of the exact sampled map) or ``"zoh"`` (ZOH of the frozen continuous
    linearization); ``cold_start_iterations`` >= 1: SQP iterations on a step without a plan
    (``"previous"`` only).
    """

    linearization: str = DEFAULT_LINEARIZATION
    sqp_iterations: int = 1
    relinearization: str = "exact"
    cold_start_iterations: int = 10

    def __post_init__(self) -> None:
        one_of("linearization", self.linearization, LINEARIZATIONS)
        one_of("relinearization", self.relinearization, RELINEARIZATIONS)
        for name in ("sqp_iterations", "cold_start_iterations"):
            object.__setattr__(self, name, integer(name, getattr(self, name), minimum=1))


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
            np.zeros((N, 3, 3)), np.zeros((N, 3, 2)), np.zeros((N, 3)), np.zeros((N + 1, 3)),
            np.zeros((N, 2)),
        )  # fmt: skip


class ReferenceLinearization:
    """Linearization around the reference: closed-form ZOH at the held twists, the stage
    residual as affine term, and the linear cost of the sample-time twist.

    With ``u_e ~ u_ref - u = -(du - d)``, ``d = cost_twist - held``, the stage input cost
    ``dt |du - d|_P^2`` gives ``q_du = -2 dt P d`` and ``const = dt sum d' P d``. ``A, B`` are
    recomputed only when a held twist moves by more than :data:`TWIST_REUSE_TOL`, and the
    residual and the box are then taken at the twists they were built for, so the model stays
    exact at zero deviation.
    """

    def __init__(self, N: int, dt: float, P: np.ndarray) -> None:
        self.N, self.dt = N, float(dt)
        self.P = np.asarray(P, dtype=float)
        self.model = LinearModel.zeros(N)
        # Constant entries of A_k, B_k, written once (only linearize() writes the model).
        self.model.A[:, 2, 2] = 1.0
        self.model.B[:, 2, 1] = -self.dt
        self.held = np.full((N, 2), np.nan)  # twists the current A, B were built for
        self._offset = np.full((N, 2), np.nan)
        self._d = np.empty((N, 2))
        self._dh = np.empty((N, 2))
        self._vdt = np.empty(N)
        self._phi = np.empty(N)
        self._nvdt2 = np.empty(N)
        A, B, c = self.model.A, self.model.B, self.model.c
        # Entry views of the own buffers, made once (a view costs as much as a small ufunc).
        self._Av = (A[:, 0, 0], A[:, 0, 1], A[:, 0, 2], A[:, 1, 0], A[:, 1, 1], A[:, 1, 2])
        self._Bv = (B[:, 0, 0], B[:, 0, 1], B[:, 1, 0], B[:, 1, 1])
        self._cv = (c[:, 0], c[:, 1], c[:, 2])
        self._hv = (self.held[:, 0], self.held[:, 1])

    def invalidate(self) -> None:
        """Forget the cached ``A, B`` (the QP was given another model meanwhile)."""
        self.held.fill(np.nan)
        self._offset.fill(np.nan)

    def linearize(self, stage: StageData) -> LinearModel:
        """The :class:`LinearModel` for ``stage`` (owned by this object, reused each call)."""
        mdl, dt = self.model, self.dt
        held = self.held
        dh = np.subtract(stage.held, held, out=self._dh)
        mdl.dynamics_changed = not (
            np.maximum.reduce(np.abs(dh, out=dh), axis=None) <= TWIST_REUSE_TOL
        )
        if mdl.dynamics_changed:
            held[...] = stage.held
            self._discretize_with_residual(stage)
        else:
            stage_residual(stage.motion, held, dt, out=mdl.c, trig=stage.trig)
        d = np.subtract(stage.cost_twist, held, out=self._d)
        # np.array_equal without its wrapper; NaN (invalidated) compares unequal: changed.
        mdl.cost_changed = not np.logical_and.reduce(np.equal(d, self._offset), axis=None)
        if mdl.cost_changed:
            self._offset[...] = d
            np.matmul(d, self.P, out=mdl.q_du)
            mdl.const = dt * float(np.einsum("ni,ni->", mdl.q_du, d))
            mdl.q_du *= -2.0 * dt
        return mdl

    def _discretize_with_residual(self, stage: StageData) -> None:
        """``A, B`` (:func:`~qpmpc.model.discretization.discretize_reference`) and ``c``
        (:func:`~qpmpc.model.stage.stage_residual`) at ``self.held`` (= ``stage.held``), fused: the
        same floating-point operations per entry, with the products the two share computed once
        (tested equal to the two functions)."""
        dt = self.dt
        a00, a01, a02, a10, a11, a12 = self._Av
        b00, b01, b10, b11 = self._Bv
        s1, c1, c2, s2 = stage.trig
        v, w = self._hv
        vdt = np.multiply(v, dt, out=self._vdt)
        phi = np.multiply(w, dt, out=self._phi)
        np.multiply(phi, c1, out=a00)
        np.subtract(1.0, a00, out=a00)  # cos(phi) = 1 - phi c1
        np.multiply(phi, s1, out=a01)  # sin(phi) = phi s1
        np.multiply(vdt, c1, out=a02)
        np.negative(a01, out=a10)
        a11[...] = a00
        np.multiply(vdt, s1, out=a12)
        np.multiply(-dt, s1, out=b00)
        nvdt2 = np.multiply(vdt, -dt, out=self._nvdt2)  # (-v dt) dt, exactly -(v dt dt)
        np.multiply(nvdt2, s2, out=b01)
        np.multiply(dt, c1, out=b10)
        np.multiply(nvdt2, c2, out=b11)
        # Residual: r = D_xy - (v dt s1, v dt c1) = D_xy - (a12, a02); c_xy = R(-phi) r.
        m0, m1, m2 = stage.motion[:, 0], stage.motion[:, 1], stage.motion[:, 2]
        r0 = m0 - a12
        r1 = m1 - a02
        o0, o1, o2 = self._cv
        np.multiply(a00, r0, out=o0)
        o0 += a01 * r1
        np.multiply(a00, r1, out=o1)
        o1 -= a01 * r0
        np.subtract(m2, phi, out=o2)

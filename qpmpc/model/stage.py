"""Stage data of the horizon: how the reference moves over each stage, and which twist stands in
for that motion in the linear model (design.md §3).

For a reference window ``ref (N+1, 5)`` sampled at ``t_k + i dt``:

* the *reference motion* of stage ``k`` is the relative pose ``D_k = r_k^-1 r_{k+1}`` in the
  frame of ``r_k`` (``(dx, dy, dtheta)``, heading wrapped): the exact error map of every
  controller moves the reference by ``D_k`` (:func:`qpmpc.model.models.error_map`), so predictions
  follow the reference's own motion whatever its twist does inside the stage;
* the *held twist* of stage ``k`` is the SE(2) logarithm of ``D_k`` divided by ``dt`` (forward
  and angular part; exact for a constant-twist stage), projected onto ``U``. It is the
  linearization point of the reference linearization and the offset of the QP's decision
  variable ``du = u - held``;
* the *residual* ``c_k`` is the exact error map at zero error with the held twist applied: zero
  for a constant-twist stage, otherwise the (second-order small) lateral motion that no unicycle
  twist reproduces, plus whatever the projection onto ``U`` removed. It enters the linear model as
  its affine term, so that the model is exact at zero deviation;
* the *cost twist* is the twist sampled at ``t_k`` (``ref[k, 3:5]``): the stage cost of every
  controller uses it in ``u_e``, exactly as the closed-loop metric does.
"""

from __future__ import annotations

import numpy as np

from .models import trig_factors
from .saturation import clip_into

_TWO_PI = 2.0 * np.pi


def reference_motion(ref: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Relative reference poses ``D (N, 3)`` [m, m, rad] of the stages of ``ref (N+1, 5)``.

    ``D_k = R(theta_k) (q_{k+1} - q_k)`` with the heading difference wrapped to ``(-pi, pi]``.
    """
    n = ref.shape[0] - 1
    if out is None:
        out = np.empty((n, 3))
    th = ref[:-1, 2]
    c, s = np.cos(th), np.sin(th)
    dx = ref[1:, 0] - ref[:-1, 0]
    dy = ref[1:, 1] - ref[:-1, 1]
    np.multiply(c, dx, out=out[:, 0])
    out[:, 0] += s * dy
    np.multiply(c, dy, out=out[:, 1])
    out[:, 1] -= s * dx
    d = np.subtract(ref[1:, 2], ref[:-1, 2], out=out[:, 2])
    # Wrap (a reference cannot turn by pi within one sample). np.mod is the identity on
    # [0, 2 pi) (bit for bit), and costs more than this check.
    d += np.pi
    if not (np.minimum.reduce(d) >= 0.0 and np.maximum.reduce(d) < _TWO_PI):
        np.mod(d, _TWO_PI, out=d)
    d -= np.pi
    return out


def log_twist(
    motion: np.ndarray,
    dt: float,
    out: np.ndarray | None = None,
    trig: tuple[np.ndarray, ...] | None = None,
) -> np.ndarray:
    """Forward and angular part ``(v, w) (N, 2)`` of the SE(2) logarithm of ``motion (N, 3)``
    divided by ``dt`` [s]: the constant twist ``(v, v_y, w)`` that moves by ``motion`` in ``dt``,
    without its lateral part ``v_y`` (zero when the motion is a unicycle arc). ``trig``:
    :func:`~qpmpc.model.models.trig_factors` of ``motion[:, 2]`` if the caller has them."""
    if out is None:
        out = np.empty((motion.shape[0], 2))
    phi = motion[:, 2]
    s1, c1 = (trig_factors(phi) if trig is None else trig)[:2]
    den = (s1 * s1 + c1 * c1) * dt
    np.multiply(s1, motion[:, 0], out=out[:, 0])
    out[:, 0] += c1 * motion[:, 1]
    out[:, 0] /= den
    np.multiply(phi, 1.0 / dt, out=out[:, 1])
    return out


def project_twists(twist: np.ndarray, v_max: float, w_max: float) -> bool:
    """Project twists ``(N, 2)`` onto ``U = {0 <= v <= v_max, |w| <= w_max}`` in place; returns
    whether an angular rate was clipped (then ``trig_factors`` of the motion no longer hold)."""
    v, w = twist[:, 0], twist[:, 1]
    clipped = bool(np.maximum.reduce(np.abs(w)) > w_max)
    if clipped:
        clip_into(w, -w_max, w_max, out=w)
    clip_into(v, 0.0, v_max, out=v)
    return clipped


def held_twists(
    motion: np.ndarray, dt: float, v_max: float, w_max: float, out: np.ndarray | None = None
) -> np.ndarray:
    """Held twists ``(N, 2)`` [m/s, rad/s]: :func:`log_twist` projected onto ``U``
    (:func:`project_twists`).

    The projection matters only for references at the edge of ``U`` whose curvature varies
    inside a stage; what it removes is carried by the residual (:func:`stage_residual`).
    """
    out = log_twist(motion, dt, out)
    project_twists(out, v_max, w_max)
    return out


def stage_residual(
    motion: np.ndarray,
    held: np.ndarray,
    dt: float,
    out: np.ndarray | None = None,
    trig: tuple[np.ndarray, ...] | None = None,
) -> np.ndarray:
    """Residual ``c (N, 3)``: the exact error map at zero error with the held twist applied.

    With ``phi = w dt`` and the robot's arc ``d = (v dt sin(phi)/phi, v dt (1 - cos phi)/phi)``:
    ``c_xy = R(-phi) (D_xy - d)``, ``c_theta = D_theta - phi``. ``trig``:
    :func:`~qpmpc.model.models.trig_factors` of ``phi`` if the caller has them.
    """
    if out is None:
        out = np.empty((motion.shape[0], 3))
    v, w = held[:, 0], held[:, 1]
    phi = w * dt
    s1, c1 = (trig_factors(phi) if trig is None else trig)[:2]
    r0 = motion[:, 0] - v * dt * s1
    r1 = motion[:, 1] - v * dt * c1
    cp, sp = 1.0 - phi * c1, phi * s1  # cos(phi), sin(phi) from the factors
    np.multiply(cp, r0, out=out[:, 0])
    out[:, 0] += sp * r1
    np.multiply(cp, r1, out=out[:, 1])
    out[:, 1] -= sp * r0
    np.subtract(motion[:, 2], phi, out=out[:, 2])
    return out


class StageData:
    """Preallocated stage data of one horizon ``N`` with sample time ``dt`` [s] (see the module
    docstring); held twists are projected onto ``U = {0 <= v <= v_max, |w| <= w_max}``.

    Attributes after :meth:`update`: ``motion (N, 3)``, ``held (N, 2)``, ``cost_twist (N, 2)``
    (the twist sampled at each stage start), ``offset (N, 2) = cost_twist - held``, ``trig``:
    :func:`~qpmpc.model.models.trig_factors` of ``held[:, 1] dt`` (of the motion's turn, which is
    the same angle unless clipped; shared by the discretization and the residual: one evaluation
    per step).
    """

    def __init__(self, N: int, dt: float, v_max: float, w_max: float) -> None:
        self.N, self.dt, self.v_max, self.w_max = N, float(dt), float(v_max), float(w_max)
        self.motion = np.empty((N, 3))
        self.held = np.empty((N, 2))
        self.cost_twist = np.empty((N, 2))
        self.offset = np.empty((N, 2))
        self.trig: tuple[np.ndarray, ...] = ()

    def update(self, ref: np.ndarray) -> StageData:
        """Fill every array from the reference window ``ref (N+1, 5)``: :func:`reference_motion`,
        then :func:`held_twists` (its two steps, so that the trig factors of the motion serve the
        logarithm and, unless an angular rate was clipped, the discretization)."""
        motion, held, dt = self.motion, self.held, self.dt
        reference_motion(ref, out=motion)
        trig = trig_factors(motion[:, 2])
        log_twist(motion, dt, out=held, trig=trig)
        if project_twists(held, self.v_max, self.w_max):
            trig = trig_factors(held[:, 1] * dt)
        self.trig = trig
        self.cost_twist[...] = ref[:-1, 3:5]
        np.subtract(self.cost_twist, held, out=self.offset)
        return self

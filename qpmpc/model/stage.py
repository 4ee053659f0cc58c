"""Stage data of the horizon: how the reference moves over each stage, and which twist stands in
for that motion in the linear model (docs/design.md §3).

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

# Each formula is written once, on columns (the ``*_into`` functions write into given column
# buffers): the public functions slice their arrays and call them; StageData and the reference
# linearization call them on column views made once (a view costs as much as a small ufunc).


def motion_into(ref_cols: tuple[np.ndarray, ...], out_cols: tuple[np.ndarray, ...]) -> None:
    """:func:`reference_motion` on columns: ``ref_cols = (theta_k, theta_k+1, x_k, x_k+1, y_k,
    y_k+1)`` (N,) each, written into ``out_cols = (dx, dy, dtheta)``."""
    th, th1, x0, x1, y0, y1 = ref_cols
    m0, m1, m2 = out_cols
    c, s = np.cos(th), np.sin(th)
    dx = x1 - x0
    dy = y1 - y0
    np.multiply(c, dx, out=m0)
    m0 += s * dy
    np.multiply(c, dy, out=m1)
    m1 -= s * dx
    np.subtract(th1, th, out=m2)
    # Wrap (a reference cannot turn by pi within one sample). np.mod is the identity on
    # [0, 2 pi) (bit for bit), and one call costs less than testing whether it is needed.
    m2 += np.pi
    np.mod(m2, _TWO_PI, out=m2)
    m2 -= np.pi


def ref_columns(ref: np.ndarray) -> tuple[np.ndarray, ...]:
    """The column views of ``ref (N+1, 5)`` that :func:`motion_into` reads."""
    return ref[:-1, 2], ref[1:, 2], ref[:-1, 0], ref[1:, 0], ref[:-1, 1], ref[1:, 1]


def reference_motion(ref: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Relative reference poses ``D (N, 3)`` [m, m, rad] of the stages of ``ref (N+1, 5)``.

    ``D_k = R(theta_k) (q_{k+1} - q_k)`` with the heading difference wrapped to ``(-pi, pi]``.
    """
    if out is None:
        out = np.empty((ref.shape[0] - 1, 3))
    motion_into(ref_columns(ref), (out[:, 0], out[:, 1], out[:, 2]))
    return out


def log_twist_into(
    motion_cols: tuple[np.ndarray, ...],
    dt: float,
    trig: tuple[np.ndarray, ...],
    out_cols: tuple[np.ndarray, np.ndarray],
) -> None:
    """:func:`log_twist` on columns ``(dx, dy, dtheta)`` into ``(v, w)``, with the trig factors
    of ``dtheta``."""
    m0, m1, phi = motion_cols
    v, w = out_cols
    s1, c1 = trig[0], trig[1]
    den = (s1 * s1 + c1 * c1) * dt
    np.multiply(s1, m0, out=v)
    v += c1 * m1
    v /= den
    np.multiply(phi, 1.0 / dt, out=w)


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
    cols = (motion[:, 0], motion[:, 1], motion[:, 2])
    log_twist_into(
        cols, dt, trig_factors(cols[2]) if trig is None else trig, (out[:, 0], out[:, 1])
    )
    return out


def project_twists(v: np.ndarray, w: np.ndarray, v_max: float, w_max: float) -> bool:
    """Project twists (columns ``v``, ``w`` (N,)) onto ``U = {0 <= v <= v_max, |w| <= w_max}``
    in place; returns whether an angular rate was clipped (then the trig factors of the motion
    are no longer those of ``w dt``)."""
    # A count of a comparison, not a max reduction (several times its cost on N floats); a NaN
    # compares false either way.
    clipped = bool(np.count_nonzero(np.abs(w) > w_max))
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
    project_twists(out[:, 0], out[:, 1], v_max, w_max)
    return out


def residual_into(
    motion_cols: tuple[np.ndarray, ...],
    phi: np.ndarray,
    rotation: tuple[np.ndarray, np.ndarray],
    arc: tuple[np.ndarray, np.ndarray],
    out_cols: tuple[np.ndarray, ...],
) -> None:
    """:func:`stage_residual` on columns: motion ``(dx, dy, dtheta)``, the held turn ``phi = w
    dt``, ``rotation = (cos phi, sin phi)`` and the robot's arc ``(v dt sin(phi)/phi, v dt (1 -
    cos phi)/phi)``, into ``(c_x, c_y, c_theta)``. The discretization computes the same
    rotation and arc (entries of ``A_d``), so the linearization passes them on."""
    m0, m1, m2 = motion_cols
    cp, sp = rotation
    o0, o1, o2 = out_cols
    r0 = m0 - arc[0]
    r1 = m1 - arc[1]
    np.multiply(cp, r0, out=o0)
    o0 += sp * r1
    np.multiply(cp, r1, out=o1)
    o1 -= sp * r0
    np.subtract(m2, phi, out=o2)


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
    vdt, phi = held[:, 0] * dt, held[:, 1] * dt
    s1, c1 = (trig_factors(phi) if trig is None else trig)[:2]
    cols = (motion[:, 0], motion[:, 1], motion[:, 2])
    rotation = (1.0 - phi * c1, phi * s1)  # cos(phi), sin(phi) from the factors
    residual_into(cols, phi, rotation, (vdt * s1, vdt * c1), (out[:, 0], out[:, 1], out[:, 2]))
    return out


class StageData:
    """Preallocated stage data of one horizon ``N`` with sample time ``dt`` [s] (see the module
    docstring); held twists are projected onto ``U = {0 <= v <= v_max, |w| <= w_max}``.

    Attributes after :meth:`update`: ``motion (N, 3)``, ``held (N, 2)``, ``cost_twist (N, 2)``
    (the twist sampled at each stage start), ``offset (N, 2) = cost_twist - held``, ``trig``:
    :func:`~qpmpc.model.models.trig_factors` of ``held[:, 1] dt`` (of the motion's turn, which is
    the same angle unless clipped; shared by the discretization and the residual: one evaluation
    per step); ``motion_cols``, ``held_cols``, ``cost_twist_cols``: column views of ``motion``,
    ``held`` and ``cost_twist``.
    """

    def __init__(self, N: int, dt: float, v_max: float, w_max: float) -> None:
        self.N, self.dt, self.v_max, self.w_max = N, float(dt), float(v_max), float(w_max)
        self.motion = np.empty((N, 3))
        self.held = np.empty((N, 2))
        self.cost_twist = np.empty((N, 2))
        self.offset = np.empty((N, 2))
        self.trig: tuple[np.ndarray, ...] = ()
        # Column views of the own buffers, made once.
        self.motion_cols = (self.motion[:, 0], self.motion[:, 1], self.motion[:, 2])
        self.held_cols = (self.held[:, 0], self.held[:, 1])
        self.cost_twist_cols = (self.cost_twist[:, 0], self.cost_twist[:, 1])
        self._ref: np.ndarray | None = None
        self._ref_cols: tuple[np.ndarray, ...] = ()
        self._ref_twist = np.empty((0, 2))

    def update(self, ref: np.ndarray) -> StageData:
        """Fill every array from the reference window ``ref (N+1, 5)``: :func:`reference_motion`,
        then :func:`held_twists` (its two steps, so that the trig factors of the motion serve the
        logarithm and, unless an angular rate was clipped, the discretization)."""
        if ref is not self._ref:  # views kept while the caller passes the same buffer
            self._ref, self._ref_cols, self._ref_twist = ref, ref_columns(ref), ref[:-1, 3:5]
        m, h, dt = self.motion_cols, self.held_cols, self.dt
        motion_into(self._ref_cols, m)
        trig = trig_factors(m[2])
        log_twist_into(m, dt, trig, h)
        if project_twists(h[0], h[1], self.v_max, self.w_max):
            trig = trig_factors(h[1] * dt)
        self.trig = trig
        self.cost_twist[...] = self._ref_twist
        np.subtract(self.cost_twist, self.held, out=self.offset)
        return self

"""The reference of a body point from the reference of the robot's centre (skid-steer robots).

A skid-steer robot turns about a point behind its centre: the body point ``P`` at body x
``offset`` < 0 moves like the unicycle (no lateral slip), while the centre ``B`` (the base
origin) at distance ``L = -offset`` ahead of it slides sideways at ``L w``. The controller tracks
``P``; the user's reference is the path of ``B``. :func:`tracked_point_reference` turns one into
the other *exactly*: ``B = P + L h(theta)`` with ``h = (cos, sin)``, so ``B' = R(theta) (v, L w)``
and a given centre velocity ``b'(t)`` is produced by

``v = b' . h(theta)``,  ``w = b' . h_perp(theta) / L``  (``theta' = w``: the heading lags the
path direction with time constant ``L / |b'|``).

Integrated from ``theta(t0) = theta_r(t0)``, this ``P`` reference is a unicycle trajectory whose
centre is the given one at every instant. Where that twist would leave ``U`` (a fast start after
a stop, a sharp corner: ``w = |b'| sin(delta) / L`` grows with the angle ``delta`` between path
and heading), the reference's clock is slowed (``tau' = lambda <= 1``) just enough to keep
``(v, w)`` inside ``U`` shrunk by ``margin``, so the centre stays on the path and is only late;
the clock then catches up (``lambda <= 1 + k_clock (t - tau)``, at most ``lambda_max``). Where the
path leaves backwards (more than 90 degrees from the heading: only a reversing robot could stay
on it) ``P`` turns in place towards it; a feedback ``k_pos (b(tau) - B)`` brings the centre back.

The result is a :class:`~qpmpc.model.references.SampledReference` on a fine grid (``step``),
with the virtual clock ``tau``, the centre ``base (M, 2)`` it implies and the offset kept.
"""

from __future__ import annotations

import math

import numpy as np

from ..core.errors import ConfigError
from ..core.validation import finite_number, positive
from .references import Reference, SampledReference

#: Integration step of the transformation [s] (RK4; also the stored sample spacing).
STEP = 0.005
#: Below this |offset| [m] the tracked point is the centre: no transformation.
MIN_OFFSET = 1e-6


class TrackedPointReference(SampledReference):
    """The reference of the tracked point (see the module docstring).

    Extra attributes: ``base_reference`` (the given one), ``offset`` [m] (body x of the
    tracked point, < 0), ``tau (M,)`` [s] (reference clock per sample, = ``t`` where no
    slowing was needed), ``base (M, 2)`` the centre implied by each sample, ``limits``
    ``(v_lim, w_lim)`` [m/s, rad/s].
    """

    def __init__(
        self,
        t: np.ndarray,
        samples: np.ndarray,
        tau: np.ndarray,
        base_reference: Reference,
        offset: float,
        limits: tuple[float, float],
        name: str,
    ) -> None:
        """``samples (M, 5)``: ``(x, y, theta, v, w)`` at ``t (M,)`` [s]; the rest as above."""
        x, y, th, v, w = (np.ascontiguousarray(samples[:, j]) for j in range(5))
        super().__init__(t, x, y, th, v, w, name=name)
        self.base_reference = base_reference
        self.offset = float(offset)
        self.tau = np.asarray(tau, dtype=float)
        self.limits = limits
        self.base = self.base_at(t)

    def base_at(self, t) -> np.ndarray:
        """Centre ``(K, 2)`` implied by this reference at times ``t (K,)``: ``P - offset h``."""
        s = self.at(np.asarray(t, dtype=float))
        return s[:, :2] - self.offset * np.stack([np.cos(s[:, 2]), np.sin(s[:, 2])], axis=-1)

    def lateness(self) -> float:
        """Largest ``t - tau`` [s]: how late the centre ever ran against the given timing."""
        return float(np.max(self._t - self.tau)) if self.tau.size else 0.0


def _clock_rate(av, cv, aw, cw, v_lim, w_lim, lam_t) -> float:
    """The clock rate ``lambda`` in ``[0, lam_t]``: the largest one with ``lambda av + cv <=
    v_lim`` and ``|lambda aw + cw| <= w_lim``; when there is none, the one nearest to ``|w| <=
    w_lim``. (``v >= 0`` is met by clipping ``v``: a path that needs ``v < 0`` is turned
    towards, not waited for.)"""
    lo, hi = 0.0, lam_t
    for a, c, lo_b, hi_b in ((av, cv, -math.inf, v_lim), (aw, cw, -w_lim, w_lim)):
        if abs(a) < 1e-12:
            if c < lo_b - 1e-12 or c > hi_b + 1e-12:
                lo, hi = 1.0, 0.0
            continue
        x1, x2 = (lo_b - c) / a, (hi_b - c) / a
        lo, hi = max(lo, min(x1, x2)), min(hi, max(x1, x2))
    if hi >= lo:
        return hi
    return min(max(-cw / aw, 0.0), lam_t) if abs(aw) >= 1e-12 else 0.0


class _Governor:
    """Right-hand side of the virtual robot ``(x, y, theta, tau)`` and its twist."""

    def __init__(self, base: Reference, t0, t1, L, v_lim, w_lim, k_pos, k_clock, lam_max):
        self.L, self.v_lim, self.w_lim = L, v_lim, w_lim
        self.k_pos, self.k_clock, self.lam_max = k_pos, k_clock, lam_max
        self.t0, self.hs = t0, 0.5 * STEP
        grid = t0 + self.hs * np.arange(int(math.ceil((t1 - t0) / self.hs)) + 3)
        s = base.at(grid)
        bd = s[:, 3:4] * np.stack([np.cos(s[:, 2]), np.sin(s[:, 2])], axis=-1)
        # columns: x, y, xdot, ydot, w_r (python floats: the loop is scalar)
        self.cols = np.column_stack([s[:, 0], s[:, 1], bd, s[:, 4]]).tolist()

    def _base(self, tau: float):
        u = (tau - self.t0) / self.hs
        i = min(max(int(u), 0), len(self.cols) - 2)
        f = u - i
        a, b = self.cols[i], self.cols[i + 1]
        return [a[j] + f * (b[j] - a[j]) for j in range(5)] if f else a

    def twist(self, t: float, z) -> tuple[float, float, float]:
        """``(v, w, lambda)`` of the virtual robot at time ``t`` in state ``z``."""
        x, y, th, tau = z
        bx, by, bdx, bdy, wr = self._base(tau)
        c, s = math.cos(th), math.sin(th)
        L = self.L
        ex, ey = bx - (x + L * c), by - (y + L * s)
        kx, ky = self.k_pos * ex, self.k_pos * ey
        av, aw = bdx * c + bdy * s, (-bdx * s + bdy * c) / L
        cv, cw = kx * c + ky * s, (-kx * s + ky * c) / L
        speed = math.hypot(bdx, bdy)
        if av < -1e-9 * max(speed, 1.0) and speed > 1e-9:
            # the path leaves backwards: turn in place towards it, the clock waits
            side = aw if abs(aw) > 1e-12 else (wr if wr != 0.0 else 1.0)
            return 0.0, math.copysign(self.w_lim, side), 0.0
        lam_t = min(max(1.0 + self.k_clock * (t - tau), 0.0), self.lam_max)
        lam = _clock_rate(av, cv, aw, cw, self.v_lim, self.w_lim, lam_t)
        v = min(max(lam * av + cv, 0.0), self.v_lim)
        w = min(max(lam * aw + cw, -self.w_lim), self.w_lim)
        return v, w, lam


def tracked_point_reference(
    base: Reference,
    offset: float,
    t0: float,
    t1: float,
    v_max: float,
    w_max: float,
    margin: float = 0.9,
    k_pos: float = 2.0,
    k_clock: float = 1.0,
    lam_max: float = 2.0,
) -> Reference:
    """The reference of the body point at body x ``offset`` [m] (< 0: behind the centre) whose
    centre follows ``base`` (a reference of the centre), sampled every :data:`STEP` s on
    ``[t0, t1]`` [s] (past ``t1`` the last twist is held). ``v_max``, ``w_max``: the bounds of
    ``U``; the twist stays in ``U`` shrunk by ``margin``. ``k_pos`` [1/s]: pull of the centre
    back to its path, ``k_clock`` [1/s]: catch-up of a late clock, ``lam_max``: fastest clock.
    Returns ``base`` itself when ``|offset|`` is below :data:`MIN_OFFSET`."""
    d = finite_number("offset [m]", offset)
    if abs(d) < MIN_OFFSET:
        return base
    if d > 0:
        raise ConfigError(
            f"the tracked point is {d:.3f} m ahead of the centre: its heading would diverge "
            "from the path (only a point behind the centre can carry the centre's path)"
        )
    t0, t1 = finite_number("t0 [s]", t0), finite_number("t1 [s]", t1)
    if not t1 > t0:
        raise ConfigError(f"the window must have t1 > t0, got [{t0:g}, {t1:g}] s")
    if not 0 < margin <= 1:
        raise ConfigError(f"margin must be in (0, 1], got {margin!r}")
    v_lim = margin * positive("v_max", v_max)
    w_lim = margin * positive("w_max", w_max)
    L = -d
    gov = _Governor(base, t0, t1, L, v_lim, w_lim, k_pos, k_clock, lam_max)
    n = int(math.ceil((t1 - t0) / STEP))
    t = t0 + STEP * np.arange(n + 1)
    x0, y0, th0 = base.at([t0])[0][:3]
    z = [x0 + d * math.cos(th0), y0 + d * math.sin(th0), th0, t0]
    out = np.empty((n + 1, 6))  # x, y, theta, v, w, tau
    h = STEP

    def rhs(ti, zi):
        v, w, lam = gov.twist(ti, zi)
        return (v * math.cos(zi[2]), v * math.sin(zi[2]), w, lam), v, w

    for k in range(n + 1):
        k1, v, w = rhs(t[k], z)
        out[k] = (z[0], z[1], z[2], v, w, z[3])
        if k == n:
            break
        k2 = rhs(t[k] + 0.5 * h, [z[i] + 0.5 * h * k1[i] for i in range(4)])[0]
        k3 = rhs(t[k] + 0.5 * h, [z[i] + 0.5 * h * k2[i] for i in range(4)])[0]
        k4 = rhs(t[k] + h, [z[i] + h * k3[i] for i in range(4)])[0]
        z = [z[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]) for i in range(4)]
    name = f"{getattr(base, 'name', 'reference')} (tracked point {d:+.3f} m)"
    return TrackedPointReference(t, out[:, :5], out[:, 5].copy(), base, d, (v_lim, w_lim), name)


__all__ = ["MIN_OFFSET", "STEP", "TrackedPointReference", "tracked_point_reference"]

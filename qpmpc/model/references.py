"""Reference trajectories: one vectorized interface returning ``(x_r, y_r, theta_r, v_r, w_r)``.

Every reference implements :meth:`Reference.at` (samples at arbitrary times) and inherits
:meth:`Reference.horizon` (samples at ``t_k + i*dt``, ``i = 0..N``). Units: metres, radians,
m/s, rad/s, seconds.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from ..core.errors import ReferenceDataError
from ..core.validation import finite_array, finite_number, number
from .models import arc_displacement, unicycle_step

CSV_COLUMNS = ("t", "x", "y", "theta", "v", "omega")


class Reference(ABC):
    """A reference trajectory of a unicycle: pose and twist as functions of time."""

    #: Human-readable name used in reports.
    name: str = "reference"

    @abstractmethod
    def at(self, t: ArrayLike) -> np.ndarray:
        """Reference samples at times ``t`` (shape ``(K,)``) as an array ``(K, 5)``."""

    def horizon(self, t_k: float, dt: float, N: int, out: np.ndarray | None = None) -> np.ndarray:
        """Samples at ``t_k + i*dt``, ``i = 0..N``: array ``(N+1, 5)`` (fills ``out`` if given)."""
        # The offsets ``dt * i`` are cached per (dt, N), stored with their key in one attribute
        # so that a concurrent call with another grid never sees a mismatched pair.
        grid = getattr(self, "_horizon_grid", None)
        if grid is None or grid[0] != dt or grid[1] != N:
            grid = (dt, N, dt * np.arange(N + 1))
            object.__setattr__(self, "_horizon_grid", grid)
        samples = self.at(grid[2] + t_k)
        if out is not None:
            out[...] = samples
            return out
        return samples

    def check_input_bounds(
        self, v_max: float, w_max: float, t_end: float | None = None, tol: float = 1e-9
    ) -> None:
        """Raise :class:`ReferenceDataError` if the reference twist leaves ``U`` anywhere.

        ``t_end`` bounds the check for references without a natural end (default: one period or
        the sampled span).
        """
        t, twist = self._twist_samples(t_end)
        v, w = twist[:, 0], twist[:, 1]
        bad = np.flatnonzero((v < -tol) | (v > v_max + tol) | (np.abs(w) > w_max + tol))
        if bad.size:
            i = bad[0]
            raise ReferenceDataError(
                f"{self.name}: {self._where(i, t[i])}: reference twist (v={v[i]:.6g} m/s, "
                f"omega={w[i]:.6g} rad/s) leaves the input set U (0 <= v <= {v_max:g}, "
                f"|w| <= {w_max:g}); "
                "the tracking problem is infeasible"
            )

    def _where(self, i: int, t: float) -> str:
        """Where sample ``i`` (at ``t`` [s]) of :meth:`_twist_samples` is, for error messages."""
        return f"t={t:.6g} s"

    def _twist_samples(self, t_end: float | None) -> tuple[np.ndarray, np.ndarray]:
        t = np.linspace(0.0, 60.0 if t_end is None else t_end, 6001)
        return t, self.at(t)[:, 3:5]

    def twist_samples(self, t_end: float | None = None) -> np.ndarray:
        """Twists ``(K, 2)`` covering the reference: one period, the sampled span, or the single
        twist of a constant-twist reference (``t_end`` bounds references with no natural end)."""
        return self._twist_samples(t_end)[1]


@dataclass(frozen=True)
class ConstantTwist(Reference):
    """Reference moving with constant ``(v, w)`` [m/s, rad/s] from ``start = (x, y, theta)`` at
    ``t = 0``: a line or a circle; ``name`` labels it in reports."""

    v: float
    w: float
    start: tuple[float, float, float] = (0.0, 0.0, 0.0)
    name: str = "constant-twist"

    def __post_init__(self) -> None:
        vals = (self.v, self.w, *self.start)
        if len(self.start) != 3 or not all(math.isfinite(float(x)) for x in vals):
            raise ReferenceDataError(
                f"constant-twist reference needs finite v, w and a start (x, y, theta); "
                f"got v={self.v!r}, w={self.w!r}, start={self.start!r}"
            )

    def at(self, t: ArrayLike) -> np.ndarray:
        t = np.asarray(t, dtype=float).reshape(-1)
        out = np.empty((t.size, 5))
        x0, y0, th0 = (float(x) for x in self.start)
        v, w = float(self.v), float(self.w)
        x, y, th = out[:, 0], out[:, 1], out[:, 2]
        np.multiply(t, w, out=th)
        th += th0
        if w == 0.0 or abs(w) * max(1.0, float(np.max(np.abs(t)))) < 1e-9:  # straight line
            np.multiply(t, v, out=x)
            np.multiply(x, math.sin(th0), out=y)
            x *= math.cos(th0)
            x += x0
            y += y0
        else:  # exact arc of radius v / w
            r = v / w
            np.sin(th, out=x)
            x -= math.sin(th0)
            x *= r
            x += x0
            np.cos(th, out=y)
            y -= math.cos(th0)
            y *= -r
            y += y0
        out[:, 3:] = (v, w)
        return out

    def _twist_samples(self, t_end: float | None) -> tuple[np.ndarray, np.ndarray]:
        return np.zeros(1), np.array([[self.v, self.w]])


@dataclass(frozen=True)
class Lemniscate(Reference):
    """Gerono lemniscate (figure-eight) ``x = a sin(phi)``, ``y = a sin(phi) cos(phi)``.

    ``phi = 2 pi t / period``; ``a`` is chosen so the peak speed (reached at the crossing) is
    ``peak_speed`` [m/s]. The curve starts at ``center`` heading 45 degrees (plus ``heading``);
    ``name`` labels it in reports.
    """

    period: float = 30.0
    peak_speed: float = 0.4
    center: tuple[float, float] = (0.0, 0.0)
    heading: float = 0.0
    name: str = "lemniscate"

    def __post_init__(self) -> None:
        for name, unit in (("period", "s"), ("peak_speed", "m/s")):
            raw = getattr(self, name)
            v = number(f"lemniscate {name}", raw, error=ReferenceDataError)
            if not (math.isfinite(v) and v > 0):
                raise ReferenceDataError(f"lemniscate {name} must be > 0 {unit}, got {raw!r}")
            object.__setattr__(self, name, v)
        center = finite_array("lemniscate center", self.center, (2,), error=ReferenceDataError)
        object.__setattr__(self, "center", (float(center[0]), float(center[1])))
        heading = finite_number("lemniscate heading", self.heading, error=ReferenceDataError)
        object.__setattr__(self, "heading", heading)

    @property
    def amplitude(self) -> float:
        """Half-width ``a`` [m]; speed ``a Om sqrt(cos^2 phi + cos^2 2phi)``, peak at phi = 0."""
        return self.peak_speed / (math.sqrt(2.0) * 2.0 * math.pi / self.period)

    def at(self, t: ArrayLike) -> np.ndarray:
        # One vectorized pass over (phi, 2 phi); the closed forms below are the textbook ones
        # (x = a sin phi, y = a sin(2 phi)/2, tangent angle, speed, curvature times speed)
        # rearranged to need few temporaries.
        t = np.asarray(t, dtype=float).reshape(-1)
        om = 2.0 * math.pi / self.period
        a = self.amplitude
        ang = np.multiply.outer(t, (om, 2.0 * om))  # (K, 2): phi, 2 phi
        sn = np.sin(ang)
        cs = np.cos(ang, out=ang)
        c1, c2 = cs[:, 0], cs[:, 1]
        out = np.empty((t.size, 5))
        th, v, w = out[:, 2], out[:, 3], out[:, 4]
        # Over a period the tangent angle sweeps [-5pi/4, pi/4] continuously (the first lobe turns
        # clockwise, the second back), so it is taken in (-3pi/2, pi/2]: atan2 of the tangent
        # turned by +pi/2, minus pi/2.
        np.arctan2(c1, -c2, out=th)
        th -= 0.5 * math.pi
        np.hypot(c1, c2, out=v)  # speed / (a om)
        # w = (x' y'' - y' x'') / speed^2 = om (c2 s1 - 2 c1 s2) / (c1^2 + c2^2)
        #   = -om s1 (c2 + 2) / (c1^2 + c2^2)   (s2 = 2 s1 c1, c2 = 2 c1^2 - 1)
        np.add(c2, 2.0, out=w)
        w *= sn[:, 0]
        w /= v
        w /= v
        w *= -om
        v *= a * om
        if self.heading == 0.0:
            np.multiply(sn, (a, 0.5 * a), out=out[:, :2])
        else:
            sn *= (a, 0.5 * a)
            c, s = math.cos(self.heading), math.sin(self.heading)
            np.matmul(sn, ((c, s), (-s, c)), out=out[:, :2])
            th += self.heading
        if self.center[0] != 0.0 or self.center[1] != 0.0:
            out[:, :2] += self.center
        return out

    def _twist_samples(self, t_end: float | None) -> tuple[np.ndarray, np.ndarray]:
        t = np.linspace(0.0, self.period, 4001)
        return t, self.at(t)[:, 3:5]


class SampledReference(Reference):
    """A reference given by samples ``(t, x, y, theta, v, omega)``: linear interpolation.

    Columns are 1-D arrays of one length; ``name`` labels the reference in reports and errors,
    ``row_offset`` is added to sample indices in error messages (the CSV line of sample 0).

    ``theta`` is unwrapped before interpolation. Before the first sample the first sample is
    held; past the last one the robot-frame twist is held and the pose follows its exact arc.
    """

    #: File line of each sample when read by :meth:`from_csv` (else ``None``).
    _csv_lines: np.ndarray | None = None

    def __init__(
        self,
        t: np.ndarray,
        x: np.ndarray,
        y: np.ndarray,
        theta: np.ndarray,
        v: np.ndarray,
        omega: np.ndarray,
        name: str = "sampled",
        row_offset: int = 0,
    ) -> None:
        cols = {"t": t, "x": x, "y": y, "theta": theta, "v": v, "omega": omega}
        arrs = {}
        n = None
        for key, val in cols.items():
            try:
                a = np.asarray(val, dtype=float)
            except (TypeError, ValueError) as exc:
                raise ReferenceDataError(f"{name}: column {key!r} is not numeric: {exc}") from None
            if a.ndim != 1:
                raise ReferenceDataError(f"{name}: column {key!r} must be 1-D, got shape {a.shape}")
            if n is None:
                n = a.size
            elif a.size != n:
                raise ReferenceDataError(
                    f"{name}: column {key!r} has {a.size} samples, expected {n} like 't'"
                )
            bad = np.flatnonzero(~np.isfinite(a))
            if bad.size:
                raise ReferenceDataError(
                    f"{name}: row {bad[0] + row_offset}: {key} is not finite ({a[bad[0]]!r})"
                )
            arrs[key] = a
        if not n:
            raise ReferenceDataError(f"{name}: a sampled reference needs at least one sample")
        dec = np.flatnonzero(np.diff(arrs["t"]) < 0)
        if dec.size:
            i = dec[0] + 1
            raise ReferenceDataError(
                f"{name}: row {i + row_offset}: t decreases "
                f"({arrs['t'][i - 1]!r} -> {arrs['t'][i]!r}); t must be non-decreasing"
            )
        self.name = name
        self._t = arrs["t"]
        self._data = np.stack(
            [arrs["x"], arrs["y"], np.unwrap(arrs["theta"]), arrs["v"], arrs["omega"]], axis=-1
        )
        self._row_offset = row_offset

    @property
    def t_start(self) -> float:
        return float(self._t[0])

    @property
    def t_end(self) -> float:
        return float(self._t[-1])

    @classmethod
    def from_twists(
        cls,
        t: np.ndarray,
        v: np.ndarray,
        omega: np.ndarray,
        start: tuple[float, float, float] = (0.0, 0.0, 0.0),
        name: str = "twist-profile",
    ) -> SampledReference:
        """The reference a unicycle drives with the twist profile ``v (K,)``, ``omega (K,)``
        [m/s, rad/s] at times ``t (K,)`` [s] from ``start``: each interval is the exact arc of
        its mean end twist, so the poses are consistent with the twists."""
        t = np.asarray(t, dtype=float)
        v = np.asarray(v, dtype=float)
        omega = np.asarray(omega, dtype=float)
        if not (t.ndim == v.ndim == omega.ndim == 1 and t.size == v.size == omega.size > 1):
            raise ReferenceDataError(
                f"{name}: t, v, omega must be 1-D of one length >= 2, got shapes "
                f"{t.shape}, {v.shape}, {omega.shape}"
            )
        h = np.diff(t)
        if np.any(h < 0) or not np.all(np.isfinite(h)):
            raise ReferenceDataError(f"{name}: t must be finite and non-decreasing")
        vm, wm = 0.5 * (v[:-1] + v[1:]), 0.5 * (omega[:-1] + omega[1:])
        d = arc_displacement(vm * h, wm * h, 1.0)  # body-frame arc of each interval
        theta = start[2] + np.concatenate([[0.0], np.cumsum(d[:, 2])])
        c, s = np.cos(theta[:-1]), np.sin(theta[:-1])
        x = start[0] + np.concatenate([[0.0], np.cumsum(c * d[:, 0] - s * d[:, 1])])
        y = start[1] + np.concatenate([[0.0], np.cumsum(s * d[:, 0] + c * d[:, 1])])
        return cls(t, x, y, theta, v, omega, name=name)

    def to_csv(self, path: str | Path) -> Path:
        """Write the samples as a CSV with header ``t,x,y,theta,v,omega`` (readable by
        :meth:`from_csv`)."""
        from ..core.io_utils import atomic_save

        rows = np.column_stack([self._t, self._data])
        return atomic_save(
            path,
            lambda tmp: np.savetxt(
                tmp, rows, delimiter=",", header=",".join(CSV_COLUMNS), comments="", fmt="%.12g"
            ),
        )

    @classmethod
    def from_csv(cls, path: str | Path, strict: bool = False) -> SampledReference:
        """Read a CSV with header ``t,x,y,theta,v,omega`` (extra columns ignored; UTF-8 with or
        without a byte-order mark; blank lines skipped; ``t`` strictly increasing). Errors name
        the file line (see :mod:`qpmpc.model.reference_csv`); poses that do not follow the
        ``v``, ``omega`` columns warn (``ReferenceDataWarning``), or raise with ``strict``."""
        from .reference_csv import parse_reference_csv

        data, lines = parse_reference_csv(path, strict=strict)
        t, x, y, theta, v, omega = data.T
        ref = cls(t, x, y, theta, v, omega, name=str(path), row_offset=2)
        ref._csv_lines = lines
        return ref

    def _row_number(self, i: int) -> int:
        """The CSV file line of sample ``i`` (``i + row_offset`` when not read from a file)."""
        lines = self._csv_lines
        return int(lines[i]) if lines is not None else int(i + self._row_offset)

    def at(self, t: ArrayLike) -> np.ndarray:
        # np.interp per column (one C pass each, on contiguous copies of the columns made once)
        # measured faster at horizon sizes than index arithmetic with a gather on the uniform
        # grid; past the end the arc of the held twist, as unicycle_step computes it.
        t = np.asarray(t, dtype=float).reshape(-1)
        ts = self._t
        cols = self.__dict__.get("_columns")
        if cols is None:
            cols = self._columns = tuple(np.ascontiguousarray(c) for c in self._data.T)
        out = np.empty((t.size, 5))
        for j in range(5):  # the five columns, not the horizon
            out[:, j] = np.interp(t, ts, cols[j])
        if t.size and not t.max() <= ts[-1]:  # some t past the end (or NaN)
            past = t > ts[-1]
            last = self._data[-1]
            tau = t[past] - ts[-1]
            d = arc_displacement(last[3] * tau, last[4] * tau, 1.0)
            c, s = math.cos(last[2]), math.sin(last[2])
            out[past, 0] = last[0] + c * d[:, 0] - s * d[:, 1]
            out[past, 1] = last[1] + s * d[:, 0] + c * d[:, 1]
            out[past, 2] = last[2] + d[:, 2]
            out[past, 3:] = last[3:]
        return out

    def _twist_samples(self, t_end: float | None) -> tuple[np.ndarray, np.ndarray]:
        return self._t, self._data[:, 3:5]

    def _where(self, i: int, t: float) -> str:
        return f"row {self._row_number(i)}"


class PiecewiseTwist(Reference):
    """Segments of constant twist (straight lines and circular arcs) driven one after another.

    ``durations (M,)`` [s] > 0, twists ``v (M,)`` [m/s], ``w (M,)`` [rad/s], from ``start =
    (x, y, theta)`` at ``t = 0``. Poses are the exact arcs; before ``t = 0`` the first twist and
    past the end the last twist are extended. The twist at a switching instant is the new one;
    ``name`` labels the reference in reports.
    """

    def __init__(
        self,
        durations,
        v,
        w,
        start: tuple[float, float, float] = (0.0, 0.0, 0.0),
        name: str = "piecewise-twist",
    ) -> None:
        d, vv, ww = (np.atleast_1d(np.asarray(a, dtype=float)) for a in (durations, v, w))
        st = np.asarray(start, dtype=float)
        if not (d.ndim == vv.ndim == ww.ndim == 1 and d.size == vv.size == ww.size > 0):
            raise ReferenceDataError(
                f"{name}: durations, v, w must be 1-D of one length >= 1, got shapes "
                f"{d.shape}, {vv.shape}, {ww.shape}"
            )
        if st.shape != (3,) or not all(np.all(np.isfinite(a)) for a in (d, vv, ww, st)):
            raise ReferenceDataError(f"{name}: durations, twists and start must be finite")
        if np.any(d <= 0):
            raise ReferenceDataError(f"{name}: every duration must be > 0 s")
        self.name = name
        self.v, self.w = vv, ww
        self.t_switch = np.concatenate([[0.0], np.cumsum(d)])  # segment k: [t_k, t_k+1)
        poses = [st]
        for k in range(d.size):  # one-off construction
            poses.append(unicycle_step(poses[-1], np.array([vv[k], ww[k]]), float(d[k])))
        self._start_poses = np.array(poses[:-1])

    @property
    def t_end(self) -> float:
        return float(self.t_switch[-1])

    def at(self, t: ArrayLike) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        k = np.clip(np.searchsorted(self.t_switch, t, side="right") - 1, 0, self.v.size - 1)
        tau = t - self.t_switch[k]
        out = np.empty((t.size, 5))
        u = np.stack([self.v[k], self.w[k]], axis=-1)
        out[:, :3] = unicycle_step(self._start_poses[k], u * tau[:, None], 1.0)
        out[:, 3] = self.v[k]
        out[:, 4] = self.w[k]
        return out

    def _twist_samples(self, t_end: float | None) -> tuple[np.ndarray, np.ndarray]:
        return self.t_switch[:-1], np.stack([self.v, self.w], axis=-1)

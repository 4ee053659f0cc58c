"""Reference trajectories: one vectorized interface returning ``(x_r, y_r, theta_r, v_r, w_r)``.

Every reference implements :meth:`Reference.at` (samples at arbitrary times) and inherits
:meth:`Reference.horizon` (samples at ``t_k + i*dt``, ``i = 0..N``). Units: metres, radians,
m/s, rad/s, seconds.
"""

from __future__ import annotations

import csv
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import ReferenceDataError
from .models import arc_displacement, unicycle_step

CSV_COLUMNS = ("t", "x", "y", "theta", "v", "omega")


def held_twists(samples: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Twist ``(v, w)`` held over each sample interval, ``(N, 2)``, from samples ``(N+1, 5)``.

    The mean of the twists at the interval's ends: the arc it drives reproduces the reference
    motion over the interval to second order (on ``figure8`` with dt = 0.1 s the one-step pose
    error is 6e-6 m against 4e-4 m for the twist at the interval's start). For a constant
    twist it is that twist exactly.
    """
    a, b = samples[:-1, 3:5], samples[1:, 3:5]
    out = np.add(a, b, out=out)
    out *= 0.5
    return out


class Reference(ABC):
    """A reference trajectory of a unicycle: pose and twist as functions of time."""

    #: Human-readable name used in reports.
    name: str = "reference"

    @abstractmethod
    def at(self, t: np.ndarray) -> np.ndarray:
        """Reference samples at times ``t`` (shape ``(K,)``) as an array ``(K, 5)``."""

    def horizon(self, t_k: float, dt: float, N: int, out: np.ndarray | None = None) -> np.ndarray:
        """Samples at ``t_k + i*dt``, ``i = 0..N``: array ``(N+1, 5)`` (fills ``out`` if given)."""
        key = (dt, N)
        if getattr(self, "_offsets_key", None) != key:  # cache the grid, not on the hot path
            object.__setattr__(self, "_offsets", dt * np.arange(N + 1))
            object.__setattr__(self, "_offsets_key", key)
        samples = self.at(t_k + self._offsets)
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
                f"{self.name}: reference leaves the input set U at t={t[i]:.6g} s "
                f"(v_r={v[i]:.6g} m/s, w_r={w[i]:.6g} rad/s; U is 0 <= v <= {v_max:g}, "
                f"|w| <= {w_max:g}); the tracking problem is infeasible"
            )

    def _twist_samples(self, t_end: float | None) -> tuple[np.ndarray, np.ndarray]:
        t = np.linspace(0.0, 60.0 if t_end is None else t_end, 6001)
        return t, self.at(t)[:, 3:5]

    def twist_samples(self, t_end: float | None = None) -> np.ndarray:
        """Twists ``(K, 2)`` covering the reference: one period, the sampled span, or the single
        twist of a constant-twist reference (``t_end`` bounds references with no natural end)."""
        return self._twist_samples(t_end)[1]


@dataclass(frozen=True)
class ConstantTwist(Reference):
    """Reference moving with constant ``(v, w)`` from ``start = (x, y, theta)``: line or circle."""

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

    def at(self, t: np.ndarray) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        out = np.empty((t.size, 5))
        x0, y0, th0 = (float(x) for x in self.start)
        th = th0 + self.w * t
        out[:, 2] = th
        if abs(self.w) * max(1.0, float(np.max(np.abs(t)))) < 1e-9:  # straight line
            out[:, 0] = x0 + self.v * t * math.cos(th0)
            out[:, 1] = y0 + self.v * t * math.sin(th0)
        else:  # exact arc of radius v / w
            r = self.v / self.w
            out[:, 0] = x0 + r * (np.sin(th) - math.sin(th0))
            out[:, 1] = y0 - r * (np.cos(th) - math.cos(th0))
        out[:, 3] = self.v
        out[:, 4] = self.w
        return out

    def _twist_samples(self, t_end: float | None) -> tuple[np.ndarray, np.ndarray]:
        return np.zeros(1), np.array([[self.v, self.w]])


@dataclass(frozen=True)
class Lemniscate(Reference):
    """Gerono lemniscate (figure-eight) ``x = a sin(phi)``, ``y = a sin(phi) cos(phi)``.

    ``phi = 2 pi t / period``; ``a`` is chosen so the peak speed (reached at the crossing) is
    ``peak_speed`` [m/s]. The curve starts at ``center`` heading 45 degrees (plus ``heading``).
    """

    period: float = 30.0
    peak_speed: float = 0.4
    center: tuple[float, float] = (0.0, 0.0)
    heading: float = 0.0
    name: str = "lemniscate"

    def __post_init__(self) -> None:
        if not (math.isfinite(self.period) and self.period > 0):
            raise ReferenceDataError(f"lemniscate period must be > 0 s, got {self.period!r}")
        if not (math.isfinite(self.peak_speed) and self.peak_speed > 0):
            raise ReferenceDataError(
                f"lemniscate peak_speed must be > 0 m/s, got {self.peak_speed!r}"
            )

    @property
    def amplitude(self) -> float:
        """Half-width ``a`` [m]; speed ``a Om sqrt(cos^2 phi + cos^2 2phi)``, peak at phi = 0."""
        return self.peak_speed / (math.sqrt(2.0) * 2.0 * math.pi / self.period)

    def at(self, t: np.ndarray) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        a, om = self.amplitude, 2.0 * math.pi / self.period
        phi = om * t
        dx = a * om * np.cos(phi)
        dy = a * om * np.cos(2 * phi)
        ddx = -a * om**2 * np.sin(phi)
        ddy = -2 * a * om**2 * np.sin(2 * phi)
        speed2 = dx * dx + dy * dy
        x = a * np.sin(phi)
        y = 0.5 * a * np.sin(2 * phi)
        # Over a period the tangent angle sweeps [-5pi/4, pi/4] continuously (the first lobe turns
        # clockwise, the second back), so mapping atan2 into (-3pi/2, pi/2] makes it continuous.
        theta = np.arctan2(dy, dx)
        theta = np.where(theta > 0.5 * np.pi, theta - 2.0 * np.pi, theta)
        c, s = math.cos(self.heading), math.sin(self.heading)
        out = np.empty((t.size, 5))
        out[:, 0] = self.center[0] + c * x - s * y
        out[:, 1] = self.center[1] + s * x + c * y
        out[:, 2] = theta + self.heading
        out[:, 3] = np.sqrt(speed2)
        out[:, 4] = (dx * ddy - dy * ddx) / speed2
        return out

    def _twist_samples(self, t_end: float | None) -> tuple[np.ndarray, np.ndarray]:
        t = np.linspace(0.0, self.period, 4001)
        return t, self.at(t)[:, 3:5]


class SampledReference(Reference):
    """A reference given by samples ``(t, x, y, theta, v, omega)``: linear interpolation.

    ``theta`` is unwrapped before interpolation. Before the first sample the first sample is
    held; past the last one the robot-frame twist is held and the pose follows its exact arc.
    """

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
        its mean end twist (:func:`held_twists`), so the poses are consistent with the twists."""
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
        path = Path(path)
        rows = np.column_stack([self._t, self._data])
        np.savetxt(
            path, rows, delimiter=",", header=",".join(CSV_COLUMNS), comments="", fmt="%.12g"
        )
        return path

    @classmethod
    def from_csv(cls, path: str | Path) -> SampledReference:
        """Read a CSV with header ``t,x,y,theta,v,omega`` (extra columns ignored)."""
        path = Path(path)
        try:
            with path.open(newline="") as fh:
                rows = list(csv.reader(fh))
        except OSError as exc:
            raise ReferenceDataError(f"{path}: cannot read reference CSV: {exc.strerror}") from None
        except UnicodeDecodeError:
            raise ReferenceDataError(f"{path}: not a text CSV file") from None
        rows = [r for r in rows if any(cell.strip() for cell in r)]
        if not rows:
            raise ReferenceDataError(f"{path}: empty file; expected header {','.join(CSV_COLUMNS)}")
        header = [h.strip() for h in rows[0]]
        missing = [c for c in CSV_COLUMNS if c not in header]
        if missing:
            raise ReferenceDataError(
                f"{path}: missing column(s) {', '.join(missing)}; header must contain "
                f"{','.join(CSV_COLUMNS)} (got {','.join(header)})"
            )
        idx = [header.index(c) for c in CSV_COLUMNS]
        body = rows[1:]
        if not body:
            raise ReferenceDataError(f"{path}: no data rows after the header")
        data = np.empty((len(body), 6))
        for r, row in enumerate(body):
            line = r + 2  # 1-based file line, header is line 1
            if len(row) < len(header):
                raise ReferenceDataError(
                    f"{path}: row {line}: {len(row)} fields, expected {len(header)}"
                )
            for j, col in enumerate(idx):
                cell = row[col].strip()
                try:
                    val = float(cell)
                except ValueError:
                    raise ReferenceDataError(
                        f"{path}: row {line}: {CSV_COLUMNS[j]}={cell!r} is not a number"
                    ) from None
                if not math.isfinite(val):
                    raise ReferenceDataError(
                        f"{path}: row {line}: {CSV_COLUMNS[j]}={cell!r} is not finite"
                    )
                data[r, j] = val
        return cls(*data.T, name=str(path), row_offset=2)

    def at(self, t: np.ndarray) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        out = np.empty((t.size, 5))
        ts = self._t
        for j in range(5):
            out[:, j] = np.interp(t, ts, self._data[:, j])
        past = t > ts[-1]
        if np.any(past):
            last = self._data[-1]
            tau = t[past] - ts[-1]
            out[past, :3] = unicycle_step(
                np.broadcast_to(last[:3], (tau.size, 3)),
                np.stack([last[3] * tau, last[4] * tau], axis=-1),
                1.0,
            )
            out[past, 3:] = last[3:]
        return out

    def _twist_samples(self, t_end: float | None) -> tuple[np.ndarray, np.ndarray]:
        return self._t, self._data[:, 3:5]

    def check_input_bounds(
        self, v_max: float, w_max: float, t_end: float | None = None, tol: float = 1e-9
    ) -> None:
        v, w = self._data[:, 3], self._data[:, 4]
        bad = np.flatnonzero((v < -tol) | (v > v_max + tol) | (np.abs(w) > w_max + tol))
        if bad.size:
            i = bad[0]
            raise ReferenceDataError(
                f"{self.name}: row {i + self._row_offset}: reference twist (v={v[i]:.6g} m/s, "
                f"omega={w[i]:.6g} rad/s) leaves U (0 <= v <= {v_max:g}, |w| <= {w_max:g})"
            )

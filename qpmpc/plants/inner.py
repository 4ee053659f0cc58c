"""Inner (velocity) controllers: wheel torques that make ``sigma = (v, w)`` follow a command.

Both laws are computed torque on a *nominal* model ``(Mhat, Chat)`` that is deliberately
different from the plant (design.md §6: 0.8 m, 1.2 I, no COM offset, no friction), with the
plant's geometry ``(b, r)`` assumed known. With ``e = sigma - sigma_c``:

* :class:`SlidingModeInner` (integral sliding mode, boundary layer ``phi``; the default):
  ``s = e + Lambda int(e)``,
  ``Bbar tau = Mhat (sigma_c' - Lambda e) + Chat sigma - K_D s - K_S sat(s / phi)``.
* :class:`ComputedTorquePD` (baseline): PD on the integrated velocity error (the configuration-
  level error of arc length and heading), ``Bbar tau = Mhat sigma_c' + Chat sigma - K_d e - K_p
  int(e)``. Its default gains are the linear part of the sliding-mode law
  (``K_d = Mhat Lambda + K_D``, ``K_p = K_D Lambda``), so the comparison isolates the switching
  term.

Torques are clipped to ``+-tau_max`` per wheel; the integral is frozen while a wheel saturates
(clamping anti-windup) and it integrates the error's deviation from the *nominal response*
``e_n``, the error the law itself would leave on its nominal model without an integral (after
a command step ``Delta`` the error jumps by ``-Delta`` and decays; :meth:`_InnerBase._nominal`).
With the model exact and no disturbance, a command step from rest winds no integral up, so the
body speed does not overshoot the command to pay it back (before: 0.60 m/s for a 0.5 m/s step);
what a disturbance or a model error adds to the error is integrated away as before, and in steady
tracking ``e_n`` is ~0. The laws run at the inner rate of
:class:`~qpmpc.plants.cascade.DynamicPlant` and take their step ``h``
[s] from it. Scalar code: one call per inner step.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..core.errors import ConfigError
from .dynamics import RobotParameters, _pair, _positive


@dataclass(frozen=True)
class NominalModel:
    """The model the inner law believes in: ``Mhat = diag(m_v, m_w)`` [kg, kg m^2],
    ``Chat = [[0, -c w], [c w, 0]]`` with ``c = m_r d`` [kg m], and the geometry ``b, r`` [m]."""

    m_v: float
    m_w: float
    c: float
    b: float
    r: float

    @classmethod
    def from_parameters(
        cls,
        params: RobotParameters,
        mass_scale: float = 0.8,
        inertia_scale: float = 1.2,
        include_offset: bool = False,
    ) -> NominalModel:
        """Nominal model from the true parameters with scaled ``Mbar`` entries (design.md §6's
        default: ``0.8 m``, ``1.2 I``, ``d = 0`` so ``Chat = 0``; friction is never modelled)."""
        M = params.mass_matrix()
        ms = _positive("mass_scale", mass_scale)
        js = _positive("inertia_scale", inertia_scale)
        c = params.m_r * params.d if include_offset else 0.0
        return cls(ms * M[0, 0], js * M[1, 1], c, params.b, params.r)

    def __post_init__(self) -> None:
        for name in ("m_v", "m_w", "b", "r"):
            object.__setattr__(self, name, _positive(name, getattr(self, name)))
        object.__setattr__(self, "c", float(self.c))


class _InnerBase:
    """Common part: nominal model, torque limit, integral state, nominal response, wheel
    mapping."""

    name = "inner"

    def __init__(self, nominal: NominalModel, tau_max: float = 1.5) -> None:
        if not isinstance(nominal, NominalModel):
            raise ConfigError(f"nominal must be a NominalModel, got {type(nominal).__name__}")
        self.nominal = nominal
        self.tau_max = _positive("tau_max", tau_max)
        self._half_r = 0.5 * nominal.r
        self._inv_b = 1.0 / nominal.b
        self.reset()

    def reset(self) -> None:
        """Zero the integral; the nominal response restarts from the first error (a new run)."""
        self.int_v = 0.0
        self.int_w = 0.0
        self._en = [0.0, 0.0]
        self._cmd: tuple[float, float] | None = None

    def _track(self, vc, wc, dvc, dwc, ev, ew, h) -> None:
        """Before the torques: the nominal error jumps with the part of a command step that the
        command derivative ``(dvc, dwc)`` did not announce (``e = sigma - sigma_c`` jumps by
        minus it; a step of a held command is all unannounced); the first call starts it at
        the error."""
        en = self._en
        if self._cmd is None:
            en[0], en[1] = ev, ew
        else:
            en[0] -= vc - self._cmd[0] - h * dvc
            en[1] -= wc - self._cmd[1] - h * dwc
        self._cmd = (vc, wc)

    def _nominal(self, i: int, e: float, h: float) -> float:
        """The nominal error of channel ``i`` after ``h`` [s] from ``e`` (the law's own closed
        loop on its nominal model, without the integral)."""
        raise NotImplementedError

    def _wheels(self, fv: float, fw: float, ev: float, ew: float, h: float) -> tuple[float, float]:
        """``tau = Bbar^-1 (fv, fw)`` clipped to ``+-tau_max``; each channel's integral advances
        by ``h (e - e_n)`` while no wheel saturates (clamping anti-windup; while one does, the
        nominal response restarts from the error), then the nominal response advances."""
        tR = self._half_r * (fv + fw * self._inv_b)
        tL = self._half_r * (fv - fw * self._inv_b)
        lim = self.tau_max
        sat = False
        if tR > lim or tR < -lim:
            tR = lim if tR > 0 else -lim
            sat = True
        if tL > lim or tL < -lim:
            tL = lim if tL > 0 else -lim
            sat = True
        en = self._en
        if sat:
            en[0], en[1] = ev, ew
        else:
            self.int_v += h * (ev - en[0])
            self.int_w += h * (ew - en[1])
        en[0] = self._nominal(0, en[0], h)
        en[1] = self._nominal(1, en[1], h)
        return tR, tL

    def torque(
        self, v: float, w: float, vc: float, wc: float, dvc: float, dwc: float, h: float
    ) -> tuple[float, float]:
        """Wheel torques ``(tau_R, tau_L)`` [N m] for measured ``(v, w)``, command ``(vc, wc)``
        and its derivative ``(dvc, dwc)``; advances the integral by ``h`` [s]."""
        raise NotImplementedError

    def describe(self) -> dict:
        raise NotImplementedError


class SlidingModeInner(_InnerBase):
    """Computed torque + integral sliding mode with a boundary layer (design.md §6).

    Parameters
    ----------
    nominal : NominalModel
        The (imperfect) model used for computed torque.
    Lambda : (2,) float
        Sliding-surface slopes [1/s].
    K_D : (2,) float
        Linear gains on ``s`` [N s/m, N m s/rad].
    K_S : (2,) float
        Switching gains [N, N m]; must exceed the lumped unmodelled forces (disturbance,
        friction, model error times acceleration) for sliding. Default ``(6, 1.5)``, above
        design.md §6's ``(4, 1)``: with the default friction and the ``(2, 0.5)`` disturbance
        the v-channel bound at 0.5 m/s is 2 + 0.8 + 0.8 = 3.6 N (disturbance, Coulomb,
        viscous) plus ``0.2 m |v'|``, too close to 4.
    phi : float
        Boundary-layer width on ``s`` (same units as ``sigma``).
    tau_max : float
        Torque limit per wheel [N m].
    """

    name = "smc"

    def __init__(
        self,
        nominal: NominalModel,
        Lambda=(2.0, 2.0),
        K_D=(20.0, 2.0),
        K_S=(6.0, 1.5),
        phi: float = 0.01,
        tau_max: float = 1.5,
    ) -> None:
        self.lam = _pair("Lambda", Lambda)
        self.kd = _pair("K_D", K_D)
        self.ks = _pair("K_S", K_S)
        if min(self.lam + self.kd + self.ks) < 0:
            raise ConfigError("Lambda, K_D and K_S must be >= 0")
        self.phi = _positive("phi", phi)
        super().__init__(nominal, tau_max)

    def _nominal(self, i, e, h):
        # M e' = -M Lambda e - K_D e - K_S sat(e / phi), semi-implicit (stable for any h)
        m = self.nominal.m_v if i == 0 else self.nominal.m_w
        lam, kd, ks, phi = self.lam[i], self.kd[i], self.ks[i], self.phi
        if -phi <= e <= phi:
            return e / (1.0 + h * (lam + (kd + ks / phi) / m))
        out = (e - h * (ks / m if e > 0 else -ks / m)) / (1.0 + h * (lam + kd / m))
        return out if out * e > 0 or abs(out) <= phi else 0.0

    def torque(self, v, w, vc, wc, dvc, dwc, h):
        nm = self.nominal
        ev, ew = v - vc, w - wc
        self._track(vc, wc, dvc, dwc, ev, ew, h)
        lv, lw = self.lam
        sv = ev + lv * self.int_v
        sw = ew + lw * self.int_w
        inv_phi = 1.0 / self.phi
        qv, qw = sv * inv_phi, sw * inv_phi
        qv = 1.0 if qv > 1.0 else (-1.0 if qv < -1.0 else qv)
        qw = 1.0 if qw > 1.0 else (-1.0 if qw < -1.0 else qw)
        cw = nm.c * w
        fv = nm.m_v * (dvc - lv * ev) - cw * w - self.kd[0] * sv - self.ks[0] * qv
        fw = nm.m_w * (dwc - lw * ew) + cw * v - self.kd[1] * sw - self.ks[1] * qw
        return self._wheels(fv, fw, ev, ew, h)

    def describe(self) -> dict:
        return {
            "kind": self.name,
            "Lambda": list(self.lam),
            "K_D": list(self.kd),
            "K_S": list(self.ks),
            "phi": self.phi,
            "tau_max": self.tau_max,
        }


class ComputedTorquePD(_InnerBase):
    """Computed torque with PD on the integrated velocity error (baseline).

    ``Bbar tau = Mhat sigma_c' + Chat sigma - K_d e - K_p int(e)``; ``K_d`` [N s/m, N m s/rad],
    ``K_p`` [N/m, N m/rad]. Defaults (``None``): the linear part of :class:`SlidingModeInner`'s
    defaults on the same nominal model, ``K_d = Mhat Lambda + K_D``, ``K_p = K_D Lambda``.
    ``nominal``: the :class:`NominalModel` of the law; ``tau_max``: wheel-torque limit [N m].
    """

    name = "pd"

    def __init__(self, nominal: NominalModel, K_d=None, K_p=None, tau_max: float = 1.5) -> None:
        lam, kd = (2.0, 2.0), (20.0, 2.0)
        if K_d is None:
            K_d = (nominal.m_v * lam[0] + kd[0], nominal.m_w * lam[1] + kd[1])
        if K_p is None:
            K_p = (kd[0] * lam[0], kd[1] * lam[1])
        self.kd = _pair("K_d", K_d)
        self.kp = _pair("K_p", K_p)
        if min(self.kd + self.kp) < 0:
            raise ConfigError("K_d and K_p must be >= 0")
        super().__init__(nominal, tau_max)

    def _nominal(self, i, e, h):
        # M e' = -K_d e (implicit Euler)
        m = self.nominal.m_v if i == 0 else self.nominal.m_w
        return e / (1.0 + h * self.kd[i] / m)

    def torque(self, v, w, vc, wc, dvc, dwc, h):
        nm = self.nominal
        ev, ew = v - vc, w - wc
        self._track(vc, wc, dvc, dwc, ev, ew, h)
        cw = nm.c * w
        fv = nm.m_v * dvc - cw * w - self.kd[0] * ev - self.kp[0] * self.int_v
        fw = nm.m_w * dwc + cw * v - self.kd[1] * ew - self.kp[1] * self.int_w
        return self._wheels(fv, fw, ev, ew, h)

    def describe(self) -> dict:
        return {
            "kind": self.name,
            "K_d": list(self.kd),
            "K_p": list(self.kp),
            "tau_max": self.tau_max,
        }


INNER_CONTROLLERS = ("smc", "pd")


def make_inner(
    kind: str = "smc",
    params: RobotParameters | None = None,
    mass_scale: float = 0.8,
    inertia_scale: float = 1.2,
    tau_max: float = 1.5,
) -> _InnerBase:
    """Inner controller by name (``"smc"`` or ``"pd"``) on a nominal model built from ``params``
    with the given scale errors (default: design.md §6's 0.8 m, 1.2 I, d = 0, no friction)."""
    params = params if params is not None else RobotParameters()
    nominal = NominalModel.from_parameters(params, mass_scale, inertia_scale)
    if kind == "smc":
        return SlidingModeInner(nominal, tau_max=tau_max)
    if kind == "pd":
        return ComputedTorquePD(nominal, tau_max=tau_max)
    raise ConfigError(
        f"unknown inner controller {kind!r}; choose from {', '.join(INNER_CONTROLLERS)}"
    )


__all__ = [
    "INNER_CONTROLLERS",
    "ComputedTorquePD",
    "NominalModel",
    "SlidingModeInner",
    "make_inner",
]

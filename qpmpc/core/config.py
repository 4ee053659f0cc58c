"""Validated configuration of the tracking controllers.

Bad values raise :class:`~qpmpc.core.errors.ConfigError` at construction, naming the field.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, fields, replace

import numpy as np

from .errors import ConfigError
from .validation import integer, one_of, positive

TERMINAL_COSTS = ("paper", "lqr")
TERMINAL_SETS = ("none", "lqr", "paper")
#: ``MPCConfig.terminal_twists``: where the certified sets exist (docs/terminal.md).
TERMINAL_TWISTS = ("reference", "grid")
#: CLI / preset names for ``--terminal``: (terminal_cost, terminal_set).
TERMINAL_PRESETS = {
    "lqr": ("lqr", "lqr"),
    "paper": ("paper", "paper"),
    "none": ("paper", "none"),
    "lqr-cost": ("lqr", "none"),
}


def _known_keys(cls, d, what: str) -> dict:
    """``d`` as keyword arguments of dataclass ``cls``; unknown keys raise ``ConfigError``."""
    if not isinstance(d, dict):
        raise ConfigError(f"{what} must be a dict, got {type(d).__name__}")
    names = {f.name for f in fields(cls)}
    unknown = sorted(set(map(str, d)) - names)
    if unknown:
        raise ConfigError(f"unknown {what} key(s): {', '.join(unknown)}")
    return dict(d)


def _weight(name: str, value, n: int) -> np.ndarray:
    """Turn a diagonal (n,) or full (n, n) weight into a symmetric positive-semidefinite matrix."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be numeric, got {value!r}") from None
    if arr.shape == (n,):
        arr = np.diag(arr)
    if arr.shape != (n, n):
        raise ConfigError(f"{name} must have shape ({n},) or ({n}, {n}), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"{name} must be finite, got {arr.tolist()}")
    if not np.allclose(arr, arr.T, rtol=0, atol=1e-12):
        raise ConfigError(f"{name} must be symmetric, got {arr.tolist()}")
    return 0.5 * (arr + arr.T)


#: ``MPCConfig.linearization``: around the reference, or around the shifted previous plan (RTI).
LINEARIZATIONS = ("reference", "previous")
#: The default linearization, in one place (LinearizationSettings and MPCConfig read it).
#: ``"previous"`` (RTI, cold-started by SQP from the reference linearization) is within 0.05 % of
#: the full NMPC's closed-loop cost from every start measured, where ``"reference"`` loses up to
#: 47 % from large initial errors (docs/nmpc.md, issue 17 item 6).
DEFAULT_LINEARIZATION = "previous"
#: ``MPCConfig.relinearization``: the model of ``"previous"`` and of extra SQP iterations.
RELINEARIZATIONS = ("exact", "zoh")
#: The fields of :class:`LinearizationSettings`, which :class:`MPCConfig` has too.
LINEARIZATION_FIELDS = (
    "linearization",
    "sqp_iterations",
    "relinearization",
    "cold_start_iterations",
)


def _check_linearization(obj) -> None:
    """Validate (and normalize) the linearization fields of ``obj`` (a frozen dataclass)."""
    one_of("linearization", obj.linearization, LINEARIZATIONS)
    one_of("relinearization", obj.relinearization, RELINEARIZATIONS)
    for name in ("sqp_iterations", "cold_start_iterations"):
        object.__setattr__(obj, name, integer(name, getattr(obj, name), minimum=1))


@dataclass(frozen=True)
class LinearizationSettings:
    """How :class:`~qpmpc.TrackingMPC` linearizes: the four linearization fields of
    :class:`MPCConfig` as one object (validated at construction; details there).

    ``linearization``: ``"reference"`` or ``"previous"`` (RTI around the shifted previous plan);
    ``sqp_iterations`` >= 1: QP solves per step; ``relinearization``: ``"exact"`` (Jacobians of
    the exact sampled map) or ``"zoh"`` (ZOH of the frozen continuous linearization);
    ``cold_start_iterations`` >= 1: SQP iterations on a step without a plan (``"previous"``).

    Deprecated as a :class:`~qpmpc.TrackingMPC` argument (``settings=``, accepted with a
    ``DeprecationWarning`` until the next release): set the fields on :class:`MPCConfig`.
    :attr:`MPCConfig.linearization_settings` gives this view of a config.
    """

    linearization: str = DEFAULT_LINEARIZATION
    sqp_iterations: int = 1
    relinearization: str = "exact"
    cold_start_iterations: int = 10

    def __post_init__(self) -> None:
        _check_linearization(self)


#: Most Ruiz passes ``SolverSettings.scaling`` accepts (the equilibration has converged to
#: rounding long before: 10 and 100 passes give the same factors to 1e-12 on the tracking QP).
MAX_SCALING_PASSES = 100


@dataclass(frozen=True)
class SolverSettings:
    """OSQP settings used by :class:`~qpmpc.TrackingMPC`.

    Defaults chosen from instruction counts of the generated C step over whole closed-loop
    runs (docs/codegen.md, "Solver settings"): ``check_termination=6``, ``first_check=1``,
    ``scaling=0`` (until issue 17: 5, none, 10 passes of OSQP's own per-update scaling), and
    ``adaptive_rho_interval=0`` (OSQP's 4 x ``check_termination``; osqp's Python default,
    used until then, is 50: no measured difference).
    ``scaling``: passes of the fixed Ruiz equilibration that :mod:`qpmpc.mpc.scaling` computes
    once at construction on a representative QP (0: the QP as posed; at most
    :data:`MAX_SCALING_PASSES`). OSQP's own scaling, which it would redo on every matrix update,
    is always off: the number no longer goes to OSQP. ``check_termination`` (>= 1: OSQP's 0
    would never test convergence and always run ``max_iter`` iterations) is the termination
    check interval; ``first_check`` (0: none; else below ``check_termination``) adds a test
    after that many iterations, where warm starts at the optimum finish
    (:class:`~qpmpc.mpc.osqp_calls.TerminationSchedule`); ``adaptive_rho_interval`` the
    iterations between rho updates (0: OSQP's choice, 4 x ``check_termination``), used when
    ``adaptive_rho``. ``max_iter`` bounds the work
    per solve (``time_limit`` is not honoured by every OSQP build, see docs/design.md §4).
    ``accept_inaccurate`` accepts OSQP's "solved inaccurate" status; ``accept_max_iter`` accepts a
    max-iteration result if its primal residual is below ``10 * eps_abs``. ``rescue``: a
    qpsolvers solver name (e.g. ``"clarabel"``) that re-solves a QP whose OSQP result is
    unusable before the controller falls back (:mod:`qpmpc.mpc.rescue`; milliseconds per rescue, so
    off by default). The other fields (``eps_rel``, ``polish``, ``rho``, ``adaptive_rho``,
    ``warm_start``) are OSQP's settings of the same names; the tolerances apply to the residuals
    of the scaled problem (docs/math.md, "The QP").
    """

    eps_abs: float = 1e-5
    eps_rel: float = 1e-5
    max_iter: int = 400
    check_termination: int = 6
    polish: bool = False
    rho: float = 0.1
    adaptive_rho: bool = True
    scaling: int = 0
    warm_start: bool = True
    accept_inaccurate: bool = True
    accept_max_iter: bool = False
    rescue: str | None = None
    adaptive_rho_interval: int = 0
    first_check: int = 1

    def __post_init__(self) -> None:
        if self.rescue is not None and not (isinstance(self.rescue, str) and self.rescue):
            raise ConfigError(
                f"solver.rescue must be None or a qpsolvers solver name, got {self.rescue!r}"
            )
        for name in ("eps_abs", "eps_rel", "rho"):
            v = getattr(self, name)
            if not isinstance(v, (int, float, np.floating)) or isinstance(v, bool):
                raise ConfigError(f"solver.{name} must be a finite number > 0, got {v!r}")
            positive(f"solver.{name}", v)
        if self.check_termination == 0 and not isinstance(self.check_termination, bool):
            raise ConfigError(
                "solver.check_termination must be >= 1: 0 (OSQP's 'never check') would run "
                "max_iter iterations on every solve"
            )
        minimum = {
            "max_iter": 1,
            "check_termination": 1,
            "scaling": 0,
            "adaptive_rho_interval": 0,
            "first_check": 0,
        }
        for name, lo in minimum.items():
            object.__setattr__(self, name, integer(f"solver.{name}", getattr(self, name), lo))
        if 0 < self.first_check and self.first_check >= self.check_termination:
            raise ConfigError(
                f"solver.first_check ({self.first_check}) must be below check_termination "
                f"({self.check_termination}): OSQP tests there anyway, the extra test only costs"
            )
        if self.scaling > MAX_SCALING_PASSES:
            raise ConfigError(
                f"solver.scaling must be at most {MAX_SCALING_PASSES} equilibration passes "
                f"(it has converged long before), got {self.scaling}"
            )
        for name in (
            "polish",
            "adaptive_rho",
            "warm_start",
            "accept_inaccurate",
            "accept_max_iter",
        ):
            v = getattr(self, name)
            if not isinstance(v, (bool, np.bool_)):
                raise ConfigError(f"solver.{name} must be True or False, got {v!r}")
            object.__setattr__(self, name, bool(v))

    # The tolerances the controller derives from eps_abs/eps_rel, defined once here (the Python
    # controller uses them, and the generated C gets them as constants).
    @property
    def box_tolerance(self) -> float:
        """How far a solution's ``du`` may lie outside the input box before the gate rejects it:
        ``100 (eps_abs + eps_rel)``."""
        return 1e2 * (self.eps_abs + self.eps_rel)

    @property
    def slack_tolerance(self) -> float:
        """The terminal slack counts as active above ``10 (eps_abs + eps_rel)``."""
        return 10.0 * (self.eps_abs + self.eps_rel)

    @property
    def terminal_cut_tolerance(self) -> float:
        """Terminal slot rows (:mod:`qpmpc.mpc.terminal_slots`): a set row outside the QP may
        be violated by ``eps_abs + eps_rel`` (original units of ``H p <= h``) before it is cut
        in, what OSQP's primal test allows a row inside it (``eps_abs + eps_rel max(|Ax|,
        |z|)``, the norms at least 1 here: the input box's bounds are of order 1); a slot's
        dual above it counts as active."""
        return self.eps_abs + self.eps_rel

    @property
    def step_tolerance(self) -> float:
        """SQP iterations stop once the iterate moves less than ``10 max(eps_abs, eps_rel)``
        (OSQP's own resolution)."""
        return 10.0 * max(self.eps_abs, self.eps_rel)

    @property
    def max_iter_residual(self) -> float:
        """With ``accept_max_iter``: the largest primal residual accepted, ``10 eps_abs``."""
        return 10.0 * self.eps_abs

    def to_dict(self) -> dict:
        """Plain-JSON view of the settings."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_dict(cls, d: dict) -> SolverSettings:
        """Settings from :meth:`to_dict` output (unknown keys raise :class:`ConfigError`)."""
        return cls(**_known_keys(cls, d, "solver"))

    def osqp_kwargs(self) -> dict:
        """Keyword arguments for ``osqp.OSQP.setup`` (OSQP's own scaling off)."""
        return dict(
            eps_abs=self.eps_abs,
            eps_rel=self.eps_rel,
            max_iter=int(self.max_iter),
            check_termination=int(self.check_termination),
            polishing=bool(self.polish),
            rho=self.rho,
            adaptive_rho=bool(self.adaptive_rho),
            adaptive_rho_interval=int(self.adaptive_rho_interval),
            scaling=0,  # the QP comes scaled (qpmpc.mpc.scaling); OSQP's would redo it per update
            warm_starting=bool(self.warm_start),
            verbose=False,
        )


@dataclass(frozen=True)
class MPCConfig:
    """Configuration of the kinematic tracking MPC and its baselines.

    Parameters
    ----------
    horizon : int
        Prediction horizon ``N`` (stages).
    dt : float
        Sample time [s].
    Q : array_like
        State weight on ``p = (xe, ye, the)``: diagonal ``(3,)`` or full ``(3, 3)``, PSD.
    P : array_like
        Input weight on ``u_e``: diagonal ``(2,)`` or full ``(2, 2)``, positive definite.
    v_max, w_max : float
        Input set ``U = {0 <= v <= v_max, |w| <= w_max}`` [m/s, rad/s].
    terminal_cost : {"paper", "lqr"}
        ``"paper"``: ``V_f = 0.5 |p_N|^2``; ``"lqr"`` (default): ``V_f = p_N' P_f p_N`` with
        ``P_f`` from the DARE of the horizon-end linearization (``Q dt``, ``P dt``), or with
        ``terminal_set="lqr"`` the certified set's Lyapunov cost.
    terminal_set : {"none", "lqr", "paper"}
        Terminal constraint on ``p_N`` (polyhedral; see :mod:`qpmpc.terminal.providers`): ``"lqr"``
        (default) the certified set of :mod:`qpmpc.terminal`, ``"paper"`` one piece of the
        paper's region (not certified).
    terminal_soft : bool
        Soften the terminal rows with a slack and an exact L1 penalty ``terminal_penalty``.
    k1, k2 : float
        Gains of the (corrected) paper terminal law ``v = v_r cos(the) + k1 xe``,
        ``w = w_r + k2 the``.
    solver : SolverSettings
        OSQP settings.
    terminal_twists : {"reference", "grid"}
        With ``terminal_set="lqr"``: ``"reference"`` (default) builds the certified sets for the
        twist cells the reference visits; ``"grid"`` takes them from a grid of certified cells
        over the whole input box (:mod:`qpmpc.terminal.grid`), built once per configuration and
        kept on disk, so any path given at run time finds its set.
    terminal_slots : int
        With ``terminal_set="lqr"``: the QP carries at most this many terminal rows, *slots*
        for the set's rows, made exact by cutting planes (:mod:`qpmpc.mpc.terminal_slots`;
        default 4); ``0``: every row of the set in the QP (the behaviour before slots).
    terminal_cut_rounds : int
        Cutting-plane rounds per QP solve at most (default 4; each solves the QP again with
        the violated rows in slots, within the same iteration cap); ``0``: never re-solve (a
        violation is reported, ``cuts_exhausted``).
    linearization : {"reference", "previous"}
        ``"previous"`` (RTI, the default): linearize the exact sampled-data error map around
        the shifted previous prediction (states and inputs; stage 0 at the measured error) with
        its affine term, and give the QP the exact gradient of the cost through a linear term
        (:mod:`qpmpc.mpc.relinearize`); the first step, or one after a fallback, uses the
        reference linearization. ``"reference"``: linearize around the reference
        (docs/design.md §3; the default before issue 17).
    sqp_iterations : int
        QP solves per step (default 1, i.e. RTI); each extra one re-linearizes around the last
        QP solution. Converged SQP iterations reach the NMPC's KKT point.
    relinearization : {"exact", "zoh"}
        Model used by ``"previous"`` and by extra SQP iterations: Jacobians of the exact sampled
        map (default), or the ZOH (augmented ``expm``) of the continuous linearization frozen at
        each stage start.
    cold_start_iterations : int
        With ``"previous"``: SQP iterations on a step without a usable previous plan (the first
        one), which starts from the reference linearization (default 10; stops early when the
        iterates stop moving). Set 1 to bound the first step's time like the others.
    """

    horizon: int = 20
    dt: float = 0.1
    Q: np.ndarray = field(default_factory=lambda: np.array([0.5, 0.5, 0.5]))
    P: np.ndarray = field(default_factory=lambda: np.array([0.2, 0.2]))
    v_max: float = 0.5
    w_max: float = 1.0
    terminal_cost: str = "lqr"
    terminal_set: str = "lqr"
    terminal_soft: bool = True
    terminal_penalty: float = 1e3
    k1: float = 2.0
    k2: float = 1.0
    solver: SolverSettings = field(default_factory=SolverSettings)
    terminal_twists: str = "reference"
    terminal_slots: int = 4
    terminal_cut_rounds: int = 4
    # One default each: LinearizationSettings' (its class attributes).
    linearization: str = LinearizationSettings.linearization
    sqp_iterations: int = LinearizationSettings.sqp_iterations
    relinearization: str = LinearizationSettings.relinearization
    cold_start_iterations: int = LinearizationSettings.cold_start_iterations

    def __post_init__(self) -> None:
        object.__setattr__(self, "horizon", integer("horizon", self.horizon, 1))
        for name in ("dt", "v_max", "w_max", "terminal_penalty", "k1", "k2"):
            object.__setattr__(self, name, positive(name, getattr(self, name)))
        Q = _weight("Q", self.Q, 3)
        P = _weight("P", self.P, 2)
        if np.linalg.eigvalsh(Q).min() < -1e-12:
            raise ConfigError(f"Q must be positive semidefinite, got {Q.tolist()}")
        if np.linalg.eigvalsh(P).min() <= 0:
            raise ConfigError(f"P must be positive definite, got {P.tolist()}")
        Q.setflags(write=False)
        P.setflags(write=False)
        object.__setattr__(self, "Q", Q)
        object.__setattr__(self, "P", P)
        one_of("terminal_cost", self.terminal_cost, TERMINAL_COSTS)
        one_of("terminal_set", self.terminal_set, TERMINAL_SETS)
        one_of("terminal_twists", self.terminal_twists, TERMINAL_TWISTS)
        if not isinstance(self.terminal_soft, (bool, np.bool_)):
            raise ConfigError(f"terminal_soft must be True or False, got {self.terminal_soft!r}")
        object.__setattr__(self, "terminal_soft", bool(self.terminal_soft))
        for name in ("terminal_slots", "terminal_cut_rounds"):
            object.__setattr__(self, name, integer(name, getattr(self, name), 0))
        if not isinstance(self.solver, SolverSettings):
            raise ConfigError(f"solver must be a SolverSettings, got {type(self.solver).__name__}")
        _check_linearization(self)

    @property
    def linearization_settings(self) -> LinearizationSettings:
        """The linearization fields as a :class:`LinearizationSettings`."""
        return LinearizationSettings(**{k: getattr(self, k) for k in LINEARIZATION_FIELDS})

    @classmethod
    def from_terminal(cls, terminal: str, **kwargs) -> MPCConfig:
        """Build a config from a ``--terminal`` preset name (see ``TERMINAL_PRESETS``)."""
        if terminal not in TERMINAL_PRESETS:
            raise ConfigError(
                f"unknown terminal option {terminal!r}; choose from {', '.join(TERMINAL_PRESETS)}"
            )
        cost, tset = TERMINAL_PRESETS[terminal]
        return cls(terminal_cost=cost, terminal_set=tset, **kwargs)

    def replace(self, **changes) -> MPCConfig:
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)

    def with_options(self, options: dict) -> MPCConfig:
        """A copy with the fields named in ``options`` changed (validated); an unknown name
        raises :class:`ConfigError` (builder options of :mod:`qpmpc.run.factory`)."""
        if not options:
            return self
        return self.replace(**_known_keys(type(self), options, "controller option"))

    def to_dict(self) -> dict:
        """Plain-JSON view of the config (weights as full matrices, ``solver`` as a dict)."""
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, np.ndarray):
                v = v.tolist()
            elif isinstance(v, SolverSettings):
                v = v.to_dict()
            out[f.name] = v
        return out

    @classmethod
    def from_dict(cls, d: dict) -> MPCConfig:
        """The config of a :meth:`to_dict` document (or any subset of its keys), validated.

        Unknown keys raise :class:`~qpmpc.core.errors.ConfigError`; ``solver`` may be a dict of
        :class:`SolverSettings` fields or a ``SolverSettings``.
        """
        kw = _known_keys(cls, d, "config")
        solver = kw.get("solver")
        if isinstance(solver, dict):
            kw["solver"] = SolverSettings.from_dict(solver)
        return cls(**kw)

    def to_json(self) -> str:
        """:meth:`to_dict` as a JSON string."""
        return json.dumps(self.to_dict())

    @classmethod
    def from_json(cls, text: str) -> MPCConfig:
        """The config of a :meth:`to_json` string; malformed JSON raises ``ConfigError``."""
        try:
            d = json.loads(text)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"config JSON is malformed: {exc}") from None
        return cls.from_dict(d)

"""The paper's section-4 simulations through the cascade, and counterparts of its Figures 2-3.

Both cases start the reference at ``(0, 0, pi/3)`` with ``v_r = 0.015`` m/s and ``w_r = 0``
(case 1, a line) or ``w_r = 0.04`` rad/s (case 2, a circle of radius 0.375 m); weights
``Q = 0.5 I``, ``P = 0.2 I``, terminal-law gains ``k1 = 2``, ``k2 = 1``; the disturbance
``a sin(0.1 t)`` acts on the dynamic sub-system (paper eq. 4) under the inner robust loop.

Choices the paper leaves open (documented in the JSON under ``"choices"``): the robot's start,
the input bounds, ``N`` and ``dt`` come from the ``paper-line`` / ``paper-circle`` scenarios
(start ``(-0.1, -0.1, 0)``, ``v_max = 0.1``, ``w_max = 0.5``, ``N = 20``, ``dt = 0.1``); the
duration is 160 s (one full reference circle takes ``2 pi / 0.04 = 157`` s); the disturbance is a
generalized force on ``(v, w)`` with amplitude ``a = (2 N, 0.5 N m)``; the robot parameters, the
inner law and its imperfect nominal model are :mod:`qpmpc.plants.dynamics` /
:mod:`qpmpc.plants.inner`'s
defaults; the robot starts at rest; the terminal ingredients are the configuration's defaults.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.config import MPCConfig
from ..core.errors import ConfigError
from ..core.io_utils import atomic_save
from ..model.references import Reference
from ..mpc.controller import TrackingMPC
from ..plants.cascade import build_dynamic_plant
from .plotting import _pyplot, finish_path_axes
from .report import run_to_dict
from .scenarios import get_scenario
from .simulation import SimulationResult, simulate

#: Paper case name -> scenario holding its reference, start and bounds.
PAPER_CASES = {"case1": "paper-line", "case2": "paper-circle"}


@dataclass(frozen=True)
class PaperSettings:
    """Settings of ``qpmpc paper`` (see the module docstring for the defaults' rationale).

    ``duration`` [s]; ``amplitude`` of ``sin(0.1 t)`` [N, N m]; ``inner`` ``"smc"`` or ``"pd"``;
    ``inner_rate`` [Hz]; ``model_error`` = nominal (mass, inertia) scales; ``terminal``: a
    ``--terminal`` preset name or ``None`` (configuration default); ``kinematic``: also run the
    ideal kinematic plant for comparison.
    """

    duration: float = 160.0
    amplitude: tuple[float, float] = (2.0, 0.5)
    inner: str = "smc"
    inner_rate: float = 1000.0
    model_error: tuple[float, float] = (0.8, 1.2)
    terminal: str | None = None
    kinematic: bool = True

    def config(self, case: str) -> MPCConfig:
        """The MPC configuration of ``case`` (paper weights and gains, scenario bounds)."""
        scen = get_scenario(PAPER_CASES[case])
        kw = dict(scen.config)
        kw.update(Q=(0.5, 0.5, 0.5), P=(0.2, 0.2), k1=2.0, k2=1.0)
        if self.terminal is not None:
            return MPCConfig.from_terminal(self.terminal, **kw)
        return MPCConfig(**kw)

    def plant_options(self) -> dict:
        return {
            "disturbance": "sin",
            "amplitude": tuple(self.amplitude),
            "inner": self.inner,
            "inner_rate": self.inner_rate,
            "model_error": tuple(self.model_error),
        }


def run_paper_case(
    case: str,
    settings: PaperSettings | None = None,
    plant: str = "dynamic",
    progress: Callable[[int, int], None] | None = None,
    prepare: Callable[[TrackingMPC, Reference], None] | None = None,
) -> SimulationResult:
    """Closed-loop run of ``case`` (``"case1"`` or ``"case2"``) on the cascade (``plant =
    "dynamic"``) or the ideal kinematic plant (``"kinematic"``).

    ``progress(k, K)`` is called every step; ``prepare(controller, reference)``, if given,
    prepares the terminal sets before the run (e.g. with a progress bar) instead of the
    controller's constructor.
    """
    if case not in PAPER_CASES:
        raise ConfigError(f"unknown paper case {case!r}; choose from {', '.join(PAPER_CASES)}")
    settings = settings or PaperSettings()
    scen = get_scenario(PAPER_CASES[case])
    ref = scen.reference()
    ctrl = TrackingMPC(settings.config(case), ref, prepare_terminal=prepare is None)
    if prepare is not None:
        prepare(ctrl, ref)
    p = build_dynamic_plant(settings.plant_options()) if plant == "dynamic" else None
    return simulate(ctrl, ref, scen.pose0, settings.duration, plant=p, progress=progress)


def choices(settings: PaperSettings) -> dict:
    """What the paper leaves open and what we chose (goes into the JSON)."""
    cfg = settings.config("case1")
    scen = get_scenario("paper-line")
    return {
        "robot_start": list(scen.pose0),
        "v_max": cfg.v_max,
        "w_max": cfg.w_max,
        "horizon": cfg.horizon,
        "dt": cfg.dt,
        "duration": settings.duration,
        "terminal_cost": cfg.terminal_cost,
        "terminal_set": cfg.terminal_set,
        "disturbance": f"tau_d = ({settings.amplitude[0]:g} N, {settings.amplitude[1]:g} N m) "
        "* sin(0.1 t), a generalized force on (v, w)",
        "inner_controller": settings.inner,
        "inner_rate_hz": settings.inner_rate,
        "nominal_model": f"{settings.model_error[0]:g} x mass, {settings.model_error[1]:g} x "
        "inertia, no COM offset, no friction",
        "robot_initial_velocity": [0.0, 0.0],
        "torque_order": "(tau_R, tau_L)",
    }


def paper_document(results: dict, kinematic: dict, settings: PaperSettings) -> dict:
    """The JSON document of ``qpmpc paper``."""
    cases: dict[str, dict] = {}
    doc = {
        "paper": "Robust MPC kinematic tracking with terminal region (section 4, Figures 2-3)",
        "choices": choices(settings),
        "config": settings.config("case1").to_dict(),
        "cases": cases,
    }
    for case, res in results.items():
        scen = get_scenario(PAPER_CASES[case])
        d = run_to_dict(
            res,
            scenario=scen.name,
            reference_file=None,
            controller="mpc",
            plant="dynamic",
            horizon=settings.config(case).horizon,
        )
        if case in kinematic:
            d["kinematic_metrics"] = kinematic[case].metrics
            d["kinematic_pose"] = kinematic[case].pose.tolist()
        cases[case] = d
    return doc


def _case_title(case: str) -> str:
    return {
        "case1": "case 1: $v_r$=0.015 m/s, $\\omega_r$=0",
        "case2": "case 2: $v_r$=0.015 m/s, $\\omega_r$=0.04 rad/s",
    }[case]


def plot_figure2(results: dict, kinematic: dict, path: str | Path) -> Path:
    """Figure 2 counterpart: reference and robot paths in the plane, one panel per case."""
    plt = _pyplot()
    path = Path(path)
    fig, axes = plt.subplots(1, len(results), figsize=(6 * len(results), 5.2), layout="constrained")
    axes = np.atleast_1d(axes)
    for ax, (case, res) in zip(axes, results.items(), strict=True):
        ref, pose = res.reference, res.pose
        ax.plot(ref[:, 0], ref[:, 1], "k--", lw=1.3, label="desired (reference)")
        ax.plot(pose[:, 0], pose[:, 1], "C0", lw=1.6, label="robot (MPC + inner-loop cascade)")
        if case in kinematic:
            kp = kinematic[case].pose
            ax.plot(kp[:, 0], kp[:, 1], "C1:", lw=1.2, label="robot (ideal kinematic plant)")
        finish_path_axes(ax, ref, pose)
        ax.set_title(_case_title(case))
    fig.suptitle(
        "Trajectory response in two cases, MPC + inner-loop cascade on the dynamic robot "
        "(counterpart of the paper's Figure 2)"
    )
    atomic_save(path, lambda tmp: fig.savefig(tmp, dpi=110))
    plt.close(fig)
    return path


#: Length of the start-up panels of Figure 3 [s].
START_WINDOW = 5.0


def _figure3_rows(axes, res) -> None:
    """Draw one case's four rows (``v``, ``w``, heading, wheel torques) into ``axes (4,)``."""
    tp = np.append(res.t, res.t[-1] + res.dt)
    vel = res.extras.get("velocity")
    tau = res.extras.get("torque")
    fb = np.asarray(res.fallback, dtype=bool)
    for row, (i, name, lo, hi, unit) in enumerate(
        [(0, "v", 0.0, res.v_max, "m/s"), (1, r"\omega", -res.w_max, res.w_max, "rad/s")]
    ):
        ax = axes[row]
        ax.step(res.t, res.command[:, i], where="post", lw=1.2, label=f"${name}$ command (MPC)")
        if vel is not None:
            ax.plot(tp, np.asarray(vel)[:, i], "C2", lw=0.9, label=f"${name}$ actual")
        ax.plot(tp, res.reference[:, 3 + i], "k--", lw=1, label=f"${name}_r$")
        if fb.any():
            ax.plot(res.t[fb], res.command[fb, i], "rx", ms=3, label="fallback command")
        ax.axhline(lo, color="r", lw=0.8, ls=":")
        ax.axhline(hi, color="r", lw=0.8, ls=":", label="bounds")
        ax.set_ylabel(f"${name}$ [{unit}]")
    axes[2].plot(tp, np.unwrap(res.pose[:, 2]), label=r"$\theta$ robot")
    axes[2].plot(tp, np.unwrap(res.reference[:, 2]), "k--", lw=1, label=r"$\theta_r$")
    axes[2].set_ylabel("heading [rad]")
    if tau is not None:
        tau = np.asarray(tau)
        axes[3].step(res.t, tau[:, 0], where="post", lw=1, label=r"$\tau_R$ (mean per sample)")
        axes[3].step(res.t, tau[:, 1], where="post", lw=1, label=r"$\tau_L$ (mean per sample)")
    axes[3].set_ylabel("wheel torque [N m]")
    axes[3].set_xlabel("t [s]")
    for ax in axes:
        ax.grid(alpha=0.3)


def plot_figure3(results: dict, path: str | Path) -> Path:
    """Figure 3 counterpart: commanded and actual ``v``, ``w``, the heading and the wheel torques
    over time; per case a column for the whole run and a narrower one for its first
    :data:`START_WINDOW` seconds (the start from rest, which the whole-run axis squashes)."""
    plt = _pyplot()
    path = Path(path)
    n = len(results)
    fig, axes = plt.subplots(
        4,
        2 * n,
        figsize=(9.5 * n, 10),
        layout="constrained",
        squeeze=False,
        gridspec_kw={"width_ratios": [3, 1.3] * n},
    )
    for j, (case, res) in enumerate(results.items()):
        whole, start = axes[:, 2 * j], axes[:, 2 * j + 1]
        _figure3_rows(whole, res)
        _figure3_rows(start, res)
        t0 = float(res.t[0]) if len(res.t) else 0.0
        for a_whole, a_start in zip(whole, start, strict=True):
            a_start.set_xlim(t0, t0 + START_WINDOW)
            a_start.set_ylabel("")
            a_whole.sharex(whole[0])
            a_start.sharex(start[0])
            if a_whole.get_legend_handles_labels()[0]:
                a_whole.legend(fontsize=7, ncol=2)
        whole[0].set_title(f"{_case_title(case)}: whole run")
        start[0].set_title(f"first {START_WINDOW:g} s (start from rest)")
    fig.suptitle(
        "Control signals in two cases, MPC + inner-loop cascade on the dynamic robot "
        "(counterpart of the paper's Figure 3)"
    )
    atomic_save(path, lambda tmp: fig.savefig(tmp, dpi=110))
    plt.close(fig)
    return path


__all__ = [
    "PAPER_CASES",
    "PaperSettings",
    "choices",
    "paper_document",
    "plot_figure2",
    "plot_figure3",
    "run_paper_case",
    "START_WINDOW",
]

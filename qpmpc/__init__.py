"""qpmpc: real-time trajectory tracking for differential-drive robots by linearized QP MPC.

The public API is re-exported here; see the README for an example. The names are imported on
first use (PEP 562), so that ``import qpmpc`` and the ``qpmpc`` command's ``--help`` load no
numpy, SciPy or OSQP; ``from qpmpc import MPCConfig, TrackingMPC`` works as before.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from .core.version import __version__ as __version__

if TYPE_CHECKING:  # the same names, for type checkers and editors
    from .core.config import (
        LinearizationSettings,
        MPCConfig,
        SolverSettings,
    )
    from .core.errors import (
        ConfigError,
        InputError,
        QpmpcError,
        ReferenceDataError,
    )
    from .core.result import (
        FallbackReason,
        FallbackSource,
        SolverStatus,
        StepResult,
    )
    from .model.discretization import (
        continuous_linearization,
        discretize_reference,
        zoh_expm,
    )
    from .model.lqr import (
        LQRSolution,
        lqr_for_twist,
    )
    from .model.models import (
        error_jacobians,
        error_rhs,
        error_step,
        tracking_error,
        unicycle_rhs,
        unicycle_step,
        wrap_angle,
    )
    from .model.references import (
        ConstantTwist,
        Lemniscate,
        PiecewiseTwist,
        Reference,
        SampledReference,
    )
    from .model.saturation import saturate
    from .model.stage import StageData
    from .mpc.baselines import (
        LQRLaw,
        PaperTerminalLaw,
    )
    from .mpc.controller import TrackingMPC
    from .mpc.nmpc import (
        NLPSolution,
        NonlinearMPC,
    )
    from .plants.cascade import DynamicPlant
    from .plants.dynamics import (
        ConstantDisturbance,
        DiffDriveDynamics,
        NoDisturbance,
        RandomBoundedDisturbance,
        RobotParameters,
        SinusoidalDisturbance,
    )
    from .plants.inner import (
        ComputedTorquePD,
        NominalModel,
        SlidingModeInner,
    )
    from .plants.kinematic import KinematicPlant
    from .run.loop import (
        FixedRateLoop,
        IterationBudget,
        LoopResult,
        SimulatedClock,
        WallClock,
    )
    from .run.scenarios import (
        SCENARIOS,
        Scenario,
        get_scenario,
    )
    from .run.simulation import (
        SimulationResult,
        simulate,
    )
    from .terminal import (
        CertifiedSet,
        CertifiedSetCache,
        CertifiedTerminalProvider,
        PaperRegionProvider,
        SetParams,
        TerminalIngredients,
        TerminalProvider,
        TerminalSetStore,
        TwistCell,
        make_terminal_provider,
    )
    from .terminal.verify import (
        TerminalVerification,
        verify_polytope,
        verify_terminal,
    )

#: Public name -> the module (relative to this package) that defines it.
_LAZY: dict[str, str] = {
    "MPCConfig": ".core.config",
    "SolverSettings": ".core.config",
    "ConfigError": ".core.errors",
    "InputError": ".core.errors",
    "QpmpcError": ".core.errors",
    "ReferenceDataError": ".core.errors",
    "FallbackReason": ".core.result",
    "FallbackSource": ".core.result",
    "SolverStatus": ".core.result",
    "StepResult": ".core.result",
    "continuous_linearization": ".model.discretization",
    "discretize_reference": ".model.discretization",
    "zoh_expm": ".model.discretization",
    "LQRSolution": ".model.lqr",
    "lqr_for_twist": ".model.lqr",
    "error_jacobians": ".model.models",
    "error_rhs": ".model.models",
    "error_step": ".model.models",
    "tracking_error": ".model.models",
    "unicycle_rhs": ".model.models",
    "unicycle_step": ".model.models",
    "wrap_angle": ".model.models",
    "ConstantTwist": ".model.references",
    "Lemniscate": ".model.references",
    "PiecewiseTwist": ".model.references",
    "Reference": ".model.references",
    "SampledReference": ".model.references",
    "saturate": ".model.saturation",
    "StageData": ".model.stage",
    "LQRLaw": ".mpc.baselines",
    "PaperTerminalLaw": ".mpc.baselines",
    "TrackingMPC": ".mpc.controller",
    "LinearizationSettings": ".core.config",
    "NLPSolution": ".mpc.nmpc",
    "NonlinearMPC": ".mpc.nmpc",
    "DynamicPlant": ".plants.cascade",
    "ConstantDisturbance": ".plants.dynamics",
    "DiffDriveDynamics": ".plants.dynamics",
    "NoDisturbance": ".plants.dynamics",
    "RandomBoundedDisturbance": ".plants.dynamics",
    "RobotParameters": ".plants.dynamics",
    "SinusoidalDisturbance": ".plants.dynamics",
    "ComputedTorquePD": ".plants.inner",
    "NominalModel": ".plants.inner",
    "SlidingModeInner": ".plants.inner",
    "KinematicPlant": ".plants.kinematic",
    "FixedRateLoop": ".run.loop",
    "IterationBudget": ".run.loop",
    "LoopResult": ".run.loop",
    "SimulatedClock": ".run.loop",
    "WallClock": ".run.loop",
    "SCENARIOS": ".run.scenarios",
    "Scenario": ".run.scenarios",
    "get_scenario": ".run.scenarios",
    "SimulationResult": ".run.simulation",
    "simulate": ".run.simulation",
    "CertifiedSet": ".terminal",
    "CertifiedSetCache": ".terminal",
    "CertifiedTerminalProvider": ".terminal",
    "PaperRegionProvider": ".terminal",
    "SetParams": ".terminal",
    "TerminalIngredients": ".terminal",
    "TerminalProvider": ".terminal",
    "TerminalSetStore": ".terminal",
    "TwistCell": ".terminal",
    "make_terminal_provider": ".terminal",
    "TerminalVerification": ".terminal.verify",
    "verify_polytope": ".terminal.verify",
    "verify_terminal": ".terminal.verify",
}
#: Subpackages reachable as attributes after a bare ``import qpmpc`` (``qpmpc.mpc.controller``).
_SUBPACKAGES = ("cli", "codegen", "core", "model", "mpc", "plants", "run", "terminal")


def __getattr__(name: str) -> Any:
    """Import a public name (or a subpackage) on first use and keep it in the namespace."""
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name], __name__), name)
    elif name in _SUBPACKAGES:
        value = importlib.import_module(f".{name}", __name__)
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY) | set(_SUBPACKAGES))


__all__ = [
    "ConfigError",
    "ConstantTwist",
    "InputError",
    "KinematicPlant",
    "LQRLaw",
    "LinearizationSettings",
    "LQRSolution",
    "Lemniscate",
    "MPCConfig",
    "NLPSolution",
    "NonlinearMPC",
    "PaperTerminalLaw",
    "PiecewiseTwist",
    "QpmpcError",
    "Reference",
    "ReferenceDataError",
    "SCENARIOS",
    "SampledReference",
    "Scenario",
    "SimulationResult",
    "SolverSettings",
    "StepResult",
    "StageData",
    "FallbackReason",
    "FallbackSource",
    "SolverStatus",
    "TerminalIngredients",
    "TerminalProvider",
    "TrackingMPC",
    "continuous_linearization",
    "discretize_reference",
    "error_jacobians",
    "error_rhs",
    "error_step",
    "get_scenario",
    "lqr_for_twist",
    "saturate",
    "simulate",
    "tracking_error",
    "unicycle_rhs",
    "unicycle_step",
    "wrap_angle",
    "zoh_expm",
]

# Robot dynamics, inner loop, cascade plant and fixed-rate loop.
__all__ += [
    "ComputedTorquePD",
    "ConstantDisturbance",
    "DiffDriveDynamics",
    "DynamicPlant",
    "FixedRateLoop",
    "IterationBudget",
    "LoopResult",
    "NoDisturbance",
    "NominalModel",
    "RandomBoundedDisturbance",
    "RobotParameters",
    "SimulatedClock",
    "SinusoidalDisturbance",
    "SlidingModeInner",
    "WallClock",
]

# Terminal ingredients: certified LQR set, the paper's region, the verifier.
__all__ += [
    "CertifiedSet",
    "CertifiedSetCache",
    "CertifiedTerminalProvider",
    "PaperRegionProvider",
    "SetParams",
    "TerminalSetStore",
    "TerminalVerification",
    "TwistCell",
    "make_terminal_provider",
    "verify_polytope",
    "verify_terminal",
]

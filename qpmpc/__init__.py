"""qpmpc: real-time trajectory tracking for differential-drive robots by linearized QP MPC.

The public API is re-exported here; see the README for an example.
"""

from .core.config import MPCConfig, SolverSettings
from .core.errors import ConfigError, InputError, QpmpcError, ReferenceDataError
from .core.result import FallbackReason, FallbackSource, SolverStatus, StepResult
from .core.version import __version__ as __version__
from .model.discretization import continuous_linearization, discretize_reference, zoh_expm
from .model.lqr import LQRSolution, lqr_for_twist
from .model.models import (
    error_jacobians,
    error_rhs,
    error_step,
    tracking_error,
    unicycle_rhs,
    unicycle_step,
    wrap_angle,
)
from .model.references import ConstantTwist, Lemniscate, PiecewiseTwist, Reference, SampledReference
from .model.saturation import saturate
from .model.stage import StageData
from .mpc.baselines import LQRLaw, PaperTerminalLaw
from .mpc.controller import TrackingMPC
from .mpc.linearization import LinearizationSettings
from .mpc.nmpc import NLPSolution, NonlinearMPC
from .plants.cascade import DynamicPlant
from .plants.dynamics import (
    ConstantDisturbance,
    DiffDriveDynamics,
    NoDisturbance,
    RandomBoundedDisturbance,
    RobotParameters,
    SinusoidalDisturbance,
)
from .plants.inner import ComputedTorquePD, NominalModel, SlidingModeInner
from .plants.kinematic import KinematicPlant
from .run.loop import FixedRateLoop, IterationBudget, LoopResult, SimulatedClock, WallClock
from .run.scenarios import SCENARIOS, Scenario, get_scenario
from .run.simulation import SimulationResult, simulate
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
from .terminal.verify import TerminalVerification, verify_polytope, verify_terminal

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

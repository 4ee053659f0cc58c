"""qpmpc: real-time trajectory tracking for differential-drive robots by linearized QP MPC.

The public API is re-exported here; see the README for an example.
"""

from .baselines import LQRLaw, PaperTerminalLaw
from .cascade import DynamicPlant
from .config import MPCConfig, SolverSettings
from .controller import TrackingMPC
from .discretization import continuous_linearization, discretize_reference, zoh_expm
from .dynamics import (
    ConstantDisturbance,
    DiffDriveDynamics,
    NoDisturbance,
    RandomBoundedDisturbance,
    RobotParameters,
    SinusoidalDisturbance,
)
from .errors import ConfigError, InputError, QpmpcError, ReferenceDataError
from .inner import ComputedTorquePD, NominalModel, SlidingModeInner
from .linearization import LinearizationSettings
from .loop import FixedRateLoop, IterationBudget, LoopResult, SimulatedClock, WallClock
from .lqr import LQRSolution, lqr_for_twist
from .models import (
    error_jacobians,
    error_rhs,
    error_step,
    tracking_error,
    unicycle_rhs,
    unicycle_step,
    wrap_angle,
)
from .nmpc import NLPSolution, NonlinearMPC
from .plants import KinematicPlant
from .references import ConstantTwist, Lemniscate, PiecewiseTwist, Reference, SampledReference
from .result import FallbackReason, FallbackSource, SolverStatus, StepResult
from .saturation import saturate
from .scenarios import SCENARIOS, Scenario, get_scenario
from .simulation import SimulationResult, simulate
from .stage import StageData
from .terminal import (
    CertifiedTerminalProvider,
    PaperRegionProvider,
    TerminalIngredients,
    TerminalProvider,
    make_terminal_provider,
)
from .terminal_cache import CertifiedSetCache
from .terminal_cell import CertifiedSet, SetParams, TwistCell
from .terminal_store import TerminalSetStore
from .verify import TerminalVerification, verify_polytope, verify_terminal

__version__ = "0.1.0"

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

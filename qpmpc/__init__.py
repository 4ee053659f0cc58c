"""qpmpc: real-time trajectory tracking for differential-drive robots by linearized QP MPC.

The public API is re-exported here; see the README for an example.
"""

from .baselines import LQRLaw, PaperTerminalLaw
from .cascade import DynamicPlant
from .config import MPCConfig, SolverSettings
from .controller import TrackingMPC, saturate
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
from .references import ConstantTwist, Lemniscate, Reference, SampledReference
from .result import StepResult
from .scenarios import SCENARIOS, Scenario, get_scenario
from .simulation import SimulationResult, simulate
from .terminal import (
    CertifiedTerminalProvider,
    PaperRegionProvider,
    TerminalIngredients,
    TerminalProvider,
    make_terminal_provider,
)
from .terminal_sets import CertifiedSet, CertifiedSetCache, SetParams, TwistCell
from .verify import TerminalVerification, verify_polytope, verify_terminal

__version__ = "0.1.0"

__all__ = [
    "ConfigError",
    "ConstantTwist",
    "InputError",
    "KinematicPlant",
    "LQRLaw",
    "LQRSolution",
    "Lemniscate",
    "MPCConfig",
    "NLPSolution",
    "NonlinearMPC",
    "PaperTerminalLaw",
    "QpmpcError",
    "Reference",
    "ReferenceDataError",
    "SCENARIOS",
    "SampledReference",
    "Scenario",
    "SimulationResult",
    "SolverSettings",
    "StepResult",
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

# Robot dynamics, inner loop, cascade plant and fixed-rate loop (issue 4).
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

# Terminal ingredients: certified LQR set, the paper's region, the verifier (issue 3).
__all__ += [
    "CertifiedSet",
    "CertifiedSetCache",
    "CertifiedTerminalProvider",
    "PaperRegionProvider",
    "SetParams",
    "TerminalVerification",
    "TwistCell",
    "make_terminal_provider",
    "verify_polytope",
    "verify_terminal",
]

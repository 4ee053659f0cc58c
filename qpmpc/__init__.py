"""qpmpc: real-time trajectory tracking for differential-drive robots by linearized QP MPC.

The public API is re-exported here; see the README for an example.
"""

from .baselines import LQRLaw, PaperTerminalLaw
from .config import MPCConfig, SolverSettings
from .controller import TrackingMPC, saturate
from .discretization import continuous_linearization, discretize_reference, zoh_expm
from .errors import ConfigError, InputError, QpmpcError, ReferenceDataError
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
from .plants import KinematicPlant
from .references import ConstantTwist, Lemniscate, Reference, SampledReference
from .result import StepResult
from .scenarios import SCENARIOS, Scenario, get_scenario
from .simulation import SimulationResult, simulate
from .terminal import TerminalIngredients, TerminalProvider

__version__ = "0.1.0"

__all__ = [
    "ConfigError", "ConstantTwist", "InputError", "KinematicPlant", "LQRLaw", "LQRSolution",
    "Lemniscate", "MPCConfig", "PaperTerminalLaw", "QpmpcError", "Reference",
    "ReferenceDataError", "SCENARIOS", "SampledReference", "Scenario", "SimulationResult",
    "SolverSettings", "StepResult", "TerminalIngredients", "TerminalProvider", "TrackingMPC",
    "continuous_linearization", "discretize_reference", "error_jacobians", "error_rhs",
    "error_step", "get_scenario", "lqr_for_twist", "saturate", "simulate", "tracking_error",
    "unicycle_rhs", "unicycle_step", "wrap_angle", "zoh_expm",
]

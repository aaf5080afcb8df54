"""minattention: minimum attention optimal control laws u = K(t)x + v(t).

Importing the package enables float64 in JAX (see ``minattention._config``).
"""

from . import _config  # noqa: F401  (enables float64 before anything is traced)
from .errors import (
    ConfigError,
    InputValueError,
    MinAttentionError,
    ShapeError,
    SolveError,
    UnreachableGoalError,
)
from . import density
from ._terminal_cost import density_matching_cost, expected_terminal_cost
from .cost import AttentionTerms, attention_terms, grid_oscillation
from .density import (
    EmpiricalDensity,
    GaussianDensity,
    InitialDensity,
    SmoothedDelta,
    StateGrid,
    characteristic_density,
    monte_carlo_density,
    paper_arm_initial_density,
)
from .ilqr import ILQRResult, ilqr
from .init import InitialLawResult, initial_law
from .law import AffineLaw, time_derivative
from .lqr import TVLQRResult, tvlqr
from .problem import AttentionProblem
from .solve import GaussNewtonModel, IterationRecord, Solution, exact_gradient, paper_direction, solve
from .simulate import RolloutResult, rollout
from .systems import (
    ArmParams,
    LinearSystem,
    System,
    TwoLinkArm,
    closed_loop_divergence,
    linearize,
    validate_system,
)

__version__ = "0.1.0"

__all__ = [
    "density",
    "AttentionProblem",
    "solve",
    "Solution",
    "GaussNewtonModel",
    "IterationRecord",
    "exact_gradient",
    "paper_direction",
    "AttentionTerms",
    "attention_terms",
    "grid_oscillation",
    "expected_terminal_cost",
    "density_matching_cost",
    "ilqr",
    "ILQRResult",
    "tvlqr",
    "TVLQRResult",
    "initial_law",
    "InitialLawResult",
    "InitialDensity",
    "SmoothedDelta",
    "GaussianDensity",
    "EmpiricalDensity",
    "StateGrid",
    "characteristic_density",
    "monte_carlo_density",
    "paper_arm_initial_density",
    "AffineLaw",
    "time_derivative",
    "rollout",
    "RolloutResult",
    "System",
    "LinearSystem",
    "TwoLinkArm",
    "ArmParams",
    "linearize",
    "closed_loop_divergence",
    "validate_system",
    "MinAttentionError",
    "ShapeError",
    "InputValueError",
    "ConfigError",
    "SolveError",
    "UnreachableGoalError",
]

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
from .law import AffineLaw, time_derivative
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

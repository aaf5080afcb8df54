"""minattention: minimum attention optimal control laws u = K(t)x + v(t).

Importing the package enables float64 in JAX (see ``minattention._config``).

Layers (each uses only the ones above it):

* core, knowing nothing of the arm: ``systems``, ``law``, ``simulate`` (rollouts),
  ``density``, ``problem``, ``cost`` (η) and ``linearization`` (its Jacobian), the solvers
  (``solve`` with ``GaussNewton``, ``LBFGS``, ``Descent``, ``PaperAlgorithm1``), ``lqr``,
  ``ilqr``, ``initial_law``;
* the paper: ``paper`` (its constants) and ``experiments`` (its experiments as TOML);
* the application, :mod:`minattention.app` (not imported here: start-up stays fast): ``files``,
  ``metrics``, ``figures``, ``run`` (one configuration end to end), ``evaluate`` (a saved law out
  of sample), ``studies`` and the ``cli``.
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
from . import density, paper
from .terminal_cost import density_matching_cost, expected_terminal_cost
from .cost import AttentionTerms, attention_terms, bound_violations, density_target_estimate, grid_oscillation
from .density import (
    EmpiricalDensity,
    GaussianDensity,
    GaussianMixture,
    InitialDensity,
    SmoothedDelta,
    StateGrid,
    characteristic_density,
    monte_carlo_density,
)
from ._ilqr import ILQRResult, ilqr
from ._initial_law import InitialLawResult, initial_law, register_initial_law
from .law import AffineLaw, time_derivative
from .lqr import TVLQRResult, tvlqr
from .paper import paper_arm_initial_density
from .problem import AttentionProblem
from ._solve import (
    LBFGS,
    Descent,
    GaussNewton,
    GaussNewtonModel,
    GaussNewtonRecord,
    IterationRecord,
    StartRecord,
    LineSearchRecord,
    PaperAlgorithm1,
    Runner,
    Abandoned,
    Solution,
    SolveInterrupted,
    Solver,
    Status,
    exact_gradient,
    paper_direction,
    solve,
    solve_batch,
    stack_problems,
    spline_basis_matrix,
    Objective,
    project_law,
)
from .simulate import RolloutResult, rollout
from .systems import (
    ArmParams,
    CartPole,
    DoubleIntegrator,
    Pendulum,
    PlanarQuadrotor,
    Unicycle,
    LinearSystem,
    System,
    TwoLinkArm,
    closed_loop_divergence,
    linearize,
    validate_system,
    with_scaled_parameters,
)

__version__ = "0.1.0"

__all__ = [
    "density",
    "paper",
    "AttentionProblem",
    "solve",
    "solve_batch",
    "stack_problems",
    "Solver",
    "GaussNewton",
    "LBFGS",
    "Descent",
    "PaperAlgorithm1",
    "Runner",
    "Abandoned",
    "Solution",
    "Status",
    "SolveInterrupted",
    "GaussNewtonModel",
    "IterationRecord",
    "StartRecord",
    "GaussNewtonRecord",
    "LineSearchRecord",
    "exact_gradient",
    "paper_direction",
    "spline_basis_matrix",
    "Objective",
    "project_law",
    "AttentionTerms",
    "attention_terms",
    "bound_violations",
    "density_target_estimate",
    "grid_oscillation",
    "expected_terminal_cost",
    "density_matching_cost",
    "ilqr",
    "ILQRResult",
    "tvlqr",
    "TVLQRResult",
    "initial_law",
    "register_initial_law",
    "InitialLawResult",
    "InitialDensity",
    "SmoothedDelta",
    "GaussianDensity",
    "GaussianMixture",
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
    "DoubleIntegrator",
    "Pendulum",
    "CartPole",
    "Unicycle",
    "PlanarQuadrotor",
    "linearize",
    "closed_loop_divergence",
    "validate_system",
    "with_scaled_parameters",
    "MinAttentionError",
    "ShapeError",
    "InputValueError",
    "ConfigError",
    "SolveError",
    "UnreachableGoalError",
]

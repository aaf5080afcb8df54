"""Solvers for minimum attention laws: the solver objects, :func:`solve`, and what it returns.

Modules: ``_solvers`` (option objects), ``_driver`` (the loop, checkpoints, signals),
``_objective`` (η and its derivatives in the solver's variables), ``_gauss_newton``,
``_line_search`` (L-BFGS, descent), ``_paper`` (Algorithm 1), ``_solution`` (Solution,
records, Gauss–Newton model), ``_status`` (Status), ``_checkpoint``, ``_runner`` (Runner: the
iteration state every solver's runner derives from; public, for user solvers).
"""

from ._batch import solve_batch, stack_problems
from ._driver import solve
from ._objective import Objective, exact_gradient, project_law, spline_basis_matrix
from ._runner import Abandoned, Runner
from ._solution import GaussNewtonModel, GaussNewtonRecord, IterationRecord, LineSearchRecord, Solution, StartRecord
from ._solvers import paper_direction
from ._solvers import LBFGS, Descent, GaussNewton, PaperAlgorithm1, Solver
from ._status import SolveInterrupted, Status

__all__ = [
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
    "IterationRecord",
    "StartRecord",
    "GaussNewtonRecord",
    "LineSearchRecord",
    "GaussNewtonModel",
    "exact_gradient",
    "paper_direction",
    "spline_basis_matrix",
    "Objective",
    "project_law",
]

"""The paper's constants and its two-link-arm setting, in one place.

Lee & Park, *On the Existence and Computation of Minimum Attention Optimal Control Laws*
(arXiv:1911.10135, IEEE Transactions on Automatic Control), Section IV and Appendix A. Values
the paper does not print, or prints wrongly, are the library's readings (see
``docs/paper-errata-and-choices.md``). The general core (systems, laws, rollouts, densities,
costs, solvers) knows none of these numbers: the arm experiments and the shipped TOML files
take them from here. :class:`~minattention.TwoLinkArm` owns the arm's own values (parameters,
box), which are re-exported here.

Units: angles rad, angular velocities rad/s, torques N·m, time s.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .._checks import as_float_array
from ..density import SmoothedDelta, StateGrid
from ..errors import InputValueError, ShapeError
from ..systems._arm import ARM_PARAMETERS as _ARM_PARAMETERS, ARM_STATE_LOWER, ARM_STATE_UPPER, ARM_VISCOSITY as _ARM_VISCOSITY

__all__ = [
    "ARM_PARAMETERS",
    "ARM_VISCOSITY",
    "STATE_LOWER",
    "STATE_UPPER",
    "GRID_CELLS",
    "KERNEL",
    "KERNEL_HALF_WIDTH",
    "HORIZON",
    "INTERVALS",
    "TERMINAL_WEIGHT",
    "R",
    "P_F_PRINTED",
    "P_F_POSITION",
    "END_EFFECTOR_WEIGHT",
    "EPSILON0",
    "EPSILON_TOL",
    "EXPERIMENT1_X_INIT",
    "EXPERIMENT1_GOAL",
    "EXPERIMENT2_X_INIT",
    "EXPERIMENT2_GOAL",
    "time_grid",
    "paper_arm_grid",
    "paper_arm_initial_density",
]

#: The two-link arm of Appendix A with Li & Todorov's (2004) values (the paper prints none):
#: masses (kg), lengths and joint-to-centre distances (m), inertias about the joints (kg m²).
#: The arm owns them (:mod:`minattention.systems`); the paper's setting is its default arm.
ARM_PARAMETERS = dict(_ARM_PARAMETERS)
#: Joint viscosity B (N m s / rad).
ARM_VISCOSITY = _ARM_VISCOSITY
#: The state box X = [−5, 5]² × [−300, 300]² of (q1, q2, q̇1, q̇2) (rad, rad/s).
STATE_LOWER = np.array(ARM_STATE_LOWER)
STATE_UPPER = np.array(ARM_STATE_UPPER)
#: Cells per state dimension of the density grid (spacing 10/256 rad and 600/256 rad/s).
GRID_CELLS = (256, 256, 256, 256)
#: ρ0: a smoothed Dirac delta with the cosine kernel, "compact support over eight grids"
#: (half-width 4 cells).
KERNEL = "cosine"
KERNEL_HALF_WIDTH = 4.0
#: T (s) and the number of grid intervals (12.5 ms each).
HORIZON = 0.5
INTERVALS = 40
#: γ, the terminal weight of η (and, on each hand coordinate, of the iLQR reference).
TERMINAL_WEIGHT = 1e6
#: R of the TV-LQR initial law, (N·m)⁻² s⁻¹.
R = np.diag([0.4, 1.3565])
#: P_f as printed: diag(1e5, 1, 1e5, 1) in state order; it weights q1 and q̇1 only.
P_F_PRINTED = np.diag([1e5, 1.0, 1e5, 1.0])
#: P_f read as "positions 1e5, velocities 1" in state order (the library's default reading).
P_F_POSITION = np.diag([1e5, 1e5, 1.0, 1.0])
#: The printed order applied to the hand (X, Ẋ, Y, Ẏ): the weight on (X, Y, Ẋ, Ẏ) of the
#: ``P_f = "end_effector"`` reading.
END_EFFECTOR_WEIGHT = np.diag([1e5, 1e5, 1.0, 1.0])
#: ε0, the first step size of Algorithm 1's line search, and ε_tol of its stopping rule
#: |Δη|/η ≤ ε_tol.
EPSILON0 = 2e-3
EPSILON_TOL = 5e-5
#: Experiment 1: from rest at q = 0 to the hand state φ_f = (X, Y, Ẋ, Ẏ) (m, m/s).
EXPERIMENT1_X_INIT = np.array([0.0, 0.0, 0.0, 0.0])
EXPERIMENT1_GOAL = np.array([-0.26, 0.40, 0.0, 0.0])
#: Experiment 2: another start and another goal, φ_f = (−0.32, 0.27, 0, 0) (Section IV, Figure 4).
EXPERIMENT2_X_INIT = np.array([0.1, -0.1, 0.0, 0.0])
EXPERIMENT2_GOAL = np.array([-0.32, 0.27, 0.0, 0.0])


def time_grid(horizon: float = HORIZON, intervals: int = INTERVALS) -> np.ndarray:
    """The uniform grid [intervals + 1] on [0, horizon] (s); default the paper's 40 × 12.5 ms."""
    return np.linspace(0.0, float(horizon), int(intervals) + 1)


def paper_arm_grid():
    """The paper's :class:`~minattention.density.StateGrid` for the arm: X with 256 cells per
    dimension (256⁴ ≈ 4.3·10⁹ cells)."""
    return StateGrid(STATE_LOWER, STATE_UPPER, GRID_CELLS)


def paper_arm_initial_density(x_init: Any = EXPERIMENT1_X_INIT, kernel: str = KERNEL,
                              half_width: float | None = None):
    """The paper's arm ρ0: a :class:`~minattention.density.SmoothedDelta` at ``x_init`` [4] with
    the spacing of :func:`paper_arm_grid` (default cosine kernel of half-width 4 cells: ±0.156 rad,
    ±9.4 rad/s)."""
    grid = paper_arm_grid()
    x_init = np.asarray(as_float_array(x_init, "x_init"), dtype=float)
    if x_init.shape != (4,):
        raise ShapeError(f"x_init must be an arm state (q1, q2, q̇1, q̇2) of shape (4,), got shape {x_init.shape}")
    if not bool(grid.contains(x_init)):
        raise InputValueError(f"x_init = {x_init.tolist()} lies outside the paper's box {grid!r}")
    if half_width is None and kernel == KERNEL:
        half_width = KERNEL_HALF_WIDTH
    return SmoothedDelta(x_init, grid.spacing, kernel=kernel, half_width=half_width)

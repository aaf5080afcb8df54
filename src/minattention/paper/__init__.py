"""The paper's setting in one place: its constants and the initial law of its arm.

Lee & Park, *On the Existence and Computation of Minimum Attention Optimal Control Laws*
(arXiv:1911.10135), Section IV and Appendix A. This package sits above the general core and
imports it, never the reverse:

* its constants (:mod:`._constants`): the arm's parameters and box (owned by
  :class:`~minattention.TwoLinkArm`, re-exported), the grid, ρ0, the horizon, γ, R, the readings
  of P_f, ε0 and ε_tol, the two experiments' starts and goals;
* the arm's initial law (:mod:`._arm_initial_law`): a minimum-jerk start to the inverse
  kinematics of the chosen elbow, iLQR, TV-LQR with the paper's R and P_f. Importing this
  package registers it as the arm's specialisation of :func:`minattention.initial_law`.

Values the paper does not print, or prints wrongly, are the library's readings
(``docs/paper-errata-and-choices.md``).
"""

from . import _arm_initial_law, _constants
from ._constants import (
    ARM_PARAMETERS,
    ARM_VISCOSITY,
    END_EFFECTOR_WEIGHT,
    EPSILON0,
    EPSILON_TOL,
    EXPERIMENT1_GOAL,
    EXPERIMENT1_X_INIT,
    EXPERIMENT2_GOAL,
    EXPERIMENT2_X_INIT,
    GRID_CELLS,
    HORIZON,
    INTERVALS,
    KERNEL,
    KERNEL_HALF_WIDTH,
    P_F_POSITION,
    P_F_PRINTED,
    R,
    STATE_LOWER,
    STATE_UPPER,
    TERMINAL_WEIGHT,
    paper_arm_grid,
    paper_arm_initial_density,
    time_grid,
)
from ._arm_initial_law import (
    P_F_READINGS,
    arm_initial_law,
    hand_error_cost,
    inverse_dynamics_controls,
    joint_excursion,
    minimum_jerk,
)

__all__ = [*_constants.__all__, *_arm_initial_law.__all__]  # each module's list, once

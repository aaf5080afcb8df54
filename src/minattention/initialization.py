"""The start of Algorithm 1, in one public namespace: iLQR for a reference motion, TV-LQR
around it, and the arm's initial-law pipeline with its helpers.

* :func:`ilqr` (:class:`ILQRResult`), :func:`open_loop_rollout`, :func:`trajectory_cost`,
  :func:`cost_gradient`: trajectory optimisation of a system of the protocol;
* :func:`initial_law` (:class:`InitialLawResult`): for any system, iLQR to the goal then
  :func:`~minattention.tvlqr` (:func:`general_initial_law`: straight state line with
  :func:`least_squares_controls` as the start, :func:`goal_state`, :func:`resolve_output`);
  the arm (:func:`is_arm`) keeps :func:`arm_initial_law`, from a minimum-jerk start; :func:`minimum_jerk`,
  :func:`inverse_dynamics_controls`, :func:`joint_excursion`, :func:`hand_error_cost`, and the
  accepted ``P_f`` readings :data:`P_F_READINGS`.

The implementations live in the private modules ``_ilqr`` and ``_initial_law``.
"""

from ._ilqr import ILQRResult, cost_gradient, ilqr, open_loop_rollout, trajectory_cost
from ._initial_law_general import general_initial_law, goal_state, least_squares_controls, resolve_output
from ._initial_law import (
    P_F_READINGS,
    InitialLawResult,
    arm_initial_law,
    is_arm,
    hand_error_cost,
    initial_law,
    inverse_dynamics_controls,
    joint_excursion,
    minimum_jerk,
)

__all__ = [
    "ilqr",
    "ILQRResult",
    "open_loop_rollout",
    "trajectory_cost",
    "cost_gradient",
    "initial_law",
    "arm_initial_law",
    "general_initial_law",
    "is_arm",
    "goal_state",
    "least_squares_controls",
    "resolve_output",
    "InitialLawResult",
    "minimum_jerk",
    "inverse_dynamics_controls",
    "joint_excursion",
    "hand_error_cost",
    "P_F_READINGS",
]

"""The start of Algorithm 1, in one public namespace: iLQR for a reference motion, TV-LQR
around it, and the arm's initial-law pipeline with its helpers.

* :func:`ilqr` (:class:`ILQRResult`), :func:`open_loop_rollout`, :func:`trajectory_cost`,
  :func:`cost_gradient`: trajectory optimisation of a system of the protocol;
* :func:`initial_law` (:class:`InitialLawResult`): the arm's iLQR reference from a
  minimum-jerk start, then :func:`~minattention.tvlqr`; :func:`minimum_jerk`,
  :func:`inverse_dynamics_controls`, :func:`joint_excursion`, :func:`hand_error_cost`, and the
  accepted ``P_f`` readings :data:`P_F_READINGS`.

The implementations live in the private modules ``_ilqr`` and ``_initial_law``.
"""

from ._ilqr import ILQRResult, cost_gradient, ilqr, open_loop_rollout, trajectory_cost
from ._initial_law import (
    P_F_READINGS,
    InitialLawResult,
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
    "InitialLawResult",
    "minimum_jerk",
    "inverse_dynamics_controls",
    "joint_excursion",
    "hand_error_cost",
    "P_F_READINGS",
]

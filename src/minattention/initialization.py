"""The start of Algorithm 1, in one public namespace: iLQR for a reference motion, TV-LQR
around it, for any system of the protocol.

* :func:`ilqr` (:class:`ILQRResult`), :func:`open_loop_rollout`, :func:`trajectory_cost`,
  :func:`cost_gradient`: trajectory optimisation of a system of the protocol;
* :func:`initial_law` (:class:`InitialLawResult`): iLQR to the goal then
  :func:`~minattention.tvlqr` (:func:`general_initial_law`: :func:`least_squares_controls` as the
  start, :func:`goal_state`, :func:`resolve_output`), or the system's own specialisation
  (:func:`register_initial_law`; the paper's arm registers
  :func:`minattention.paper.arm_initial_law`, from a minimum-jerk start).

The implementations live in the private modules ``_ilqr`` and ``_initial_law``.
"""

from ._ilqr import ILQRResult, cost_gradient, ilqr, open_loop_rollout, trajectory_cost
from ._initial_law import (
    InitialLawResult,
    general_initial_law,
    goal_state,
    initial_law,
    least_squares_controls,
    register_initial_law,
    resolve_output,
)

__all__ = [
    "ilqr",
    "ILQRResult",
    "open_loop_rollout",
    "trajectory_cost",
    "cost_gradient",
    "initial_law",
    "register_initial_law",
    "general_initial_law",
    "goal_state",
    "least_squares_controls",
    "resolve_output",
    "InitialLawResult",
]

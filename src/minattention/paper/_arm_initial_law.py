"""The paper's initial law for its two-link arm: minimum-jerk start, iLQR, then TV-LQR.

:func:`arm_initial_law` is registered as :class:`~minattention.TwoLinkArm`'s specialisation of
:func:`minattention.initial_law` (:func:`~minattention.initialization.register_initial_law`) when
:mod:`minattention.paper` is imported, which ``import minattention`` does.

Problem contract
----------------
Shapes: ``T`` intervals on ``ts`` [T+1] (s, default ``linspace(0, 0.5, 41)``: the paper's 40
intervals of 12.5 ms); the arm has ``n = 4`` states x = (q1, q2, q̇1, q̇2) and ``m = 2`` torques.
The goal is an end-effector state φ_f = (X, Y, Ẋ, Ẏ) (m, m/s) at ``t_T``.

1. *Reference motion* (paper, Section III: "e.g. the [iLQR] method of Li"): :func:`~minattention
   .ilqr.ilqr` minimises ``(φ(x_T) − φ_f)ᵀ W (φ(x_T) − φ_f) + Σ Δt_k u_kᵀ R_ilqr u_k`` with
   ``W = terminal_weight`` (default γ I, γ = 10⁶ as the paper's terminal weight). It starts from
   a minimum-jerk joint path from ``x_init`` to the inverse-kinematics solution of the chosen
   ``elbow`` (controls by inverse dynamics u = M(q) q̈ + b(q, q̇) at interval midpoints), not from
   zero torque: from zero torque iLQR can converge to a motion in which the forearm makes an extra
   full turn (docs/paper-errata-and-choices.md#ilqr-reference). The result's joint excursion is checked.
2. *Initial law*: :func:`~minattention.lqr.tvlqr` around (x*, u*) with the paper's P_f and R:
   ``K0 = −R⁻¹BᵀP`` (discrete analogue), ``v0 = u* − K0 x*``.

P_f reading (docs/paper-errata-and-choices.md#pf-ordering)
-------------------------------------
``P_f`` accepts a matrix [4, 4] (used as given) or a name:

* ``"printed"``: diag(1e5, 1, 1e5, 1) in state order (q1, q2, q̇1, q̇2), literally as printed: it
  weights q1 and q̇1 and leaves q2 and q̇2 almost free.
* ``"position"``: diag(1e5, 1e5, 1, 1) in state order: joint positions 1e5, velocities 1.
* ``"end_effector"``: the printed order applied to (X, Ẋ, Y, Ẏ), i.e. hand positions 1e5 and hand
  velocities 1, pulled back to the state: ``J_φᵀ diag(1e5, 1e5, 1, 1) J_φ`` with
  ``J_φ = ∂φ/∂x`` at x*_T.

**Default: ``"position"``.** Measured (``benchmarks/initial_law.py``) by closed-loop rollouts of
2000 particles drawn from the paper's initial density around x_init (cosine kernel, half-width
4 cells: ±0.156 rad, ±9.4 rad/s), discrete TV-LQR, elbow down; terminal hand-position error
mean / 95th percentile / max in mm:

=============  ====================  ===================  ===================
reading        Exp 1, g = 0          Exp 2, g = 0         Exp 1, g = 9.81
=============  ====================  ===================  ===================
printed        69 / 328 / 668        73 / 410 / 663       121 / 625 / 668
position       0.068 / 0.27 / 3.8    0.044 / 0.17 / 1.2   0.33 / 1.1 / 30
end_effector   0.31 / 1.3 / 9.4      0.23 / 0.91 / 3.9    1.0 / 5.2 / 49
=============  ====================  ===================  ===================

(hand-velocity error, Exp 1, g = 0, mean: 68, 33 and 303 mm/s). The printed matrix leaves q2
almost free, so the forearm's spread goes straight into the hand position; the terminal cost of
the attention problem is on the hand, so the reading that brings the whole cloud to φ_f is the
default. With a cloud ten times narrower the ranking of the position error is the same
(0.75 mm mean printed vs 0.005 mm position), while "printed" has a slightly smaller mean velocity
error (1.1 vs 1.9 mm/s) since it weights q̇1 by 1e5. :func:`~minattention.lqr.tvlqr` on its own
keeps the printed matrix as its default, to reproduce the paper literally.
"""

from __future__ import annotations

import warnings
from typing import Any, Literal

import jax
import jax.numpy as jnp
import numpy as np
from jax.tree_util import Partial

from .._checks import as_float_array, check_positive, check_shape, check_spd
from .._ilqr import _SystemBox, ilqr
from .._initial_law import InitialLawResult, general_initial_law, register_initial_law
from .._threads import single_threaded_blas
from ..errors import InputValueError
from ..law import check_time_grid
from ..lqr import tvlqr
from ..systems import TwoLinkArm
from . import _constants as paper

__all__ = [
    "arm_initial_law",
    "minimum_jerk",
    "inverse_dynamics_controls",
    "joint_excursion",
    "hand_error_cost",
    "P_F_READINGS",
]

#: Names accepted for ``P_f``.
P_F_READINGS = ("printed", "position", "end_effector")


# ----------------------------------------------------------------------------- pieces
def minimum_jerk(ts: Any, x_start: Any, x_end: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Quintic joint path with given end positions/velocities and zero end accelerations.

    Args:
        ts: times [K] (s); the path runs from ``ts[0]`` to ``ts[-1]``.
        x_start, x_end: joint states (q, q̇) [2p] at the two ends.
    Returns:
        (q, q̇, q̈) each [K, p] (rad, rad/s, rad/s²). With zero end velocities this is the
        minimum-jerk profile q0 + (qf − q0)(10τ³ − 15τ⁴ + 6τ⁵).
    """
    ts = np.asarray(ts, dtype=float)
    x_start, x_end = np.asarray(x_start, float), np.asarray(x_end, float)
    p = x_start.shape[0] // 2
    q0, v0, qf, vf = x_start[:p], x_start[p:], x_end[:p], x_end[p:]
    D = ts[-1] - ts[0]
    # Coefficients of q(s) = Σ a_j s^j for s in [0, D], with q''(0) = q''(D) = 0.
    a3 = (20 * (qf - q0) - (8 * vf + 12 * v0) * D) / (2 * D**3)
    a4 = (30 * (q0 - qf) + (14 * vf + 16 * v0) * D) / (2 * D**4)
    a5 = (12 * (qf - q0) - 6 * (vf + v0) * D) / (2 * D**5)
    s = (ts - ts[0])[:, None]
    q = q0 + v0 * s + a3 * s**3 + a4 * s**4 + a5 * s**5
    dq = v0 + 3 * a3 * s**2 + 4 * a4 * s**3 + 5 * a5 * s**4
    ddq = 6 * a3 * s + 12 * a4 * s**2 + 20 * a5 * s**3
    return q, dq, ddq


def inverse_dynamics_controls(system: Any, ts: Any, x_start: Any, x_end: Any) -> np.ndarray:
    """Held torques [T, 2] u_k = M(q) q̈ + b(q, q̇) of the minimum-jerk path at interval midpoints."""
    ts = np.asarray(ts, dtype=float)
    mids = 0.5 * (ts[1:] + ts[:-1])
    q, dq, ddq = minimum_jerk(np.concatenate([[ts[0]], mids, [ts[-1]]]), x_start, x_end)
    q, dq, ddq = q[1:-1], dq[1:-1], ddq[1:-1]
    # eager on purpose: jitted, XLA fuses M q̈ + b differently (last-bit changes that move the
    # iLQR reference and every law after it at the 1e-12 level)
    tau = jax.vmap(lambda a, b, c: system.mass_matrix(a) @ c + system.bias(a, b))(q, dq, ddq)
    return np.asarray(tau)


# One program instead of ~10 eagerly dispatched operations, each lowered and compiled (or loaded
# from the cache) on its own in every fresh process.
@jax.jit
def _end_effector(box, x):
    return box.system.end_effector(x)


def joint_excursion(states: Any, joint_goal: Any = None) -> tuple[np.ndarray, np.ndarray]:
    """Joint-space detour of a trajectory: (excursion [p], travel [p]) in rad.

    Args:
        states: trajectory [T+1, 2p] (q, q̇) on a uniform grid.
        joint_goal: the intended final joint state [2p] (e.g. the inverse-kinematics goal);
            default ``states[-1]``.
    Returns:
        ``excursion`` = max_k |q_k − (q_0 + (q_goal − q_0) k / T)| (deviation from the straight
        joint line to the goal; > π flags an extra turn or a final state on another branch, such
        as q2 = 2π − 1.43 instead of 1.43) and ``travel`` = Σ_k |q_{k+1} − q_k|.
    """
    X = np.asarray(states)
    p = X.shape[1] // 2
    q = X[:, :p]
    q_goal = q[-1] if joint_goal is None else np.asarray(joint_goal, float)[:p]
    frac = np.linspace(0.0, 1.0, q.shape[0])[:, None]
    line = q[0] + (q_goal - q[0]) * frac
    return np.max(np.abs(q - line), axis=0), np.sum(np.abs(np.diff(q, axis=0)), axis=0)


def hand_error_cost(system: Any, goal: jax.Array, weight: jax.Array, x: jax.Array) -> jax.Array:
    """(φ(x) − φ_f)ᵀ W (φ(x) − φ_f): the iLQR terminal cost. Bind with ``Partial(hand_error_cost,
    system, goal, weight)`` so the goal and weight are traced (no recompile per goal)."""
    e = system.end_effector(x) - goal
    return e @ weight @ e


def _boxed_hand_error_cost(box: _SystemBox, goal, weight, x):
    return hand_error_cost(box.system, goal, weight, x)


def _resolve_P_f(P_f: Any, system: Any, x_T: jax.Array) -> np.ndarray:
    if isinstance(P_f, str):
        if P_f == "printed":
            return paper.P_F_PRINTED
        if P_f == "position":
            return paper.P_F_POSITION
        if P_f == "end_effector":
            J = np.asarray(jax.jacfwd(system.end_effector)(x_T))
            Pm = J.T @ paper.END_EFFECTOR_WEIGHT @ J
            return 0.5 * (Pm + Pm.T)
        raise InputValueError(f"P_f must be a [4, 4] matrix or one of {P_F_READINGS}, got {P_f!r}")
    arr = as_float_array(P_f, "P_f")
    check_shape(arr, "P_f", (4, 4))
    return check_spd(arr, "P_f", semi=True)


def _check_arm(system: Any) -> None:
    if not isinstance(system, TwoLinkArm):
        raise TypeError(f"arm_initial_law needs the arm (TwoLinkArm), got {type(system).__name__}")


def _arm_specialisation(system: Any, x_init: Any, goal: Any, ts: Any = None, *, output: Any = None,
                        reference: Any = None, control_weight: Any = None, terminal_weight: Any = None,
                        P_f: Any = None, R: Any = None, **options: Any) -> InitialLawResult:
    """:func:`minattention.initial_law` for the arm: :func:`arm_initial_law`, with the general
    keywords mapped onto its own; with an ``output`` of its own, the general pipeline."""
    if output is not None:
        bad = sorted(set(options) & {"elbow", "reference_controls"})
        if bad:
            raise InputValueError(f"initial_law: {bad[0]!r} is an option of the arm's own initial law, not with output=")
        return general_initial_law(system, x_init, goal, ts, output=output, reference=reference,
                                   control_weight=control_weight, terminal_weight=terminal_weight,
                                   P_f="output" if P_f is None else P_f, R=R, **options)
    kw = dict(options)
    if P_f is not None:
        kw["P_f"] = P_f
    if R is not None:
        kw["R"] = R
    elif control_weight is not None:
        kw["R"] = control_weight
    if control_weight is not None:
        kw.setdefault("control_cost_weight", control_weight)
    if reference is not None:
        if "reference_controls" in kw:
            raise InputValueError("pass reference or reference_controls, not both")
        kw["reference_controls"] = reference
    return arm_initial_law(system, x_init, goal, ts, terminal_weight=terminal_weight, **kw)


def arm_initial_law(
    system: Any,
    x_init: Any,
    goal: Any,
    ts: Any = None,
    *,
    elbow: Literal["down", "up"] = "down",
    P_f: Any = "position",
    R: Any = paper.R,
    Q: Any = None,
    terminal_weight: Any = None,
    control_cost_weight: Any = None,
    lqr_method: Literal["discrete", "continuous"] = "discrete",
    substeps: int = 1,
    max_iterations: int = 100,
    tolerance: float = 1e-10,
    reference_controls: Any = None,
    control_lower: Any = None,
    control_upper: Any = None,
    throw: bool = False,
) -> InitialLawResult:
    """iLQR reference (x*, u*) to an end-effector goal, then TV-LQR: the initial law (K0, v0).

    Args:
        system: the arm (:class:`~minattention.systems.TwoLinkArm`, any gravity).
        x_init: initial state (q1, q2, q̇1, q̇2) [4] (rad, rad/s).
        goal: φ_f = (X, Y, Ẋ, Ẏ) [4] (m, m/s). Raises
            :class:`~minattention.errors.UnreachableGoalError` outside the workspace.
        ts: grid [T+1] (s); default ``linspace(0, 0.5, 41)``.
        elbow: inverse-kinematics branch of the warm start: ``"down"`` (q2 > 0) or ``"up"``.
        P_f: TV-LQR terminal weight: a [4, 4] matrix or ``"printed"``, ``"position"``
            (default), ``"end_effector"`` (module docstring: the measured choice).
        R: TV-LQR control weight [2, 2] (default the paper's diag(0.4, 1.3565)).
        Q: TV-LQR state weight [4, 4] per second (default 0, as in the paper).
        terminal_weight: W [4, 4] of the iLQR hand-error cost (default 1e6 I).
        control_cost_weight: iLQR's R [2, 2]; default ``R``.
        lqr_method: ``"discrete"`` (default; exact for the sampled-data rollout) or
            ``"continuous"``.
        substeps: RK4 steps per interval, for iLQR, TV-LQR and any rollout of the law.
        max_iterations: iLQR iteration cap (:func:`~minattention.ilqr`).
        tolerance: iLQR tolerance on the predicted relative decrease.
        reference_controls: iLQR's starting controls u [T, 2] (N·m); default (None) the
            inverse dynamics of the minimum-jerk joint path to the chosen elbow's goal. Zero torque,
            for one, can end a full forearm turn further (flagged by ``extra_turn``).
        control_lower: optional lower torque bounds [2] (N·m; −inf: none).
        control_upper: optional upper torque bounds [2] (N·m; +inf: none). With either, iLQR is
            box-constrained (:func:`~minattention.ilqr`), so the reference torques, and hence the
            law's torques on its nominal path (``K x* + v = u*``), respect it.
        throw: raise :class:`~minattention.errors.SolveError` if iLQR does not converge.

    Returns:
        :class:`InitialLawResult` (law, reference, both solver results, terminal error and the
        joint-excursion check).
    """
    _check_arm(system)
    ts = check_time_grid(paper.time_grid() if ts is None else ts)
    x_init = np.asarray(as_float_array(x_init, "x_init", (4,)))
    goal = np.asarray(as_float_array(goal, "goal", (4,)))
    if elbow not in ("down", "up"):
        raise InputValueError(f"elbow must be 'down' or 'up', got {elbow!r}")
    if terminal_weight is None:
        terminal_weight = paper.TERMINAL_WEIGHT * np.eye(4)
    W = as_float_array(terminal_weight, "terminal_weight", (4, 4))
    W = jnp.asarray(check_spd(W, "terminal_weight", semi=True))
    R = jnp.asarray(check_spd(as_float_array(R, "R", (2, 2)), "R"))
    R_ilqr = R if control_cost_weight is None else control_cost_weight  # ilqr checks it
    substeps = check_positive(substeps, "substeps", integer=True)

    # Joint goal of the chosen elbow (raises UnreachableGoalError); q1 within π of the start, so
    # the warm start does not sweep an extra turn of the shoulder. q2 keeps its branch's sign.
    x_goal = np.asarray(system.inverse_kinematics(goal, elbow=elbow), dtype=float)
    x_goal[0] = x_init[0] + np.remainder(x_goal[0] - x_init[0] + np.pi, 2 * np.pi) - np.pi

    ts_np = np.asarray(ts)
    if reference_controls is None:
        u_init = inverse_dynamics_controls(system, ts_np, x_init, x_goal)
    else:
        u_init = np.asarray(as_float_array(reference_controls, "reference_controls", (ts_np.shape[0] - 1, 2)))
    q_mj, dq_mj, _ = minimum_jerk(ts_np, x_init, x_goal)

    # The system rides in a _SystemBox: a pytree arm is traced, a plain (hashable) class static.
    terminal = Partial(_boxed_hand_error_cost, _SystemBox(system), jnp.asarray(goal), W)
    with single_threaded_blas():  # small LAPACK solves inside XLA: see minattention._threads
        ref = ilqr(
            system, ts, x_init,
            terminal_cost=terminal, control_cost_weight=R_ilqr, controls_init=u_init,
            max_iterations=max_iterations, tolerance=tolerance, substeps=substeps,
            control_lower=control_lower, control_upper=control_upper, throw=throw,
        )
        X, U = ref.states, ref.controls
        P_f_mat = _resolve_P_f(P_f, system, X[-1])
        lqr = tvlqr(system, ts, X, U, P_f=P_f_mat, R=R, Q=Q, method=lqr_method, substeps=substeps)

    err = np.asarray(_end_effector(_SystemBox(system), X[-1])) - goal
    excursion, travel = joint_excursion(X, x_goal)
    joint_goal_error = np.asarray(X[-1]) - x_goal
    extra_turn = bool(np.any(excursion > np.pi))
    if extra_turn:
        warnings.warn(
            f"initial_law: the iLQR reference deviates {excursion.max():.3g} rad from the straight "
            f"joint path to the {elbow}-elbow goal (final joint error {joint_goal_error[:2]} rad: "
            "an extra turn or the other branch); try the other elbow or another warm start",
            RuntimeWarning,
            stacklevel=2,
        )
    return InitialLawResult(
        law=lqr.law,
        states=X,
        controls=U,
        ilqr=ref,
        lqr=lqr,
        goal=goal,
        joint_goal=x_goal,
        terminal_error=err,
        position_error=float(np.linalg.norm(err[:2])),
        velocity_error=float(np.linalg.norm(err[2:])),
        joint_goal_error=joint_goal_error,
        joint_excursion=excursion,
        joint_travel=travel,
        extra_turn=extra_turn,
        P_f=np.asarray(P_f_mat),
        initial_states=np.concatenate([q_mj, dq_mj], axis=1),
        initial_controls=u_init,
        goal_state=x_goal,
        output=system.end_effector,
    )


register_initial_law(TwoLinkArm, _arm_specialisation)

"""initial_law (minattention.init): iLQR reaches the paper's goals, (K0, v0) reproduces x*, P_f, inputs."""

import jax.numpy as jnp
import numpy as np
import pytest
from jax.tree_util import Partial

import minattention as ma
from minattention.errors import InputValueError, ShapeError, UnreachableGoalError
from minattention import paper
from minattention.initialization import ilqr, initial_law, open_loop_rollout
from minattention.paper import hand_error_cost, inverse_dynamics_controls, joint_excursion, minimum_jerk

DEFAULT_TS = paper.time_grid()
DEFAULT_TERMINAL_WEIGHT = paper.TERMINAL_WEIGHT * np.eye(4)

EXPERIMENTS = {
    1: (np.array([0.0, 0.0, 0.0, 0.0]), np.array([-0.26, 0.40, 0.0, 0.0])),
    2: (np.array([0.1, -0.1, 0.0, 0.0]), np.array([-0.32, 0.27, 0.0, 0.0])),
}
CASES = [(g, e, elbow) for g in (0.0, 9.81) for e in (1, 2) for elbow in ("down", "up")]


@pytest.fixture(scope="module")
def arms():
    return {g: ma.TwoLinkArm(gravity=g) for g in (0.0, 9.81)}


@pytest.fixture(scope="module")
def results(arms):
    out = {}
    for g, e, elbow in CASES:
        x0, goal = EXPERIMENTS[e]
        out[g, e, elbow] = initial_law(arms[g], x0, goal, elbow=elbow)
    return out


@pytest.mark.parametrize("g, e, elbow", CASES)
def test_reference_reaches_the_goal_on_the_chosen_elbow(results, arms, g, e, elbow):
    res = results[g, e, elbow]
    arm = arms[g]
    x0, goal = EXPERIMENTS[e]
    assert res.ilqr.converged, res.ilqr.status
    hand = np.asarray(arm.end_effector(res.states[-1]))
    assert np.linalg.norm(hand[:2] - goal[:2]) <= 1e-3  # m
    assert np.linalg.norm(hand[2:] - goal[2:]) <= 1e-3  # m/s
    np.testing.assert_allclose(res.terminal_error, hand - goal)
    # It ends in the chosen elbow's configuration, not on the other branch or a turn further.
    np.testing.assert_allclose(res.states[-1, :2], res.joint_goal[:2], atol=1e-3)
    assert (res.states[-1, 1] > 0) == (elbow == "down")
    assert not res.extra_turn and np.all(res.joint_excursion < np.pi)
    np.testing.assert_array_equal(res.states[0], x0)
    # The reference is a trajectory of its own controls under the rollout discretisation.
    np.testing.assert_allclose(open_loop_rollout(arm, DEFAULT_TS, x0, res.controls), res.states, atol=1e-12)
    # iLQR lowered the cost from the minimum-jerk warm start, monotonically.
    assert np.all(np.diff(res.ilqr.cost_history) <= 0.0)


@pytest.mark.parametrize("g, e, elbow", CASES)
def test_closed_loop_rollout_of_K0_v0_reproduces_the_reference(results, arms, g, e, elbow):
    res = results[g, e, elbow]
    x0, _ = EXPERIMENTS[e]
    out = ma.rollout(arms[g], res.law, x0)
    np.testing.assert_allclose(out.states[0], res.states, atol=1e-6)
    np.testing.assert_allclose(out.controls[0], res.controls, atol=1e-6)
    u_grid = np.einsum("kmn,kn->km", res.law.K, res.states) + res.law.v
    np.testing.assert_allclose(u_grid[:-1], res.controls, atol=1e-9)


def test_default_grid_and_weights(results):
    res = results[0.0, 1, "down"]
    np.testing.assert_allclose(res.law.ts, np.linspace(0.0, 0.5, 41))
    assert res.law.K.shape == (41, 2, 4) and res.law.v.shape == (41, 2)
    assert res.states.shape == (41, 4) and res.controls.shape == (40, 2)
    np.testing.assert_allclose(res.P_f, paper.P_F_POSITION)
    np.testing.assert_allclose(res.lqr.P[-1], paper.P_F_POSITION)


def test_feedback_grows_towards_the_goal(results):
    # TV-LQR with a terminal weight only: the gain is small early and large near T.
    for res in results.values():
        K = np.linalg.norm(np.asarray(res.law.K), axis=(1, 2))
        assert K[-2] > 50 * K[0]


def test_position_reading_of_P_f_brings_a_particle_cloud_closer_to_the_goal(arms):
    # The reason for the default (init module docstring), measured at small scale.
    arm = arms[0.0]
    x0, goal = EXPERIMENTS[1]
    rng = np.random.default_rng(20)
    particles = x0 + rng.uniform(-1.0, 1.0, size=(64, 4)) * np.array([0.08, 0.08, 2.0, 2.0])
    errors = {}
    for reading in ("printed", "position", "end_effector"):
        res = initial_law(arm, x0, goal, P_f=reading)
        final = ma.rollout(arm, res.law, particles).states[:, -1]
        errors[reading] = np.mean(np.linalg.norm(np.asarray(arm.end_effector(final))[:, :2] - goal[:2], axis=1))
    assert errors["position"] < 0.1 * errors["printed"]
    assert errors["position"] < errors["end_effector"]
    res = initial_law(arm, x0, goal, P_f="printed")
    np.testing.assert_allclose(res.P_f, paper.P_F_PRINTED)
    custom = np.diag([2e5, 1e5, 3.0, 1.0])
    np.testing.assert_allclose(initial_law(arm, x0, goal, P_f=custom).lqr.P[-1], custom)


def test_zero_torque_start_ends_on_another_branch_and_is_flagged(arms):
    # docs/paper-errata-and-choices.md#ilqr-reference: why initial_law starts from a minimum-jerk path.
    arm = arms[0.0]
    x0, goal = EXPERIMENTS[1]
    term = Partial(hand_error_cost, arm, jnp.asarray(goal), jnp.asarray(DEFAULT_TERMINAL_WEIGHT))
    ref = ilqr(arm, DEFAULT_TS, x0, terminal_cost=term, control_cost_weight=paper.R)
    hand = np.asarray(arm.end_effector(ref.states[-1]))
    assert np.linalg.norm(hand[:2] - goal[:2]) < 1e-3  # it does reach the hand goal ...
    for elbow in ("down", "up"):  # ... but neither elbow's joint goal without a detour
        excursion, _ = joint_excursion(ref.states, arm.inverse_kinematics(goal, elbow=elbow))
        assert excursion.max() > np.pi


def test_minimum_jerk_boundary_conditions_and_inverse_dynamics(arms):
    rng = np.random.default_rng(21)
    ts = np.linspace(0.0, 0.5, 41)
    xa, xb = rng.normal(size=4), rng.normal(size=4)
    q, dq, ddq = minimum_jerk(ts, xa, xb)
    np.testing.assert_allclose([q[0], dq[0], q[-1], dq[-1]], [xa[:2], xa[2:], xb[:2], xb[2:]], atol=1e-12)
    np.testing.assert_allclose([ddq[0], ddq[-1]], 0.0, atol=1e-10)
    np.testing.assert_allclose(np.gradient(q, ts, axis=0)[1:-1], dq[1:-1], rtol=0, atol=2e-2 * np.abs(dq).max())
    # Held inverse-dynamics torques make the arm follow the path (to the hold's O(Δt²) error).
    arm = arms[9.81]
    u = inverse_dynamics_controls(arm, ts, xa, xb)
    X = np.asarray(open_loop_rollout(arm, ts, xa, u))
    assert np.max(np.abs(X[:, :2] - q)) < 0.02


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        (dict(goal=[0.9, 0.0, 0.0, 0.0]), UnreachableGoalError, r"hand position \(0.9, 0\) at distance 0.9 m is unreachable"),
        (dict(goal=[0.0, 0.0, 0.0, 0.0]), UnreachableGoalError, r"unreachable"),
        (dict(goal=[-0.26, 0.40]), ShapeError, r"goal must have shape \(4\), got shape \(2,\)"),
        (dict(x_init=[0.0, 0.0]), ShapeError, r"x_init must have shape \(4\), got shape \(2,\)"),
        (dict(elbow="sideways"), InputValueError, r"elbow must be 'down' or 'up', got 'sideways'"),
        (dict(P_f="diagonal"), InputValueError, r"P_f must be a \[4, 4\] matrix or one of \('printed', 'position', 'end_effector'\), got 'diagonal'"),
        (dict(P_f=np.triu(np.ones((4, 4)))), InputValueError, r"P_f must be symmetric"),
        (dict(P_f=-np.eye(4)), InputValueError, r"P_f must be positive semi-definite; its smallest eigenvalue is -1"),
        (dict(P_f=np.eye(3)), ShapeError, r"P_f must have shape \(4, 4\), got shape \(3, 3\)"),
        (dict(R=[[0.4, 0.0], [0.0, -1.0]]), InputValueError, r"R must be positive-definite; its smallest eigenvalue is -1"),
        (dict(R=[[0.4, 0.1], [0.0, 1.0]]), InputValueError, r"R must be symmetric"),
        (dict(R=np.eye(3)), ShapeError, r"R must have shape \(2, 2\), got shape \(3, 3\)"),
        (dict(terminal_weight=-np.eye(4)), InputValueError, r"terminal_weight must be positive semi-definite"),
        (dict(lqr_method="exact"), InputValueError, r"method must be 'discrete' or 'continuous', got 'exact'"),
    ],
)
def test_bad_inputs_raise(arms, kwargs, error, match):
    x0, goal = EXPERIMENTS[1]
    args = dict(x_init=x0, goal=goal)
    args.update(kwargs)
    with pytest.raises(error, match=match):
        initial_law(arms[0.0], args.pop("x_init"), args.pop("goal"), **args)


def test_non_arm_system_needs_a_time_grid():
    # Any system now has an initial law (tests/test_initial_law.py); only the arm's specialisation has a default grid.
    with pytest.raises(InputValueError, match=r"initial_law needs ts .* for LinearSystem: a general system has no default horizon"):
        initial_law(ma.LinearSystem(np.eye(4), np.ones((4, 2))), np.zeros(4), [-0.26, 0.4, 0.0, 0.0])


def test_extra_turn_is_flagged_and_warned(arms):
    # Make initial_law's iLQR start from zero torque (which ends on another branch, see above):
    # the joint-excursion check must flag it.
    x0, goal = EXPERIMENTS[1]
    zero_torque = np.zeros((DEFAULT_TS.shape[0] - 1, 2))
    with pytest.warns(RuntimeWarning, match=r"deviates .* rad from the straight joint path to the down-elbow goal"):
        res = initial_law(arms[0.0], x0, goal, reference_controls=zero_torque)
    assert res.extra_turn and res.joint_excursion.max() > np.pi
    assert np.abs(res.joint_goal_error[:2]).max() > np.pi

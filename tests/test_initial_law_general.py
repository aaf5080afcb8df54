"""initial_law for systems other than the arm: the closed-form optimum on a linear system, a
nonlinear swing-up, outputs smaller than the state, the iLQR starts, and bad inputs."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import minattention as ma
from minattention.errors import InputValueError, ShapeError
from minattention.initialization import goal_state, least_squares_controls
from minattention.simulate import held_step

TS = np.linspace(0.0, 2.0, 21)


def closed_form_controls(system, ts, x0, goal, W, R):
    """argmin (x_T − g)ᵀW(x_T − g) + Σ Δt uᵀRu for a linear system: one least-squares solve on
    the exact held-control RK4 maps x_{k+1} = A_d x_k + B_d u_k."""
    dt = ts[1] - ts[0]
    n, m = system.state_dim, system.control_dim
    A_d, B_d = jax.jacfwd(lambda x, u: held_step(system, x, u, 0.0, dt), argnums=(0, 1))(jnp.zeros(n), jnp.zeros(m))
    A_d, B_d = np.asarray(A_d), np.asarray(B_d)
    T = ts.shape[0] - 1
    G = np.concatenate([np.linalg.matrix_power(A_d, T - 1 - k) @ B_d for k in range(T)], axis=1)
    free = np.linalg.matrix_power(A_d, T) @ x0
    H = G.T @ W @ G + dt * np.kron(np.eye(T), R)
    return np.linalg.solve(H, G.T @ W @ (goal - free)).reshape(T, m)


@pytest.mark.parametrize("system", [ma.DoubleIntegrator(dimension=2, mass=2.0), ma.DoubleIntegrator(dimension=2, mass=2.0).as_linear()],
                         ids=["DoubleIntegrator", "LinearSystem"])
def test_linear_system_reaches_the_closed_form_optimum(system):
    x0, goal = np.array([0.0, 0.0, 0.5, 0.0]), np.array([1.0, -1.0, 0.0, 0.0])
    W, R = 1e4 * np.eye(4), np.diag([1.0, 2.0])
    res = ma.initial_law(system, x0, goal, TS, terminal_weight=W, control_weight=R)
    assert res.ilqr.converged, res.ilqr.status
    np.testing.assert_allclose(res.controls, closed_form_controls(system, TS, x0, goal, W, R), rtol=1e-8, atol=1e-8)
    # TV-LQR around the reference: K x* + v = u*, P_f = J_φᵀ W J_φ = W for the full state, R as given.
    K, v = np.asarray(res.law.K), np.asarray(res.law.v)
    np.testing.assert_allclose(np.einsum("kmn,kn->km", K[:-1], res.states[:-1]) + v[:-1], res.controls, atol=1e-9)
    np.testing.assert_allclose(res.P_f, W)
    np.testing.assert_allclose(res.goal_state, goal)
    assert res.joint_goal is None and res.velocity_error is None and res.extra_turn is False
    assert res.position_error == pytest.approx(np.linalg.norm(res.terminal_error))


def test_pendulum_swing_up_reaches_upright_and_the_law_reproduces_it():
    pend = ma.Pendulum()
    ts = np.linspace(0.0, 2.0, 41)
    res = ma.initial_law(pend, [0.0, 0.0], [np.pi, 0.0], ts)
    # the default weight 1e6 diag(1/s^2) (s: the box's half-widths 2 pi, 4 pi) lands within 1e-3
    # of the scale; the old 1e6 I within 1e-4 rad
    scale = np.array([2 * np.pi, 4 * np.pi])
    assert res.ilqr.converged and np.max(np.abs(res.terminal_error) / scale) < 1e-3
    np.testing.assert_allclose(res.ilqr.cost, ma.initial_law(pend, [0.0, 0.0], [np.pi, 0.0], ts,
                               terminal_weight=1e6 * np.diag(1 / scale**2)).ilqr.cost, rtol=1e-12)
    assert ma.initial_law(pend, [0.0, 0.0], [np.pi, 0.0], ts, terminal_weight=1e6 * np.eye(2)).position_error < 1e-4
    states = np.asarray(ma.rollout(pend, res.law, np.zeros((1, 2))).states[0])
    np.testing.assert_allclose(states, res.states, atol=1e-8)
    # Particles near x_init end near the goal under the TV-LQR law.
    x0s = np.array([[0.05, 0.0], [-0.05, 0.1], [0.0, -0.1]])
    ends = np.asarray(ma.rollout(pend, res.law, x0s).states[:, -1])
    assert np.max(np.abs(ends - [np.pi, 0.0])) < 1e-2


def test_output_smaller_than_the_state():
    """φ = position only (p = 1 < n = 2): the goal state is found by least squares, P_f = J W J."""
    di = ma.DoubleIntegrator()
    phi = lambda x: x[:1]
    res = ma.initial_law(di, [0.0, 0.0], [2.0], TS, output=phi)
    assert res.ilqr.converged and abs(res.terminal_error[0]) < 1e-4
    np.testing.assert_allclose(goal_state(phi, [2.0], [0.0, 0.0]), [2.0, 0.0], atol=1e-5)  # regularised: 2e-6 short
    # the default W is 1e6 / s^2 with s the position's half-range over the box (position_limit)
    s = di.state_box[1][0]
    np.testing.assert_allclose(res.P_f, np.diag([1e6 / s**2, 0.0]))
    assert res.output is phi


@pytest.mark.parametrize("reference", ["hold", "zero", "interpolate", "controls", "states"])
def test_every_start_gives_the_same_optimum_on_a_linear_system(reference):
    di = ma.DoubleIntegrator()
    goal = np.array([1.0, 0.0])
    base = ma.initial_law(di, [0.0, 0.0], goal, TS)
    if reference == "controls":
        reference = np.full((TS.shape[0] - 1, 1), 0.3)
    elif reference == "states":
        reference = np.linspace([0.0, 0.0], goal, TS.shape[0])
    res = ma.initial_law(di, [0.0, 0.0], goal, TS, reference=reference)
    np.testing.assert_allclose(res.controls, base.controls, atol=1e-8)


def test_least_squares_controls_recover_the_controls_of_a_trajectory():
    quad = ma.PlanarQuadrotor()
    u = np.tile(quad.hover_thrust, (20, 1)) + np.linspace(-0.2, 0.3, 40).reshape(20, 2)
    states = ma.initialization.open_loop_rollout(quad, TS, np.zeros(6), u)
    np.testing.assert_allclose(least_squares_controls(quad, TS, states), u, atol=1e-8)
    # "hold": the hover thrust holds the quadrotor where it is.
    res = ma.initial_law(quad, np.zeros(6), np.zeros(6), TS, max_iterations=2)
    np.testing.assert_allclose(res.initial_controls, np.tile(quad.hover_thrust, (20, 1)), atol=1e-10)


@pytest.mark.parametrize("kwargs, error, match", [
    (dict(ts=None), InputValueError, r"initial_law needs ts \(the time grid \[T\+1\], s\) for Pendulum"),
    (dict(goal=[1.0, 2.0, 3.0]), ShapeError, r"goal"),
    (dict(elbow="up"), InputValueError, r"'elbow' is not an option for Pendulum, which has no specialisation"),
    (dict(reference="straight"), InputValueError, r"reference must be one of \('hold', 'interpolate', 'zero'\)"),
    (dict(reference=np.zeros((3, 3))), ShapeError, r"reference must be controls \[T, m\] = \(20, 1\) or states \[T\+1, n\] = \(21, 2\)"),
    (dict(P_f="position"), InputValueError, r"P_f must be an \[n, n\] = \[2, 2\] matrix or 'output' for Pendulum"),
    (dict(control_weight=-np.eye(1)), InputValueError, r"control_weight must be positive-definite"),
])
def test_bad_inputs_are_one_clear_error(kwargs, error, match):
    args = dict(ts=TS, goal=[np.pi, 0.0])
    args.update(kwargs)
    with pytest.raises(error, match=match):
        ma.initial_law(ma.Pendulum(), [0.0, 0.0], args.pop("goal"), args.pop("ts"), **args)

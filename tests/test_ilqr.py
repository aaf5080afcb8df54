"""iLQR (minattention.ilqr): LQ exactness, adjoint gradient, NaN-safe line search, compile-once, inputs."""

from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np
import pytest
from jax.tree_util import Partial

import minattention as ma
from minattention.errors import InputValueError, ShapeError, SolveError
from minattention.initialization import cost_gradient, ilqr, open_loop_rollout, trajectory_cost

from conftest import count_compilations


def quad_terminal(target, P, x):
    e = x - target
    return e @ P @ e


def quad_running(Q, x, t):
    return x @ Q @ x


def rk4_discretisation(A, B, dt):
    n = A.shape[0]
    hA = dt * A
    Ad = np.eye(n) + hA + hA @ hA / 2 + hA @ hA @ hA / 6 + hA @ hA @ hA @ hA / 24
    Bd = dt * (np.eye(n) + hA / 2 + hA @ hA / 6 + hA @ hA @ hA / 24) @ B
    return Ad, Bd


def batch_lq_solution(Ad, Bd, x0, target, P, Q, R, dt, T):
    """Minimise Σ dt (uᵀRu + xᵀQx) + (x_T − target)ᵀP(x_T − target) as one least-squares problem."""
    n, m = Bd.shape
    # x_k = Ad^k x0 + Σ_{j<k} Ad^{k-1-j} Bd u_j  ->  X = F x0 + G U (U stacked [T m]).
    F = np.zeros(((T + 1) * n, n))
    G = np.zeros(((T + 1) * n, T * m))
    F[:n] = np.eye(n)
    for k in range(1, T + 1):
        F[k * n:(k + 1) * n] = Ad @ F[(k - 1) * n:k * n]
        G[k * n:(k + 1) * n] = Ad @ G[(k - 1) * n:k * n]
        G[k * n:(k + 1) * n, (k - 1) * m:k * m] = Bd
    W = np.zeros(((T + 1) * n, (T + 1) * n))
    for k in range(T):
        W[k * n:(k + 1) * n, k * n:(k + 1) * n] = Q * dt
    W[T * n:, T * n:] = P
    offset = np.zeros((T + 1) * n)
    offset[T * n:] = target
    H = G.T @ W @ G + np.kron(np.eye(T), R * dt)
    r = G.T @ W @ (F @ x0 - offset)
    U = -np.linalg.solve(H, r)
    return U.reshape(T, m)


def _lq_problem(seed):
    rng = np.random.default_rng(seed)
    n, m, T, dt = 3, 2, 15, 0.1
    A, B = rng.normal(size=(n, n)) * 0.5, rng.normal(size=(n, m))
    Q, R, P = np.diag(rng.uniform(0.5, 2.0, n)), np.diag(rng.uniform(0.2, 1.0, m)), 50.0 * np.eye(n)
    x0, target = rng.normal(size=n), rng.normal(size=n)
    ts = np.linspace(0.0, dt * T, T + 1)
    kwargs = dict(
        terminal_cost=Partial(quad_terminal, jnp.asarray(target), jnp.asarray(P)),
        control_cost_weight=R,
        running_state_cost=Partial(quad_running, jnp.asarray(Q)),
        controls_init=rng.normal(size=(T, m)),
    )
    Ad, Bd = rk4_discretisation(A, B, dt)
    U_lq = batch_lq_solution(Ad, Bd, x0, target, P, Q, R, dt, T)
    return ma.LinearSystem(A, B), ts, x0, kwargs, U_lq


def test_lq_problem_converges_in_one_iteration_to_the_lq_solution():
    system, ts, x0, kwargs, U_lq = _lq_problem(10)
    res = ilqr(system, ts, x0, **kwargs)
    assert res.converged and res.iterations == 1, res.status
    assert res.step_size_history[1] == 1.0 and res.regularization_history[1] == 0.0
    np.testing.assert_allclose(res.controls, U_lq, rtol=1e-8, atol=1e-10)
    assert res.cost_history[1] < res.cost_history[0]
    assert res.grad_norm_history[-1] < 1e-9 * res.cost
    assert res.states.shape == (16, 3) and res.controls.shape == (15, 2)


def test_solver_compiles_once_for_new_matrices_goals_and_weights():
    system, ts, x0, kwargs, _ = _lq_problem(13)
    ilqr(system, ts, x0, **kwargs)
    system, ts, x0, kwargs, U_lq = _lq_problem(14)  # new A, B, Q, R, P, target, x0
    with count_compilations() as compiled:
        res = ilqr(system, ts * 1.5, x0, **kwargs)  # and a new grid of the same size
    assert len(compiled) == 0
    assert res.converged and res.iterations == 1


def test_adjoint_gradient_equals_finite_differences_on_the_arm():
    arm = ma.TwoLinkArm(gravity=9.81)
    rng = np.random.default_rng(11)
    T = 20
    ts = np.linspace(0.0, 0.25, T + 1)
    x0 = np.array([0.2, 0.4, 0.5, -0.3])
    U = rng.normal(size=(T, 2)) * 2.0
    goal = jnp.array([-0.2, 0.4, 0.1, 0.0])
    hand_cost = lambda g, x: 1e3 * jnp.sum((arm.end_effector(x) - g) ** 2)
    kwargs = dict(
        terminal_cost=Partial(hand_cost, goal),
        control_cost_weight=np.diag([0.4, 1.3565]),
        running_state_cost=lambda x, t: 0.1 * jnp.sum(x[2:] ** 2) * (1.0 + t),
    )
    g = np.asarray(cost_gradient(arm, ts, x0, U, **kwargs))
    J = lambda V: float(trajectory_cost(arm, ts, x0, V, **kwargs))
    h = 1e-6
    for _ in range(3):  # random directions
        D = rng.normal(size=U.shape)
        fd = (J(U + h * D) - J(U - h * D)) / (2 * h)
        np.testing.assert_allclose(np.sum(g * D), fd, rtol=1e-6)
    for k, j in [(0, 0), (7, 1), (T - 1, 0)]:  # single coordinates, first/middle/last interval
        E = np.zeros_like(U)
        E[k, j] = 1.0
        fd = (J(U + h * E) - J(U - h * E)) / (2 * h)
        np.testing.assert_allclose(g[k, j], fd, rtol=1e-5, atol=1e-7)


def test_open_loop_rollout_is_the_simulate_rollout_with_zero_gain():
    arm = ma.TwoLinkArm()
    rng = np.random.default_rng(12)
    T = 10
    ts = np.linspace(0.0, 0.125, T + 1)
    U = rng.normal(size=(T, 2))
    x0 = np.array([0.1, 0.2, 0.0, 0.0])
    for substeps in (2,):  # substeps = 1 is checked against the iLQR states in test_initial_law
        X = open_loop_rollout(arm, ts, x0, U, substeps=substeps)
        law = ma.AffineLaw(ts, np.zeros((T + 1, 2, 4)), np.concatenate([U, U[-1:]]))
        ref = ma.rollout(arm, law, x0, substeps=substeps)
        np.testing.assert_array_equal(X, ref.states[0])


def _nan_region_cost(x):
    # Quadratic pull to 2, but NaN beyond 1.5: the full Newton step lands in the NaN region.
    return 100.0 * (x[0] - 2.0) ** 2 + jnp.where(x[0] > 1.5, jnp.nan, 0.0)


def test_line_search_rejects_non_finite_trials():
    T = 10
    res = ilqr(
        ma.LinearSystem([[0.0]], [[1.0]]), np.linspace(0.0, 1.0, T + 1), [0.0],
        terminal_cost=_nan_region_cost, control_cost_weight=[[1.0]], max_iterations=30,
    )
    assert np.isfinite(res.cost) and np.all(np.isfinite(res.states))
    assert np.all(np.diff(res.cost_history) <= 0.0)
    assert res.step_size_history[1] == 0.5  # α = 1 gave NaN and was rejected
    assert np.any(res.step_size_history[1:] == 0.0) and res.regularization_history.max() > 0.0  # LM kicked in
    assert not res.converged  # the optimum lies in the NaN region: no false convergence
    assert float(res.states[-1, 0]) <= 1.5
    assert res.cost < res.cost_history[0]


@dataclass(frozen=True)
class _Pendulum:
    """A plain (non-pytree) user class: compiled in as a static constant."""

    state_dim: int = 2
    control_dim: int = 1

    def dynamics(self, x, u, t):
        return jnp.array([x[1], -9.81 * jnp.sin(x[0]) + u[0]])


def test_plain_user_class_system_swings_up():
    ts = np.linspace(0.0, 2.0, 41)
    res = ilqr(
        _Pendulum(), ts, [0.0, 0.0],
        terminal_cost=lambda x: 1e3 * ((x[0] - np.pi) ** 2 + x[1] ** 2), control_cost_weight=[[0.01]],
        running_state_cost=lambda x, t: 0.0 * x[0],
    )
    assert res.converged, res.status
    assert abs(float(res.states[-1, 0]) - np.pi) < 0.05 and abs(float(res.states[-1, 1])) < 0.1
    assert np.all(np.diff(res.cost_history) <= 0.0)


def test_throw_raises_solve_error_when_not_converged():
    with pytest.raises(SolveError, match=r"ilqr did not converge after 30 iterations: not converged: max_iterations reached"):
        ilqr(
            ma.LinearSystem([[0.0]], [[1.0]]), np.linspace(0.0, 1.0, 11), [0.0],
            terminal_cost=_nan_region_cost, control_cost_weight=[[1.0]], max_iterations=30, throw=True,
        )


@dataclass(frozen=True)
class _Dummy:
    state_dim: int = 2
    control_dim: int = 1


@pytest.mark.parametrize(
    "change, error, match",
    [
        (dict(control_cost_weight=[[1.0, 2.0], [0.0, 1.0]]), ShapeError, r"control_cost_weight must have shape \(1, 1\), got shape \(2, 2\)"),
        (dict(control_cost_weight=[[-1.0]]), InputValueError, r"control_cost_weight must be positive-definite; its smallest eigenvalue is -1"),
        (dict(x0=[0.0, 0.0, 0.0]), ShapeError, r"x0 must have shape \(2\), got shape \(3,\)"),
        (dict(controls_init=np.zeros((11, 1))), ShapeError, r"controls_init must have shape \[T, m\] = \(10, 1\) \(one held control per interval of ts\), got shape \(11, 1\)"),
        (dict(terminal_cost=lambda x: x), ShapeError, r"terminal_cost\(x\) must return a scalar, got shape \(2,\)"),
        (dict(terminal_cost=3.0), TypeError, r"terminal_cost must be a function, got float"),
        (dict(running_state_cost=lambda x: x @ x), ShapeError, r"running_state_cost\(x, t\) could not be evaluated"),
        (dict(ts=np.array([0.0, 0.2, 0.1] + list(np.linspace(0.3, 1, 8)))), InputValueError, r"ts must be strictly increasing; ts\[2\] = 0.1 <= ts\[1\] = 0.2"),
        (dict(max_iterations=0), InputValueError, r"max_iterations must be >= 1, got 0"),
        (dict(mu_factor=1.0), InputValueError, r"mu_factor must be > 1"),
        (dict(x0=[np.nan, 0.0]), InputValueError, r"x0 contains 1 NaN/inf"),
    ],
)
def test_bad_inputs_raise(change, error, match):
    args = dict(
        system=ma.LinearSystem(np.eye(2), np.ones((2, 1))), ts=np.linspace(0.0, 1.0, 11), x0=[0.0, 0.0],
        terminal_cost=lambda x: x @ x, control_cost_weight=[[1.0]],
    )
    args.update(change)
    with pytest.raises(error, match=match):
        ilqr(args.pop("system"), args.pop("ts"), args.pop("x0"), **args)


def _weighted_distance(goal, x):
    return jnp.sum((x - goal) ** 2, axis=-1)


def test_remembered_cost_check_is_keyed_on_the_bound_shapes():
    """The scalar check of a terminal cost is remembered per function *and* bound shapes: a
    Partial that passed with a goal [2] is checked again (and fails) with a goal [3, 2]."""
    system, ts = ma.LinearSystem(np.eye(2), np.ones((2, 1))), np.linspace(0.0, 1.0, 11)
    good = Partial(_weighted_distance, jnp.ones(2))
    for _ in range(2):  # the second call takes the remembered check
        assert ilqr(system, ts, [0.0, 0.0], terminal_cost=good, control_cost_weight=[[1.0]]).converged
    with pytest.raises(ShapeError, match=r"terminal_cost\(x\) must return a scalar, got shape \(3,\)"):
        ilqr(system, ts, [0.0, 0.0], terminal_cost=Partial(_weighted_distance, jnp.ones((3, 2))),
             control_cost_weight=[[1.0]])


def test_control_weight_must_be_symmetric():
    with pytest.raises(InputValueError, match=r"control_cost_weight must be symmetric; max \|control_cost_weight - control_cost_weight\^T\| = 1"):
        ilqr(ma.LinearSystem(np.eye(2), np.eye(2)), np.linspace(0, 1, 5), [0.0, 0.0], terminal_cost=lambda x: x @ x,
             control_cost_weight=[[1.0, 1.0], [0.0, 1.0]])


def test_system_protocol_is_checked():
    with pytest.raises(TypeError, match=r"system _Dummy lacks 'dynamics'"):
        ilqr(_Dummy(), np.linspace(0, 1, 5), [0.0, 0.0], terminal_cost=lambda x: x @ x, control_cost_weight=[[1.0]])

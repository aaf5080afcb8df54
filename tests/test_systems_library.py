"""The library's systems: physics invariants under RK4, finite-difference Jacobians, equilibria,
parameter checks, hashing and the pytree round trip."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import minattention as ma
from minattention.errors import InputValueError
from minattention.simulate import held_step

SYSTEMS = {
    "double_integrator": ma.DoubleIntegrator(dimension=2),
    "pendulum": ma.Pendulum(),
    "cartpole": ma.CartPole(),
    "unicycle": ma.Unicycle(),
    "planar_quadrotor": ma.PlanarQuadrotor(),
}


def free_motion(system, x0, u, duration=2.0, steps=400):
    """States [steps+1, n] under held controls u by RK4 (the rollout's step)."""
    dt = duration / steps
    step = jax.jit(lambda x, k: held_step(system, x, jnp.asarray(u, float), k * dt, dt))
    xs = [jnp.asarray(x0, float)]
    for k in range(steps):
        xs.append(step(xs[-1], k))
    return np.asarray(jnp.stack(xs))


@pytest.mark.parametrize("name", sorted(SYSTEMS))
def test_protocol_box_output_hash_and_pytree(name):
    system = SYSTEMS[name]
    ma.validate_system(system)
    lo, hi = system.state_box
    assert lo.shape == hi.shape == (system.state_dim,) and np.all(lo < hi)
    x = jnp.asarray(0.5 * (lo + hi) + 0.1)
    np.testing.assert_array_equal(system.output(x), x)
    assert type(system)(**system.__dict__) == system and hash(type(system)(**system.__dict__)) == hash(system)
    leaves, treedef = jax.tree_util.tree_flatten(system)
    assert leaves == [] and jax.tree_util.tree_unflatten(treedef, leaves) == system


@pytest.mark.parametrize("name", sorted(SYSTEMS))
def test_jacobians_match_central_differences(name, rng):
    system = SYSTEMS[name]
    n, m = system.state_dim, system.control_dim
    lo, hi = system.state_box
    x = jnp.asarray(rng.uniform(0.3 * lo, 0.3 * hi))
    u = jnp.asarray(rng.normal(size=m))
    A, B = ma.linearize(system, x, u)
    h = 1e-6
    fd_A = np.stack([(system.dynamics(x + h * e, u, 0.0) - system.dynamics(x - h * e, u, 0.0)) / (2 * h)
                     for e in np.eye(n)], axis=1)
    fd_B = np.stack([(system.dynamics(x, u + h * e, 0.0) - system.dynamics(x, u - h * e, 0.0)) / (2 * h)
                     for e in np.eye(m)], axis=1)
    np.testing.assert_allclose(A, fd_A, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(B, fd_B, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("name, x0", [
    ("pendulum", [2.5, 0.3]),
    ("cartpole", [0.2, 2.0, 0.5, -1.0]),
    ("planar_quadrotor", [0.0, 1.0, 0.3, 1.0, 2.0, 0.5]),
    ("double_integrator", [1.0, -1.0, 0.5, 0.2]),
])
def test_energy_is_conserved_without_inputs_or_damping(name, x0):
    system = SYSTEMS[name]
    xs = free_motion(system, x0, np.zeros(system.control_dim))
    energy = np.asarray(jax.vmap(system.energy)(jnp.asarray(xs)))
    scale = max(1.0, abs(energy[0]))
    assert np.max(np.abs(energy - energy[0])) <= 1e-6 * scale


def test_cartpole_conserves_horizontal_momentum_without_force():
    system = SYSTEMS["cartpole"]
    xs = free_motion(system, [0.0, 1.0, 0.3, 2.0], [0.0])
    p = np.asarray(jax.vmap(system.momentum)(jnp.asarray(xs)))
    np.testing.assert_allclose(p, p[0], atol=1e-8)


def test_pendulum_damping_dissipates_energy():
    system = ma.Pendulum(damping=0.2)
    energy = np.asarray(jax.vmap(system.energy)(jnp.asarray(free_motion(system, [2.0, 0.0], [0.0]))))
    assert np.all(np.diff(energy) <= 1e-12) and energy[-1] < energy[0] - 0.1


@pytest.mark.parametrize("name, x, u", [
    ("pendulum", [0.0, 0.0], [0.0]),
    ("pendulum", [np.pi, 0.0], [0.0]),
    ("cartpole", [1.3, 0.0, 0.0, 0.0], [0.0]),
    ("cartpole", [-0.4, np.pi, 0.0, 0.0], [0.0]),
    ("unicycle", [1.0, -2.0, 0.7], [0.0, 0.0]),
    ("planar_quadrotor", [1.0, 2.0, 0.0, 0.0, 0.0, 0.0], ma.PlanarQuadrotor().hover_thrust),
    ("double_integrator", [3.0, -1.0, 0.0, 0.0], [0.0, 0.0]),
])
def test_known_equilibria(name, x, u):
    np.testing.assert_allclose(SYSTEMS[name].dynamics(jnp.asarray(x), jnp.asarray(u, float), 0.0), 0.0, atol=1e-12)


def test_upright_pendulum_is_unstable_and_hanging_is_stable():
    A, _ = ma.linearize(SYSTEMS["pendulum"], jnp.array([np.pi, 0.0]), jnp.zeros(1))
    assert np.max(np.linalg.eigvals(np.asarray(A)).real) > 0  # sqrt(g / l) = 3.13 1/s
    np.testing.assert_allclose(np.max(np.linalg.eigvals(np.asarray(A)).real), np.sqrt(9.81), rtol=1e-12)
    A, _ = ma.linearize(SYSTEMS["pendulum"], jnp.zeros(2), jnp.zeros(1))
    np.testing.assert_allclose(np.linalg.eigvals(np.asarray(A)).real, 0.0, atol=1e-12)


def test_unicycle_runs_a_circle_of_radius_v_over_omega_and_never_slides():
    v, w = 1.0, 0.5
    xs = free_motion(SYSTEMS["unicycle"], [0.0, 0.0, 0.0], [v, w], duration=4.0)
    t = np.linspace(0.0, 4.0, xs.shape[0])
    exact = np.stack([v / w * np.sin(w * t), v / w * (1 - np.cos(w * t)), w * t], axis=1)
    np.testing.assert_allclose(xs, exact, atol=1e-9)
    f = jax.vmap(lambda x, u: SYSTEMS["unicycle"].dynamics(x, u, 0.0))
    rng = np.random.default_rng(0)
    X, U = jnp.asarray(rng.normal(size=(50, 3))), jnp.asarray(rng.normal(size=(50, 2)))
    xd = np.asarray(f(X, U))
    np.testing.assert_allclose(xd[:, 0] * np.sin(X[:, 2]) - xd[:, 1] * np.cos(X[:, 2]), 0.0, atol=1e-12)


def test_double_integrator_is_the_linear_system_it_says():
    di = ma.DoubleIntegrator(dimension=2, mass=2.0)
    lin = di.as_linear()
    x, u = jnp.arange(4.0), jnp.array([1.0, -3.0])
    np.testing.assert_allclose(di.dynamics(x, u), lin.dynamics(x, u))
    np.testing.assert_allclose(di.dynamics(x, u), [2.0, 3.0, 0.5, -1.5])


@pytest.mark.parametrize("make, match", [
    (lambda: ma.Pendulum(mass=-1.0), r"Pendulum.mass must be a finite positive number, got -1.0"),
    (lambda: ma.CartPole(length=0.0), r"CartPole.length must be a finite positive number"),
    (lambda: ma.Pendulum(damping=-0.1), r"Pendulum.damping must be a finite number >= 0"),
    (lambda: ma.DoubleIntegrator(dimension=0), r"dimension must be an integer >= 1"),
    (lambda: ma.PlanarQuadrotor(gravity=float("nan")), r"PlanarQuadrotor.gravity must be a finite number"),
])
def test_bad_parameters_are_one_clear_error(make, match):
    with pytest.raises(InputValueError, match=match):
        make()

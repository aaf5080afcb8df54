"""Attention cost: closed-form values, the centred stencil's blind spot, box moments."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import minattention as ma
from minattention import AttentionProblem
from minattention.cost import attention_terms, box_moments, grid_oscillation, trapezoid_weights

from conftest import Gaussian as _Gaussian, count_compilations


def _problem(**kw):
    system = ma.LinearSystem([[0.0, 1.0], [0.0, -0.1]], [[0.0], [1.0]])
    ts = jnp.linspace(0.0, 1.0, 11)
    base = dict(
        goal=[1.0, 0.0], output=lambda x: x, terminal_weight=10.0,
        state_lower=[-10.0, -10.0], state_upper=[10.0, 10.0], num_particles=32, seed=3,
    )
    base.update(kw)
    return AttentionProblem(system, ts, _Gaussian([0.0, 0.0], [0.1, 0.1]), **base), system, ts


def test_trapezoid_weights_integrate_linear_exactly():
    ts = jnp.array([0.0, 0.1, 0.35, 0.5, 1.0])
    w = trapezoid_weights(ts)
    assert float(jnp.sum(w)) == pytest.approx(1.0)
    assert float(jnp.sum(w * (3 * ts + 2))) == pytest.approx(1.5 + 2.0)


def test_state_attention_is_integral_of_gain_norm():
    problem, _, ts = _problem()
    K = jnp.array([[-2.0, -3.0]])
    law = ma.AffineLaw.constant(ts, K, jnp.zeros(1))
    terms = attention_terms(problem, law)
    assert float(terms.state_attention) == pytest.approx(13.0 * 1.0, rel=1e-12)


def test_time_attention_of_linear_feedforward_is_exact():
    # v(t) = c t with K = 0: du/dt = c, ∫|c|² dt = c² T for every stencil and derivative.
    for deriv in ("total", "partial"):
        for stencil in ("difference", "centred"):
            problem, _, ts = _problem(time_derivative=deriv, time_stencil=stencil)
            law = ma.AffineLaw(ts, jnp.zeros((11, 1, 2)), 2.5 * ts[:, None])
            terms = attention_terms(problem, law)
            assert float(terms.time_attention) == pytest.approx(2.5**2, rel=1e-12), (deriv, stencil)
            assert float(terms.state_attention) == 0.0


def test_centred_stencil_is_blind_to_zigzag_but_difference_is_not():
    problem_c, _, ts = _problem(time_stencil="centred", time_derivative="partial")
    problem_d, _, _ = _problem(time_stencil="difference", time_derivative="partial")
    zigzag = (-1.0) ** jnp.arange(11)
    law = ma.AffineLaw(ts, jnp.zeros((11, 1, 2)), zigzag[:, None])
    centred = float(attention_terms(problem_c, law).time_attention)
    diff = float(attention_terms(problem_d, law).time_attention)
    # Only the one-sided end stencils see anything; the interior is exactly zero.
    dt = 0.1
    assert centred == pytest.approx(2 * 0.5 * dt * (2 / dt) ** 2, rel=1e-12)
    assert diff == pytest.approx(10 * 4 / dt, rel=1e-12)
    assert diff > 9 * centred


def test_total_derivative_includes_feedback_through_dynamics():
    # With K constant and v = 0 the partial derivative vanishes; the total does not: du/dt = K f.
    problem_t, system, ts = _problem(time_derivative="total")
    problem_p, _, _ = _problem(time_derivative="partial")
    law = ma.AffineLaw.constant(ts, jnp.array([[-1.0, -1.0]]), jnp.array([1.0]))
    assert float(attention_terms(problem_p, law).time_attention) == 0.0
    total = float(attention_terms(problem_t, law).time_attention)
    states = ma.rollout(system, law, problem_t.particles).states
    u = np.einsum("mn,ikn->ikm", np.asarray(law.K[0]), np.asarray(states)) + 1.0
    expected = np.mean(np.sum(np.diff(u, axis=1)[..., 0] ** 2 / 0.1, axis=1))
    assert total == pytest.approx(expected, rel=1e-12)
    assert total > 0


def test_box_moments_match_uniform_samples():
    lower = jnp.array([-1.0, 0.0, 2.0])
    upper = jnp.array([1.0, 3.0, 2.5])
    volume, mean, second = box_moments(lower, upper)
    rng = np.random.default_rng(0)
    xs = rng.uniform(np.asarray(lower), np.asarray(upper), size=(400_000, 3))
    assert float(volume) == pytest.approx(2.0 * 3.0 * 0.5)
    np.testing.assert_allclose(mean, xs.mean(0), atol=5e-3)
    np.testing.assert_allclose(second, xs.T @ xs / len(xs), atol=2e-2)


def test_box_attention_closed_form_equals_monte_carlo_integral():
    problem, _, ts = _problem(attention_domain="box", time_derivative="partial")
    rng = np.random.default_rng(1)
    K = jnp.asarray(rng.normal(size=(11, 1, 2)))
    v = jnp.asarray(rng.normal(size=(11, 1)))
    law = ma.AffineLaw(ts, K, v)
    terms = attention_terms(problem, law)
    # Monte Carlo over the box of ∫∫ |ΔK/Δt x + Δv/Δt|² dx dt (difference stencil).
    xs = rng.uniform(-10, 10, size=(200_000, 2))
    dK = np.diff(np.asarray(K), axis=0) / 0.1
    dv = np.diff(np.asarray(v), axis=0) / 0.1
    rate = np.einsum("kmn,in->kim", dK, xs) + dv[:, None]
    mc = 400.0 * np.sum(0.1 * np.mean(np.sum(rate**2, -1), axis=1))
    assert float(terms.time_attention) == pytest.approx(mc, rel=1e-2)
    assert float(terms.state_attention) == pytest.approx(400.0 * float(jnp.sum(trapezoid_weights(ts) * jnp.sum(K**2, (1, 2)))))


def test_terminal_cost_is_weighted_mean_squared_error():
    problem, system, ts = _problem(terminal_matrix=[[2.0, 0.0], [0.0, 0.5]])
    law = ma.AffineLaw.constant(ts, jnp.zeros((1, 2)), jnp.array([0.3]))
    terms = attention_terms(problem, law)
    final = np.asarray(ma.rollout(system, law, problem.particles).states[:, -1])
    err = final - np.array([1.0, 0.0])
    expected = 10.0 * np.mean(2.0 * err[:, 0] ** 2 + 0.5 * err[:, 1] ** 2)
    assert float(terms.terminal) == pytest.approx(expected, rel=1e-12)
    assert float(terms.total) == pytest.approx(float(terms.terminal + terms.state_attention + terms.time_attention))


def test_attention_weights_scale_terms():
    problem, _, ts = _problem()
    law = ma.AffineLaw(ts, jnp.ones((11, 1, 2)), ts[:, None])
    base = attention_terms(problem, law)
    scaled = attention_terms(problem.replace(attention_weight=0.5, time_attention_weight=4.0), law)
    assert float(scaled.state_attention) == pytest.approx(0.5 * float(base.state_attention))
    assert float(scaled.time_attention) == pytest.approx(2.0 * float(base.time_attention))
    assert float(scaled.terminal) == float(base.terminal)


def test_grid_oscillation_measure():
    t = jnp.linspace(0, 1, 41)
    assert float(grid_oscillation(jnp.sin(2 * t))) < 1e-3
    assert float(grid_oscillation((-1.0) ** jnp.arange(41))) == pytest.approx(1.0, abs=0.03)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(attention_domain="everywhere"), "attention_domain must be one of 'density', 'box'"),
        (dict(time_derivative="full"), "time_derivative must be one of"),
        (dict(time_stencil="spline"), "time_stencil must be one of"),
        (dict(terminal_weight=0.0), r"terminal_weight \(gamma\) must be > 0, got 0.0"),
        (dict(terminal_weight=-1.0), r"must be > 0, got -1.0"),
        (dict(num_particles=0), "num_particles must be >= 1, got 0"),
        (dict(attention_weight=-1.0), "attention_weight must be >= 0.0"),
        (dict(state_lower=[1.0, 1.0], state_upper=[0.0, 2.0]), "state box is empty or inverted"),
        (dict(goal=[1.0, 0.0, 0.0]), r"goal must have shape \(2\), got shape \(3,\)"),
        (dict(goal=[np.nan, 0.0]), "goal contains 1 NaN/inf"),
        (dict(terminal_matrix=[[1.0, 2.0], [0.0, 1.0]]), "terminal_matrix must be symmetric"),
        (dict(seed=-1), r"seed = -1 is out of range; accepted: integers 0 <= seed < 2\*\*63"),
        (dict(seed=2**63), r"seed = 9223372036854775808 is out of range"),
        (dict(seed=1.5), r"seed must be an integer 0 <= seed < 2\*\*63, got 1.5 \(float\)"),
        (dict(grid_cells=0), r"grid_cells must be an integer >= 1 or \[n\] = \[2\] such integers, got 0"),
        (dict(grid_cells=[4, 4, 4]), r"grid_cells must be an integer >= 1 or \[n\] = \[2\] such integers"),
    ],
)
def test_problem_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        _problem(**kwargs)


def test_initial_state_outside_box_is_rejected():
    with pytest.raises(ma.InputValueError, match="32 of 32 initial particles lie outside the state box"):
        _problem(state_lower=[5.0, -1.0], state_upper=[6.0, 1.0])


def test_a_system_without_a_state_box_needs_one():
    system = ma.LinearSystem(np.eye(4), np.ones((4, 2)))  # 4 states, 2 controls: not the arm
    with pytest.raises(ma.InputValueError, match=r"LinearSystem has no state_box: pass state_lower and state_upper .*\[n\] = \[4\]"):
        AttentionProblem(system, jnp.linspace(0, 1, 5), _Gaussian(np.zeros(4), np.ones(4)), np.zeros(4), output=lambda x: x)
    arm = ma.TwoLinkArm()  # the arm knows its box: the paper's
    problem = AttentionProblem(arm, jnp.linspace(0, 0.5, 5), ma.paper_arm_initial_density(), ma.paper.EXPERIMENT1_GOAL,
                               num_particles=4)
    np.testing.assert_array_equal(problem.state_upper, ma.paper.STATE_UPPER)
    assert problem.grid == ma.paper.paper_arm_grid()


def test_problem_is_a_pytree_whose_arrays_are_traced_and_choices_static():
    problem, _, _ = _problem()
    leaves, treedef = jax.tree_util.tree_flatten(problem)
    assert any(leaf is problem.particles for leaf in leaves) and any(leaf is problem.goal for leaf in leaves)
    again = jax.tree_util.tree_unflatten(treedef, leaves)
    assert again.attention_domain == problem.attention_domain and again.seed == problem.seed
    moved = problem.replace(goal=[0.5, 0.0], terminal_weight=3.0, attention_weight=0.5)
    assert jax.tree_util.tree_structure(moved) == treedef  # same compiled code
    assert np.array_equal(np.asarray(moved.particles), np.asarray(problem.particles))  # not redrawn
    assert jax.tree_util.tree_structure(problem.replace(time_stencil="centred")) != treedef
    other_seed = problem.replace(seed=4)
    assert jax.tree_util.tree_structure(other_seed) == treedef  # provenance is not compared
    assert not np.array_equal(np.asarray(other_seed.particles), np.asarray(problem.particles))
    law = ma.AffineLaw.constant(problem.ts, jnp.zeros((1, 2)), jnp.zeros(1))
    attention_terms(problem, law)
    with count_compilations() as compiled:
        terms = attention_terms(moved, law)
    assert len(compiled) == 0
    error = np.asarray(ma.rollout(problem.system, law, problem.particles).states[:, -1]) - [0.5, 0.0]
    W = np.asarray(moved.terminal_matrix)  # the default diag(1/s^2), kept by replace
    np.testing.assert_array_equal(W, np.asarray(problem.terminal_matrix))
    assert float(terms.terminal) == pytest.approx(3.0 * float(np.mean(np.einsum("ip,pq,iq->i", error, W, error))), rel=1e-12)
    fresh = problem.with_particles(np.zeros((5, 2)))
    assert fresh.num_particles == 5 and jax.tree_util.tree_structure(fresh) == treedef

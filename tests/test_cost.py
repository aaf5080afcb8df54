"""Attention cost: closed-form values, the centred stencil's blind spot, box moments."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import minattention as ma
from minattention.cost import attention_terms, box_moments, grid_oscillation, trapezoid_weights
from minattention.problem import AttentionProblem


class _Gaussian:
    """Minimal isotropic Gaussian ρ0 for tests (sample + log_pdf)."""

    def __init__(self, mean, std):
        self.mean = jnp.asarray(mean, jnp.float64)
        self.std = jnp.asarray(std, jnp.float64)

    def sample(self, key, num):
        return self.mean + self.std * jax.random.normal(key, (num, self.mean.shape[0]))

    def log_pdf(self, x):
        z = (x - self.mean) / self.std
        return -0.5 * jnp.sum(z**2, -1) - jnp.sum(jnp.log(self.std)) - 0.5 * self.mean.shape[0] * jnp.log(2 * jnp.pi)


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
    ],
)
def test_problem_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        _problem(**kwargs)


def test_initial_state_outside_box_is_rejected():
    problem, _, _ = _problem(state_lower=[5.0, -1.0], state_upper=[6.0, 1.0])
    with pytest.raises(ma.InputValueError, match="initial particles lie outside the state box"):
        problem.particles

"""Control and state bounds over the particle cloud: the penalty term of η, its gradient, the
violation report, validation (first part of the limits issue; the fused Gauss–Newton path does
not cover bounded problems yet: they take the generic Jacobian)."""

import jax.numpy as jnp
import numpy as np
import pytest

import minattention as ma
from minattention import AttentionProblem, GaussNewton, attention_terms, bound_violations, exact_gradient

from conftest import Gaussian


def _problem(**kw):
    system = ma.LinearSystem([[0.0, 1.0], [-1.0, -0.2]], [[0.0], [1.0]])
    ts = jnp.linspace(0.0, 1.0, 9)
    base = dict(goal=[0.5, 0.0], output=lambda x: x, terminal_weight=50.0, state_lower=[-10.0, -10.0],
                state_upper=[10.0, 10.0], num_particles=16, seed=1)
    base.update(kw)
    return AttentionProblem(system, ts, Gaussian([0.0, 0.0], [0.05, 0.05]), **base)


def test_an_unbounded_problem_has_no_bound_term():
    problem = _problem()
    law = ma.AffineLaw.constant(problem.ts, jnp.array([[-1.0, -0.5]]), jnp.array([0.5]))
    terms = attention_terms(problem, law)
    assert float(terms.bounds) == 0.0
    assert float(terms.total) == float(terms.terminal + terms.state_attention + terms.time_attention)
    assert not problem.has_control_bounds and not problem.has_state_bounds
    assert np.all(np.isinf(np.asarray(problem.control_upper)))


def test_control_penalty_is_the_integral_of_the_squared_excess():
    # K = 0: every particle applies u = v = 2 at every applied time; the bound 1.5 is exceeded by 0.5
    problem = _problem(control_upper=[1.5], bound_weight=40.0)
    law = ma.AffineLaw.constant(problem.ts, jnp.zeros((1, 2)), jnp.array([2.0]))
    expected = 40.0 * 1.0 * 0.5**2  # w Σ_k Δt_k (excess)² over T = 1 s
    assert float(attention_terms(problem, law).bounds) == pytest.approx(expected, rel=1e-12)
    report = bound_violations(problem, law)
    np.testing.assert_allclose(report["control_max"], [0.5], rtol=1e-12)
    assert report["control_fraction"] == 1.0 and report["state_fraction"] == 0.0


def test_state_limits_penalise_only_the_limited_component():
    # u = 0, x2 decays from ~0: limit x2 <= -1 (violated by ~1 everywhere), x1 unlimited
    problem = _problem(state_limit_lower=[-np.inf, -np.inf], state_limit_upper=[np.inf, -1.0], bound_weight=1.0)
    law = ma.AffineLaw.constant(problem.ts, jnp.zeros((1, 2)), jnp.zeros(1))
    states = np.asarray(ma.rollout(problem.system, law, problem.particles).states)
    excess = np.maximum(states[:, 1:, 1] + 1.0, 0.0)
    expected = np.sum(np.diff(np.asarray(problem.ts))[None, :] * excess**2) / problem.num_particles
    assert float(attention_terms(problem, law).bounds) == pytest.approx(expected, rel=1e-12)
    assert bound_violations(problem, law)["state_max"][0] == 0.0


def test_gradient_with_active_bounds_matches_central_differences():
    problem = _problem(control_lower=[-0.3], control_upper=[0.4], bound_weight=100.0)
    rng = np.random.default_rng(2)
    law = ma.AffineLaw.constant(problem.ts, jnp.array([[-1.0, -0.5]]), jnp.array([0.5]))
    law = law.replace(v=law.v + 0.1 * rng.normal(size=law.v.shape))
    _, gK, gv = exact_gradient(problem, law)
    total = lambda lw: float(attention_terms(problem, lw).total)
    h = 1e-6
    for k in (0, 3, 7):
        e = jnp.zeros_like(law.v).at[k, 0].set(h)
        fd = (total(law.replace(v=law.v + e)) - total(law.replace(v=law.v - e))) / (2 * h)
        assert float(gv[k, 0]) == pytest.approx(fd, rel=1e-5, abs=1e-8)


def test_gauss_newton_pulls_the_cloud_inside_the_bounds():
    free = _problem()
    law = ma.AffineLaw.constant(free.ts, jnp.array([[-1.0, -0.5]]), jnp.array([0.5]))
    unbounded = ma.solve(free, law, GaussNewton(), max_iterations=100, tolerance=1e-10)
    bound = 0.6 * float(np.max(np.abs(np.asarray(ma.rollout(free.system, unbounded.law, free.particles).controls))))
    bounded = free.replace(control_lower=[-bound], control_upper=[bound], bound_weight=1e6)
    before = bound_violations(bounded, unbounded.law)
    sol = ma.solve(bounded, unbounded.law, GaussNewton(), max_iterations=200, tolerance=1e-10)
    after = bound_violations(bounded, sol.law)
    assert before["control_max"][0] > 0.05 * bound
    assert after["control_max"][0] < 1e-2 * before["control_max"][0]
    assert np.all(np.diff(sol.eta_history) < 0) and sol.final_terms["bounds"] < 1e-2 * sol.initial_terms["bounds"]


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        (dict(control_lower=[1.0], control_upper=[0.5]), ma.InputValueError, r"control_lower\[0\] = 1 must be < control_upper\[0\] = 0.5"),
        (dict(control_upper=[1.0, 2.0]), ma.ShapeError, r"control_upper must have shape \[m\] = \(1,\), got shape \(2,\)"),
        (dict(control_upper=[np.nan]), ma.InputValueError, r"control_upper contains NaN at index 0; use -inf/inf for no bound"),
        (dict(state_limit_lower=[0.0, 1.0], state_limit_upper=[1.0, 1.0]), ma.InputValueError,
         r"state_limit_lower\[1\] = 1 must be < state_limit_upper\[1\] = 1"),
        (dict(state_limit_upper=[1.0]), ma.ShapeError, r"state_limit_upper must have shape \[n\] = \(2,\)"),
        (dict(control_upper=[1.0], bound_weight=0.0), ma.InputValueError, r"bound_weight must be > 0, got 0.0"),
    ],
)
def test_bad_bounds_are_clear_errors(kwargs, error, match):
    with pytest.raises(error, match=match):
        _problem(**kwargs)


@pytest.mark.parametrize("bounds", [dict(control_lower=[-0.3], control_upper=[0.4]),
                                    dict(state_limit_lower=[-np.inf, 0.02], state_limit_upper=[0.05, np.inf])])
def test_fused_normal_equations_with_bounds_equal_forward_mode_autodiff(bounds):
    from minattention.linearization import causal_segments, normal_equations

    from conftest import coefficients, law_of_coefficients, reference_jacobian

    problem = _problem(bound_weight=300.0, **bounds)
    basis = ma.spline_basis_matrix(problem.ts, 5)
    rng = np.random.default_rng(3)
    law = ma.AffineLaw.constant(problem.ts, jnp.array([[-1.0, -0.5]]), jnp.array([0.5]))
    z = coefficients(basis, law.K, law.v) + 0.2 * rng.normal(size=5 * 3)
    K, v = law_of_coefficients(basis, z, 1, 2)
    assert float(attention_terms(problem, ma.AffineLaw(problem.ts, K, v)).bounds) > 0  # active
    eta, jtr, jtj = normal_equations(problem, K, v, jnp.asarray(basis), causal_segments(basis))
    r, J = reference_jacobian(problem, basis, z)
    assert float(eta) == pytest.approx(float(jnp.sum(r**2)), rel=1e-12)
    np.testing.assert_allclose(jtr, J.T @ r, rtol=1e-9, atol=1e-12 * float(np.max(np.abs(J.T @ r))))
    np.testing.assert_allclose(jtj, J.T @ J, rtol=1e-9, atol=1e-12 * float(np.max(np.abs(J.T @ J))))

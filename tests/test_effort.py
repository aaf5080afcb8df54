"""The optional effort term of η, ``control_weight`` R: Σ_k Δt_k mean_i u_{i,k}ᵀ R u_{i,k} over
the applied controls; its value, exact gradient, Gauss–Newton residuals (both Jacobian paths),
effect on a solve, validation and the ``[cost] control_weight`` config key."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import minattention as ma
from minattention import AttentionProblem, GaussNewton, attention_terms, exact_gradient
from minattention.cost import evaluate_residuals
from minattention.errors import ConfigError, InputValueError

from conftest import Gaussian, assert_fused_normal_equations_match, coefficients, law_of_coefficients

R_MATRIX = [[2.0, 0.5], [0.5, 1.0]]


def _identity(x):
    return x


def _problem(system=None, **kw):
    """A small problem: the 1-D double integrator (m = 1) moved 1 m, or ``system`` (state dim 2)."""
    system = ma.systems.DoubleIntegrator() if system is None else system
    base = dict(goal=[1.0, 0.0], output=_identity, terminal_weight=200.0, num_particles=12, seed=3,
                state_lower=[-10.0, -10.0], state_upper=[10.0, 10.0], terminal_matrix=np.eye(2))
    base.update(kw)
    return AttentionProblem(system, jnp.linspace(0.0, 1.0, 11), Gaussian([0.0, 0.0], [0.05, 0.05]), **base)


def _two_input():
    """A 2-state, 2-input linear system (for a full R matrix)."""
    return ma.LinearSystem([[0.0, 1.0], [-1.0, -0.3]], [[0.3, 0.0], [1.0, 0.5]])


def _law(problem, seed=0):
    rng = np.random.default_rng(seed)
    m, n = problem.control_dim, problem.state_dim
    K = jnp.asarray(-1.0 + 0.3 * rng.normal(size=(problem.ts.shape[0], m, n)))
    v = jnp.asarray(0.8 + 0.3 * rng.normal(size=(problem.ts.shape[0], m)))
    return ma.AffineLaw(problem.ts, K, v)


def _direct_effort(problem, law, R, limits=None):
    """Σ_k Δt_k mean_i u_{i,k}ᵀ R u_{i,k} in NumPy from a rollout (u: the applied control)."""
    states = np.asarray(ma.rollout(problem.system, law, problem.particles, control_limits=limits).states)
    u = np.einsum("kmn,ikn->ikm", np.asarray(law.K)[:-1], states[:, :-1]) + np.asarray(law.v)[None, :-1]
    if limits is not None:
        u = np.clip(u, np.asarray(limits[0]), np.asarray(limits[1]))
    dts = np.diff(np.asarray(problem.ts))
    return float(np.sum(dts[None, :] * np.einsum("ika,ab,ikb->ik", u, np.asarray(R), u)) / states.shape[0])


# ------------------------------------------------------------------------------------ the value
@pytest.mark.parametrize("case", ["scalar", "matrix", "saturation"])
def test_effort_equals_the_direct_sum_over_a_rollout(case):
    if case == "scalar":
        problem, R = _problem(control_weight=0.3), 0.3 * np.eye(1)
    elif case == "matrix":
        problem, R = _problem(_two_input(), control_weight=R_MATRIX), np.array(R_MATRIX)
    else:
        problem, R = _problem(control_weight=0.3, control_lower=[-0.5], control_upper=[0.6],
                              control_bound_method="saturation"), 0.3 * np.eye(1)
    law = _law(problem)
    terms = attention_terms(problem, law)
    expected = _direct_effort(problem, law, R, problem.control_limits)
    assert float(terms.effort) == pytest.approx(expected, rel=1e-12)
    assert float(terms.total) == pytest.approx(float(terms.terminal + terms.state_attention + terms.time_attention
                                                     + terms.bounds + terms.effort), rel=1e-14)
    if case == "saturation":  # the applied (clipped) control, not the commanded one
        commanded = np.einsum("kmn,ikn->ikm", np.asarray(law.K)[:-1],
                              np.asarray(ma.cost.rollout_problem(problem, law).states)[:, :-1]) + np.asarray(law.v)[None, :-1]
        assert np.any(commanded > 0.6) or np.any(commanded < -0.5)  # the clip is active
    np.testing.assert_allclose(np.asarray(problem.control_weight), R, rtol=0, atol=0)


def test_zero_weight_is_the_papers_eta_with_no_residual_rows():
    plain, zero = _problem(), _problem(control_weight=0.0)
    with_effort = _problem(control_weight=0.3)
    assert not plain.has_effort and not zero.has_effort and with_effort.has_effort
    law = _law(plain)
    a, b = attention_terms(plain, law), attention_terms(zero, law)
    assert float(a.effort) == 0.0 and a == b
    rows = evaluate_residuals(plain, law.K, law.v).shape[0]
    assert evaluate_residuals(with_effort, law.K, law.v).shape[0] == rows + 10 * 12 * 1  # T N m rows
    # the weight is a leaf: a new nonzero R reuses the program of another one
    assert jax.tree_util.tree_structure(with_effort) == jax.tree_util.tree_structure(_problem(control_weight=5.0))
    assert jax.tree_util.tree_structure(plain) != jax.tree_util.tree_structure(with_effort)


# ---------------------------------------------------------------------------------- derivatives
@pytest.mark.parametrize("case", ["scalar", "matrix", "saturation"])
def test_exact_gradient_with_effort_matches_central_differences(case):
    if case == "matrix":
        problem = _problem(_two_input(), control_weight=(20 * np.array(R_MATRIX)).tolist(), terminal_weight=2.0)
    elif case == "scalar":
        problem = _problem(control_weight=40.0, terminal_weight=2.0)
    else:
        problem = _problem(control_weight=40.0, control_lower=[-0.5], control_upper=[0.6], control_bound_method="saturation",
                           terminal_weight=2.0)
    law = _law(problem, 1)
    terms, gK, gv = exact_gradient(problem, law)
    assert float(terms.effort) > 0.1 * float(terms.total)  # the term matters here
    # the effort term's own gradient: η's with R minus η's without (the same law and particles)
    _, gK0, gv0 = exact_gradient(problem.replace(control_weight=0.0), law)
    total = lambda lw: float(attention_terms(problem, lw).total)
    effort = lambda lw: float(attention_terms(problem, lw).effort)
    h = 1e-6
    for k, a, j in ((0, 0, 0), (4, problem.control_dim - 1, 1), (9, 0, 1)):
        e = jnp.zeros_like(law.K).at[k, a, j].set(h)
        up, down = law.replace(K=law.K + e), law.replace(K=law.K - e)
        assert float(gK[k, a, j]) == pytest.approx((total(up) - total(down)) / (2 * h), rel=1e-6, abs=1e-7)
        assert float(gK[k, a, j] - gK0[k, a, j]) == pytest.approx((effort(up) - effort(down)) / (2 * h), rel=1e-6, abs=1e-7)
    for k in (0, 5, 9):
        e = jnp.zeros_like(law.v).at[k, 0].set(h)
        up, down = law.replace(v=law.v + e), law.replace(v=law.v - e)
        assert float(gv[k, 0]) == pytest.approx((total(up) - total(down)) / (2 * h), rel=1e-6, abs=1e-7)
        assert float(gv[k, 0] - gv0[k, 0]) == pytest.approx((effort(up) - effort(down)) / (2 * h), rel=1e-6, abs=1e-7)


@pytest.mark.parametrize("case", ["scalar", "matrix", "saturation"])
def test_residuals_sum_to_eta_and_fused_normal_equations_equal_autodiff(case):
    if case == "matrix":
        problem = _problem(_two_input(), control_weight=R_MATRIX)
    elif case == "scalar":
        problem = _problem(control_weight=2.0)
    else:
        problem = _problem(control_weight=2.0, control_lower=[-0.5], control_upper=[0.6], control_bound_method="saturation")
    m, n = problem.control_dim, problem.state_dim
    basis = ma.spline_basis_matrix(problem.ts, 5)
    law = _law(problem, 2)
    z = coefficients(basis, law.K, law.v)
    K, v = law_of_coefficients(basis, z, m, n)
    terms = attention_terms(problem, ma.AffineLaw(problem.ts, K, v))
    assert float(terms.effort) > 0
    r = evaluate_residuals(problem, K, v)
    assert float(jnp.sum(r**2)) == pytest.approx(float(terms.total), rel=1e-12)
    # the fused (sensitivity) path against plain jax.jacfwd through the rollout
    assert_fused_normal_equations_match(problem, K, v, basis, z)


def test_solver_normal_equations_agree_on_both_jacobian_paths():

    problem = _problem(_two_input(), control_weight=R_MATRIX)
    law = _law(problem, 4)
    obj = ma.Objective(problem, np.ones(problem.state_dim), ma.spline_basis_matrix(problem.ts, 5))
    z = obj.pack(law.K, law.v)
    fast, ref = obj.normal_equations(z), obj.normal_equations(z, reference=True)
    assert fast[0] == pytest.approx(ref[0], rel=1e-12)
    np.testing.assert_allclose(fast[1], ref[1], rtol=1e-9, atol=1e-12 * float(np.max(np.abs(ref[1]))))
    np.testing.assert_allclose(fast[2], ref[2], rtol=1e-9, atol=1e-12 * float(np.max(np.abs(ref[2]))))


# ------------------------------------------------------------------------------------- a solve
def test_effort_lowers_the_peak_control_of_a_solve():
    # the double integrator moved 1 m in 1 s: the paper's η charges only how u varies; R = 10
    # charges its size too
    def solve(weight):
        problem = _problem(control_weight=weight, terminal_weight=1e3, num_particles=8)
        K = jnp.broadcast_to(jnp.array([[-4.0, -3.0]]), (problem.ts.shape[0], 1, 2))
        v = jnp.full((problem.ts.shape[0], 1), 4.0)
        sol = ma.solve(problem, ma.AffineLaw(problem.ts, K, v), solver=GaussNewton(), max_iterations=60, progress=False)
        states = np.asarray(ma.rollout(problem.system, sol.law, problem.particles).states)
        u = np.einsum("kmn,ikn->ikm", np.asarray(sol.law.K)[:-1], states[:, :-1]) + np.asarray(sol.law.v)[None, :-1]
        return problem, sol, float(np.max(np.abs(u))), float(np.mean(states[:, -1, 0]))

    _, free, u_free, reach_free = solve(0.0)
    costly_problem, costly, u_costly, _ = solve(10.0)
    assert free.converged and costly.converged and reach_free > 0.8  # it does move about 1 m
    assert free.final_terms["effort"] == 0.0 and costly.final_terms["effort"] > 0
    assert costly.terms_history["effort"][-1] == costly.final_terms["effort"]
    # the weighted solve spends less effort than the free law would under the same R, and peaks lower
    assert costly.final_terms["effort"] < float(attention_terms(costly_problem, free.law).effort)
    assert u_costly < 0.95 * u_free, (u_costly, u_free)  # measured 4.06 N against 4.49 N


def test_paper_algorithm_refuses_the_effort_term():
    problem = _problem(control_weight=1.0)
    with pytest.raises(InputValueError, match=r"PaperAlgorithm1\(\) cannot minimise the effort term"):
        ma.solve(problem, _law(problem), solver=ma.PaperAlgorithm1(), max_iterations=1, progress=False)


def test_progress_line_shows_effort_only_when_nonzero():
    IterationRecord = ma.IterationRecord

    base = dict(iteration=1, eta=2.0, terminal=1.0, state_attention=0.5, time_attention=0.5, accepted=True,
                nonfinite_trials=0, evaluations=2)
    assert "effort" not in IterationRecord(**base).line()
    assert "effort 3.0000e-01" in IterationRecord(**base, effort=0.3).line()


# ----------------------------------------------------------------------------------- validation
@pytest.mark.parametrize("value, match", [
    (-1.0, r"control_weight must be a number >= 0 \(R = r\*I\) or a symmetric positive semi-definite "
           r"\[m, m\] = \[1, 1\] matrix; got -1\.0"),
    ([[1.0, 0.0], [0.0, 1.0]], r"\[m, m\] = \[1, 1\] matrix; got \[\[1\.0, 0\.0\], \[0\.0, 1\.0\]\]"),
    (float("nan"), r"control_weight must be a number >= 0 .*; got nan"),
    ("big", r"control_weight must be a number >= 0 .*; got 'big'"),
])
def test_bad_control_weights_are_one_clear_error(value, match):
    with pytest.raises(InputValueError, match=match):
        _problem(control_weight=value)


@pytest.mark.parametrize("value, match", [
    ([[1.0, 2.0], [2.0, 1.0]], r"symmetric positive semi-definite \[m, m\] = \[2, 2\] matrix; got \[\[1\.0, 2\.0\], \[2\.0, 1\.0\]\]"),
    ([[1.0, 0.5], [0.0, 1.0]], r"symmetric positive semi-definite \[m, m\] = \[2, 2\] matrix; got \[\[1\.0, 0\.5\], \[0\.0, 1\.0\]\]"),
    ([1.0, 2.0], r"\[m, m\] = \[2, 2\] matrix; got \[1\.0, 2\.0\]"),
])
def test_bad_control_weight_matrices_are_one_clear_error(value, match):
    with pytest.raises(InputValueError, match=match):
        _problem(_two_input(), control_weight=value)


def test_a_semi_definite_weight_and_replace_keep_the_matrix():
    problem = _problem(_two_input(), control_weight=[[1.0, 1.0], [1.0, 1.0]])  # singular: charges u1 + u2 only
    root = np.asarray(problem.control_weight_sqrt)
    np.testing.assert_allclose(root @ root, [[1.0, 1.0], [1.0, 1.0]], atol=1e-14)
    again = problem.replace(seed=4)
    np.testing.assert_array_equal(np.asarray(again.control_weight), np.asarray(problem.control_weight))
    assert again.has_effort and not problem.replace(control_weight=0).has_effort


# ---------------------------------------------------------------------------------------- config
def _config(**cost):
    from minattention.experiments import parse_config

    data = {"system": {"name": "double_integrator"},
            "task": {"x_init": [0.0, 0.0], "goal": [1.0, 0.0], "horizon": 1.0, "intervals": 10},
            "density": {"particles": 8}, "cost": cost}
    return parse_config(data, "effort.toml")


def test_config_control_weight_reaches_the_problem_and_round_trips(tmp_path):
    from minattention.experiments import (build_experiment, config_from_dict, config_hash, config_to_dict,
                                          config_to_toml, experiment_config, load_config)

    assert experiment_config(1).cost.control_weight == 0.0
    assert not build_experiment(_config()).problem.has_effort
    cfg = _config(control_weight=0.25)
    problem = build_experiment(cfg).problem
    assert problem.has_effort
    np.testing.assert_array_equal(np.asarray(problem.control_weight), [[0.25]])
    for back in (config_from_dict(config_to_dict(cfg)), ):
        assert back.cost == cfg.cost and config_hash(back) == config_hash(cfg)
    path = tmp_path / "back.toml"
    path.write_text(config_to_toml(cfg))
    assert load_config(path).cost == cfg.cost
    diagonal = _config(control_weight=[3.0])  # a diagonal reads as the m x m matrix
    assert diagonal.cost.control_weight == ((3.0,),)
    np.testing.assert_array_equal(np.asarray(build_experiment(diagonal).problem.control_weight), [[3.0]])
    assert config_from_dict(config_to_dict(diagonal)).cost == diagonal.cost


@pytest.mark.parametrize("value, match", [
    (-0.5, r"\[cost\] control_weight = -0\.5 \(float\): expected a finite number >= 0 \(times the identity\) or a "
           r"symmetric positive semi-definite 1x1 matrix"),
    ([1.0, 2.0], r"\[cost\] control_weight = \[1\.0, 2\.0\] \(list\): expected a finite number >= 0"),
    ([[-1.0]], r"\[cost\] control_weight = \[\[-1\.0\]\] \(list\): expected .* \(smallest eigenvalue here: -1\)"),
])
def test_bad_config_control_weight_is_a_config_error(value, match):
    with pytest.raises(ConfigError, match=match):
        _config(control_weight=value)


def test_config_control_weight_is_refused_with_the_papers_algorithm():
    with pytest.raises(ConfigError, match=r"\[cost\] control_weight = 1\.0: the effort term cannot be minimised by "
                                          r"\[solver\] method = 'paper'"):
        from minattention.experiments import parse_config

        parse_config({"task": {"x_init": [0.0, 0.0, 0.0, 0.0], "goal": [-0.26, 0.40, 0.0, 0.0]},
                      "cost": {"control_weight": 1.0}, "solver": {"method": "paper"}}, "effort.toml")

"""The fast paths equal the plain ones (issue: performance, "accuracy must not drop for speed").

* the fused Gauss–Newton normal equations equal those of ``jax.jacfwd`` through the rollout;
* a whole Gauss–Newton solve with the fast Jacobian (``jacobian="sensitivity"``, default) ends
  with the same law, η, terminal error and feedforward/feedback profiles as with the plain
  ``jax.jacfwd`` Jacobian (``jacobian="autodiff"``);
* a warm re-solve (``warm_start=``) after the goal moved ends where the cold re-solve ends, with
  one evaluation fewer (its first linearisation comes from the previous solve's model).

Stated tolerances: the two Jacobians agree to ~1e-13 relative (rounding of different operation
orders), and through ~20 Levenberg–Marquardt iterations that difference stays below 1e-8
relative in η and 1e-6 relative in the law.
"""

import jax.numpy as jnp
import numpy as np
import pytest

import minattention as ma
from minattention import GaussNewton, LBFGS, PaperAlgorithm1, spline_basis_matrix
from minattention.cost import evaluate
from minattention.linearization import causal_segments, normal_equations

from conftest import GOAL, X_INIT, assert_fused_normal_equations_match, coefficients, count_compilations, law_of_coefficients

SHIFT = np.array([0.01, 0.0, 0.0, 0.0])  # the re-solve's goal moves 1 cm along X


#: the parametrisation these tests were written for (the default "auto" picks 24 on the arm)
SIXTEEN = GaussNewton(spline_basis=16)


@pytest.fixture(scope="module")
def arm_setup(arm_initial, arm_problem):
    arm, init = arm_initial
    return arm, init, arm_problem(16, 3)


@pytest.fixture(scope="module")
def fast_solution(arm_setup):
    _, init, problem = arm_setup
    return ma.solve(problem, init.law, SIXTEEN)


def _profiles(arm, law):
    """Nominal hand error (m) and the feedforward ‖v(t)‖ and feedback ‖K(t)x(t)‖ profiles (N·m)."""
    states = ma.rollout(arm, law, jnp.asarray(X_INIT)).states[0]
    feedback = jnp.linalg.norm(jnp.einsum("kmn,kn->km", law.K, states), axis=1)
    feedforward = jnp.linalg.norm(law.v, axis=1)
    hand_error = jnp.linalg.norm(arm.end_effector(states[-1])[:2] - GOAL[:2])
    return float(hand_error), np.asarray(feedforward), np.asarray(feedback)


@pytest.mark.parametrize("spline_basis, substeps", [(16, 1), (None, 2)])
def test_fused_normal_equations_equal_forward_mode_autodiff_on_the_arm(arm_setup, spline_basis, substeps):
    _, init, problem = arm_setup
    problem = problem.replace(num_particles=6, substeps=substeps)
    basis = np.eye(problem.ts.shape[0]) if spline_basis is None else spline_basis_matrix(problem.ts, spline_basis)
    rng = np.random.default_rng(7)
    z = coefficients(basis, init.law.K, init.law.v)
    z = z + 0.01 * rng.normal(size=z.shape) * jnp.abs(z)
    K, v = law_of_coefficients(basis, z, 2, 4)
    eta, _, _ = assert_fused_normal_equations_match(problem, K, v, basis, z, eta_rel=1e-13)
    assert float(eta) == pytest.approx(float(evaluate(problem, K, v)[0].total), rel=1e-13)


def test_fast_jacobian_solve_matches_the_plain_autodiff_solve(arm_setup, fast_solution):
    arm, init, problem = arm_setup
    plain = ma.solve(problem, init.law, GaussNewton(jacobian="autodiff", spline_basis=16))
    fast = fast_solution
    assert fast.converged and plain.converged
    assert fast.iterations == plain.iterations and fast.evaluations == plain.evaluations
    assert fast.eta == pytest.approx(plain.eta, rel=1e-8)
    np.testing.assert_allclose(fast.eta_history, plain.eta_history, rtol=1e-8)
    for key in ("terminal", "state_attention", "time_attention"):
        assert fast.final_terms[key] == pytest.approx(plain.final_terms[key], rel=1e-7)
    err_f, ff_f, fb_f = _profiles(arm, fast.law)
    err_p, ff_p, fb_p = _profiles(arm, plain.law)
    assert abs(err_f - err_p) < 1e-9  # m
    np.testing.assert_allclose(ff_f, ff_p, rtol=0, atol=1e-6 * np.max(ff_p))
    np.testing.assert_allclose(fb_f, fb_p, rtol=0, atol=1e-6 * np.max(fb_p))
    assert plain.solver.jacobian == "autodiff" and fast.solver.jacobian == "sensitivity"


def test_warm_resolve_equals_the_cold_resolve_with_one_evaluation_less(arm_setup, fast_solution):
    arm, _, problem = arm_setup
    moved = problem.replace(goal=GOAL + SHIFT)
    cold = ma.solve(moved, fast_solution.law, SIXTEEN)
    warm = ma.solve(moved, fast_solution.law, warm_start=fast_solution)  # "auto" takes the model's 16
    assert cold.converged and warm.converged
    assert warm.iterations == cold.iterations
    assert warm.evaluations == cold.evaluations - 1
    np.testing.assert_allclose(warm.eta_history, cold.eta_history, rtol=1e-9)
    np.testing.assert_allclose(warm.law.K, cold.law.K, rtol=0, atol=1e-7 * float(jnp.max(jnp.abs(cold.law.K))))
    np.testing.assert_allclose(warm.law.v, cold.law.v, rtol=0, atol=1e-7 * float(jnp.max(jnp.abs(cold.law.v))))
    # and the re-solve lowered the moved goal's η (the goal moved, the start law is off by ~1 cm)
    assert warm.eta < 0.95 * warm.eta_history[0]


def test_model_is_the_gauss_newton_matrix_at_the_final_law_for_any_goal(arm_setup, fast_solution):
    _, _, problem = arm_setup
    model = fast_solution.model
    assert isinstance(model, ma.GaussNewtonModel) and model.shape == (41, 2, 4) and model.spline_basis == 16
    basis = spline_basis_matrix(problem.ts, 16)
    for goal in (GOAL, GOAL + SHIFT):  # the goal does not enter J, so JᵀJ is the same matrix
        law = fast_solution.law
        jtj = normal_equations(problem.replace(goal=goal), law.K, law.v, jnp.asarray(basis), causal_segments(basis))[2]
        np.testing.assert_allclose(model.matrix, jtj, rtol=1e-10, atol=1e-13 * np.max(np.abs(jtj)))
    assert model.prepare() is model and "computed" in repr(model)


def test_warm_start_errors_name_what_is_wrong(arm_setup, fast_solution):
    _, init, problem = arm_setup
    with pytest.raises(ma.InputValueError, match="warm_start applies to solver=GaussNewton\\(\\) only, got LBFGS"):
        ma.solve(problem, fast_solution.law, LBFGS(), warm_start=fast_solution)
    with pytest.raises(ma.InputValueError, match=r"warm_start belongs to a law of shape \(T\+1, m, n\) = \(41, 2, 4\) with spline_basis = 16"):
        ma.solve(problem, fast_solution.law, GaussNewton(spline_basis=None), warm_start=fast_solution)
    with pytest.raises(TypeError, match="warm_start must be a Solution, a GaussNewtonModel or None, got dict"):
        ma.solve(problem, fast_solution.law, warm_start={})
    paper = ma.solve(problem, init.law, PaperAlgorithm1(), max_iterations=1)
    assert paper.model is None
    with pytest.raises(ma.InputValueError, match="carries no Gauss-Newton model"):
        ma.solve(problem, fast_solution.law, warm_start=paper)


def test_causal_segments_cover_every_step_and_every_column_that_has_acted():
    basis = spline_basis_matrix(np.linspace(0.0, 0.5, 41), 16)
    segments = causal_segments(basis, 4)
    assert segments[0][0] == 0 and segments[-1][1] == 40
    assert all(a[1] == b[0] for a, b in zip(segments, segments[1:]))  # contiguous
    for k_start, k_end, width in segments:
        # every column non-zero in a row the segment touches (rows ≤ k_end) is inside the width
        touched = np.abs(basis[: k_end + 1]).sum(axis=0) > 0
        assert not touched[width:].any() and width <= 16
    assert [w for *_, w in segments] == sorted(w for *_, w in segments)
    assert segments[0][2] < 16  # the early steps skip the late basis functions
    # a basis whose columns are not ordered in time: the width is the last active column + 1
    shuffled = np.eye(5)[:, [0, 4, 1, 2, 3]]
    assert causal_segments(shuffled, 1) == ((0, 4, 5),)
    # step 0 touches rows 0-1: columns 0 and 2 (column 1 starts at row 4) → width 3, then 4, 5, 5
    assert causal_segments(shuffled, 4) == ((0, 1, 3), (1, 2, 4), (2, 3, 5), (3, 4, 5))


def test_a_prepared_model_leaves_nothing_to_compile_for_the_re_solve(arm_setup):
    _, init, problem = arm_setup
    problem = problem.replace(num_particles=12)  # shapes no other test compiled
    solution = ma.solve(problem, init.law, SIXTEEN, max_iterations=3)
    solution.model.prepare()
    moved = problem.replace(goal=GOAL + SHIFT)
    with count_compilations() as compiled:
        resolved = ma.solve(moved, solution.law, warm_start=solution, max_iterations=3)
    assert resolved.iterations >= 1
    assert len(compiled) == 0

"""The solver on the paper's arm (Experiment 1), at a small particle count."""

import jax.numpy as jnp
import numpy as np
import pytest

import minattention as ma

X_INIT = np.zeros(4)
GOAL = np.array([-0.26, 0.40, 0.0, 0.0])


@pytest.fixture(scope="module")
def arm_setup():
    arm = ma.TwoLinkArm()
    init = ma.initial_law(arm, X_INIT, GOAL)
    problem = ma.AttentionProblem(arm, init.law.ts, ma.paper_arm_initial_density(X_INIT), GOAL, num_particles=32, seed=0)
    return arm, init, problem


def test_gradient_method_decreases_eta_monotonically_and_reaches_goal(arm_setup):
    arm, init, problem = arm_setup
    sol = ma.solve(problem, init.law, max_iterations=60)  # default: Gauss–Newton on 16 spline coefficients
    assert sol.converged and sol.iterations > 5
    assert np.all(np.diff(sol.eta_history) < 0)
    eta_lqr = float(ma.attention_terms(problem, init.law).total)
    assert sol.eta < 0.05 * eta_lqr  # far below the TV-LQR law's attention cost
    nominal = ma.rollout(arm, sol.law, jnp.asarray(X_INIT)).states[0, -1]
    assert float(jnp.linalg.norm(arm.end_effector(nominal)[:2] - GOAL[:2])) < 0.003  # within 3 mm
    # The attention penalty is integrated from neighbouring differences: no zig-zag in u(t).
    u = np.asarray(jnp.einsum("kmn,kn->km", sol.law.K, ma.rollout(arm, sol.law, jnp.asarray(X_INIT)).states[0]) + sol.law.v)
    assert float(ma.grid_oscillation(jnp.asarray(u[:-1]))) < 0.05


@pytest.mark.parametrize("update", ["printed", "corrected"])
def test_paper_method_never_accepts_an_increase(arm_setup, update):
    _, init, problem = arm_setup
    sol = ma.solve(problem, init.law, method="paper", paper_update=update, max_iterations=5, max_halvings=60)
    assert np.all(np.diff(sol.eta_history) < 0)
    assert np.all(np.isfinite(sol.eta_history))
    assert sol.status  # it says why it stopped


def test_printed_line_search_exit_can_accept_an_increase(arm_setup):
    # NOTES.md: "until η_m ≤ η_(m−1)" compares two trials; it accepts η above the current iterate.
    _, init, problem = arm_setup
    sol = ma.solve(problem, init.law, method="paper", paper_update="printed", line_search_exit="printed",
                   max_iterations=1, max_halvings=60)
    assert sol.iterations == 1
    assert sol.eta_history[1] > sol.eta_history[0]


def test_printed_update_is_nearly_orthogonal_to_the_gradient(arm_setup):
    _, init, problem = arm_setup
    _, gK, gv = ma.exact_gradient(problem, init.law)
    dK, dv, _ = ma.paper_direction(problem, init.law)
    g = np.concatenate([np.ravel(gK), np.ravel(gv)])
    d = np.concatenate([np.ravel(dK), np.ravel(dv)])  # the printed step is −εd
    cosine = float(np.dot(d, g) / (np.linalg.norm(d) * np.linalg.norm(g)))
    assert abs(cosine) < 0.05


def test_zero_attention_drives_terminal_cost_below_the_lqr_level(arm_setup):
    _, init, problem = arm_setup
    free = problem.replace(attention_weight=0.0)
    sol = ma.solve(free, init.law, max_iterations=60)
    lqr_level = sol.initial_terms["terminal"]  # the TV-LQR law's expected terminal cost
    assert sol.final_terms["state_attention"] == 0.0 and sol.final_terms["time_attention"] == 0.0
    assert sol.final_terms["terminal"] < 0.05 * lqr_level

"""The solver on the paper's arm (Experiment 1), at a small particle count."""

import jax.numpy as jnp
import numpy as np
import pytest

import minattention as ma

from minattention import PaperAlgorithm1, Status

from conftest import GOAL, X_INIT


@pytest.fixture(scope="module")
def arm_setup(arm_initial, arm_problem):
    arm, init = arm_initial
    return arm, init, arm_problem(32, 0)


def test_gradient_method_decreases_eta_monotonically_and_reaches_goal(arm_setup):
    arm, init, problem = arm_setup
    sol = ma.solve(problem, init.law, ma.GaussNewton(spline_basis=16), max_iterations=60)  # Experiment 1's basis
    assert sol.converged and sol.iterations > 5
    assert np.all(np.diff(sol.eta_history) < 0)
    eta_lqr = float(ma.attention_terms(problem, init.law).total)
    assert sol.eta < 0.05 * eta_lqr  # far below the TV-LQR law's attention cost
    nominal = ma.rollout(arm, sol.law, jnp.asarray(X_INIT)).states[0, -1]
    assert float(jnp.linalg.norm(arm.end_effector(nominal)[:2] - GOAL[:2])) < 0.003  # within 3 mm
    # The attention penalty is integrated from neighbouring differences: no zig-zag in u(t).
    u = np.asarray(jnp.einsum("kmn,kn->km", sol.law.K, ma.rollout(arm, sol.law, jnp.asarray(X_INIT)).states[0]) + sol.law.v)
    assert float(ma.grid_oscillation(jnp.asarray(u[:-1]))) < 0.05


@pytest.mark.slow
@pytest.mark.parametrize(
    "update, density, iterations, result, eta_after",
    [  # Experiment 1 at the paper's N = 256 (docs/paper-errata-and-choices.md#printed-method-measured)
        ("printed", "characteristic", 0, Status.LINE_SEARCH_FAILED, None),  # no step lowers η
        ("printed", "monte_carlo", 1, Status.CONVERGED, 65663.57058418),  # a step of 4e-15, "converged"
        ("corrected", "characteristic", 1, Status.LINE_SEARCH_FAILED, 65625.0706),
        ("corrected", "monte_carlo", 1, Status.LINE_SEARCH_FAILED, 63979.9834),
    ],
)
def test_algorithm1_as_measured_at_the_papers_particle_count(arm_problem, arm_initial, update, density, iterations,
                                                              result, eta_after):
    _, init = arm_initial
    problem = arm_problem(256, 0)
    sol = ma.solve(problem, init.law, PaperAlgorithm1(update=update, density=density, max_halvings=60), max_iterations=5)
    assert sol.eta_history[0] == pytest.approx(65663.57058418, rel=1e-9)  # the TV-LQR law
    assert sol.iterations == iterations and sol.result is result
    assert np.all(np.diff(sol.eta_history) <= 0) and np.all(np.isfinite(sol.eta_history))
    if eta_after is not None:
        assert sol.eta_history[1] == pytest.approx(eta_after, rel=1e-8)
    if result is Status.LINE_SEARCH_FAILED:
        assert not sol.records[-1].accepted and sol.records[-1].halvings == 60


def test_monte_carlo_density_counts_particles_on_the_problems_grid(arm_setup):
    # Algorithm 2: ρ at the nominal state = N_pass / (N |cell|) of the cell holding it, on the
    # grid of the problem's box and grid_cells (a coarser grid: larger cells, other counts).
    _, init, problem = arm_setup
    for cells in (256, 64):
        p = problem.replace(grid_cells=cells)
        _, _, q = ma.paper_direction(p, init.law, PaperAlgorithm1(density="monte_carlo"))
        cloud = np.asarray(ma.rollout(p.system, init.law, p.particles).states)  # [N, T+1, n]
        h = (np.asarray(p.state_upper) - np.asarray(p.state_lower)) / cells
        idx = lambda x: np.floor((x - np.asarray(p.state_lower)) / h)
        same = np.all(idx(cloud) == idx(np.asarray(q["states"]))[None], axis=-1)  # [N, T+1]
        np.testing.assert_allclose(q["rho"], same.sum(axis=0) / (p.num_particles * np.prod(h)), rtol=1e-12)
        assert q["rho"][0] > 0  # the centre of ρ0 shares its cell with particles at t = 0


def test_printed_line_search_exit_can_accept_an_increase(arm_setup):
    # docs/paper-errata-and-choices.md#line-search-exit: "until η_m ≤ η_(m−1)" compares two trials;
    # it accepts η above the current iterate.
    _, init, problem = arm_setup
    sol = ma.solve(problem, init.law, PaperAlgorithm1(update="printed", line_search_exit="printed", max_halvings=60),
                   max_iterations=1)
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

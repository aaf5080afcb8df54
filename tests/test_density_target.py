"""Density targets: γ ∫(ρ_T − ψ)² against closed forms and Algorithm 2's grid estimate, its exact
gradient, a solve that lowers it, compile-once, and every bad input as a clear error."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import minattention as ma
from minattention import AttentionProblem, Descent, GaussNewton, LBFGS, PaperAlgorithm1
from minattention.cost import evaluate_residuals
from minattention._solve._driver import held_out_particles  # the held-out draw density_check uses
from minattention.density import GaussianDensity, SmoothedDelta, StateGrid, characteristic_density, monte_carlo_density
from minattention.errors import InputValueError, ShapeError
from minattention.terminal_cost import density_matching_cost, density_matching_terminal

from conftest import Gaussian, count_compilations

A = np.array([[0.0, 1.0], [-1.0, -0.3]])  # a damped oscillator: every step Jacobian differs from I
B = np.array([[0.0], [1.0]])
TS = jnp.linspace(0.0, 1.0, 11)
RHO0 = GaussianDensity([0.0, 0.0], [[0.04, 0.01], [0.01, 0.09]])
PSI = GaussianDensity([0.8, 0.2], [[0.02, 0.005], [0.005, 0.05]])
# a target that overlaps ρ_T of _law(): L2 matching from a cloud that misses ψ entirely prefers
# spreading the cloud (∫ρ² falls) to moving it, as ∫ρψ has no gradient there
PSI_NEAR = GaussianDensity([0.45, 0.25], [[0.01, -0.005], [-0.005, 0.015]])
BOX = dict(state_lower=[-1.5, -2.5], state_upper=[2.5, 2.5])


def _law(seed=0):
    rng = np.random.default_rng(seed)
    K = np.array([[-1.0, -1.0]]) + 0.3 * rng.normal(size=(11, 1, 2))
    v = 1.0 + 0.3 * rng.normal(size=(11, 1))
    return ma.AffineLaw(TS, K, v)


def _problem(num_particles=64, **kw):
    base = dict(target_density=PSI, terminal_weight=1.0, num_particles=num_particles, seed=0, **BOX)
    base.update(kw)
    return AttentionProblem(ma.LinearSystem(A, B), TS, RHO0, **base)


def _closed_form_final_gaussian(law, A=A, B=B, rho0=RHO0):
    """Mean and covariance of ρ_T: the RK4 step of ẋ = Ax + Bu with u = K_k x + v_k held is the
    affine map x ↦ (Φ + Γ K_k) x + Γ v_k (Φ, Γ the RK4 polynomials in hA), so ρ_T is Gaussian
    (default this file's system and ρ0)."""
    mu, S = np.asarray(rho0.mean), np.asarray(rho0.covariance)
    K, v, ts = np.asarray(law.K), np.asarray(law.v), np.asarray(law.ts)
    eye = np.eye(A.shape[0])
    for k in range(ts.shape[0] - 1):
        hA = (ts[k + 1] - ts[k]) * A
        Phi = eye + hA + hA @ hA / 2 + hA @ hA @ hA / 6 + hA @ hA @ hA @ hA / 24
        Gam = (ts[k + 1] - ts[k]) * (eye + hA / 2 + hA @ hA / 6 + hA @ hA @ hA / 24) @ B
        M = Phi + Gam @ K[k]
        mu, S = M @ mu + Gam @ v[k], M @ S @ M.T
    return mu, S


def _closed_form_mismatch(mu, S, psi=PSI):
    """∫(N(μ, S) − ψ)² = ∫N² + ∫ψ² − 2 N(μ; μ_ψ, S + Σ_ψ)."""
    sq = lambda C: 1.0 / np.sqrt(np.linalg.det(4 * np.pi * C))
    C = S + np.asarray(psi.covariance)
    d = mu - np.asarray(psi.mean)
    cross = np.exp(-0.5 * d @ np.linalg.solve(C, d)) / np.sqrt(np.linalg.det(2 * np.pi * C))
    return sq(S) + sq(np.asarray(psi.covariance)) - 2 * cross


def test_characteristic_density_is_the_closed_form_gaussian():
    law = _law()
    problem = _problem(256)
    result = ma.rollout(problem.system, law, problem.particles, with_log_density=True)
    log_rho = characteristic_density(RHO0, result).log_density[:, -1]
    mu, S = _closed_form_final_gaussian(law)
    exact = GaussianDensity(mu, S).log_pdf(result.states[:, -1])
    np.testing.assert_allclose(np.asarray(log_rho), np.asarray(exact), rtol=0, atol=1e-9)


def test_terminal_term_matches_the_closed_form_within_its_standard_error():
    law, gamma, N = _law(), 3.0, 20000
    problem = _problem(N, terminal_weight=gamma)
    terms = ma.attention_terms(problem, law)
    exact = gamma * _closed_form_mismatch(*_closed_form_final_gaussian(law))
    # the estimator is a mean of g_i = γ(ρ_T(x_i) − 2ψ(x_i)) (+ γ∫ψ²): its standard error
    result = ma.rollout(problem.system, law, problem.particles, with_log_density=True)
    rho = characteristic_density(RHO0, result).density[:, -1]
    g = gamma * (rho - 2 * PSI.pdf(result.states[:, -1]))
    se = float(jnp.std(g)) / np.sqrt(N)
    assert abs(float(terms.terminal) - exact) < 4 * se
    assert se < 0.02 * exact
    # the total is the terminal term plus the attention terms, as for a goal
    assert float(terms.total) == pytest.approx(float(terms.terminal + terms.state_attention + terms.time_attention))


def test_terminal_term_agrees_with_the_grid_monte_carlo_estimate():
    """Algorithm 2 on a 256² grid, N = 10⁵: minus its stated upward bias Σp(1−p)/(N|cell|), it
    differs from the particle estimate by its midpoint-rule error (~0.2 % here) and Monte Carlo."""
    law, N = _law(), 100_000
    grid = StateGrid(np.array(BOX["state_lower"]), np.array(BOX["state_upper"]), (256, 256))
    mc = monte_carlo_density(ma.LinearSystem(A, B), law, RHO0, grid, jax.random.PRNGKey(1), N)
    cost = density_matching_cost(mc, PSI, target_sq="analytic")
    _, rho = mc.cell_densities(-1)
    p = rho * grid.cell_volume
    corrected = cost - (1.0 - np.sum(p * p)) / (N * grid.cell_volume)
    particle = float(ma.attention_terms(_problem(20000), law).terminal)
    assert corrected == pytest.approx(particle, rel=0.01)
    assert particle == pytest.approx(_closed_form_mismatch(*_closed_form_final_gaussian(law)), rel=0.01)


class _Pendulum:
    """A user system (static, hashed by identity) whose step Jacobian depends on the state."""

    state_dim, control_dim = 2, 1

    def dynamics(self, x, u, t):
        return jnp.array([x[1], -jnp.sin(x[0]) - 0.2 * x[1] + u[0]])


def test_exact_gradient_matches_central_differences():
    problem = AttentionProblem(_Pendulum(), TS, RHO0, target_density=PSI, terminal_weight=2.0, num_particles=64, seed=2, **BOX)
    law = _law(1)
    terms, gK, gv = ma.exact_gradient(problem, law)
    assert float(terms.terminal) > 0.1 * float(terms.total)  # the density term matters here
    total = jax.jit(lambda K, v: ma.attention_terms(problem, ma.AffineLaw.tree_unflatten(None, (law.ts, K, v))).total)
    h = 1e-6
    rng = np.random.default_rng(0)
    for _ in range(4):
        k, j = int(rng.integers(10)), int(rng.integers(2))
        e = jnp.zeros_like(law.K).at[k, 0, j].set(h)
        fd = (float(total(law.K + e, law.v)) - float(total(law.K - e, law.v))) / (2 * h)
        assert float(gK[k, 0, j]) == pytest.approx(fd, rel=1e-5, abs=1e-6)
        e = jnp.zeros_like(law.v).at[k, 0].set(h)
        fd = (float(total(law.K, law.v + e)) - float(total(law.K, law.v - e))) / (2 * h)
        assert float(gv[k, 0]) == pytest.approx(fd, rel=1e-5, abs=1e-6)


def test_solve_lowers_the_density_term_with_lbfgs_by_default():
    problem = _problem(64, terminal_weight=10.0, target_density=PSI_NEAR)
    law = _law()
    solution = ma.solve(problem, law, max_iterations=60)
    assert isinstance(solution.solver, LBFGS)
    assert solution.final_terms["terminal"] < 0.2 * solution.initial_terms["terminal"]
    assert solution.final_terms["total"] < solution.initial_terms["total"]
    # in closed form (out of sample): the law really moved ρ_T towards ψ (5.6 -> 0.4 measured)
    before = _closed_form_mismatch(*_closed_form_final_gaussian(law), PSI_NEAR)
    after = _closed_form_mismatch(*_closed_form_final_gaussian(solution.law), PSI_NEAR)
    assert after < 0.2 * before
    descent = ma.solve(problem, law, Descent(), max_iterations=3)
    assert descent.final_terms["total"] < descent.initial_terms["total"]


def test_a_new_target_mean_reuses_the_compiled_objective():
    problem = _problem(64)
    law = _law()
    ma.exact_gradient(problem, law)
    moved = problem.replace(target_density=GaussianDensity([0.5, -0.1], np.asarray(PSI.covariance)))
    with count_compilations() as compiled:
        terms, _, _ = ma.exact_gradient(moved, law)
    assert len(compiled) == 0
    assert float(terms.terminal) != float(ma.exact_gradient(problem, law)[0].terminal)


def test_with_particles_and_replace_keep_the_density_target_consistent():
    problem, other, law = _problem(64), _problem(64, seed=1), _law()
    moved = problem.with_particles(other.particles)  # log ρ0 is re-evaluated at the new particles
    np.testing.assert_allclose(np.asarray(moved.initial_log_density), np.asarray(other.initial_log_density))
    assert float(ma.attention_terms(moved, law).terminal) == pytest.approx(float(ma.attention_terms(other, law).terminal), rel=1e-12)
    goal_problem = AttentionProblem(ma.LinearSystem(A, B), TS, RHO0, [0.8, 0.2], output=lambda x: x, num_particles=64, **BOX)
    switched = goal_problem.replace(goal=None, target_density=PSI, terminal_weight=1.0)
    assert switched.has_target_density and switched.terminal_matrix is None


def test_smoothed_delta_target_and_a_target_without_sq_integral():
    delta = SmoothedDelta([0.8, 0.2], [0.1, 0.1])
    problem = _problem(64, target_density=delta)
    assert float(problem.target_sq_integral) == pytest.approx(float(delta.sq_integral()))
    assert np.isfinite(float(ma.attention_terms(problem, _law()).terminal))
    # a user density with sample and log_pdf only: ∫ψ² by Monte Carlo from ψ's own draws
    user = Gaussian([0.8, 0.2], [0.15, 0.2])
    problem = _problem(64, target_density=user)
    exact = 1.0 / (4 * np.pi * 0.15 * 0.2)
    assert float(problem.target_sq_integral) == pytest.approx(exact, rel=0.01)


def test_log_domain_estimator_does_not_overflow():
    """ρ_T = e^690 ≈ 1e300 at every particle and ψ as narrow (∫ψ² ≈ 1e289): the means are taken
    relative to ∫ψ², so the value is finite (and exp(690) itself would not be summable N times)."""
    x = jnp.zeros((4, 2))
    log_rho = jnp.full(4, 690.0)
    narrow = GaussianDensity([0.0, 0.0], 1e-290 * np.eye(2))
    value = density_matching_terminal(x, log_rho, narrow, narrow.sq_integral())
    assert np.isfinite(float(value)) and float(value) > 0
    grad = jax.grad(lambda a: density_matching_terminal(x, a, PSI, PSI.sq_integral()))(jnp.full(4, -jnp.inf))
    assert np.all(np.asarray(grad) == 0.0)  # ρ0 = 0 at every particle: value ∫ψ², zero gradient


# ------------------------------------------------------------------------------------- errors
def test_exactly_one_of_goal_and_target_density():
    system = ma.LinearSystem(A, B)
    with pytest.raises(InputValueError, match="exactly one of goal .* got both"):
        AttentionProblem(system, TS, RHO0, [1.0, 0.0], output=lambda x: x, target_density=PSI, **BOX)
    with pytest.raises(InputValueError, match="exactly one of goal .* got neither"):
        AttentionProblem(system, TS, RHO0, output=lambda x: x, **BOX)


def test_bad_targets_are_clear_errors():
    with pytest.raises(TypeError, match="target_density must provide log_pdf.*lacks 'log_pdf'"):
        _problem(target_density=np.zeros(2))
    with pytest.raises(ShapeError, match="target_density has n = 3 states but the system has n = 2"):
        _problem(target_density=GaussianDensity(np.zeros(3), np.eye(3)))

    class WrongShape:
        def log_pdf(self, x):
            return jnp.zeros(x.shape)  # [N, n] instead of [N]

        def sq_integral(self):
            return 1.0

    with pytest.raises(ShapeError, match=r"log_pdf\(x \[N, 2\]\) must return \[N\] = \[64\]"):
        _problem(target_density=WrongShape())

    class LogPdfOnly:
        def log_pdf(self, x):
            return PSI.log_pdf(x)

    with pytest.raises(TypeError, match="has neither sq_integral\\(\\) nor sample"):
        _problem(target_density=LogPdfOnly())

    class Unhashable(LogPdfOnly):
        __hash__ = None

    with pytest.raises(TypeError, match="neither a JAX pytree nor hashable"):
        _problem(target_density=Unhashable())
    with pytest.raises(InputValueError, match="terminal_matrix weights the output error of a goal"):
        _problem(terminal_matrix=np.eye(2))


def test_solvers_without_a_density_target_model_are_refused():
    problem, law = _problem(64), _law()
    for solver in (GaussNewton(), PaperAlgorithm1()):
        with pytest.raises(InputValueError, match=r"cannot solve a density target.*use solver=LBFGS\(\)"):
            ma.solve(problem, law, solver)
    with pytest.raises(InputValueError, match="not a sum of squares.*LBFGS"):
        evaluate_residuals(problem, law.K, law.v)


# ------------------------------------------------------------------------------------- config
def _config_with_target(**target):
    from minattention.experiments import config_to_dict, experiment_config, parse_config

    data = config_to_dict(experiment_config(1))
    data = {k: ({kk: vv for kk, vv in v.items() if vv is not None} if isinstance(v, dict) else v) for k, v in data.items()}
    data["solver"]["optimizer"] = target.pop("optimizer", "lbfgs")
    data["target"] = target
    return parse_config(data, "t.toml")


def test_config_target_table_builds_a_density_target_problem():
    from minattention.experiments import build_experiment

    cfg = _config_with_target(density="gaussian", mean=[0.5, 1.0, 0.0, 0.0], covariance=[0.01, 0.01, 1.0, 1.0])
    built = build_experiment(cfg)
    assert built.problem.has_target_density and built.problem.goal is None
    np.testing.assert_allclose(np.asarray(built.problem.target_density.covariance), np.diag([0.01, 0.01, 1.0, 1.0]))
    assert built.solve_kwargs["solver"].name == "lbfgs"
    delta = build_experiment(_config_with_target(density="smoothed_delta", mean=[0.5, 1.0, 0.0, 0.0]))
    np.testing.assert_allclose(np.asarray(delta.problem.target_density.spacing), np.asarray(delta.density.spacing))
    assert not build_experiment(_config_with_target(density="none", optimizer="gauss_newton")).problem.has_target_density


def test_config_target_table_round_trips(tmp_path):
    from minattention.experiments import config_to_toml, load_config

    cfg = _config_with_target(density="gaussian", mean=[0.5, 1.0, 0.0, 0.0], covariance=[0.01, 0.01, 1.0, 1.0])
    path = tmp_path / "t.toml"
    path.write_text(config_to_toml(cfg))
    assert load_config(path).target == cfg.target


@pytest.mark.parametrize("target, match", [
    (dict(density="gaussian", mean=[0.0] * 4), r"\[target\] density = 'gaussian' needs \[target\] covariance"),
    (dict(density="gaussian", mean=[0.0] * 3, covariance=[1.0] * 3), r"\[target\] mean = \[0.0, 0.0, 0.0\]: expected 4 entries"),
    (dict(density="gaussian", mean=[0.0] * 4, covariance=[1.0, -1.0, 1.0, 1.0]), r"\[target\] covariance = .*positive-definite"),
    (dict(density="smoothed_delta", mean=[0.0] * 4, covariance=[1.0] * 4), r"\[target\] covariance = .*not used by density = 'smoothed_delta'"),
    (dict(density="gaussian", mean=[0.0] * 4, covariance=[1.0] * 4, optimizer="gauss_newton"),
     r"cannot be solved with \[solver\] optimizer = 'gauss_newton'.*optimizer = 'lbfgs'"),
    (dict(density="kde"), r"\[target\] density = 'kde' \(str\): expected one of 'none', 'gaussian', 'smoothed_delta'"),
])
def test_config_target_errors(target, match):
    from minattention.errors import ConfigError

    with pytest.raises(ConfigError, match=match):
        _config_with_target(**target)


# ------------------------------------------------------------------ honest values (issue 26)
def test_the_held_out_value_agrees_with_the_closed_form_and_the_in_sample_one_is_fitted():
    """A solve's density_check: the final law's ∫(ρ_T − ψ)² on held-out particles is within 3 of
    its standard errors of the closed form (ρ_T Gaussian for a linear system), while the value on
    the solve's own particles, to which the law is fitted, is no more honest than that."""
    problem = _problem(num_particles=256, target_density=PSI_NEAR)
    sol = ma.solve(problem, _law(), LBFGS(), max_iterations=40)
    check = sol.density_check
    exact = _closed_form_mismatch(*_closed_form_final_gaussian(sol.law), psi=PSI_NEAR)
    held = check["held_out"]
    assert check["closed_form"] == pytest.approx(exact, rel=1e-9)  # the solution carries the closed form
    assert held["particles"] == 256 and len(check["held_out_history"]) == sol.iterations + 1
    assert abs(held["value"] - exact) <= 3 * held["standard_error"], (held, exact)
    # the estimator itself on fresh particles: the same number as density_check's
    fresh = ma.density_target_estimate(problem, sol.law, held_out_particles(problem))
    assert fresh["value"] == pytest.approx(held["value"], rel=1e-12)
    inside = check["in_sample"]
    assert inside["value"] == pytest.approx(sol.final_terms["terminal"] / float(problem.terminal_weight), rel=1e-9, abs=1e-12)
    assert check["disagree"] == (check["disagreement_sigmas"] > 3.0)


def test_a_goal_problem_has_no_density_check():
    problem = AttentionProblem(ma.LinearSystem(A, B), TS, RHO0, np.array([0.5, 0.0]), num_particles=16, seed=0, **BOX)
    assert ma.solve(problem, _law(), LBFGS(), max_iterations=2).density_check is None
    with pytest.raises(InputValueError, match="density_target_estimate needs a density-target problem"):
        ma.density_target_estimate(problem, _law())


def test_a_solve_that_misses_psi_is_target_missed_not_converged():
    """ψ far from where the law takes the cloud: the L2 match has no gradient towards it, the
    solver spreads the cloud and its stopping rule holds, but the status says the target was
    missed (held-out overlap ∫ρ_T ψ / ∫ψ² below 0.1)."""
    far = GaussianDensity([3.0, -1.5], [[0.01, 0.0], [0.0, 0.01]])
    problem = _problem(num_particles=64, target_density=far, state_lower=[-4, -4], state_upper=[4, 4])
    sol = ma.solve(problem, _law(), LBFGS(), max_iterations=200)
    assert sol.result is ma.Status.TARGET_MISSED and not sol.converged
    assert sol.density_check["closed_form"] == pytest.approx(
        _closed_form_mismatch(*_closed_form_final_gaussian(sol.law), psi=far), rel=1e-9)
    assert sol.density_check["held_out"]["overlap"] < 1e-100
    assert "overlap ∫ρ_T ψ / ∫ψ² is" in sol.detail and "< 0.1" in sol.detail
    # the near target of the test above is reached: its overlap is of order one
    near = ma.solve(_problem(num_particles=256, target_density=PSI_NEAR), _law(), LBFGS(), max_iterations=40)
    assert near.density_check["held_out"]["overlap"] > 0.3

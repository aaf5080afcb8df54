"""Richer density targets (issue 26): a Gaussian mixture and a kernel density estimate of samples.

Closed forms against quadrature and direct sums, sampling moments within their standard errors,
a 4-state linear system whose ρ_T is exactly Gaussian (the particle estimate of γ∫(ρ_T − ψ)²
against the closed form, for a Gaussian and a mixture ψ), a short L-BFGS solve towards a mixture,
and the ``[target]`` table (build, round trip, one-line errors)."""

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

import minattention as ma
from minattention import AttentionProblem, LBFGS
from minattention.density import EmpiricalDensity, GaussianDensity, GaussianMixture, characteristic_density
from minattention.errors import ConfigError, InputValueError, ShapeError
from minattention.terminal_cost import density_matching_cost_particles

from conftest import count_compilations
from test_density_target import _closed_form_final_gaussian

WEIGHTS = np.array([0.2, 0.5, 0.3])
MEANS = np.array([[-0.6, 0.1], [0.4, -0.3], [0.5, 0.6]])
COVS = np.array([
    [[0.04, 0.012], [0.012, 0.09]],
    [[0.02, -0.01], [-0.01, 0.03]],
    [[0.06, 0.0], [0.0, 0.015]],
])
MIX = GaussianMixture(WEIGHTS, MEANS, COVS)


def _grid(lo, hi, num):
    """Midpoint nodes [num², 2] of the square [lo, hi]² and the cell area."""
    h = (hi - lo) / num
    axis = lo + h * (np.arange(num) + 0.5)
    X, Y = np.meshgrid(axis, axis, indexing="ij")
    return jnp.asarray(np.stack([X.ravel(), Y.ravel()], -1)), h * h


def _gauss_overlap(m1, S1, m2, S2):
    """∫N(x; m1, S1) N(x; m2, S2) dx = N(m1; m2, S1 + S2)."""
    return float(stats.multivariate_normal(m2, S1 + S2).pdf(m1))


# --------------------------------------------------------------------------------- mixture
def test_mixture_sq_integral_matches_quadrature_and_the_pair_sum():
    x, area = _grid(-3.0, 3.0, 1200)  # ≥ 8 σ of every component inside: the midpoint rule is spectral here
    quad = float(jnp.sum(MIX.pdf(x) ** 2) * area)
    exact = float(MIX.sq_integral())
    assert exact == pytest.approx(quad, rel=1e-6)
    pairs = sum(WEIGHTS[i] * WEIGHTS[j] * _gauss_overlap(MEANS[i], COVS[i], MEANS[j], COVS[j])
                for i in range(3) for j in range(3))
    assert exact == pytest.approx(pairs, rel=1e-12)
    assert float(jnp.sum(MIX.pdf(x)) * area) == pytest.approx(1.0, rel=1e-9)  # a density


def test_one_component_mixture_is_the_gaussian():
    mean, cov = np.array([0.3, -0.2, 0.1]), np.array([[0.5, 0.1, 0.0], [0.1, 0.2, 0.05], [0.0, 0.05, 0.3]])
    mix, gauss = GaussianMixture([7.0], mean[None], cov[None]), GaussianDensity(mean, cov)
    assert float(mix.sq_integral()) == pytest.approx(float(gauss.sq_integral()), rel=1e-12)
    x = np.random.default_rng(0).normal(size=(5, 4, 3))
    np.testing.assert_allclose(np.asarray(mix.log_pdf(x)), np.asarray(gauss.log_pdf(x)), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(mix.mean), mean, rtol=1e-15)
    np.testing.assert_allclose(np.asarray(mix.covariance), cov, rtol=1e-14)
    assert float(mix.weights[0]) == 1.0


def test_mixture_log_pdf_is_the_direct_sum_even_far_away():
    x = np.random.default_rng(1).normal(size=(50, 2))
    direct = sum(w * stats.multivariate_normal(m, c).pdf(x) for w, m, c in zip(WEIGHTS, MEANS, COVS))
    np.testing.assert_allclose(np.asarray(MIX.log_pdf(x)), np.log(direct), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(MIX.pdf(x[:7].reshape(7, 1, 2))), direct[:7, None], rtol=1e-12)
    far = MIX.log_pdf(jnp.array([40.0, -40.0]))  # every component's pdf underflows, the log does not
    assert np.isfinite(float(far)) and float(far) < -1e4
    grad = jax.grad(lambda y: MIX.log_pdf(y))(jnp.array([0.1, 0.2]))
    h = 1e-6
    fd = [(float(MIX.log_pdf(jnp.array([0.1 + h * (i == 0), 0.2 + h * (i == 1)])))
           - float(MIX.log_pdf(jnp.array([0.1 - h * (i == 0), 0.2 - h * (i == 1)])))) / (2 * h) for i in range(2)]
    np.testing.assert_allclose(np.asarray(grad), fd, rtol=1e-7)


def test_mixture_samples_have_its_moments_within_their_standard_errors():
    N = 200_000
    draws = np.asarray(MIX.sample(jax.random.key(3), N))
    assert draws.shape == (N, 2)
    mean, cov = np.asarray(MIX.mean), np.asarray(MIX.covariance)
    np.testing.assert_allclose(mean, WEIGHTS @ MEANS, rtol=1e-14)
    d = MEANS - mean
    np.testing.assert_allclose(cov, np.einsum("k,kij->ij", WEIGHTS, COVS + d[:, :, None] * d[:, None, :]), rtol=1e-13)
    se_mean = draws.std(0) / np.sqrt(N)
    assert np.all(np.abs(draws.mean(0) - mean) < 4 * se_mean)
    c = draws - mean
    products = c[:, :, None] * c[:, None, :]
    se_cov = products.reshape(N, 4).std(0).reshape(2, 2) / np.sqrt(N)
    assert np.all(np.abs(products.mean(0) - cov) < 4 * se_cov)
    # the component draw follows the weights: far-apart modes, the fraction on each side
    apart = GaussianMixture([1.0, 4.0], [[-10.0, 0.0], [10.0, 0.0]], [np.eye(2), np.eye(2)])
    left = float(np.mean(np.asarray(apart.sample(jax.random.key(5), N))[:, 0] < 0))
    assert abs(left - 0.2) < 4 * np.sqrt(0.2 * 0.8 / N)
    np.testing.assert_array_equal(np.asarray(MIX.sample(jax.random.key(3), 16)), draws[:16])  # reproducible


def test_mixture_widened_pytree_and_compile_once():
    wide = MIX.widened(1.7)
    np.testing.assert_allclose(np.asarray(wide.mean), np.asarray(MIX.mean), rtol=1e-14)
    np.testing.assert_allclose(np.asarray(wide.covariance), 1.7**2 * np.asarray(MIX.covariance), rtol=1e-12)
    leaves, treedef = jax.tree_util.tree_flatten(MIX)
    back = jax.tree_util.tree_unflatten(treedef, leaves)
    x = jnp.array([[0.1, 0.2], [0.5, -0.4]])
    np.testing.assert_array_equal(np.asarray(back.log_pdf(x)), np.asarray(MIX.log_pdf(x)))
    f = jax.jit(lambda psi, y: psi.log_pdf(y))
    f(MIX, x)
    moved = GaussianMixture([1.0, 1.0, 2.0], MEANS + 0.3, COVS * 2.0)
    with count_compilations() as compiled:
        value = f(moved, x)
    assert len(compiled) == 0
    np.testing.assert_allclose(np.asarray(value), np.asarray(moved.log_pdf(x)), rtol=1e-13)
    assert MIX.support is None and MIX.num_components == 3 and MIX.state_dim == 2


@pytest.mark.parametrize("args, error, match", [
    (([0.5, 0.0], MEANS[:2], COVS[:2]), InputValueError, r"weights must be > 0 .*got weights\[1\] = 0"),
    (([0.5, -1.0], MEANS[:2], COVS[:2]), InputValueError, r"got weights\[1\] = -1"),
    (([[0.5, 0.5]], MEANS[:2], COVS[:2]), ShapeError, r"weights must be a 1-D array \[K\]"),
    (([0.5, 0.5], MEANS, COVS[:2]), ShapeError, r"means must have shape \[K, n\] = \[2, n\] .*got shape \(3, 2\)"),
    (([0.5, 0.5], MEANS[:2], COVS), ShapeError, r"covariances must have shape \[K, n, n\] = \[2, 2, 2\]"),
    (([0.5, 0.5], MEANS[:2], [[[1.0, 2.0], [2.0, 1.0]], np.eye(2)]), InputValueError,
     r"covariances\[0\] must be positive-definite; its smallest eigenvalue is -1"),
    (([0.5, 0.5], MEANS[:2], [[[1.0, 0.5], [0.0, 1.0]], np.eye(2)]), InputValueError, r"covariances\[0\] must be symmetric"),
    (([0.5, 0.5], MEANS[:2], [[1.0, 1.0], [1.0, 0.0]]), InputValueError,
     r"covariances given as diagonals \[K, n\] must be > 0, got covariances\[1\]\[1\] = 0"),
    (([0.5, np.nan], MEANS[:2], COVS[:2]), InputValueError, r"weights contains 1 NaN/inf"),
])
def test_mixture_bad_inputs_are_one_line_errors(args, error, match):
    with pytest.raises(error, match=match) as info:
        GaussianMixture(*args)
    assert "\n" not in str(info.value)


def test_mixture_diagonal_covariances():
    mix = GaussianMixture([1.0, 1.0], MEANS[:2], [[0.04, 0.09], [0.02, 0.03]])
    np.testing.assert_allclose(np.asarray(mix.covariances[1]), np.diag([0.02, 0.03]))


# ------------------------------------------------------------------------------- empirical
PTS = np.random.default_rng(7).normal(size=(60, 2)) @ np.array([[0.6, 0.0], [0.2, 0.3]]) + np.array([0.2, -0.1])


@pytest.mark.parametrize("kwargs", [dict(kernel_std=[0.15, 0.1]), dict(kernel_std=0.12), dict(), dict(bandwidth=0.4)])
def test_empirical_sq_integral_matches_quadrature(kwargs):
    psi = EmpiricalDensity(PTS, **kwargs)
    x, area = _grid(-4.0, 4.0, 1000)
    pdf = psi.pdf(x)
    assert float(jnp.sum(pdf) * area) == pytest.approx(1.0, rel=1e-8)
    assert float(psi.sq_integral()) == pytest.approx(float(jnp.sum(pdf**2) * area), rel=1e-6)
    H = np.asarray(psi.kernel_covariance)
    direct = np.mean([[_gauss_overlap(a, H, b, H) for b in PTS] for a in PTS])  # (1/M²) Σ_ij N(x_i; x_j, 2H)
    assert float(psi.sq_integral()) == pytest.approx(direct, rel=1e-12)


def test_empirical_kernel_std_kernel_and_kde_sampling():
    psi = EmpiricalDensity(PTS[:2], kernel_std=[0.1, 0.2])  # M <= n is fine with a fixed kernel
    np.testing.assert_allclose(np.asarray(psi.kernel_covariance), np.diag([0.01, 0.04]))
    q = np.random.default_rng(8).normal(size=(9, 2))
    direct = np.mean([stats.multivariate_normal(p, np.diag([0.01, 0.04])).pdf(q) for p in PTS[:2]], axis=0)
    np.testing.assert_allclose(np.asarray(psi.log_pdf(q)), np.log(direct), rtol=1e-12)
    assert psi.bandwidth is None and "kernel_std=[0.1, 0.2]" in repr(psi)
    wide = psi.widened(2.0)
    np.testing.assert_allclose(np.asarray(wide.kernel_std), [0.2, 0.4])
    # kde=True draws from ψ itself: the empirical covariance plus the kernel's
    scott = EmpiricalDensity(PTS)
    N = 200_000
    draws = np.asarray(scott.sample(jax.random.key(4), N, kde=True))
    cov = np.asarray(scott.covariance + scott.kernel_covariance)
    c = draws - np.asarray(scott.mean)
    products = c[:, :, None] * c[:, None, :]
    se = products.reshape(N, 4).std(0).reshape(2, 2) / np.sqrt(N)
    assert np.all(np.abs(products.mean(0) - cov) < 4 * se)
    with pytest.raises(InputValueError, match="give bandwidth .* or kernel_std .*not both"):
        EmpiricalDensity(PTS, 0.5, kernel_std=0.1)
    with pytest.raises(InputValueError, match=r"kernel_std must be > 0 in every state, got \[0.1, 0.0\]"):
        EmpiricalDensity(PTS, kernel_std=[0.1, 0.0])
    with pytest.raises(ShapeError, match=r"kernel_std must be a number or have shape \(2,\)"):
        EmpiricalDensity(PTS, kernel_std=[0.1, 0.1, 0.1])
    with pytest.raises(InputValueError, match=r"M > n\), got M = 2, n = 2; or give kernel_std"):
        EmpiricalDensity(PTS[:2]).log_pdf(q)


def test_a_fixed_kernel_estimate_is_the_equal_weight_mixture_in_a_problem():
    """A KDE with H = diag(h²) is the mixture of M equal components N(x_j, H): the same ∫ψ², the
    same terminal term and gradient through the compiled objective."""
    h = np.array([0.15, 0.1])
    kde = EmpiricalDensity(PTS[:20], kernel_std=h)
    mix = GaussianMixture(np.ones(20), PTS[:20], np.tile(h**2, (20, 1)))
    assert float(kde.sq_integral()) == pytest.approx(float(mix.sq_integral()), rel=1e-12)
    ts = jnp.linspace(0.0, 1.0, 6)
    law = ma.AffineLaw(ts, np.full((6, 1, 2), -0.5), np.full((6, 1), 0.3))
    values = []
    for psi in (kde, mix):
        problem = AttentionProblem(ma.LinearSystem([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]]), ts,
                                   GaussianDensity([0.0, 0.0], 0.05 * np.eye(2)), target_density=psi,
                                   terminal_weight=1.0, num_particles=64, seed=0,
                                   state_lower=[-3.0, -3.0], state_upper=[3.0, 3.0])
        terms, gK, gv = ma.exact_gradient(problem, law)
        values.append((float(terms.terminal), np.asarray(gK), np.asarray(gv)))
    assert values[0][0] == pytest.approx(values[1][0], rel=1e-10)
    np.testing.assert_allclose(values[0][1], values[1][1], rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(values[0][2], values[1][2], rtol=1e-8, atol=1e-12)


# ------------------------------------------------- 4 states, Gaussian ρ_T: the closed form
A4 = np.kron(np.eye(2), np.array([[0.0, 1.0], [0.0, 0.0]]))  # two decoupled double integrators
B4 = np.kron(np.eye(2), np.array([[0.0], [1.0]]))
TS4 = jnp.linspace(0.0, 1.0, 11)
RHO0_4 = GaussianDensity([0.0, 0.0, 0.1, 0.0], np.diag([0.04, 0.09, 0.05, 0.06]) + 0.01)
PSI_4 = GaussianDensity([0.5, 0.2, 0.6, -0.1], np.diag([0.03, 0.06, 0.04, 0.05]) + 0.005)
MIX_4 = GaussianMixture([0.4, 0.6], [[0.45, 0.3, 0.5, 0.0], [0.6, 0.1, 0.7, -0.2]],
                        [np.diag([0.03, 0.06, 0.04, 0.05]), np.diag([0.02, 0.05, 0.03, 0.04]) + 0.004])
BOX4 = dict(state_lower=[-3.0] * 4, state_upper=[3.0] * 4)


def _law4(seed=0):
    """A hand-made affine law u = K_k x + v_k: a PD feedback on each double integrator, perturbed."""
    rng = np.random.default_rng(seed)
    K = np.kron(np.eye(2), np.array([[-1.0, -1.2]]))[None] + 0.3 * rng.normal(size=(11, 2, 4))
    v = np.array([1.0, 1.2]) + 0.3 * rng.normal(size=(11, 2))
    return ma.AffineLaw(TS4, K, v)


def _final_gaussian4(law):
    """ρ_T's mean and covariance (ρ_T is Gaussian: the sampled-data RK4 flow is affine)."""
    return _closed_form_final_gaussian(law, A4, B4, RHO0_4)


def _mismatch(mu, S, psi):
    """∫(N(μ, S) − ψ)² = ∫N² + ∫ψ² − 2∫Nψ, ψ a Gaussian or a mixture (Σ_k w_k N(μ; μ_k, S + Σ_k))."""
    if isinstance(psi, GaussianDensity):
        w, means, covs = [1.0], [np.asarray(psi.mean)], [np.asarray(psi.covariance)]
    else:
        w, means, covs = np.asarray(psi.weights), np.asarray(psi.means), np.asarray(psi.covariances)
    rho_sq = 1.0 / np.sqrt(np.linalg.det(4 * np.pi * S))
    cross = sum(wk * _gauss_overlap(mu, S, mk, ck) for wk, mk, ck in zip(w, means, covs))
    return rho_sq + float(psi.sq_integral()) - 2.0 * cross


@pytest.mark.parametrize("psi", [PSI_4, MIX_4], ids=["gaussian", "mixture"])
def test_four_state_terminal_term_matches_the_closed_form_within_three_standard_errors(psi):
    law, gamma, N = _law4(), 2.5, 20_000
    problem = AttentionProblem(ma.LinearSystem(A4, B4), TS4, RHO0_4, target_density=psi, terminal_weight=gamma,
                               num_particles=N, seed=0, **BOX4)
    mu, S = _final_gaussian4(law)
    result = ma.rollout(problem.system, law, problem.particles, with_log_density=True)
    final, log_rho = result.states[:, -1], characteristic_density(RHO0_4, result).log_density[:, -1]
    # the characteristic density is ρ_T's exact Gaussian density at every particle
    np.testing.assert_allclose(np.asarray(log_rho), np.asarray(GaussianDensity(mu, S).log_pdf(final)), atol=1e-9)
    exact = _mismatch(mu, S, psi)
    terminal = float(ma.attention_terms(problem, law).terminal) / gamma
    particles = float(density_matching_cost_particles(final, jnp.exp(log_rho), psi))
    assert terminal == pytest.approx(particles, rel=1e-10)
    g = np.asarray(jnp.exp(log_rho) - 2.0 * psi.pdf(final))  # the estimator is mean g_i + ∫ψ²
    se = float(g.std()) / np.sqrt(N)
    assert abs(terminal - exact) < 3 * se, (terminal, exact, se)
    assert se < 0.03 * exact  # the check has teeth: the term is resolved to a few per cent


# -------------------------------------------------------------- a solve towards a mixture
@dataclass(frozen=True)
class _Duffing:
    """ẍ = u − x³ − 0.8 ẋ (a damped mass on a cubic spring): nonlinear, so an affine law can split
    a Gaussian cloud in two (a linear system under an affine law keeps ρ_T Gaussian)."""

    state_dim, control_dim = 2, 1

    def dynamics(self, x, u, t):
        return jnp.stack([x[1], u[0] - x[0] ** 3 - 0.8 * x[1]])


TS2 = jnp.linspace(0.0, 2.0, 21)
RHO0_2 = GaussianDensity([0.0, 0.0], 0.04 * np.eye(2))
MIX_2 = GaussianMixture([0.5, 0.5], [[-0.6, 0.0], [0.6, 0.0]], [np.diag([0.15**2, 0.2**2])] * 2)


def test_lbfgs_lowers_eta_towards_a_mixture_target():
    gamma = 10.0
    problem = AttentionProblem(_Duffing(), TS2, RHO0_2, target_density=MIX_2, terminal_weight=gamma,
                               num_particles=64, seed=0, state_lower=[-3.0, -3.0], state_upper=[3.0, 3.0])
    assert float(problem.target_sq_integral) == pytest.approx(float(MIX_2.sq_integral()))
    law = ma.AffineLaw(TS2, np.zeros((21, 1, 2)), np.zeros((21, 1)))  # u = 0: the cloud stays at 0, squeezed
    solution = ma.solve(problem, law, LBFGS(), max_iterations=30)
    assert solution.final_terms["total"] < 0.2 * solution.initial_terms["total"]  # 107.6 -> 11.3 measured
    # out of sample (20 000 fresh particles): 105 -> 8.5 measured, below γ∫ψ² = 13.3 (a cloud that
    # misses ψ entirely costs more than that): ρ_T now overlaps both modes
    fresh = RHO0_2.sample(jax.random.key(7), 20_000)
    before = float(ma.attention_terms(problem, law, x0s=fresh).terminal)
    after = float(ma.attention_terms(problem, solution.law, x0s=fresh).terminal)
    assert after < 0.2 * before and after < 0.8 * gamma * float(MIX_2.sq_integral()), (before, after)
    final = np.asarray(ma.rollout(problem.system, solution.law, fresh).states[:, -1, 0])
    assert 0.3 < np.mean(final < 0) < 0.7  # both sides of the split are populated


# ------------------------------------------------------------------------------- [target]
def _config_with_target(**target):
    from minattention.experiments import config_to_dict, experiment_config, parse_config

    data = config_to_dict(experiment_config(1))
    data = {k: ({kk: vv for kk, vv in v.items() if vv is not None} if isinstance(v, dict) else v) for k, v in data.items()}
    data["solver"]["optimizer"] = "lbfgs"
    data["target"] = target
    return parse_config(data, "t.toml")


MIX_TABLE = dict(density="mixture", weights=[1.0, 3.0], means=[[0.5, 1.0, 0.0, 0.0], [0.7, 0.9, 0.1, 0.0]],
                 covariances=[[0.01, 0.01, 1.0, 1.0], [[0.02, 0.005, 0, 0], [0.005, 0.02, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0]]])
SAMPLES = np.random.default_rng(2).normal(size=(12, 4)) * [0.1, 0.1, 1.0, 1.0] + [0.5, 1.0, 0.0, 0.0]


def test_config_mixture_and_empirical_targets_build():
    from minattention.experiments import build_experiment

    built = build_experiment(_config_with_target(**MIX_TABLE))
    psi = built.problem.target_density
    assert isinstance(psi, GaussianMixture) and built.problem.goal is None
    np.testing.assert_allclose(np.asarray(psi.weights), [0.25, 0.75])
    np.testing.assert_allclose(np.asarray(psi.covariances[0]), np.diag([0.01, 0.01, 1.0, 1.0]))
    assert float(built.problem.target_sq_integral) == pytest.approx(float(psi.sq_integral()))
    emp = build_experiment(_config_with_target(density="empirical", samples=SAMPLES.tolist(), bandwidth=[0.05, 0.05, 0.5, 0.5]))
    psi = emp.problem.target_density
    assert isinstance(psi, EmpiricalDensity)
    np.testing.assert_allclose(np.asarray(psi.kernel_std), [0.05, 0.05, 0.5, 0.5])
    one = build_experiment(_config_with_target(density="empirical", samples=SAMPLES.tolist(), bandwidth=0.2))
    np.testing.assert_allclose(np.asarray(one.problem.target_density.kernel_std), [0.2] * 4)
    scott = build_experiment(_config_with_target(density="empirical", samples=SAMPLES.tolist()))
    assert scott.problem.target_density.bandwidth == pytest.approx(12 ** (-1 / 8))
    # Python's spelling kernel_std is accepted for bandwidth
    alias = _config_with_target(density="empirical", samples=SAMPLES.tolist(), kernel_std=0.2)
    assert alias.target == one.config.target


@pytest.mark.parametrize("table", [
    MIX_TABLE,
    dict(density="empirical", samples=SAMPLES.tolist(), bandwidth=[0.05, 0.05, 0.5, 0.5]),
    dict(density="empirical", samples=SAMPLES.tolist(), bandwidth=0.3),
    dict(density="empirical", samples=SAMPLES.tolist()),
], ids=["mixture", "empirical-vector", "empirical-number", "empirical-scott"])
def test_config_rich_targets_round_trip(tmp_path, table):
    from minattention.experiments import config_from_dict, config_hash, config_to_dict, config_to_toml, load_config

    cfg = _config_with_target(**table)
    path = tmp_path / "t.toml"
    path.write_text(config_to_toml(cfg))
    loaded = load_config(path)
    assert loaded.target == cfg.target
    back = config_from_dict(config_to_dict(cfg))
    assert back.target == cfg.target and config_hash(back) == config_hash(cfg)


_MEANS = [[0.5, 1.0, 0.0, 0.0], [0.7, 0.9, 0.1, 0.0]]
_DIAG = [[0.01, 0.01, 1.0, 1.0], [0.02, 0.02, 1.0, 1.0]]


@pytest.mark.parametrize("target, match", [
    (dict(density="mixture", weights=[1.0, 1.0], means=_MEANS), r"\[target\] density = 'mixture' needs \[target\] covariances"),
    (dict(density="mixture", weights=[1.0, 0.0], means=_MEANS, covariances=_DIAG),
     r"\[target\] weights = \[1.0, 0.0\] \(list\): expected a list of numbers > 0"),
    (dict(density="mixture", weights=[1.0, 1.0, 1.0], means=_MEANS, covariances=_DIAG),
     r"\[target\] means = .*: expected K = 3 entries \(one per weight\), got 2"),
    (dict(density="mixture", weights=[1.0, 1.0], means=[[0.5, 1.0, 0.0]] * 2, covariances=_DIAG),
     r"\[target\] means = .*: expected 4 entries per component \(one per state\), entry 0 has 3"),
    (dict(density="mixture", weights=[1.0, 1.0], means=[[0.5, 1.0, 0.0, 0.0], [0.5]], covariances=_DIAG),
     r"\[target\] means = .*row 0 has 4 entries, row 1 has 1"),
    (dict(density="mixture", weights=[1.0, 1.0], means=_MEANS, covariances=[[0.01, 0.01, 1.0, 1.0], [0.02, -1.0, 1.0, 1.0]]),
     r"\[target\] covariances = .*entry 1 is not a symmetric positive-definite 4x4 matrix.*smallest eigenvalue here: -1"),
    (dict(density="mixture", weights=[1.0, 1.0], means=_MEANS, covariances=[[0.01, 0.01, 1.0, 1.0], [0.02, 1.0, 1.0]]),
     r"\[target\] covariances = .*expected 4 entries per component \(one per state\), entry 1 has 3"),
    (dict(density="mixture", weights=[1.0, 1.0], means=_MEANS, covariances=_DIAG, mean=[0.0] * 4),
     r"\[target\] mean = \[0.0, 0.0, 0.0, 0.0\]: not used by density = 'mixture'; accepted with it: weights, means, covariances"),
    (dict(density="gaussian", mean=[0.0] * 4, covariance=[1.0] * 4, samples=[[0.0] * 4]),
     r"\[target\] samples = .*not used by density = 'gaussian'"),
    (dict(density="empirical"), r"\[target\] density = 'empirical' needs \[target\] samples"),
    (dict(density="empirical", samples=[[0.0] * 3] * 5, bandwidth=0.1), r"\[target\] samples = .*expected rows of 4 numbers"),
    (dict(density="empirical", samples=[[0.0] * 4] * 5, bandwidth=[0.1, 0.1]),
     r"\[target\] bandwidth = \[0.1, 0.1\]: expected 4 entries \(one per state\) or one number, got 2"),
    (dict(density="empirical", samples=[[0.0] * 4] * 5, bandwidth=0.0), r"\[target\] bandwidth = 0.0 \(float\): expected a number > 0"),
    (dict(density="empirical", samples=[[0.0] * 4] * 3),
     r"\[target\] samples: 3 samples of 4 states have a singular covariance.*give \[target\] bandwidth"),
    (dict(density="empirical", samples=[[0.0] * 4] * 3, bandwidth=0.1, kernel_std=0.1),
     r"\[target\] kernel_std and bandwidth are one option"),
    (dict(density="empirical", samples=[[0.0] * 4] * 3, bandwidth=0.1, optimizer="gauss_newton"),
     r"\[target\] density = 'empirical' cannot be solved with \[solver\] optimizer = 'gauss_newton'"),
    (dict(density="gmm"), r"\[target\] density = 'gmm' \(str\): expected one of .*'mixture', 'empirical'"),
])
def test_config_rich_target_errors_name_file_and_key(target, match):
    target = dict(target)
    optimizer = target.pop("optimizer", None)
    with pytest.raises(ConfigError, match=r"^t\.toml: " + match) as info:
        if optimizer is None:
            _config_with_target(**target)
        else:
            from minattention.experiments import config_to_dict, experiment_config, parse_config

            data = config_to_dict(experiment_config(1))
            data = {k: ({kk: vv for kk, vv in v.items() if vv is not None} if isinstance(v, dict) else v)
                    for k, v in data.items()}
            data["solver"]["optimizer"] = optimizer
            data["target"] = target
            parse_config(data, "t.toml")
    assert "\n" not in str(info.value)

"""Initial densities: smoothed delta (both kernels, both samplers), Gaussian, empirical."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

import minattention  # noqa: F401
from minattention.paper import paper_arm_grid, paper_arm_initial_density
from minattention.density import (
    EmpiricalDensity,
    GaussianDensity,
    InitialDensity,
    SmoothedDelta,
    get_kernel,
    inverse_cdf,
    rejection_sample,
)

CENTER = np.array([0.3, -1.0, 2.0])
SPACING = np.array([0.1, 0.5, 2.0])
NUM = 120_000


def _check_moments(samples, mean, cov, n_sigma=5.0):
    """Sample mean/covariance agree with the analytic ones within n_sigma standard errors."""
    x = np.asarray(samples)
    num = x.shape[0]
    sd = np.sqrt(np.diag(cov))
    assert np.all(np.abs(x.mean(0) - mean) <= n_sigma * sd / np.sqrt(num))
    c = np.cov(x.T)
    # Var of a sample variance <= 2σ⁴/N for these light-tailed densities (kurtosis < 3).
    tol = n_sigma * np.sqrt(2.0 / num) * np.outer(sd, sd)
    assert np.all(np.abs(c - cov) <= tol), (c, cov)


@pytest.mark.parametrize("kernel", ["cosine", "peskin4"])
@pytest.mark.parametrize("method", ["exact", "rejection"])
def test_smoothed_delta_samplers_reproduce_moments(kernel, method):
    rho0 = SmoothedDelta(CENTER, SPACING, kernel=kernel)
    xs = rho0.sample(jax.random.key(11), NUM, method=method)
    assert xs.shape == (NUM, 3)
    lo, hi = rho0.support
    assert np.all((np.asarray(xs) >= np.asarray(lo)) & (np.asarray(xs) <= np.asarray(hi)))
    var = get_kernel(kernel).variance * SPACING**2
    np.testing.assert_allclose(np.asarray(rho0.covariance), np.diag(var), rtol=1e-14)
    np.testing.assert_allclose(np.asarray(rho0.mean), CENTER)
    _check_moments(xs, CENTER, np.diag(var))
    # Each 1-D marginal is the scaled kernel (Kolmogorov-Smirnov against its closed-form CDF).
    cdf = jax.jit(get_kernel(kernel).cdf)
    for d in range(3):
        r = (np.asarray(xs[:20_000, d]) - CENTER[d]) / SPACING[d]
        assert stats.kstest(r, lambda s: np.asarray(cdf(s))).pvalue > 1e-3


@pytest.mark.parametrize("kernel", ["cosine", "peskin4"])
def test_inverse_cdf_to_machine_precision(kernel):
    k = get_kernel(kernel)
    u = np.concatenate([np.logspace(-15, np.log10(0.5), 300), 1 - np.logspace(-15, np.log10(0.5), 300), [0.0, 0.5]])
    r = jax.jit(lambda u: inverse_cdf(k, u))(u)
    assert np.all(np.abs(np.asarray(r)) <= k.radius)
    np.testing.assert_allclose(np.asarray(jax.jit(k.cdf)(r)), u, rtol=0, atol=2e-15)
    assert np.all(np.diff(np.asarray(r)[:300]) > 0)  # monotone in u


def test_samplers_are_reproducible():
    rho0 = SmoothedDelta(CENTER, SPACING)
    for method in ("exact", "rejection"):
        a = rho0.sample(jax.random.key(3), 500, method=method)
        b = rho0.sample(jax.random.key(3), 500, method=method)
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.parametrize("kernel, half_width", [("cosine", None), ("cosine", 2), ("peskin4", None)])
def test_smoothed_delta_grid_mass_is_one(kernel, half_width):
    # The kernels' discrete unit-mass property makes the grid sum of ρ0 exactly 1 for any offset.
    rho0 = SmoothedDelta(CENTER[:2], SPACING[:2], kernel=kernel, half_width=half_width)
    j = np.arange(-6, 7)
    for off in [(0.0, 0.0), (0.31, -0.77)]:
        pts = np.array(list(itertools.product(*(CENTER[d] + (j + off[d]) * SPACING[d] for d in range(2)))))
        mass = float(jnp.sum(rho0.pdf(pts))) * np.prod(SPACING[:2])
        assert mass == pytest.approx(1.0, abs=1e-13)
    # And its ∫ρ0² matches the midpoint grid sum on a 10x finer grid.
    sub = SPACING[:2] / 10
    lo, hi = (np.asarray(s) for s in rho0.support)
    axes = [np.arange(lo[d] + sub[d] / 2, hi[d], sub[d]) for d in range(2)]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 2)
    grid_sq = float(jnp.sum(rho0.pdf(pts) ** 2)) * np.prod(sub)
    assert grid_sq == pytest.approx(float(rho0.sq_integral()), rel=2e-3)


def test_smoothed_delta_is_pure_jax():
    rho0 = SmoothedDelta(CENTER, SPACING, kernel="peskin4")
    x = np.asarray(rho0.sample(jax.random.key(0), 5))
    lp = jax.jit(rho0.log_pdf)(x)
    np.testing.assert_allclose(np.asarray(lp), np.log(np.asarray(rho0.pdf(x))), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(jax.vmap(rho0.log_pdf)(x)), np.asarray(lp), rtol=1e-14)
    # As a pytree it passes through jit as an argument.
    lp2 = jax.jit(lambda d, y: d.log_pdf(y))(rho0, x)
    np.testing.assert_allclose(np.asarray(lp2), np.asarray(lp), rtol=1e-14)
    g = jax.grad(rho0.log_pdf)(jnp.asarray(x[0]))
    eps = 1e-6
    fd = [
        (float(rho0.log_pdf(x[0] + eps * e)) - float(rho0.log_pdf(x[0] - eps * e))) / (2 * eps)
        for e in np.eye(3)
    ]
    np.testing.assert_allclose(np.asarray(g), fd, rtol=1e-6, atol=1e-6)
    far = jnp.asarray(CENTER + 5 * SPACING)
    assert float(rho0.pdf(far)) == 0.0 and float(rho0.log_pdf(far)) == -np.inf
    assert np.all(np.isfinite(np.asarray(jax.grad(rho0.log_pdf)(far))))
    assert rho0.log_pdf(np.zeros((2, 7, 3))).shape == (2, 7)


def test_smoothed_delta_pdf_max_and_support():
    rho0 = SmoothedDelta(CENTER, SPACING)  # cosine, w = 4
    assert float(rho0.pdf(CENTER)) == pytest.approx(float(rho0.pdf_max), rel=1e-14)
    assert float(rho0.pdf_max) == pytest.approx(np.prod(0.25 / SPACING), rel=1e-14)
    lo, hi = rho0.support
    np.testing.assert_allclose(np.asarray(hi) - np.asarray(lo), 8 * SPACING)
    assert isinstance(rho0, InitialDensity)


def test_paper_arm_initial_density():
    rho0 = paper_arm_initial_density((0.1, -0.1, 0.0, 0.0))
    g = paper_arm_grid()
    np.testing.assert_allclose(np.asarray(rho0.spacing), [10 / 256, 10 / 256, 600 / 256, 600 / 256])
    lo, hi = rho0.support
    # "Compact support over eight grids" in each dimension.
    np.testing.assert_allclose((np.asarray(hi) - np.asarray(lo)) / g.spacing, 8.0)
    np.testing.assert_allclose(np.asarray(rho0.center), [0.1, -0.1, 0.0, 0.0])
    assert rho0.kernel == "cosine" and rho0.radius == 4
    with pytest.raises(ValueError, match=r"x_init = \[6.0, 0.0, 0.0, 0.0\] lies outside the paper's box"):
        paper_arm_initial_density((6.0, 0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match=r"x_init must be an arm state .* got shape \(3,\)"):
        paper_arm_initial_density((0.0, 0.0, 0.0))


def test_rejection_sample_generic_density():
    pdf = lambda x: 2.0 * x[:, 0]  # triangular density on [0, 1]: mean 2/3, variance 1/18
    xs, proposed = rejection_sample(pdf, jax.random.key(5), 50_000, [0.0], [1.0], 2.0)
    assert xs.shape == (50_000, 1) and proposed >= 50_000
    _check_moments(xs, np.array([2 / 3]), np.array([[1 / 18]]))
    with pytest.raises(RuntimeError, match=r"accepted only 0 of"):
        rejection_sample(lambda x: 0.0 * x[:, 0], jax.random.key(0), 10, [0.0], [1.0], 1.0, max_rounds=2)


def test_gaussian_density():
    mean = np.array([1.0, -2.0])
    cov = np.array([[2.0, 0.6], [0.6, 0.5]])
    rho = GaussianDensity(mean, cov)
    x = np.random.default_rng(1).normal(size=(7, 2))
    np.testing.assert_allclose(
        np.asarray(rho.log_pdf(x)), stats.multivariate_normal(mean, cov).logpdf(x), rtol=1e-12
    )
    _check_moments(rho.sample(jax.random.key(2), NUM), mean, cov)
    assert float(rho.sq_integral()) == pytest.approx(1 / (4 * np.pi * np.sqrt(np.linalg.det(cov))), rel=1e-12)
    assert rho.support is None
    assert float(jax.grad(lambda m: GaussianDensity.tree_unflatten(None, (m, rho._cov, rho._chol)).log_pdf(jnp.zeros(2)))(jnp.asarray(mean))[0]) == pytest.approx(
        float(-np.linalg.solve(cov, mean)[0]), rel=1e-12
    )
    with pytest.raises(ValueError, match=r"cov must be positive-definite; its smallest eigenvalue is"):
        GaussianDensity(mean, [[1.0, 2.0], [2.0, 1.0]])
    with pytest.raises(ValueError, match=r"cov must have shape \(2, 2\) to match mean, got shape \(3, 3\)"):
        GaussianDensity(mean, np.eye(3))


def test_empirical_density():
    pts = np.random.default_rng(4).normal(size=(400, 2)) @ np.array([[1.0, 0.0], [0.5, 0.3]])
    rho = EmpiricalDensity(pts)
    kde = stats.gaussian_kde(pts.T)
    q = np.random.default_rng(5).normal(size=(9, 2))
    np.testing.assert_allclose(np.asarray(rho.log_pdf(q)), kde.logpdf(q.T), rtol=1e-10)
    assert float(rho.sq_integral()) == pytest.approx(kde.integrate_kde(kde), rel=1e-10)
    draws = np.asarray(rho.sample(jax.random.key(6), NUM))
    # Resampling: every draw is one of the samples.
    assert np.all(np.any(np.all(draws[:1000, None, :] == pts[None], axis=-1), axis=1))
    np.testing.assert_allclose(np.asarray(rho.mean), pts.mean(0), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(rho.covariance), np.cov(pts.T, ddof=0), rtol=1e-12)
    _check_moments(draws, pts.mean(0), np.cov(pts.T, ddof=0))
    with pytest.raises(ValueError, match=r"the KDE log_pdf needs more samples than states \(M > n\), got M = 2, n = 2"):
        EmpiricalDensity(pts[:2]).log_pdf(q)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(center=[0.0, 0.0], spacing=[0.1, 0.0]), r"spacing must be > 0 in every dimension, got \[0.1, 0.0\]"),
        (dict(center=[0.0, 0.0], spacing=[0.1]), r"spacing must have shape \(2,\) like center, got shape \(1,\)"),
        (dict(center=[0.0], spacing=[0.1], half_width=0.5), r"half_width must be >= 1 cell"),
        (dict(center=[0.0], spacing=[0.1], kernel="peskin4", half_width=3), r"fixed half-width of 2 cells"),
        (dict(center=[0.0], spacing=[0.1], kernel="box"), r"kernel must be one of"),
        (dict(center=5.0, spacing=1.0), r"center must be a 1-D array \[n\]"),
    ],
)
def test_smoothed_delta_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SmoothedDelta(**kwargs)


def test_sample_and_evaluation_errors():
    rho0 = SmoothedDelta([0.0, 0.0], [1.0, 1.0])
    with pytest.raises(ValueError, match=r"method must be 'exact' or 'rejection', got 'mcmc'"):
        rho0.sample(jax.random.key(0), 3, method="mcmc")
    with pytest.raises(ValueError, match=r"num must be >= 1, got 0"):
        rho0.sample(jax.random.key(0), 0)
    with pytest.raises(TypeError, match=r"key must be a jax.random key"):
        rho0.sample(0, 3)
    with pytest.raises(ValueError, match=r"x must have shape \[\.\.\., 2\] \(states of this density\), got shape \(4, 3\)"):
        rho0.log_pdf(np.zeros((4, 3)))

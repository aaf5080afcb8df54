"""Smoothed delta kernels: discrete moment conditions on the grid and continuous moments."""

import math

import jax
import numpy as np
import pytest
from scipy.integrate import quad

import minattention  # noqa: F401
from minattention.density import cosine_grid_first_moment, get_kernel, peskin4_kernel

OFFSETS = [0.0, 0.1, 0.25, 0.37, 0.5, 0.71, 0.93]
SHIFTS = np.arange(-12, 13)


@pytest.mark.parametrize("r", OFFSETS)
def test_peskin4_discrete_moments(r):
    s = r - SHIFTS
    phi = np.asarray(peskin4_kernel(s))
    assert phi.sum() == pytest.approx(1.0, abs=1e-14)
    assert (s * phi).sum() == pytest.approx(0.0, abs=1e-14)
    even = phi[SHIFTS % 2 == 0].sum()
    assert even == pytest.approx(0.5, abs=1e-14)
    assert phi[SHIFTS % 2 == 1].sum() == pytest.approx(0.5, abs=1e-14)
    assert (phi**2).sum() == pytest.approx(3 / 8, abs=1e-14)
    # Support of 4 points: at most 4 nonzero weights for any offset.
    assert np.count_nonzero(phi) <= 4


@pytest.mark.parametrize("w", [1, 2, 4, 5])
@pytest.mark.parametrize("r", OFFSETS)
def test_cosine_discrete_moments(w, r):
    s = r - SHIFTS
    phi = np.asarray(get_kernel("cosine", w).pdf(s))
    assert phi.sum() == pytest.approx(1.0, abs=1e-14)
    # The first moment is not zero: it is the closed form t - sin(πt/w)/(2 sin(π/2w)) ...
    first = (s * phi).sum()
    assert first == pytest.approx(float(cosine_grid_first_moment(r, w)), abs=1e-14)
    # ... which vanishes at integer and half-integer offsets and is small otherwise.
    if r in (0.0, 0.5):
        assert first == pytest.approx(0.0, abs=1e-14)
    bound = {1: 0.11, 2: 0.021, 4: 0.0051, 5: 0.0033}[w]
    assert abs(first) <= bound


def test_cosine_first_moment_is_really_nonzero():
    # Guard against claiming Peskin's first-moment condition for the cosine kernel.
    assert abs(float(cosine_grid_first_moment(0.25, 4))) > 4e-3


@pytest.mark.parametrize("name, w", [("peskin4", None), ("cosine", 4), ("cosine", 2), ("cosine", 1.5)])
def test_continuous_moments_and_cdf(name, w):
    k = get_kernel(name, w)
    R = k.radius
    pts = [p for p in (-1.0, 0.0, 1.0) if -R < p < R]
    f = lambda r: float(k.pdf(r))
    assert quad(f, -R, R, points=pts)[0] == pytest.approx(1.0, abs=1e-12)
    assert quad(lambda r: r * f(r), -R, R, points=pts)[0] == pytest.approx(0.0, abs=1e-12)
    assert quad(lambda r: r * r * f(r), -R, R, points=pts)[0] == pytest.approx(k.variance, rel=1e-11)
    assert quad(lambda r: f(r) ** 2, -R, R, points=pts)[0] == pytest.approx(k.sq_integral, rel=1e-11)
    assert f(0.0) == pytest.approx(k.peak, rel=1e-14)
    assert f(R + 1e-9) == 0.0 and f(-R - 0.3) == 0.0
    for r in (-R + 0.1, -0.6, 0.0, 0.3, 1.2 if R > 1.2 else 0.9):
        assert float(k.cdf(r)) == pytest.approx(quad(f, -R, r, points=[p for p in pts if p < r] or None)[0], abs=1e-12)
    assert float(k.cdf(-R)) == 0.0 and float(k.cdf(R)) == pytest.approx(1.0, abs=1e-15)


def test_analytic_values():
    assert get_kernel("peskin4").variance == pytest.approx(11 / 12 - math.pi / 8)
    assert get_kernel("cosine", 4).variance == pytest.approx(16 * (1 / 3 - 2 / math.pi**2))


def test_kernel_gradients_finite_everywhere():
    g = jax.jit(jax.vmap(jax.grad(lambda r: peskin4_kernel(r))))
    r = np.linspace(-2.5, 2.5, 101)
    assert np.all(np.isfinite(np.asarray(g(r))))
    # Derivative is continuous at r = 0 (both sides 0) and at the support edge.
    assert float(jax.grad(peskin4_kernel)(0.0)) == 0.0


def test_kernel_validation():
    with pytest.raises(ValueError, match=r"half_width must be >= 1 cell .* got 0.5"):
        get_kernel("cosine", 0.5)
    with pytest.raises(ValueError, match=r"peskin4 kernel has a fixed half-width of 2 cells, got half_width=4"):
        get_kernel("peskin4", 4)
    with pytest.raises(ValueError, match=r"kernel must be one of \('cosine', 'peskin4'\), got 'gauss'"):
        get_kernel("gauss")

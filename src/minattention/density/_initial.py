"""Initial densities ρ0 of the Liouville equation, behind one interface.

Shapes: ``n`` states. Densities are evaluated at ``x [..., n]`` and return ``[...]``; samples
are ``[num, n]``; ``mean`` is ``[n]`` and ``covariance`` ``[n, n]`` (state units: rad, rad/s for
the arm, so a density has units 1 / (rad² (rad/s)²) there).

Every density is an :class:`InitialDensity`:

* ``log_pdf(x)``, ``pdf(x)`` — pure ``jax.numpy`` (jit/vmap/grad-able);
* ``sample(key, num, ...)`` → ``[num, n]`` (a ``jax.random`` key; every draw is reproducible);
* ``mean``, ``covariance`` — exact moments of the distribution that ``sample`` draws from;
* ``support`` — ``(lower [n], upper [n])`` of a compact support, or ``None``;
* ``sq_integral()`` — ``∫ ρ0² dx`` (used by the density-matching terminal cost).

Implementations: :class:`SmoothedDelta` (the paper's smoothed Dirac delta, tensor product of
Peskin kernels on the grid spacing), :class:`GaussianDensity`, :class:`EmpiricalDensity`
(resampling; ``log_pdf`` is a Gaussian kernel density estimate) and, in :mod:`._mixture`,
:class:`~minattention.density.GaussianMixture`. The paper's arm ρ0 is
:func:`minattention.paper.paper_arm_initial_density`.

The paper's rejection sampler (Algorithm 2) is :func:`rejection_sample`; see its docstring for
the fix to the printed acceptance test (docs/paper-errata-and-choices.md#algorithm2-density).
"""

from __future__ import annotations

import abc
import functools
import math
from functools import partial
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from .._checks import _is_tracer, as_float_array, check_positive, check_spd
from .._program_store import stored_jit
from ..errors import InputValueError, ShapeError
from ._kernels import get_kernel

__all__ = [
    "InitialDensity",
    "SmoothedDelta",
    "GaussianDensity",
    "EmpiricalDensity",
    "rejection_sample",
    "inverse_cdf",
]


def _check_x(x: Any, n: int):
    x = jnp.asarray(x, dtype=jnp.float64)
    if x.ndim < 1 or x.shape[-1] != n:
        raise ShapeError(f"x must have shape [..., {n}] (states of this density), got shape {tuple(x.shape)}")
    return x


def _check_num(num: Any) -> int:
    return check_positive(num, "num", integer=True)


def _check_key(key: Any):
    if not isinstance(key, jax.Array) or not (
        jnp.issubdtype(key.dtype, jax.dtypes.prng_key) or (key.dtype == jnp.uint32 and key.shape == (2,))
    ):
        raise TypeError(
            f"key must be a jax.random key (jax.random.key(seed) or jax.random.PRNGKey(seed)), got {key!r}"
        )
    return key


class InitialDensity(abc.ABC):
    """Interface of an initial density ρ0 on ``R^n`` (see the module docstring)."""

    @property
    @abc.abstractmethod
    def state_dim(self) -> int:
        """n."""

    @abc.abstractmethod
    def log_pdf(self, x: Any) -> jax.Array:
        """``log ρ0(x)`` [...] for ``x [..., n]`` (``−inf`` outside the support)."""

    def pdf(self, x: Any) -> jax.Array:
        """``ρ0(x)`` [...] for ``x [..., n]``."""
        return jnp.exp(self.log_pdf(x))

    @abc.abstractmethod
    def sample(self, key: jax.Array, num: int, **options: Any) -> jax.Array:
        """``num`` independent draws ``[num, n]``."""

    @property
    @abc.abstractmethod
    def mean(self) -> jax.Array:
        """``E[x]`` [n]."""

    @property
    @abc.abstractmethod
    def covariance(self) -> jax.Array:
        """``Cov[x]`` [n, n]."""

    @property
    def support(self) -> tuple[jax.Array, jax.Array] | None:
        """``(lower [n], upper [n])`` of a compact support, or ``None`` (unbounded)."""
        return None

    def sq_integral(self) -> float:
        """``∫ ρ0(x)² dx``."""
        raise NotImplementedError(f"{type(self).__name__} has no closed-form ∫ρ²")

    def widened(self, scale: float) -> "InitialDensity":
        """ρ0 widened about its mean by ``scale`` > 0: the law of ``μ + scale (x − μ)``, x ~ ρ0,
        of the same class (covariance × scale², a compact support × scale about μ).

        :class:`SmoothedDelta` (spacing × scale), :class:`GaussianDensity` (covariance × scale²),
        :class:`EmpiricalDensity` (samples moved about their mean) and
        :class:`~minattention.density.GaussianMixture` (means moved about the mean, covariances ×
        scale²) implement it; any other density raises :class:`~minattention.InputValueError`."""
        raise InputValueError(
            f"{type(self).__name__} cannot be widened: widened(scale) is implemented by SmoothedDelta, "
            "GaussianDensity, EmpiricalDensity and GaussianMixture"
        )


# ---------------------------------------------------------------------------------------------
@partial(jax.jit, static_argnames=("pdf", "batch_size"))
def _propose(key, lower, upper, pdf_max, pdf_args, *, pdf, batch_size):
    kx, kr = jax.random.split(key)
    n = lower.shape[0]
    x = lower + (upper - lower) * jax.random.uniform(kx, (batch_size, n), dtype=jnp.float64)
    r = jax.random.uniform(kr, (batch_size,), dtype=jnp.float64)
    # r < pdf/pdf_max, written without the division.
    return x, r * pdf_max < pdf(x, *pdf_args)


def rejection_sample(
    pdf: Callable[[jax.Array], jax.Array],
    key: jax.Array,
    num: int,
    lower: Any,
    upper: Any,
    pdf_max: float,
    *,
    pdf_args: tuple = (),
    batch_size: int | None = None,
    max_rounds: int = 1000,
) -> tuple[jax.Array, int]:
    """The paper's rejection sampler (Algorithm 2), vectorised over batches of proposals.

    Proposes ``x_r`` uniformly on the box ``[lower, upper]`` (which must contain the support of
    ``pdf``) and ``r ~ U[0, 1]``, and accepts when ``r < pdf(x_r) / pdf_max``.

    The printed test ``r < ρ0(x_r) Δx Δt`` is not a probability (its right side has units and
    can exceed 1 or be tiny, which biases or starves the sampler); dividing by ``pdf_max ≥ max ρ0``
    makes it the textbook acceptance probability, and the accepted points are then exact draws
    from ``ρ0`` (docs/paper-errata-and-choices.md#algorithm2-density). The expected acceptance rate is
    ``1 / (pdf_max · |box|)`` (1/16 for the 4-D smoothed deltas).

    Args:
        pdf: ``pdf(x [B, n], *pdf_args) -> [B]``, pure jax. It is a static argument of the
            jitted proposal step (compiled once per function object and batch size), so pass a
            module-level function and its parameters in ``pdf_args`` to reuse the compilation.
        key: ``jax.random`` key.
        num: number of samples to return (>= 1).
        lower, upper: proposal box [n].
        pdf_max: an upper bound of ``pdf`` on the box (> 0).
        batch_size: proposals per round (default: from the expected acceptance rate, rounded up
            to a power of two and at most 2²¹, so one or two rounds usually suffice).
        max_rounds: give up (``RuntimeError``) after this many rounds.
        pdf_args: extra (array) arguments of ``pdf``.

    Returns:
        ``(samples [num, n], num_proposed)``: the first ``num`` accepted proposals in proposal
        order, and how many proposals were drawn in all.
    """
    _check_key(key)
    num = _check_num(num)
    lower = np.asarray(as_float_array(lower, "lower"), dtype=float)
    upper = np.asarray(as_float_array(upper, "upper"), dtype=float)
    if lower.ndim != 1 or upper.shape != lower.shape:
        raise ShapeError(f"lower and upper must be [n] of one shape, got {lower.shape} and {upper.shape}")
    if np.any(upper <= lower):
        raise InputValueError(f"the proposal box must have lower < upper, got {lower.tolist()} and {upper.tolist()}")
    pdf_max = check_positive(pdf_max, "pdf_max")
    rate = min(1.0, 1.0 / (pdf_max * float(np.prod(upper - lower))))
    if batch_size is None:
        # A power of two, so that nearby sample counts share one compiled proposal step.
        want = min(max(1.25 * num / rate + 64, 1024), 2**21)
        batch_size = 1 << int(math.ceil(math.log2(want)))
    batch_size = check_positive(batch_size, "batch_size", integer=True)

    chunks, have, proposed = [], 0, 0
    for _ in range(max_rounds):
        key, sub = jax.random.split(key)
        x, accept = _propose(sub, lower, upper, pdf_max, tuple(pdf_args), pdf=pdf, batch_size=batch_size)
        accept = np.asarray(accept)
        proposed += batch_size
        if accept.any():
            chunks.append(np.asarray(x)[accept])
            have += int(accept.sum())
        if have >= num:
            break
    else:
        raise RuntimeError(
            f"rejection sampling accepted only {have} of {proposed} proposals in {max_rounds} rounds; "
            "check that pdf_max bounds the pdf and that the box covers its support"
        )
    return jnp.asarray(np.concatenate(chunks, axis=0)[:num]), proposed


# ---------------------------------------------------------------------------------------------
# Jitted kernels of the smoothed delta (the kernel is static). Jitting here, not only in the
# caller, keeps eager use fast: eager jax compiles every primitive separately. Under an outer
# jit/grad/vmap these are simply inlined.
@partial(jax.jit, static_argnums=(3, 4))
def _sd_log_pdf(center, spacing, x, name, half_width):
    phi = get_kernel(name, half_width).pdf((x - center) / spacing)
    pos = phi > 0.0
    # Guarded log: −inf outside the support with a zero (not NaN) gradient there.
    logs = jnp.where(pos, jnp.log(jnp.where(pos, phi, 1.0)), -jnp.inf)
    return jnp.sum(logs, axis=-1) - jnp.sum(jnp.log(spacing))


@partial(jax.jit, static_argnums=(3, 4))
def _sd_pdf(center, spacing, x, name, half_width):
    phi = get_kernel(name, half_width).pdf((x - center) / spacing)
    return jnp.prod(phi / spacing, axis=-1)


@functools.lru_cache(maxsize=None)
def _sd_pdf_fn(name, half_width):
    """One function object per kernel, so the rejection sampler's compilation is reused."""
    return lambda x, center, spacing: _sd_pdf(center, spacing, x, name, half_width)


# ---------------------------------------------------------------------------------------------
@jax.tree_util.register_pytree_node_class
class SmoothedDelta(InitialDensity):
    """The paper's smoothed Dirac delta: ``ρ0(x) = Π_i φ((x_i − c_i) / h_i) / h_i``.

    A tensor product of a 1-D kernel φ (:mod:`._kernels`) scaled to the grid spacing ``h`` of
    each dimension (docs/paper-errata-and-choices.md#smoothed-delta).

    Args:
        center: c [n] (state units).
        spacing: h [n] > 0, the grid spacing of each dimension (state units).
        kernel: ``"cosine"`` (default; ``(1 + cos(π r / w)) / (2w)``, ``|r| ≤ w``) or
            ``"peskin4"`` (Peskin's 4-point kernel, half-width 2 cells).
        half_width: cosine half-width ``w`` in cells (default ``None`` = 4 cells, eight cells
            across as in the paper; must be >= 1). ``peskin4`` has the fixed half-width 2:
            ``half_width`` must then be ``None`` or 2.

    Moments (exact): mean ``c``; covariance ``diag(h_i² σ²)`` with ``σ² = w² (1/3 − 2/π²)``
    (cosine) or ``11/12 − π/8`` (peskin4). Support ``[c − R h, c + R h]`` with ``R`` the kernel
    half-width. ``max ρ0 = Π φ(0) / h_i``.
    """

    def __init__(self, center: Any, spacing: Any, kernel: str = "cosine", half_width: float | None = None):
        center = as_float_array(center, "center")
        spacing = as_float_array(spacing, "spacing")
        if center.ndim != 1 or center.shape[0] < 1:
            raise ShapeError(f"center must be a 1-D array [n] with n >= 1, got shape {tuple(center.shape)}")
        if spacing.shape != center.shape:
            raise ShapeError(
                f"spacing must have shape {tuple(center.shape)} like center, got shape {tuple(spacing.shape)}"
            )
        if not _is_tracer(spacing) and np.any(np.asarray(spacing) <= 0):
            raise InputValueError(f"spacing must be > 0 in every dimension, got {np.asarray(spacing).tolist()}")
        self._kernel = get_kernel(kernel, half_width)
        self._half_width = None if half_width is None else float(half_width)
        self._center = center
        self._spacing = spacing

    # pytree: centre and spacing are leaves, the kernel is static.
    def tree_flatten(self):
        return (self._center, self._spacing), (self._kernel.name, self._half_width)

    @classmethod
    def tree_unflatten(cls, aux, children):
        obj = object.__new__(cls)
        obj._center, obj._spacing = children
        obj._kernel = get_kernel(*aux)
        obj._half_width = aux[1]
        return obj

    def __repr__(self) -> str:
        return (
            f"SmoothedDelta(center={np.asarray(self._center).tolist()}, spacing={np.asarray(self._spacing).tolist()}, "
            f"kernel={self._kernel.name!r}, half_width={self._kernel.radius:g})"
        )

    @property
    def state_dim(self) -> int:
        return int(self._center.shape[0])

    @property
    def center(self) -> jax.Array:
        return self._center

    @property
    def spacing(self) -> jax.Array:
        return self._spacing

    @property
    def kernel(self) -> str:
        return self._kernel.name

    @property
    def radius(self) -> float:
        """Support half-width in cells (``w`` for cosine, 2 for peskin4)."""
        return self._kernel.radius

    def log_pdf(self, x: Any) -> jax.Array:
        x = _check_x(x, self.state_dim)
        return _sd_log_pdf(self._center, self._spacing, x, self._kernel.name, self._half_width)

    def pdf(self, x: Any) -> jax.Array:
        x = _check_x(x, self.state_dim)
        return _sd_pdf(self._center, self._spacing, x, self._kernel.name, self._half_width)

    @property
    def pdf_max(self) -> jax.Array:
        """``max ρ0 = Π φ(0) / h_i`` (attained at the centre)."""
        return jnp.prod(self._kernel.peak / self._spacing)

    @property
    def mean(self) -> jax.Array:
        return self._center

    @property
    def covariance(self) -> jax.Array:
        return jnp.diag(self._kernel.variance * self._spacing**2)

    @property
    def support(self) -> tuple[jax.Array, jax.Array]:
        half = self._kernel.radius * self._spacing
        return self._center - half, self._center + half

    def sq_integral(self) -> float:
        """``∫ ρ0² = Π (∫ φ²) / h_i`` (``∫φ² = 3/(4w)`` cosine, ``3/8`` peskin4)."""
        return jnp.prod(self._kernel.sq_integral / self._spacing)

    def widened(self, scale: float) -> "SmoothedDelta":
        """The smoothed delta with spacing ``scale · h``: exactly the law of ``c + scale (x − c)``."""
        scale = check_positive(scale, "scale")
        return SmoothedDelta(self._center, self._spacing * scale, kernel=self._kernel.name, half_width=self._half_width)

    def sample(self, key: jax.Array, num: int, *, method: str = "exact") -> jax.Array:
        """``num`` draws ``[num, n]``.

        Args:
            key: ``jax.random`` key.
            num: number of samples.
            method: ``"exact"`` — each 1-D factor by inverting its closed-form CDF (Newton on
                ``F^{1/3}`` to machine precision, :func:`inverse_cdf`; jit-able, fixed cost);
                ``"rejection"`` — the paper's Algorithm 2 sampler (:func:`rejection_sample`,
                uniform proposals on the support box, accept when ``r < ρ0(x)/max ρ0``;
                expected acceptance ``2^−n``, as ``φ(0) · 2R = 2`` for both kernels).
        """
        _check_key(key)
        num = _check_num(num)
        if method == "exact":
            return _sample_product_kernel(key, num, self._center, self._spacing, self._kernel.name, self._half_width)
        if method == "rejection":
            lo, hi = self.support
            samples, _ = rejection_sample(
                _sd_pdf_fn(self._kernel.name, self._half_width),
                key,
                num,
                lo,
                hi,
                float(self.pdf_max) * (1.0 + 1e-12),
                pdf_args=(self._center, self._spacing),
            )
            return samples
        raise InputValueError(f"method must be 'exact' or 'rejection', got {method!r}")


def _sample_product_kernel(key, num, center, spacing, name, half_width):
    return _sample_product_kernel_jit(key, center, spacing, num=num, name=name, half_width=half_width)


def inverse_cdf(kern, u: jax.Array, iterations: int = 6) -> jax.Array:
    """Solve ``F(r) = u`` for a symmetric kernel's CDF F on ``[−R, R]`` (elementwise).

    By symmetry only the left half is solved (``v = min(u, 1 − u)``, exact in float64 for
    ``u >= ½``). Newton's method runs on ``F^{1/3}`` rather than F: both kernels vanish
    quadratically at ``±R``, so F is cubic in the tail and ``F^{1/3}`` nearly linear there,
    and Newton converges to ``|F(r) − u| ~ 1e-16`` in 4 steps from the start
    ``r0 = −R + R (2v)^{1/3}`` (measured for u from 1e-15 to ½; 6 steps are taken). About 5x
    cheaper than 64 bisection halvings, with the same residual.
    """
    R = kern.radius
    v = jnp.minimum(u, 1.0 - u)
    target = jnp.cbrt(v)
    r = -R + R * jnp.cbrt(2.0 * v)

    def body(_, r):
        g = jnp.cbrt(kern.cdf(r))
        dg = kern.pdf(r) / jnp.maximum(3.0 * g * g, 1e-300)
        step = r - (g - target) / jnp.where(dg > 0, dg, 1.0)
        return jnp.clip(jnp.where(dg > 0, step, r), -R, 0.0)

    r = jax.lax.fori_loop(0, iterations, body, r)
    return jnp.where(u > 0.5, -r, r)


@stored_jit(static_argnames=("num", "name", "half_width"))
def _sample_product_kernel_jit(key, center, spacing, *, num, name, half_width):
    kern = get_kernel(name, half_width)
    u = jax.random.uniform(key, (num, center.shape[0]), dtype=jnp.float64)
    r = inverse_cdf(kern, u)
    return center + spacing * r


# ---------------------------------------------------------------------------------------------
@jax.jit
def _gauss_log_pdf(mean, chol, x):
    n = mean.shape[0]
    d = (x - mean).reshape(-1, n)
    z = jax.scipy.linalg.solve_triangular(chol, d.T, lower=True).T
    quad = jnp.sum(z * z, axis=-1).reshape(x.shape[:-1])
    return -0.5 * quad - 0.5 * n * math.log(2.0 * math.pi) - jnp.sum(jnp.log(jnp.diag(chol)))


# ---------------------------------------------------------------------------------------------
@jax.tree_util.register_pytree_node_class
class GaussianDensity(InitialDensity):
    """Normal density ``N(mean, cov)``.

    Args:
        mean: μ [n]. cov: Σ [n, n], symmetric positive-definite.
    """

    def __init__(self, mean: Any, cov: Any):
        mean = as_float_array(mean, "mean")
        if mean.ndim != 1 or mean.shape[0] < 1:
            raise ShapeError(f"mean must be a 1-D array [n] with n >= 1, got shape {tuple(mean.shape)}")
        n = mean.shape[0]
        cov_np = check_spd(cov, "cov")
        if cov_np.shape != (n, n):
            raise ShapeError(f"cov must have shape ({n}, {n}) to match mean, got shape {cov_np.shape}")
        self._mean = mean
        self._cov = jnp.asarray(cov_np)
        self._chol = jnp.linalg.cholesky(self._cov)

    def tree_flatten(self):
        return (self._mean, self._cov, self._chol), None

    @classmethod
    def tree_unflatten(cls, aux, children):
        obj = object.__new__(cls)
        obj._mean, obj._cov, obj._chol = children
        return obj

    def __repr__(self) -> str:
        return f"GaussianDensity(mean={np.asarray(self._mean).tolist()}, cov={np.asarray(self._cov).tolist()})"

    @property
    def state_dim(self) -> int:
        return int(self._mean.shape[0])

    def log_pdf(self, x: Any) -> jax.Array:
        x = _check_x(x, self.state_dim)
        return _gauss_log_pdf(self._mean, self._chol, x)

    def sample(self, key: jax.Array, num: int) -> jax.Array:
        _check_key(key)
        num = _check_num(num)
        z = jax.random.normal(key, (num, self.state_dim), dtype=jnp.float64)
        return self._mean + z @ self._chol.T

    @property
    def mean(self) -> jax.Array:
        return self._mean

    @property
    def covariance(self) -> jax.Array:
        return self._cov

    def widened(self, scale: float) -> "GaussianDensity":
        """``N(μ, scale² Σ)``."""
        scale = check_positive(scale, "scale")
        return GaussianDensity(self._mean, self._cov * scale**2)

    def sq_integral(self) -> float:
        """``∫ N(x; μ, Σ)² dx = (4π)^{−n/2} det(Σ)^{−1/2}``."""
        n = self.state_dim
        return (4.0 * math.pi) ** (-0.5 * n) / jnp.prod(jnp.diag(self._chol))


# ---------------------------------------------------------------------------------------------
@jax.jit
def _kde_log_pdf(samples, chol, x):
    m, n = samples.shape
    flat = x.reshape(-1, n)
    # Whiten once: z_j = L⁻¹ x_j, so every kernel is a standard normal in whitened space.
    zs = jax.scipy.linalg.solve_triangular(chol, samples.T, lower=True).T
    zx = jax.scipy.linalg.solve_triangular(chol, flat.T, lower=True).T
    sq = jnp.sum(zx**2, 1)[:, None] - 2.0 * zx @ zs.T + jnp.sum(zs**2, 1)[None, :]
    log_norm = -0.5 * n * math.log(2.0 * math.pi) - jnp.sum(jnp.log(jnp.diag(chol))) - math.log(m)
    out = jax.scipy.special.logsumexp(-0.5 * jnp.maximum(sq, 0.0), axis=1) + log_norm
    return out.reshape(x.shape[:-1])


@jax.jit
def _kde_chol(samples, factor):
    n = samples.shape[1]
    cov = jnp.cov(samples, rowvar=False, ddof=1).reshape(n, n)
    return jnp.linalg.cholesky(factor**2 * cov)


@jax.jit
def _kde_sq_integral(samples, chol):
    m, n = samples.shape
    chol = chol * math.sqrt(2.0)  # the convolution of two kernels N(0, H) is N(0, 2H)
    zs = jax.scipy.linalg.solve_triangular(chol, samples.T, lower=True).T
    log_norm = -0.5 * n * math.log(2.0 * math.pi) - jnp.sum(jnp.log(jnp.diag(chol)))
    row = lambda z: jax.scipy.special.logsumexp(-0.5 * jnp.sum((zs - z) ** 2, axis=1))
    return jnp.exp(jax.scipy.special.logsumexp(jax.lax.map(row, zs)) + log_norm - 2.0 * math.log(m))


@partial(jax.jit, static_argnums=(2,))
def _resample(key, samples, num):
    return samples[jax.random.randint(key, (num,), 0, samples.shape[0])]


@partial(jax.jit, static_argnums=(3,))
def _kde_sample(key, samples, chol, num):
    kr, kz = jax.random.split(key)
    z = jax.random.normal(kz, (num, samples.shape[1]), dtype=jnp.float64)
    return _resample(kr, samples, num) + z @ chol.T


# ---------------------------------------------------------------------------------------------
@jax.tree_util.register_pytree_node_class
class EmpiricalDensity(InitialDensity):
    """Empirical distribution of ``samples [M, n]``, with a Gaussian kernel density estimate.

    ``sample`` *resamples* with replacement (so ``mean`` and ``covariance`` are those of the
    empirical measure: the sample mean and the ``1/M`` sample covariance); ``sample(...,
    kde=True)`` draws from the KDE instead. ``log_pdf`` is the Gaussian kernel density estimate
    ``ψ(x) = (1/M) Σ_j N(x; x_j, H)`` with the kernel covariance H (:attr:`kernel_covariance`):

    * ``kernel_std = h`` (a number or [n], state units): ``H = diag(h²)``, any M >= 1 — the
      choice for a target (a fixed kernel, in the units of the state);
    * otherwise ``H = f² Σ̂`` (``Σ̂`` the ``1/(M−1)`` sample covariance) with Scott's factor
      ``f = M^{−1/(n+4)}`` unless ``bandwidth`` gives ``f`` (as :class:`scipy.stats.gaussian_kde`;
      needs M > n and a nonsingular ``Σ̂``; with several modes ``Σ̂`` spans them all, so the
      kernel is stretched between them).

    The KDE is the empirical measure convolved with ``N(0, H)``: its mean is :attr:`mean` and its
    covariance exactly ``covariance + kernel_covariance``. Its support is unbounded, so
    :attr:`support` is ``None`` (``bounding_box`` holds the samples' box).
    ``sq_integral`` is exact for the KDE: ``(1/M²) Σ_ij N(x_i; x_j, 2H)``.

    Args:
        samples: [M, n], M >= 1.
        bandwidth: KDE factor f > 0, or ``None`` for Scott's rule (not with ``kernel_std``).
        kernel_std: the kernel's standard deviation h > 0 per state ([n] or one number).
    """

    def __init__(self, samples: Any, bandwidth: float | None = None, *, kernel_std: Any = None):
        samples = as_float_array(samples, "samples")
        if samples.ndim != 2 or samples.shape[0] < 1 or samples.shape[1] < 1:
            raise ShapeError(f"samples must have shape [M, n] with M, n >= 1, got shape {tuple(samples.shape)}")
        self._samples = samples
        m, n = samples.shape
        self._kernel_std = None
        if kernel_std is not None:
            if bandwidth is not None:
                raise InputValueError(
                    "give bandwidth (a factor of the sample covariance) or kernel_std (the kernel's standard "
                    "deviation in state units), not both"
                )
            h = np.asarray(as_float_array(kernel_std, "kernel_std", host=True), dtype=float)
            if h.ndim == 0:
                h = np.full(n, float(h))
            if h.shape != (n,):
                raise ShapeError(f"kernel_std must be a number or have shape ({n},) (one per state), got shape {h.shape}")
            if np.any(h <= 0):
                raise InputValueError(f"kernel_std must be > 0 in every state, got {h.tolist()}")
            self._kernel_std = jnp.asarray(h)
            self._factor = None
        else:
            self._factor = float(m ** (-1.0 / (n + 4))) if bandwidth is None else check_positive(bandwidth, "bandwidth")

    def tree_flatten(self):
        return (self._samples, self._kernel_std), self._factor

    @classmethod
    def tree_unflatten(cls, aux, children):
        obj = object.__new__(cls)
        obj._samples, obj._kernel_std = children
        obj._factor = aux
        return obj

    def __repr__(self) -> str:
        kernel = (f"bandwidth={self._factor:.4g}" if self._kernel_std is None
                  else f"kernel_std={np.asarray(self._kernel_std).tolist()}")
        return f"EmpiricalDensity(M={self._samples.shape[0]}, n={self._samples.shape[1]}, {kernel})"

    @property
    def state_dim(self) -> int:
        return int(self._samples.shape[1])

    @property
    def samples(self) -> jax.Array:
        return self._samples

    @property
    def bandwidth(self) -> float | None:
        """The factor f of ``H = f² Σ̂`` (``None`` with ``kernel_std``)."""
        return self._factor

    @property
    def kernel_std(self) -> jax.Array | None:
        """h [n] of ``H = diag(h²)``, or ``None`` (H from the bandwidth factor)."""
        return self._kernel_std

    @property
    def kernel_covariance(self) -> jax.Array:
        """The kernel covariance H [n, n] of ``log_pdf``."""
        chol = self._kde_chol()
        return chol @ chol.T

    @property
    def bounding_box(self) -> tuple[jax.Array, jax.Array]:
        return jnp.min(self._samples, axis=0), jnp.max(self._samples, axis=0)

    def _kde_chol(self) -> jax.Array:
        if self._kernel_std is not None:
            return jnp.diag(self._kernel_std)
        m, n = self._samples.shape
        if m <= n:
            raise InputValueError(
                f"the KDE log_pdf needs more samples than states (M > n), got M = {m}, n = {n}; "
                "or give kernel_std (a fixed kernel)"
            )
        chol = _kde_chol(self._samples, self._factor)
        if not _is_tracer(chol) and not bool(jnp.all(jnp.isfinite(chol))):
            raise InputValueError("the samples' covariance is singular; the KDE log_pdf is undefined (give kernel_std)")
        return chol

    def log_pdf(self, x: Any) -> jax.Array:
        x = _check_x(x, self.state_dim)
        return _kde_log_pdf(self._samples, self._kde_chol(), x)

    def sample(self, key: jax.Array, num: int, *, kde: bool = False) -> jax.Array:
        """``num`` draws ``[num, n]``: resampled samples, or with ``kde`` draws from the KDE
        ``log_pdf`` (a resampled sample plus ``N(0, H)`` noise)."""
        _check_key(key)
        num = _check_num(num)
        if kde:
            return _kde_sample(key, self._samples, self._kde_chol(), num)
        return _resample(key, self._samples, num)

    @property
    def mean(self) -> jax.Array:
        return jnp.mean(self._samples, axis=0)

    @property
    def covariance(self) -> jax.Array:
        n = self.state_dim
        return jnp.cov(self._samples, rowvar=False, ddof=0).reshape(n, n)

    def widened(self, scale: float) -> "EmpiricalDensity":
        """The samples moved to ``x̄ + scale (x_j − x̄)`` (the same bandwidth factor, or
        ``scale · kernel_std``): the empirical covariance × scale² exactly, the mean unchanged, and
        the KDE exactly the law of ``x̄ + scale (x − x̄)`` for x from the KDE."""
        scale = check_positive(scale, "scale")
        mean = jnp.mean(self._samples, axis=0)
        moved = mean + scale * (self._samples - mean)
        if self._kernel_std is not None:
            return EmpiricalDensity(moved, kernel_std=self._kernel_std * scale)
        return EmpiricalDensity(moved, bandwidth=self._factor)

    def sq_integral(self) -> float:
        """``∫ ψ² = (1/M²) Σ_ij N(x_i; x_j, 2H)`` for the KDE ψ (exact; O(M²) work, O(M) memory)."""
        return _kde_sq_integral(self._samples, self._kde_chol())

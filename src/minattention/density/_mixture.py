"""A Gaussian mixture ``ψ(x) = Σ_k w_k N(x; μ_k, Σ_k)``, a density of the :class:`InitialDensity`
kind (a target with several modes, or an initial density).

Shapes: K components, n states; ``weights [K]``, ``means [K, n]``, ``covariances [K, n, n]``.
Every quantity of the interface is exact: ``log_pdf`` (a log-sum-exp over the components),
``sample`` (a component drawn from the weights, then its Gaussian), ``mean`` ``Σ w_k μ_k``,
``covariance`` ``Σ w_k (Σ_k + (μ_k − μ)(μ_k − μ)ᵀ)`` and ``sq_integral``
``∫ψ² = Σ_ij w_i w_j N(μ_i; μ_j, Σ_i + Σ_j)`` (the product of two Gaussians integrates to the
Gaussian of the difference of their means with the summed covariance).
"""

from __future__ import annotations

import math
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .._checks import as_float_array, check_positive, check_spd
from ..errors import InputValueError, ShapeError
from ._initial import InitialDensity, _check_key, _check_num, _check_x

__all__ = ["GaussianMixture"]


def _component_log_pdfs(means, chols, flat):
    """``log N(x_b; μ_k, L_k L_kᵀ)`` [K, B] of points ``flat [B, n]``."""
    n = means.shape[1]

    def one(mu, chol):
        z = jax.scipy.linalg.solve_triangular(chol, (flat - mu).T, lower=True).T
        return -0.5 * jnp.sum(z * z, axis=-1) - jnp.sum(jnp.log(jnp.diag(chol)))

    return jax.vmap(one)(means, chols) - 0.5 * n * math.log(2.0 * math.pi)


@jax.jit
def _mix_log_pdf(weights, means, chols, x):
    n = means.shape[1]
    flat = x.reshape(-1, n)
    logs = _component_log_pdfs(means, chols, flat) + jnp.log(weights)[:, None]
    return jax.scipy.special.logsumexp(logs, axis=0).reshape(x.shape[:-1])


@jax.jit
def _mix_sq_integral(weights, means, covs):
    """``Σ_ij w_i w_j N(μ_i; μ_j, Σ_i + Σ_j)``, summed in logs (no underflow for far modes)."""
    n = means.shape[1]

    def row(mu_i, cov_i):
        chol = jnp.linalg.cholesky(cov_i[None] + covs)  # [K, n, n]
        d = mu_i[None] - means
        z = jax.vmap(lambda c, e: jax.scipy.linalg.solve_triangular(c, e, lower=True))(chol, d)
        logdet = jnp.sum(jnp.log(jnp.diagonal(chol, axis1=1, axis2=2)), axis=-1)
        return -0.5 * jnp.sum(z * z, axis=-1) - logdet - 0.5 * n * math.log(2.0 * math.pi)

    log_overlap = jax.vmap(row)(means, covs)  # [K, K]
    log_w = jnp.log(weights)
    return jnp.exp(jax.scipy.special.logsumexp(log_overlap + log_w[:, None] + log_w[None, :]))


@partial(jax.jit, static_argnames=("num",))
def _mix_sample(key, weights, means, chols, *, num):
    kc, kz = jax.random.split(key)
    comp = jax.random.categorical(kc, jnp.log(weights), shape=(num,))
    z = jax.random.normal(kz, (num, means.shape[1]), dtype=jnp.float64)
    return means[comp] + jnp.einsum("bij,bj->bi", chols[comp], z)


@jax.tree_util.register_pytree_node_class
class GaussianMixture(InitialDensity):
    """Gaussian mixture ``ψ(x) = Σ_k w_k N(x; μ_k, Σ_k)`` (see the module docstring).

    Args:
        weights: w [K], every entry > 0; normalised to sum to 1 (so ``[1, 3]`` means 1/4, 3/4).
        means: μ [K, n] (state units).
        covariances: Σ [K, n, n], each symmetric positive-definite (state units squared), or
            their diagonals [K, n] (entries > 0).

    A pytree (weights, means, covariances and their Cholesky factors are leaves), so a problem
    whose target moves to another mixture of the same K and n reuses its compiled code.
    """

    def __init__(self, weights: Any, means: Any, covariances: Any):
        w = np.asarray(as_float_array(weights, "weights", host=True), dtype=float)
        if w.ndim != 1 or w.shape[0] < 1:
            raise ShapeError(f"weights must be a 1-D array [K] with K >= 1 components, got shape {w.shape}")
        bad = np.flatnonzero(w <= 0)
        if bad.size:
            raise InputValueError(
                f"weights must be > 0 (leave a component out rather than weight it 0), got weights[{bad[0]}] = {w[bad[0]]:g}"
            )
        K = w.shape[0]
        mu = np.asarray(as_float_array(means, "means", host=True), dtype=float)
        if mu.ndim != 2 or mu.shape[0] != K or mu.shape[1] < 1:
            raise ShapeError(f"means must have shape [K, n] = [{K}, n] (one row per weight), got shape {mu.shape}")
        n = mu.shape[1]
        cov = np.asarray(as_float_array(covariances, "covariances", host=True), dtype=float)
        if cov.shape == (K, n):  # diagonals
            bad = np.argwhere(cov <= 0)
            if bad.size:
                k, i = bad[0]
                raise InputValueError(
                    f"covariances given as diagonals [K, n] must be > 0, got covariances[{k}][{i}] = {cov[k, i]:g}"
                )
            cov = np.stack([np.diag(c) for c in cov])
        elif cov.shape != (K, n, n):
            raise ShapeError(
                f"covariances must have shape [K, n, n] = [{K}, {n}, {n}] (or diagonals [{K}, {n}]), got shape {cov.shape}"
            )
        for k in range(K):
            check_spd(cov[k], f"covariances[{k}]")
        self._weights = jnp.asarray(w / w.sum())
        self._means = jnp.asarray(mu)
        self._covs = jnp.asarray(cov)
        self._chols = jnp.linalg.cholesky(self._covs)

    def tree_flatten(self):
        return (self._weights, self._means, self._covs, self._chols), None

    @classmethod
    def tree_unflatten(cls, aux, children):
        obj = object.__new__(cls)
        obj._weights, obj._means, obj._covs, obj._chols = children
        return obj

    def __repr__(self) -> str:
        return (f"GaussianMixture(weights={np.asarray(self._weights).tolist()}, means={np.asarray(self._means).tolist()}, "
                f"covariances={np.asarray(self._covs).tolist()})")

    @property
    def state_dim(self) -> int:
        return int(self._means.shape[1])

    @property
    def num_components(self) -> int:
        """K."""
        return int(self._weights.shape[0])

    @property
    def weights(self) -> jax.Array:
        """w [K], normalised (sum 1)."""
        return self._weights

    @property
    def means(self) -> jax.Array:
        """μ [K, n]."""
        return self._means

    @property
    def covariances(self) -> jax.Array:
        """Σ [K, n, n]."""
        return self._covs

    def log_pdf(self, x: Any) -> jax.Array:
        """``log Σ_k w_k N(x; μ_k, Σ_k)`` [...] for ``x [..., n]`` (log-sum-exp: finite far from every mode)."""
        x = _check_x(x, self.state_dim)
        return _mix_log_pdf(self._weights, self._means, self._chols, x)

    def sample(self, key: jax.Array, num: int) -> jax.Array:
        """``num`` draws ``[num, n]``: a component ``k ~ Categorical(w)`` each, then ``μ_k + L_k z``."""
        _check_key(key)
        return _mix_sample(key, self._weights, self._means, self._chols, num=_check_num(num))

    @property
    def mean(self) -> jax.Array:
        """``Σ_k w_k μ_k`` [n]."""
        return self._weights @ self._means

    @property
    def covariance(self) -> jax.Array:
        """``Σ_k w_k (Σ_k + (μ_k − μ)(μ_k − μ)ᵀ)`` [n, n] (within-component plus between-component)."""
        d = self._means - self.mean
        return jnp.einsum("k,kij->ij", self._weights, self._covs + d[:, :, None] * d[:, None, :])

    def sq_integral(self) -> jax.Array:
        """``∫ψ² = Σ_ij w_i w_j N(μ_i; μ_j, Σ_i + Σ_j)`` (exact; K² Cholesky factors of n × n)."""
        return _mix_sq_integral(self._weights, self._means, self._covs)

    def widened(self, scale: float) -> "GaussianMixture":
        """The law of ``μ + scale (x − μ)`` (μ the mixture's mean): means ``μ + scale (μ_k − μ)``,
        covariances ``scale² Σ_k``, the same weights (so the covariance × scale² exactly)."""
        scale = check_positive(scale, "scale")
        mu = self.mean
        return GaussianMixture(self._weights, mu + scale * (self._means - mu), self._covs * scale**2)

"""Terminal costs of the attention functional, from densities or particles.

Shapes: N particles, n states, p features; ``final_states [N, n]`` are the particles at ``T``.

* :func:`density_matching_cost` — the paper's eq. (attn_cost) terminal term
  ``∫ (ρ(x, T) − ψ(x))² dx`` for a Monte Carlo density on a grid (sparse, host side);
* :func:`density_matching_cost_particles` — the same integral estimated from particles with
  their characteristic densities (jax, differentiable); :func:`density_matching_terminal` is
  the same estimator on log densities, the terminal term of a density-target problem;
* :func:`expected_terminal_cost` — Section IV's ``γ ∫ ‖φ(x) − φ_f‖²_W ρ(x, T) dx`` estimated
  as ``γ · mean_i ‖φ(x_i(T)) − φ_f‖²_W`` (jax, differentiable).
"""

from __future__ import annotations

from functools import partial
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from ._checks import _is_tracer, as_float_array, check_positive, check_spd, psd_sqrt
from .errors import InputValueError, ShapeError
from .density._grid import StateGrid
from .density._monte_carlo import MonteCarloDensity

__all__ = [
    "density_matching_cost",
    "density_matching_cost_particles",
    "density_matching_terminal",
    "expected_terminal_cost",
    "grid_sq_integral",
    "terminal_residuals",
]


def _chunked_pdf_sq_sum(target, centers_fn, total, chunk=1 << 16):
    acc = 0.0
    for start in range(0, total, chunk):
        pts = centers_fn(start, min(total, start + chunk))
        acc += float(jnp.sum(target.pdf(jnp.asarray(pts)) ** 2))
    return acc


def grid_sq_integral(target: Any, grid: StateGrid, *, max_cells: int = 2 * 10**6) -> float:
    """Midpoint rule ``Σ_cells ψ(x_c)² |cell|`` over the cells that meet ψ's support box.

    Needs a compactly supported ψ (``target.support`` not ``None``); only cells of ``grid``
    count (the box is the domain of the integral). Refuses more than ``max_cells`` cells.
    """
    support = getattr(target, "support", None)
    if support is None:
        raise InputValueError(
            f"{type(target).__name__} has no compact support, so ∫ψ² cannot be summed over the "
            "grid cells; pass target_sq='analytic' (or a number)"
        )
    lo, hi = (np.asarray(s, dtype=float) for s in support)
    first = np.floor((lo - grid.lower) / grid.spacing).astype(np.int64)
    last = np.floor((hi - grid.lower) / grid.spacing).astype(np.int64)
    first = np.clip(first, 0, grid.cells - 1)
    last = np.clip(last, 0, grid.cells - 1)
    if np.any(hi < grid.lower) or np.any(lo >= grid.upper):
        return 0.0  # the support misses the box entirely
    sizes = last - first + 1
    total = int(np.prod(sizes, dtype=object))
    if total > max_cells:
        raise InputValueError(
            f"ψ's support meets {total} grid cells > max_cells = {max_cells}; pass "
            "target_sq='analytic' or raise max_cells"
        )

    def centers(a, b):
        idx = np.stack(np.unravel_index(np.arange(a, b), tuple(sizes)), axis=-1) + first
        return grid.lower + (idx + 0.5) * grid.spacing

    return _chunked_pdf_sq_sum(target, centers, total) * grid.cell_volume


def density_matching_cost(
    density: MonteCarloDensity,
    target: Any,
    *,
    time_index: int = -1,
    target_sq: str | float = "grid",
) -> float:
    """``∫_X (ρ(x, t_k) − ψ(x))² dx`` for a Monte Carlo density on its grid.

    ρ is piecewise constant on the cells (:class:`MonteCarloDensity`) and ψ is taken at the
    cell centres, so the integral is the midpoint sum ``Σ_cells (ρ_c − ψ(x_c))² |cell|``. It is
    computed sparsely without visiting empty cells:

        Σ_occupied (ρ_c² − 2 ρ_c ψ(x_c)) |cell|  +  Ψ₂,

    where ``Ψ₂ = ∫ψ²``. With ``target_sq="grid"`` (default) ``Ψ₂`` is the *same* midpoint sum
    over every cell meeting ψ's support (:func:`grid_sq_integral`), which makes the result
    exactly ``Σ_cells (ρ_c − ψ_c)² |cell| ≥ 0`` (0 when ρ equals ψ on the cells). With
    ``"analytic"`` it is ``target.sq_integral()`` (the exact ``∫_{R^n} ψ²``; differs from the
    grid sum by the midpoint-rule error and by ψ's mass outside the box); a number is used as
    given. Mass outside the box (``density.outside``) is not part of the integral.

    Note ``E[Σ ρ_c² |cell|]`` exceeds the true value by the Monte Carlo variance
    ``Σ p_c(1 − p_c) / (N |cell|)``: the estimate is biased upward at small N.

    Args:
        density: the :class:`MonteCarloDensity`.
        target: ψ, anything with ``pdf(x [..., n])`` (e.g. a SmoothedDelta at the goal state).
        time_index: grid time k (default the last, T).
        target_sq: ``"grid"``, ``"analytic"`` or a float.

    Returns:
        the cost (float).
    """
    if not isinstance(density, MonteCarloDensity):
        raise TypeError(f"density must be a MonteCarloDensity, got {type(density).__name__}")
    if not hasattr(target, "pdf"):
        raise TypeError(f"target must have pdf(x), got {type(target).__name__}")
    grid = density.grid
    tdim = getattr(target, "state_dim", grid.state_dim)
    if tdim != grid.state_dim:
        raise ShapeError(f"target has n = {tdim} states but the grid has n = {grid.state_dim}")
    cells, rho = density.cell_densities(time_index)
    vol = grid.cell_volume
    if cells.size:
        psi = np.asarray(target.pdf(jnp.asarray(grid.linear_center(cells))))
        occupied = float(np.sum(rho * rho - 2.0 * rho * psi) * vol)
    else:
        occupied = 0.0
    if isinstance(target_sq, str):
        if target_sq == "grid":
            psi_sq = grid_sq_integral(target, grid)
        elif target_sq == "analytic":
            psi_sq = float(target.sq_integral())
        else:
            raise InputValueError(f"target_sq must be 'grid', 'analytic' or a number, got {target_sq!r}")
    else:
        psi_sq = check_positive(target_sq, "target_sq", minimum=0.0)
    return occupied + psi_sq


def density_matching_cost_particles(
    final_states: Any,
    final_densities: Any,
    target: Any,
    *,
    target_sq: str | float = "analytic",
) -> jax.Array:
    """``∫ (ρ − ψ)² = E_ρ[ρ(X)] − 2 E_ρ[ψ(X)] + ∫ψ²`` from particles ``X_i ~ ρ(·, T)``.

    Uses the particles' characteristic densities ``final_densities [N]`` (exact along each
    particle) and ``final_states [N, n]``: ``mean_i ρ_i − 2 mean_i ψ(x_i) + ∫ψ²``, an unbiased
    estimate, differentiable by jax (no grid). ``target_sq``: ``"analytic"``
    (``target.sq_integral()``) or a number (e.g. :func:`grid_sq_integral`).
    """
    x = jnp.asarray(final_states, dtype=jnp.float64)
    rho = jnp.asarray(final_densities, dtype=jnp.float64)
    if x.ndim != 2 or rho.shape != (x.shape[0],):
        raise ShapeError(
            f"final_states must be [N, n] and final_densities [N], got shapes {tuple(x.shape)} and {tuple(rho.shape)}"
        )
    if isinstance(target_sq, str):
        if target_sq != "analytic":
            raise InputValueError(f"target_sq must be 'analytic' or a number, got {target_sq!r}")
        psi_sq = target.sq_integral()
    else:
        psi_sq = target_sq
    positive = rho > 0  # guarded log: ρ = 0 contributes 0 with a zero (not NaN) gradient
    log_rho = jnp.where(positive, jnp.log(jnp.where(positive, rho, 1.0)), -jnp.inf)
    return density_matching_terminal(x, log_rho, target, psi_sq)


def _scaled_mean_exp(log_values: jax.Array, log_scale: jax.Array) -> jax.Array:
    """``mean_i exp(a_i) / exp(log_scale)`` computed as ``exp(M − log_scale) · mean exp(a_i − M)``
    with M = max finite a_i (no gradient through M): no overflow for any a_i, exact gradient,
    0 (gradient 0) when every a_i is −inf."""
    finite = jnp.isfinite(log_values)
    top = jnp.max(jnp.where(finite, log_values, -jnp.inf))
    top = jax.lax.stop_gradient(jnp.where(jnp.isfinite(top), top, 0.0))
    return jnp.exp(top - log_scale) * jnp.mean(jnp.exp(log_values - top))


def density_matching_terminal(
    final_states: Any, final_log_densities: Any, target: Any, target_sq: Any, gamma: Any = 1.0
) -> jax.Array:
    """``γ ∫ (ρ_T − ψ)² dx`` from particles ``x_i ~ ρ_T`` and their exact log densities.

    The estimator (docs/paper-errata-and-choices.md#density-target): with ``x_i`` drawn from
    ρ0 and pushed by the flow, ``x_i(T) ~ ρ_T`` exactly, and the characteristic density
    ``ρ_T(x_i) = ρ0(x_i(0)) exp(log_density_change_i)`` is exact at the particle, so

        ∫ρ_T² = E_{ρ_T}[ρ_T(X)] ≈ mean_i ρ_T(x_i),   ∫ρ_T ψ = E_{ρ_T}[ψ(X)] ≈ mean_i ψ(x_i),

    and ``mean_i ρ_i − 2 mean_i ψ(x_i) + ∫ψ²`` is unbiased for the integral, costs O(N) (no
    grid, no kernel bandwidth) and is a smooth function of the law with common particles, so its
    reverse-mode gradient is exact. It can be slightly negative when ρ_T ≈ ψ (Monte Carlo).

    Scaling: ρ_T can span many decades (a contracting law multiplies it by e^{Σ log|det|}), so
    both means are taken in logs relative to ``c = ∫ψ²``: ``γ c (E[ρ]/c − 2 E[ψ]/c + 1)``, whose
    bracket is O(1) near the target (relative error of the match: the bracket itself).

    Args:
        final_states: x_i(T) [N, n].
        final_log_densities: log ρ_T(x_i(T)) [N] (−inf where ρ0 = 0).
        target: ψ with ``log_pdf(x [N, n]) -> [N]``.
        target_sq: ``∫ψ² > 0`` (e.g. ``target.sq_integral()``).
        gamma: γ >= 0.

    Returns:
        scalar (jax; pure, jit/grad-able).
    """
    log_c = jnp.log(target_sq)
    rel = (_scaled_mean_exp(final_log_densities, log_c)
           - 2.0 * _scaled_mean_exp(target.log_pdf(final_states), log_c) + 1.0)
    return gamma * target_sq * rel


def expected_terminal_cost(
    final_states: Any,
    feature_fn: Callable[[jax.Array], jax.Array] | None,
    target: Any,
    *,
    gamma: float = 1.0,
    weight: Any = None,
) -> jax.Array:
    """``γ ∫ ‖φ(x) − φ_f‖²_W ρ(x, T) dx ≈ γ · mean_i (φ(x_i) − φ_f)ᵀ W (φ(x_i) − φ_f)``.

    The particles ``x_i(T) ~ ρ(·, T)`` are the rollout's final states, so the Monte Carlo mean
    estimates the density-weighted integral without a grid (Section IV's terminal term).

    Args:
        final_states: [N, n] particles at the final time.
        feature_fn: φ, mapping one state [n] to features [p] (e.g. ``TwoLinkArm.end_effector``,
            hand (X, Y, Ẋ, Ẏ)); ``None`` for the identity. It is ``vmap``-ed over particles.
        target: φ_f [p].
        gamma: γ >= 0 (the paper uses 1e6).
        weight: W [p, p] symmetric positive semi-definite, default identity (e.g. a P_f).

    Returns:
        scalar (jax; differentiable in the states, hence in the law through the rollout).
    """
    x = jnp.asarray(final_states, dtype=jnp.float64) if not _is_tracer(final_states) else final_states
    if x.ndim != 2:
        raise ShapeError(f"final_states must have shape [N, n], got shape {tuple(x.shape)}; use states[:, -1]")
    feats = jax.eval_shape(lambda y: y if feature_fn is None else jax.vmap(feature_fn)(y), x)
    if feats.ndim != 2:
        raise ShapeError(f"feature_fn must map a state [n] to a vector [p], got output shape {tuple(feats.shape[1:])}")
    p = feats.shape[1]
    target = as_float_array(target, "target")
    if tuple(target.shape) != (p,):
        raise ShapeError(f"target must have shape ({p},) like the features, got shape {tuple(target.shape)}")
    if not _is_tracer(gamma):
        gamma = check_positive(gamma, "gamma", minimum=0.0)
    if weight is not None and not _is_tracer(weight):
        w = check_spd(weight, "weight", semi=True)
        if w.shape != (p, p):
            raise ShapeError(f"weight must have shape ({p}, {p}), got shape {w.shape}")
        weight = jnp.asarray(psd_sqrt(w))
    elif weight is not None:  # traced: W^{1/2} by eigh in jax
        eigval, eigvec = jnp.linalg.eigh(weight)
        weight = (eigvec * jnp.sqrt(jnp.clip(eigval, 0.0, None))) @ eigvec.T
    return _expected_cost(x, target, gamma, weight, feature_fn)


def terminal_residuals(final_states: Any, output: Callable, goal: Any, gamma: Any, weight_sqrt: Any, num: int) -> jax.Array:
    """[N', p] residuals ``sqrt(γ/N) W^{1/2}(φ(x_T) − φ_f)`` of final states [N', n] (N particles in
    all): their squares sum to the terminal term ``γ · mean_i ‖φ(x_i) − φ_f‖²_W``. The one
    definition of the terminal term: the solver's η (:mod:`minattention.cost`) and
    :func:`expected_terminal_cost` both use it. ``weight_sqrt`` is the symmetric square root of W
    (None: identity)."""
    err = jax.vmap(output)(final_states) - goal[None]
    residuals = jnp.sqrt(gamma / num) * err
    return residuals if weight_sqrt is None else residuals @ weight_sqrt


@partial(jax.jit, static_argnums=(4,))
def _expected_cost(x, target, gamma, weight_sqrt, feature_fn):
    # Jitted with φ static so that eager calls compile once instead of op by op.
    output = (lambda y: y) if feature_fn is None else feature_fn
    return jnp.sum(terminal_residuals(x, output, target, gamma, weight_sqrt, x.shape[0]) ** 2)

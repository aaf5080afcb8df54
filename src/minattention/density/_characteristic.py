"""Characteristic (Lagrangian) solution of the discrete Liouville equation along particles.

Shapes: N particles, T intervals (T+1 grid times), n states.

Along a trajectory of the sampled-data flow ``x_{k+1} = S_k(x_k)`` the density obeys
``ρ_{k+1}(S_k(x)) = ρ_k(x) / |det ∂S_k/∂x|`` (docs/paper-errata-and-choices.md#sampled-data-density;
the Jacobian includes the feedback K_k), so

    log ρ(x_k, t_k) = log ρ0(x_0) + log_density_change[k],
    log_density_change[k] = −Σ_{j<k} log |det ∂x_{j+1}/∂x_j|,

which :func:`minattention.rollout` returns with ``with_log_density=True``. This is exact for the
discretised flow (no grid, no sampling error at the particles) and differentiable in the law,
the initial states and the density's parameters.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from .._checks import check_shape
from ..errors import ShapeError
from ..simulate import RolloutResult

__all__ = ["CharacteristicDensity", "characteristic_density"]


class CharacteristicDensity(NamedTuple):
    """Densities along particle trajectories.

    Attributes:
        density: ρ(x_k, t_k) [N, T+1] at each particle's state at each grid time.
        log_density: its logarithm [N, T+1] (``−inf`` where ρ0(x_0) = 0).
    """

    density: jax.Array
    log_density: jax.Array


def characteristic_density(
    initial_density: Any,
    x0s: Any,
    log_density_change: Any | None = None,
) -> CharacteristicDensity:
    """ρ(x_k, t_k) = ρ0(x_0) · exp(log_density_change[k]) along each particle.

    Args:
        initial_density: anything with ``log_pdf(x [..., n]) -> [...]`` (an
            :class:`~minattention.density.InitialDensity`).
        x0s: initial states [N, n], or a :class:`~minattention.RolloutResult` (its
            ``states[:, 0]`` and ``log_density_change`` are used; pass no third argument).
        log_density_change: [N, T+1] from ``rollout(..., with_log_density=True)``.

    Returns:
        :class:`CharacteristicDensity` (density, log_density), both [N, T+1]. Pure jax
        (jit/grad-able).

    Raises:
        ShapeError: mismatched shapes, or a RolloutResult computed without log densities.
    """
    if isinstance(x0s, RolloutResult):
        if log_density_change is not None:
            raise TypeError("pass either a RolloutResult or (x0s, log_density_change), not both")
        if x0s.log_density_change is None:
            raise ShapeError(
                "this RolloutResult has no log_density_change; call rollout(..., with_log_density=True)"
            )
        log_density_change = x0s.log_density_change
        x0s = x0s.states[:, 0]
    elif log_density_change is None:
        raise TypeError("log_density_change [N, T+1] is required when x0s is an array of initial states")
    if not hasattr(initial_density, "log_pdf"):
        raise TypeError(
            f"initial_density must have log_pdf(x), got {type(initial_density).__name__}"
        )
    x0s = jnp.asarray(x0s, dtype=jnp.float64)
    ldc = jnp.asarray(log_density_change, dtype=jnp.float64)
    if x0s.ndim != 2:
        raise ShapeError(f"x0s must have shape [N, n], got shape {tuple(x0s.shape)}")
    check_shape(ldc, "log_density_change", (x0s.shape[0], None))
    if ldc.ndim != 2 or ldc.shape[1] < 1:
        raise ShapeError(f"log_density_change must have shape [N, T+1], got shape {tuple(ldc.shape)}")
    log_rho0 = initial_density.log_pdf(x0s)
    log_rho = log_rho0[:, None] + ldc
    return CharacteristicDensity(jnp.exp(log_rho), log_rho)

"""Particle rollouts of a system under a sampled-data affine law.

Shapes: N particles, T intervals (T+1 grid points), n states, m controls.

One step over ``[t_k, t_{k+1}]`` (:func:`step`) holds ``u_k = K_k x_k + v_k`` and takes
``substeps`` classical RK4 steps of ``ẋ = f(x, u_k, t)``. Its flow map is ``x_{k+1} = S_k(x_k)``
and, because the feedback acts through ``x_k``, the volume change of one step is
``det ∂S_k/∂x_k`` *with* ``K_k`` included. Along each trajectory :func:`rollout` accumulates

    log_density_change[k] = −Σ_{j<k} log |det ∂x_{j+1}/∂x_j|,

so that ``log ρ(x_k, t_k) = log ρ0(x_0) + log_density_change[k]`` (the discrete Liouville
equation; the characteristic density solver builds on it). As Δt → 0 it tends to
``−∫ tr(A + B K) dt``; ``−∫ ∇ₓ·f dt`` with ``u`` frozen would miss the feedback's effect.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ._checks import as_float_array, check_positive, check_shape
from .errors import ShapeError
from .law import AffineLaw
from .systems import System, validate_system

__all__ = ["RolloutResult", "rollout", "step", "rk4_step"]


class RolloutResult(NamedTuple):
    """Output of :func:`rollout`.

    Attributes:
        states: [N, T+1, n] states on the law's grid (``states[:, 0]`` = ``x0s``).
        controls: [N, T, m] the held controls ``u_k = K_k x_k + v_k``.
        log_density_change: [N, T+1] ``−Σ log|det ∂x_{j+1}/∂x_j|`` (zeros at k = 0), or
            ``None`` when not requested.
    """

    states: jax.Array
    controls: jax.Array
    log_density_change: jax.Array | None


def rk4_step(system: System, x: jax.Array, u: jax.Array, t: jax.Array, dt: jax.Array) -> jax.Array:
    """One classical RK4 step of ``ẋ = f(x, u, t)`` with ``u`` held constant."""
    f = system.dynamics
    k1 = f(x, u, t)
    k2 = f(x + 0.5 * dt * k1, u, t + 0.5 * dt)
    k3 = f(x + 0.5 * dt * k2, u, t + 0.5 * dt)
    k4 = f(x + dt * k3, u, t + dt)
    return x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def step(
    system: System,
    x: jax.Array,
    gain: jax.Array,
    feedforward: jax.Array,
    t: jax.Array,
    dt: jax.Array,
    substeps: int = 1,
) -> jax.Array:
    """Flow map ``S_k`` of one sampled-data interval: ``x_k [n] ↦ x_{k+1} [n]``.

    Holds ``u = gain @ x + feedforward`` ([m, n], [m]) and takes ``substeps`` RK4 steps of
    length ``dt / substeps``.
    """
    u = gain @ x + feedforward
    h = dt / substeps

    def body(i, y):
        return rk4_step(system, y, u, t + i * h, h)

    if substeps == 1:
        return body(0, x)
    return jax.lax.fori_loop(0, substeps, body, x)


def _rollout_impl(system, law, x0s, substeps, with_log_density):
    ts, K, v = law.ts, law.K, law.v
    dts = jnp.diff(ts)

    def one_particle(x0):
        def body(carry, inputs):
            x, logdet = carry
            gain, ff, t, dt = inputs
            u = gain @ x + ff
            flow = lambda y: step(system, y, gain, ff, t, dt, substeps)
            if with_log_density:
                x_next = flow(x)
                jac = jax.jacfwd(flow)(x)
                _, log_abs_det = jnp.linalg.slogdet(jac)
                logdet = logdet - log_abs_det
            else:
                x_next = flow(x)
            return (x_next, logdet), (x_next, u, logdet)

        init = (x0, jnp.zeros((), x0.dtype))
        _, (xs, us, logs) = jax.lax.scan(body, init, (K[:-1], v[:-1], ts[:-1], dts))
        states = jnp.concatenate([x0[None], xs], axis=0)
        logs = jnp.concatenate([jnp.zeros((1,), x0.dtype), logs], axis=0)
        return states, us, logs

    states, controls, logs = jax.vmap(one_particle)(x0s)
    return RolloutResult(states, controls, logs if with_log_density else None)


# A registered pytree system (LinearSystem, TwoLinkArm) is traced: new instances of the same
# shapes reuse the compiled code. Any other object is a static argument (hashable, e.g. a user's
# plain class hashed by identity) and its parameters are compiled in as constants.
_rollout_traced = jax.jit(_rollout_impl, static_argnames=("substeps", "with_log_density"))
_rollout_static = jax.jit(_rollout_impl, static_argnames=("system", "substeps", "with_log_density"))


def _is_pytree(system) -> bool:
    return not jax.tree_util.all_leaves([system])


def _rollout(system, law, x0s, substeps, with_log_density):
    """Compiled rollout (no input checks); dispatches on whether ``system`` is a pytree."""
    fn = _rollout_traced if _is_pytree(system) else _rollout_static
    return fn(system, law, x0s, substeps, with_log_density)


def rollout(
    system: System,
    law: AffineLaw,
    x0s: jax.Array,
    *,
    substeps: int = 1,
    with_log_density: bool = False,
) -> RolloutResult:
    """Roll particles ``x0s`` [N, n] (or one state [n]) forward under the sampled-data ``law``.

    Args:
        system: a system of the protocol (``state_dim`` must equal the law's n).
        law: the :class:`AffineLaw`; its grid is the output grid.
        x0s: initial states [N, n]; a single state [n] is treated as N = 1.
        substeps: RK4 steps per grid interval (>= 1).
        with_log_density: also return ``log_density_change`` [N, T+1] (costs one forward-mode
            Jacobian of the step per particle and interval, about n extra passes).

    Returns:
        :class:`RolloutResult` with states [N, T+1, n], controls [N, T, m] and optionally the
        log-density change. One compiled program: ``jit`` + ``vmap`` over particles and
        ``lax.scan`` over time, no Python loop.
    """
    if not isinstance(law, AffineLaw):
        raise TypeError(f"law must be an AffineLaw, got {type(law).__name__}")
    validate_system(system)
    n, m = system.state_dim, system.control_dim
    if law.state_dim != n or law.control_dim != m:
        raise ShapeError(
            f"law has K of shape [T+1, m, n] = [*, {law.control_dim}, {law.state_dim}] but the "
            f"system has m = {m} controls and n = {n} states"
        )
    x0s = as_float_array(x0s, "x0s")
    if x0s.ndim == 1:
        x0s = x0s[None]
    check_shape(x0s, "x0s", (None, n))
    if x0s.shape[0] < 1:
        raise ShapeError("x0s must hold at least one particle, got shape (0, n)")
    substeps = check_positive(substeps, "substeps", integer=True)
    return _rollout(system, law, x0s, substeps, bool(with_log_density))

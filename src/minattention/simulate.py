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

A saturated plant (``control_limits = (lower [m], upper [m])``) applies
``u_k = sat(K_k x_k + v_k)``, each component clipped to its limits; the flow map, hence the
volume change, then uses the saturated Jacobian (a clipped component does not respond to x).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from ._checks import (as_float_array, check_bound_pair, check_choice, check_positive, check_shape,
                      pytree_shape_key, remembered_check)
from ._program_store import stored_jit
from .errors import InputValueError, ShapeError
from .law import AffineLaw
from .systems import System, validate_system

__all__ = ["RolloutResult", "rollout", "step", "held_step", "rk4_step", "saturate", "ROLLOUT_PATHS", "ROLLOUT_KEEP", "has_components",
           "log_abs_det_columns"]

#: Accepted ``path`` values of :func:`rollout`.
ROLLOUT_PATHS = ("auto", "components", "generic")
#: Accepted ``keep`` values of :func:`rollout`.
ROLLOUT_KEEP = ("trajectory", "final")


class RolloutResult(NamedTuple):
    """Output of :func:`rollout`.

    Attributes:
        states: [N, T+1, n] states on the law's grid (``states[:, 0]`` = ``x0s``); with
            ``keep="final"`` [N, 1, n], the final states x_T only (``states[:, -1]`` is x_T
            either way).
        controls: [N, T, m] the held (applied) controls ``u_k = K_k x_k + v_k``, saturated when
            the rollout had ``control_limits``, plus ``control_noise`` when given; ``None`` with
            ``keep="final"``.
        log_density_change: [N, T+1] ``−Σ log|det ∂x_{j+1}/∂x_j|`` (zeros at k = 0), [N, 1]
            (the total at t_T) with ``keep="final"``, or ``None`` when not requested.
    """

    states: jax.Array
    controls: jax.Array | None
    log_density_change: jax.Array | None


def rk4_step(system: System, x: jax.Array, u: jax.Array, t: jax.Array, dt: jax.Array) -> jax.Array:
    """One classical RK4 step of ``ẋ = f(x, u, t)`` with ``u`` held constant."""
    f = system.dynamics
    k1 = f(x, u, t)
    k2 = f(x + 0.5 * dt * k1, u, t + 0.5 * dt)
    k3 = f(x + 0.5 * dt * k2, u, t + 0.5 * dt)
    k4 = f(x + dt * k3, u, t + dt)
    return x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def held_step(system: System, x: jax.Array, u: jax.Array, t: jax.Array, dt: jax.Array, substeps: int = 1) -> jax.Array:
    """``x_k [n] ↦ x_{k+1} [n]`` with the control ``u [m]`` held over ``[t, t + dt]``:
    ``substeps`` RK4 steps of length ``dt / substeps`` (the sampled-data step with u given)."""
    h = dt / substeps

    def body(i, y):
        return rk4_step(system, y, u, t + i * h, h)

    if substeps == 1:
        return body(0, x)
    return jax.lax.fori_loop(0, substeps, body, x)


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
    return held_step(system, x, gain @ x + feedforward, t, dt, substeps)


def saturate(u, control_limits):
    """``u [..., m]`` with each component clipped to ``control_limits = (lower [m], upper [m])``
    (±inf: that side unbounded); ``u`` itself when ``control_limits`` is None."""
    if control_limits is None:
        return u
    return jnp.clip(u, control_limits[0], control_limits[1])


def _rollout_impl(system, law, x0s, substeps, with_log_density, path="auto", control_limits=None, control_noise=None,
                  keep="trajectory"):
    if path == "components" or (path == "auto" and has_components(system)):
        return _rollout_components(system, law, x0s, substeps, with_log_density, control_limits, control_noise, keep)
    return _rollout_vmap(system, law, x0s, substeps, with_log_density, control_limits, control_noise, keep)


def _rollout_vmap(system, law, x0s, substeps, with_log_density, control_limits=None, control_noise=None,
                  keep="trajectory"):
    """The generic rollout: vmap over particles of a scan over time of :func:`step`."""
    ts, K, v = law.ts, law.K, law.v
    dts = jnp.diff(ts)

    def one_particle(x0, noise):
        def body(carry, inputs):
            x, logdet = carry
            gain, ff, t, dt, w = inputs

            def applied(y):  # the plant: the (saturated) law's control, plus a disturbance w held with it
                u = saturate(gain @ y + ff, control_limits)
                return u if w is None else u + w

            u = applied(x)
            flow = lambda y: held_step(system, y, applied(y), t, dt, substeps)
            if with_log_density:
                x_next = flow(x)
                jac = jax.jacfwd(flow)(x)
                _, log_abs_det = jnp.linalg.slogdet(jac)
                logdet = logdet - log_abs_det
            else:
                x_next = flow(x)
            return (x_next, logdet), ((x_next, u, logdet) if keep == "trajectory" else None)

        init = (x0, jnp.zeros((), x0.dtype))
        (x_final, logdet_final), outputs = jax.lax.scan(body, init, (K[:-1], v[:-1], ts[:-1], dts, noise))
        if keep == "final":
            return x_final[None], None, logdet_final[None]
        xs, us, logs = outputs
        states = jnp.concatenate([x0[None], xs], axis=0)
        logs = jnp.concatenate([jnp.zeros((1,), x0.dtype), logs], axis=0)
        return states, us, logs

    states, controls, logs = jax.vmap(one_particle)(x0s, control_noise)
    return RolloutResult(states, controls, logs if with_log_density else None)


# ---------------------------------------------------------------------------------------------
# Structure-of-arrays fast path, for systems that offer ``_dynamics_components(x, u, t)``: ẋ as
# a tuple of n arrays from tuples x (n arrays) and u (m arrays) of one common shape (TwoLinkArm).
#
# Why: in _rollout_impl the vmapped dynamics returns a stacked [N, n] array; XLA builds each
# stage as a concatenate fusion whose output rows are computed separately (the shared sin/cos
# and determinant once per row) in a scalar loop that LLVM does not vectorise (the loop picks
# the operand per element). Here every state component is its own [N] array, so each stage is
# a few elementwise fusions that XLA vectorises, and the feedback u = K x + v is written as
# broadcast multiply-adds instead of a per-particle matmul. Same arithmetic, same results up
# to rounding (tests/test_rollout_soa.py).


def has_components(system) -> bool:
    """Whether ``system`` offers ``_dynamics_components`` *for its own* ``dynamics``: a subclass
    that overrides ``dynamics`` (but not ``_dynamics_components``) takes the generic path, so
    its own dynamics are the ones integrated."""
    if not callable(getattr(system, "_dynamics_components", None)):
        return False
    if "dynamics" in getattr(system, "__dict__", {}):  # set on the instance
        return False

    def owner(name):
        return next((c for c in type(system).__mro__ if name in vars(c)), None)

    return owner("dynamics") is owner("_dynamics_components")


def _rk4_components(f, x, u, t, dt):
    """One RK4 step on tuples of arrays (the arithmetic of :func:`rk4_step`)."""
    axpy = lambda a, b, c: tuple(ai + c * bi for ai, bi in zip(a, b))
    k1 = f(x, u, t)
    k2 = f(axpy(x, k1, 0.5 * dt), u, t + 0.5 * dt)
    k3 = f(axpy(x, k2, 0.5 * dt), u, t + 0.5 * dt)
    k4 = f(axpy(x, k3, dt), u, t + dt)
    return tuple(xi + (dt / 6.0) * (a + 2.0 * b + 2.0 * c + d) for xi, a, b, c, d in zip(x, k1, k2, k3, k4))


def _step_components(f, x, u, t, dt, substeps):
    """:func:`step` on tuples of arrays with the held control tuple ``u``."""
    h = dt / substeps
    if substeps == 1:
        return _rk4_components(f, x, u, t, dt)
    return jax.lax.fori_loop(0, substeps, lambda i, y: _rk4_components(f, y, u, t + i * h, h), x)


def log_abs_det_columns(cols):
    """log|det J| for J given as columns ``cols[j][i]`` = J_ij, each an array (any common shape).

    Gaussian elimination with partial pivoting, unrolled for the static n, elementwise over the
    arrays: the pivots (hence log|det| = Σ log|pivot|) are those of LAPACK's getrf up to
    rounding and ties, without a LAPACK call per matrix. A zero pivot gives −inf, as slogdet.
    """
    n = len(cols)
    a = [[cols[j][i] for j in range(n)] for i in range(n)]  # rows
    total = None
    for k in range(n):
        for i in range(k + 1, n):  # bring the largest |a[i][k]|, i >= k, to row k
            swap = jnp.abs(a[i][k]) > jnp.abs(a[k][k])
            for j in range(k, n):
                a[k][j], a[i][j] = jnp.where(swap, a[i][j], a[k][j]), jnp.where(swap, a[k][j], a[i][j])
        piv = a[k][k]
        term = jnp.log(jnp.abs(piv))
        total = term if total is None else total + term
        safe = jnp.where(piv == 0.0, 1.0, piv)
        for i in range(k + 1, n):
            l = a[i][k] / safe
            for j in range(k + 1, n):
                a[i][j] = a[i][j] - l * a[k][j]
    return total


def _rollout_components(system, law, x0s, substeps, with_log_density, control_limits=None, control_noise=None,
                        keep="trajectory"):
    """:func:`rollout` (no checks) on the structure-of-arrays path: x0s [N, n] → states
    [N, T+1, n], controls [N, T, m], log-density change [N, T+1] or None, as _rollout_vmap."""
    ts, K, v = law.ts, law.K, law.v
    n, m = K.shape[2], K.shape[1]
    f = system._dynamics_components
    x0 = tuple(x0s[:, j] for j in range(n))

    def feedback(y, gain, ff, w=None):  # u = K y + v as broadcast multiply-adds (saturated if limited)
        u = tuple(sum(gain[i, j] * y[j] for j in range(n)) + ff[i] for i in range(m))
        if control_limits is not None:
            u = tuple(jnp.clip(u[i], control_limits[0][i], control_limits[1][i]) for i in range(m))
        if w is not None:  # additive disturbance w [N, m], held with u_k
            u = tuple(u[i] + w[:, i] for i in range(m))
        return u

    num_particles, num_intervals = x0s.shape[0], K.shape[0] - 1

    def body(carry, inputs):
        x, logdet, states, controls, logs = carry
        gain, ff, t, dt, w, k = inputs
        u = feedback(x, gain, ff, w)
        # u is recomputed from y inside the flow so that its Jacobian includes the feedback.
        flow = lambda y: _step_components(f, y, feedback(y, gain, ff, w), t, dt, substeps)
        if with_log_density:
            # columns of ∂S/∂x_k (with the feedback through u = K x_k + v): one jvp per basis
            # direction (each also carries the primal; they are identical computations).
            zeros, ones = jnp.zeros_like(x[0]), jnp.ones_like(x[0])
            cols = []
            for j in range(n):
                x_next, col = jax.jvp(flow, (x,), (tuple(ones if i == j else zeros for i in range(n)),))
                cols.append(col)
            logdet = logdet - log_abs_det_columns(cols)
            if keep == "trajectory":
                logs = jax.lax.dynamic_update_slice(logs, logdet[:, None], (0, k + 1))
        else:
            x_next = flow(x)
        if keep == "trajectory":
            # Written in place into the [N, T+1, n] / [N, T, m] results: stacking the scan's
            # outputs time-major and transposing at the end made two more result-sized arrays,
            # and each fresh page of them costs a fault (measured: half the time of a large rollout).
            states = jax.lax.dynamic_update_slice(states, jnp.stack(x_next, -1)[:, None], (0, k + 1, 0))
            controls = jax.lax.dynamic_update_slice(controls, jnp.stack(u, -1)[:, None], (0, k, 0))
        return (x_next, logdet, states, controls, logs), None

    zeros = jnp.zeros(x0s.shape[:1], x0s.dtype)
    states = controls = logs = None
    if keep == "trajectory":
        states = jnp.zeros((num_particles, num_intervals + 1, n), x0s.dtype).at[:, 0].set(x0s)
        controls = jnp.zeros((num_particles, num_intervals, m), x0s.dtype)
        logs = jnp.zeros((num_particles, num_intervals + 1), x0s.dtype) if with_log_density else None
    noise = None if control_noise is None else control_noise.transpose(1, 0, 2)  # [T, N, m]
    steps = (K[:-1], v[:-1], ts[:-1], jnp.diff(ts), noise, jnp.arange(num_intervals))
    (x_final, logdet, states, controls, logs), _ = jax.lax.scan(body, (x0, zeros, states, controls, logs), steps)
    if keep == "final":  # x_T [N, 1, n] and the total log-density change [N, 1]; no controls
        return RolloutResult(jnp.stack(x_final, -1)[:, None], None, logdet[:, None] if with_log_density else None)
    return RolloutResult(states, controls, logs)


# A registered pytree system (LinearSystem, TwoLinkArm) is traced: new instances of the same
# shapes reuse the compiled code. Any other object is a static argument (hashable, e.g. a user's
# plain class hashed by identity) and its parameters are compiled in as constants.
# Both are traced once per configuration on a machine, not once per process, where the system is
# minattention's own (minattention._program_store; a user's system runs as a plain jit).
_rollout_traced = stored_jit(_rollout_impl, static_argnames=("substeps", "with_log_density", "path", "keep"),
                             name=f"{__name__}._rollout_traced")
_rollout_static = stored_jit(_rollout_impl, static_argnames=("system", "substeps", "with_log_density", "path", "keep"),
                             name=f"{__name__}._rollout_static")


def _is_pytree(system) -> bool:
    return not jax.tree_util.all_leaves([system])


def _rollout(system, law, x0s, substeps, with_log_density, path="auto", control_limits=None, control_noise=None,
             keep="trajectory"):
    """Compiled rollout (no input checks); dispatches on whether ``system`` is a pytree."""
    fn = _rollout_traced if _is_pytree(system) else _rollout_static
    if control_limits is None and control_noise is None and keep == "trajectory":
        return fn(system, law, x0s, substeps, with_log_density, path)  # the call (and cache key) of a plain rollout, unchanged
    return fn(system, law, x0s, substeps, with_log_density, path, control_limits, control_noise, keep=keep)


_VALIDATED: dict = {}  # validation keys of systems that passed (bounded below)


def _validation_key(system):
    """What ``validate_system``'s outcome depends on: a registered pytree system by its type,
    treedef (static parts) and leaf shapes/dtypes (the check only traces ``dynamics`` on shapes);
    any other system by itself (hash/eq). None for an unhashable one (never cached)."""
    try:
        leaves, treedef = jax.tree_util.tree_flatten(system)
        if treedef.num_leaves == 1 and treedef.num_nodes == 1 and leaves[0] is system:
            hash(system)
            return ("object", system)
    except TypeError:
        return None
    shapes = pytree_shape_key(system)
    return None if shapes is None else ("pytree", type(system), *shapes)


def _validate(system) -> None:
    """validate_system, remembered per system (:func:`_validation_key`): it traces ``dynamics``
    (jax.eval_shape), which cost 6 ms a call — 3/4 of a whole N = 1000 arm rollout — and ~19 ms
    in every ``ilqr``/``tvlqr`` call (measured). The compiled rollouts are cached on the same
    hash, so a system that passed once is the one they run. Failures are not cached."""
    remembered_check(_VALIDATED, _validation_key(system), lambda: validate_system(system))


def rollout(
    system: System,
    law: AffineLaw,
    x0s: jax.Array,
    *,
    substeps: int = 1,
    with_log_density: bool = False,
    path: str = "auto",
    control_limits: Any = None,
    control_noise: jax.Array | None = None,
    keep: str = "trajectory",
) -> RolloutResult:
    """Roll particles ``x0s`` [N, n] (or one state [n]) forward under the sampled-data ``law``.

    Args:
        system: a system of the protocol (``state_dim`` must equal the law's n).
        law: the :class:`AffineLaw`; its grid is the output grid.
        x0s: initial states [N, n]; a single state [n] is treated as N = 1.
        substeps: RK4 steps per grid interval (>= 1).
        with_log_density: also return ``log_density_change`` [N, T+1] (costs one forward-mode
            Jacobian of the step per particle and interval, about n extra passes).
        path: ``"auto"`` (default): the structure-of-arrays path for a system that offers
            ``_dynamics_components`` for its own dynamics (:func:`has_components`, e.g.
            :class:`~minattention.TwoLinkArm`), else the generic one; ``"components"`` or
            ``"generic"`` forces one (the two agree to rounding; tested).
        control_limits: None (default), or ``(lower [m], upper [m])``: a saturated plant that
            applies ``sat(K x + v)`` componentwise (±inf: that side unbounded; lower < upper).
        control_noise: optional [N, T, m] disturbance added to the held control of each particle
            and interval (control units, N·m for the arm): over [t_k, t_{k+1}) particle i applies
            ``sat(K_k x_k + v_k) + control_noise[i, k]`` (e.g. i.i.d. torque noise, a disturbance
            acting after the actuator's limit); ``controls`` then holds these applied controls.
            None (default): no noise, the same program as before.
        keep: ``"trajectory"`` (default): every state and control; ``"final"``: only x_T
            (states [N, 1, n], controls ``None``, log-density change [N, 1]). The final states
            are the same numbers; without result-sized writes a large rollout is ~3× faster
            (3.6·10⁷ against 1.1·10⁷ particle-steps/s for the arm at N = 10⁵ on 2 CPU cores,
            ``benchmarks/rollout.py``) and needs O(N n) memory instead of O(N T n).

    Returns:
        :class:`RolloutResult` with states [N, T+1, n], controls [N, T, m] and optionally the
        log-density change. One compiled program: ``jit`` + ``vmap`` over particles and
        ``lax.scan`` over time, no Python loop.
    """
    if not isinstance(law, AffineLaw):
        raise TypeError(f"law must be an AffineLaw, got {type(law).__name__}")
    _validate(system)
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
    check_choice(path, "path", ROLLOUT_PATHS)
    check_choice(keep, "keep", ROLLOUT_KEEP)
    if path == "components" and not has_components(system):
        raise InputValueError(
            f"path='components' needs a system with _dynamics_components for its own dynamics; "
            f"{type(system).__name__} has none: use path='auto' or 'generic'"
        )
    if control_limits is not None:

        if not isinstance(control_limits, (tuple, list)) or len(control_limits) != 2:
            raise InputValueError(
                f"control_limits must be a pair (lower [m], upper [m]) or None, got {type(control_limits).__name__}"
            )
        control_limits = check_bound_pair(control_limits[0], control_limits[1], m, "control_limits[0] (lower)",
                                          "control_limits[1] (upper)", "m")
    if control_noise is not None:
        control_noise = as_float_array(control_noise, "control_noise", (x0s.shape[0], law.num_intervals, m))
    return _rollout(system, law, x0s, substeps, bool(with_log_density), path, control_limits, control_noise, keep)

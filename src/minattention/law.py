"""Affine feedback laws ``u = K(t) x + v(t)`` on a time grid.

Shapes: ``T`` intervals, ``T + 1`` grid points ``ts``; ``n`` states, ``m`` controls.

* ``ts``  [T+1]        strictly increasing times (s)
* ``K``   [T+1, m, n]  feedback gains
* ``v``   [T+1, m]     feedforward terms

**Between grid points the law is sampled-data**: over ``[t_k, t_{k+1})`` the control is held at
``u_k = K_k x_k + v_k``, with ``x_k`` the state at ``t_k`` (as a robot controller would run it).
Re-evaluating ``K x`` inside every Runge–Kutta stage with gains of 10³ and more is unworkable at
the paper's Δt = 12.5 ms (docs/paper-errata-and-choices.md#sampled-data-hold), and with the hold the discrete
Riccati recursion matches the rollout exactly. The gains at the last grid point ``K_T, v_T`` are
part of the law (Algorithm 1 updates them, the attention cost sees them) but act on no interval.

Time derivatives use the paper's stencils (:func:`time_derivative`): second-order centred inside,
first-order one-sided at ``t = 0`` and ``t = T``; second derivatives apply the same stencil to the
first derivative.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ._checks import _is_tracer, as_float_array, check_shape
from .errors import InputValueError, ShapeError

__all__ = ["AffineLaw", "time_derivative", "check_time_grid"]


def check_time_grid(ts: Any, name: str = "ts") -> jax.Array:
    """Validate a time grid: 1-D, at least two points, finite and strictly increasing."""
    ts = as_float_array(ts, name, host=True)  # checked in NumPy, then one transfer
    if ts.ndim != 1 or ts.shape[0] < 2:
        raise ShapeError(f"{name} must be a 1-D array of at least 2 times, got shape {tuple(ts.shape)}")
    if _is_tracer(ts):
        return ts
    steps = np.diff(ts)
    if np.any(steps <= 0):
        k = int(np.argmax(steps <= 0))
        raise InputValueError(
            f"{name} must be strictly increasing; {name}[{k + 1}] = {float(ts[k + 1])} <= "
            f"{name}[{k}] = {float(ts[k])}"
        )
    return jnp.asarray(ts)


def time_derivative(values: jax.Array, ts: jax.Array) -> jax.Array:
    """Paper's finite-difference time derivative of grid values ``values`` [T+1, ...].

    Centred ``(Z[i+1] − Z[i−1]) / (t[i+1] − t[i−1])`` inside (second order on a uniform grid),
    one-sided ``(Z[1] − Z[0]) / (t[1] − t[0])`` and ``(Z[T] − Z[T−1]) / (t[T] − t[T−1])`` at the
    ends (first order). Exact for linear functions; exact for quadratics at interior points.
    """
    values = jnp.asarray(values)
    ts = jnp.asarray(ts)
    extra = (1,) * (values.ndim - 1)
    first = (values[1:2] - values[0:1]) / (ts[1] - ts[0]).reshape((1,) + extra)
    last = (values[-1:] - values[-2:-1]) / (ts[-1] - ts[-2]).reshape((1,) + extra)
    if values.shape[0] == 2:
        return jnp.concatenate([first, last], axis=0)
    inner = (values[2:] - values[:-2]) / (ts[2:] - ts[:-2]).reshape((-1,) + extra)
    return jnp.concatenate([first, inner, last], axis=0)


@jax.tree_util.register_pytree_node_class
class AffineLaw:
    """Time-varying affine feedback law ``u(x, t) = K(t) x + v(t)`` (see the module docstring).

    Args:
        ts: time grid [T+1] (s), strictly increasing.
        K: feedback gains [T+1, m, n].
        v: feedforward [T+1, m].

    A JAX pytree with leaves ``(ts, K, v)``: it can be passed through ``jit``, ``grad`` and
    ``vmap``. Constructing one from concrete arrays validates shapes and values.
    """

    __slots__ = ("ts", "K", "v")

    def __init__(self, ts: Any, K: Any, v: Any) -> None:
        ts = check_time_grid(ts)
        K = as_float_array(K, "K")
        v = as_float_array(v, "v")
        n_t = ts.shape[0]
        if K.ndim != 3:
            raise ShapeError(f"K must have shape [T+1, m, n] = ({n_t}, m, n), got shape {tuple(K.shape)}")
        check_shape(K, "K", (n_t, None, None))
        check_shape(v, "v", (n_t, K.shape[1]))
        object.__setattr__(self, "ts", ts)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "v", v)

    def __setattr__(self, name, value):  # immutable, like every pytree here
        raise AttributeError("AffineLaw is immutable; use .replace(K=..., v=...)")

    def tree_flatten(self):
        return (self.ts, self.K, self.v), None

    @classmethod
    def tree_unflatten(cls, aux, children):
        obj = object.__new__(cls)
        for name, val in zip(cls.__slots__, children):
            object.__setattr__(obj, name, val)
        return obj

    def __repr__(self) -> str:
        shape = getattr(self.K, "shape", None)
        return f"AffineLaw(T={self.num_intervals}, m={shape[1] if shape else '?'}, n={shape[2] if shape else '?'})"

    # -- construction helpers
    @classmethod
    def constant(cls, ts: Any, K: Any, v: Any) -> "AffineLaw":
        """A law with the same gain K [m, n] and feedforward v [m] at every grid point."""
        ts = check_time_grid(ts)
        K = as_float_array(K, "K")
        v = as_float_array(v, "v")
        if K.ndim != 2 or v.ndim != 1 or v.shape[0] != K.shape[0]:
            raise ShapeError(f"constant law needs K [m, n] and v [m], got {tuple(K.shape)} and {tuple(v.shape)}")
        n_t = ts.shape[0]
        return cls(ts, jnp.broadcast_to(K, (n_t,) + K.shape), jnp.broadcast_to(v, (n_t,) + v.shape))

    def replace(self, **changes: Any) -> "AffineLaw":
        """A copy with some of ``ts``, ``K``, ``v`` replaced (validated)."""
        fields = {"ts": self.ts, "K": self.K, "v": self.v, **changes}
        unknown = set(changes) - {"ts", "K", "v"}
        if unknown:
            raise TypeError(f"AffineLaw has fields ts, K, v; got unknown {sorted(unknown)}")
        return AffineLaw(**fields)

    # -- sizes
    @property
    def num_intervals(self) -> int:
        """T, the number of time intervals."""
        return int(self.ts.shape[0]) - 1

    @property
    def control_dim(self) -> int:
        return int(self.K.shape[1])

    @property
    def state_dim(self) -> int:
        return int(self.K.shape[2])

    @property
    def dts(self) -> jax.Array:
        """Interval lengths [T] (s)."""
        return jnp.diff(self.ts)

    # -- evaluation
    def control(self, k: int | jax.Array, x: jax.Array) -> jax.Array:
        """u_k = K_k x + v_k [m] at grid index ``k`` for a state x [n] (or [..., n])."""
        return jnp.einsum("mn,...n->...m", self.K[k], x) + self.v[k]

    def index_at(self, t: float | jax.Array) -> jax.Array:
        """Index k of the interval [t_k, t_{k+1}) holding ``t`` (clamped to 0..T-1)."""
        k = jnp.searchsorted(self.ts, t, side="right") - 1
        return jnp.clip(k, 0, self.num_intervals - 1)

    # -- derivatives (paper's stencils)
    @property
    def K_dot(self) -> jax.Array:
        """dK/dt [T+1, m, n] by :func:`time_derivative`."""
        return time_derivative(self.K, self.ts)

    @property
    def v_dot(self) -> jax.Array:
        """dv/dt [T+1, m]."""
        return time_derivative(self.v, self.ts)

    @property
    def K_ddot(self) -> jax.Array:
        """d²K/dt² [T+1, m, n]: the stencil applied to :attr:`K_dot`."""
        return time_derivative(self.K_dot, self.ts)

    @property
    def v_ddot(self) -> jax.Array:
        """d²v/dt² [T+1, m]."""
        return time_derivative(self.v_dot, self.ts)

    def to_numpy(self) -> dict[str, np.ndarray]:
        """``{"t", "K", "v"}`` as NumPy arrays (for saving)."""
        return {"t": np.asarray(self.ts), "K": np.asarray(self.K), "v": np.asarray(self.v)}

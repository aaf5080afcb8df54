"""Shared machinery of the library's systems: frozen parameter dataclasses as JAX pytrees.

Each library system is a frozen dataclass of floats (its physical parameters, SI units). Equal
parameters give equal, equally hashed systems, so they share compiled code; the dataclass is
registered as a pytree with no leaves (the parameters are static aux data: a change of
parameters recompiles, as for :class:`~minattention.systems.TwoLinkArm`).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp

from ..errors import InputValueError

__all__ = ["static_system", "full_state", "check_params"]


def static_system(cls):
    """Register a frozen dataclass system as a pytree whose aux data is its field values."""
    names = tuple(f.name for f in dataclasses.fields(cls) if f.init)

    def flatten(obj):
        return (), tuple(getattr(obj, k) for k in names)

    def unflatten(aux, children):
        return cls(**dict(zip(names, aux)))

    jax.tree_util.register_pytree_node(cls, flatten, unflatten)
    return cls


def full_state(x: jax.Array) -> jax.Array:
    """The identity output φ(x) = x [n]: the goal is a state (a module-level function, so it is
    hashable and problems using it share compiled code)."""
    return jnp.asarray(x)


def check_params(obj, positive: tuple[str, ...] = (), nonnegative: tuple[str, ...] = (), finite: tuple[str, ...] = ()) -> None:
    """Raise :class:`InputValueError` naming the first parameter that is not as required."""
    name = type(obj).__name__
    for key in positive:
        val = getattr(obj, key)
        if not isinstance(val, (int, float)) or isinstance(val, bool) or not math.isfinite(val) or val <= 0:
            raise InputValueError(f"{name}.{key} must be a finite positive number, got {val!r}")
    for key in nonnegative:
        val = getattr(obj, key)
        if not isinstance(val, (int, float)) or isinstance(val, bool) or not math.isfinite(val) or val < 0:
            raise InputValueError(f"{name}.{key} must be a finite number >= 0, got {val!r}")
    for key in finite:
        val = getattr(obj, key)
        if not isinstance(val, (int, float)) or isinstance(val, bool) or not math.isfinite(val):
            raise InputValueError(f"{name}.{key} must be a finite number, got {val!r}")

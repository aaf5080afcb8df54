"""The scales of a system's outputs: what size of output error matters, for default weights.

The terminal weights of η and of the initial law's iLQR default to ``diag(1 / s²)`` with ``s``
[p] the output's scale (:func:`output_scale`), so that a default solve weighs every output
component by its own size (an angle in rad and a velocity in rad/s alike), not by the arm's
identity. Shapes: n states, p outputs.
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from .._checks import as_float_array
from ..errors import InputValueError
from ._base import full_state

__all__ = ["output_scale", "scaled_terminal_matrix"]

#: Uniform draws of the state box (besides its corners) over which a non-linear output's range is taken.
SCALE_SAMPLES = 4096


def output_scale(system: Any, output: Callable, lower: Any, upper: Any) -> np.ndarray:
    """The scale s [p] of each output component: the system's own ``output_scale`` attribute if
    it has one (in the output's units), else half the range of ``output`` over the state box
    [lower, upper] [n] (its corners, up to 2¹⁰ of them, and :data:`SCALE_SAMPLES` uniform draws
    with seed 0), floored at 10⁻⁹ of the largest. For the full state it is the box's half-width."""
    lower = np.asarray(as_float_array(lower, "state_lower"), float)
    upper = np.asarray(as_float_array(upper, "state_upper"), float)
    own = getattr(system, "output_scale", None)
    if own is not None:
        s = np.asarray(own, float)
        if s.ndim != 1 or not np.all(np.isfinite(s)) or np.any(s <= 0):
            raise InputValueError(
                f"{type(system).__name__}.output_scale must be a vector [p] of positive finite numbers "
                f"(the size of an output error that matters), got {own!r}"
            )
        return s

    if output is full_state:
        return 0.5 * (upper - lower)
    n = lower.shape[0]
    corners = np.array(np.meshgrid(*[[0.0, 1.0]] * min(n, 10), indexing="ij")).reshape(min(n, 10), -1).T
    corners = np.concatenate([corners, np.zeros((corners.shape[0], n - corners.shape[1]))], axis=1)
    draws = np.random.default_rng(0).random((SCALE_SAMPLES, n))
    points = lower + (upper - lower) * np.concatenate([corners, draws])
    values = np.asarray(jax.vmap(output)(jnp.asarray(points)))  # eager: no program to compile per problem
    s = 0.5 * (np.nanmax(values, axis=0) - np.nanmin(values, axis=0))
    s = np.where(np.isfinite(s), s, 0.0)
    return np.maximum(s, 1e-9 * max(float(s.max()), 1e-300))


def scaled_terminal_matrix(system: Any, output: Callable, lower: Any, upper: Any) -> np.ndarray:
    """``diag(1 / s²)`` [p, p] with s = :func:`output_scale`: the default terminal matrix W."""
    return np.diag(1.0 / output_scale(system, output, lower, upper) ** 2)

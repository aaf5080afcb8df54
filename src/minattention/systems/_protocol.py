"""The system protocol and generic autodiff helpers.

A *system* is any object with

* ``state_dim: int`` (n) and ``control_dim: int`` (m),
* ``dynamics(x, u, t) -> xdot``: a pure function, jit- and vmap-able, with ``x`` of shape
  ``[n]``, ``u`` of shape ``[m]``, ``t`` a scalar (seconds) and ``xdot`` of shape ``[n]``.

and optionally

* ``output(x) -> y`` [p], the quantity the goal is set on (default: the full state),
* ``state_box = (lower [n], upper [n])``, the default state box of a problem,
* ``state_names`` / ``control_names``: n (resp. m) strings naming the states and controls, and
  ``state_units`` / ``control_units``: n (resp. m) unit strings (``""``: none). Figures and
  printed tables label the coordinates with them (``"θ (rad)"``); without them they read
  x1..xn and u1..um (:func:`variable_names`),
* ``plot_coordinates = (i, j)``, the two states of the cloud figure.

Systems must be hashable: they are static arguments of the compiled rollouts (a plain class
hashed by identity is fine; :class:`TwoLinkArm` hashes by its parameters, so equal arms share
compiled code). The library's systems are also JAX pytrees. Jacobians and the divergence come from autodiff:

* ``A = ∂f/∂x`` ``[n, n]``, ``B = ∂f/∂u`` ``[n, m]`` (:func:`linearize`),
* the divergence of the closed-loop field ``x ↦ f(x, Kx + v, t)``, which is
  ``tr(A + B K)`` (:func:`closed_loop_divergence`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, NamedTuple, Protocol, runtime_checkable

import jax
import jax.numpy as jnp
import numpy as np

from .._checks import as_float_array
from ..errors import ShapeError

__all__ = [
    "NotTraceableError",
    "System",
    "LinearSystem",
    "Linearization",
    "linearize",
    "closed_loop_divergence",
    "validate_system",
    "variable_names",
]


class NotTraceableError(TypeError):
    """A system's ``dynamics`` (or ``output``) cannot be traced by JAX."""


_NUMPY_ON_TRACER = (jax.errors.TracerArrayConversionError, jax.errors.TracerIntegerConversionError)


@runtime_checkable
class System(Protocol):
    """Structural type of a controlled system ``ẋ = f(x, u, t)``."""

    state_dim: int
    control_dim: int

    def dynamics(self, x: jax.Array, u: jax.Array, t: jax.Array) -> jax.Array:  # pragma: no cover
        ...


class Linearization(NamedTuple):
    """Jacobians of the dynamics at one point: ``A = ∂f/∂x`` [n, n], ``B = ∂f/∂u`` [n, m]."""

    A: jax.Array
    B: jax.Array


def linearize(system: System, x: jax.Array, u: jax.Array, t: jax.Array | float = 0.0) -> Linearization:
    """Autodiff Jacobians ``(A, B)`` of ``system.dynamics`` at ``(x, u, t)``."""
    A, B = jax.jacfwd(system.dynamics, argnums=(0, 1))(x, u, t)
    return Linearization(A, B)


def closed_loop_divergence(
    system: System, x: jax.Array, gain: jax.Array, feedforward: jax.Array, t: jax.Array | float = 0.0
) -> jax.Array:
    """Divergence ``∇ₓ·f(x, Kx + v, t) = tr(A + B K)`` of the closed-loop vector field.

    Args:
        x: state [n]; gain: K [m, n]; feedforward: v [m]; t: time (s).
    Returns:
        scalar divergence (1/s).
    """
    field_fn = lambda y: system.dynamics(y, gain @ y + feedforward, t)
    return jnp.trace(jax.jacfwd(field_fn)(x))


def validate_system(system: Any) -> None:
    """Check the protocol on ``system`` and that ``dynamics`` returns a float vector of shape [n].

    ``dynamics`` is traced once with :func:`jax.eval_shape` (no numbers are computed).

    Raises :class:`ShapeError` (a ``ValueError``), :class:`NotTraceableError` (a ``TypeError``:
    NumPy or Python control flow on a traced value) or ``TypeError`` naming what is wrong.
    """
    for attr in ("state_dim", "control_dim", "dynamics"):
        if not hasattr(system, attr):
            raise TypeError(
                f"system {type(system).__name__} lacks '{attr}'; a system needs state_dim, "
                "control_dim and dynamics(x, u, t)"
            )
    n, m = system.state_dim, system.control_dim
    for name, val in (("state_dim", n), ("control_dim", m)):
        if isinstance(val, bool) or not isinstance(val, (int, np.integer)) or val < 1:
            raise ShapeError(f"system.{name} must be a positive integer, got {val!r}")
    name = type(system).__name__
    _check_names(system, int(n), int(m))
    try:
        out = jax.eval_shape(
            system.dynamics,
            jax.ShapeDtypeStruct((n,), jnp.float64),
            jax.ShapeDtypeStruct((m,), jnp.float64),
            jax.ShapeDtypeStruct((), jnp.float64),
        )
    except jax.errors.TracerBoolConversionError as exc:
        raise NotTraceableError(
            f"{name}.dynamics is not traceable by JAX: it uses Python control flow (if/while/and/or) "
            f"on a traced value ({type(exc).__name__}); use jnp.where or jax.lax.cond"
        ) from None
    except _NUMPY_ON_TRACER as exc:
        raise NotTraceableError(
            f"{name}.dynamics is not traceable by JAX: it calls NumPy on a traced array "
            f"({type(exc).__name__}); write it with jax.numpy (jnp.sin, jnp.stack, ...)"
        ) from None
    except jax.errors.ConcretizationTypeError as exc:
        raise NotTraceableError(
            f"{name}.dynamics is not traceable by JAX: it needs a concrete value of a traced array "
            f"(float(), int(), math.* or Python control flow; {type(exc).__name__}); use jax.numpy "
            "and jnp.where / jax.lax.cond"
        ) from None
    if not hasattr(out, "shape") or tuple(out.shape) != (n,):
        raise ShapeError(
            f"{name}.dynamics(x, u, t) must return shape ({n},) for x of shape "
            f"({n},) and u of shape ({m},), got {getattr(out, 'shape', type(out).__name__)}"
        )
    if not jnp.issubdtype(out.dtype, jnp.floating):
        raise ShapeError(
            f"{type(system).__name__}.dynamics must return floats, got dtype {out.dtype}"
        )


#: The optional naming attributes of a system: attribute -> (what it names, its dimension's attribute).
NAME_ATTRIBUTES = {
    "state_names": ("state", "state_dim"), "state_units": ("state", "state_dim"),
    "control_names": ("control", "control_dim"), "control_units": ("control", "control_dim"),
}


def _check_names(system: Any, n: int, m: int) -> None:
    """Each of ``state_names``, ``state_units``, ``control_names``, ``control_units`` that the
    system has (and is not None) is a sequence of n (resp. m) strings; a ShapeError otherwise."""
    sizes = {"state_dim": n, "control_dim": m}
    for attr, (what, dim) in NAME_ATTRIBUTES.items():
        val = getattr(system, attr, None)
        if val is None:
            continue
        size = sizes[dim]
        ok = not isinstance(val, (str, bytes)) and hasattr(val, "__len__") and hasattr(val, "__iter__")
        if ok:
            items = list(val)
            ok = len(items) == size and all(isinstance(v, str) for v in items)
        if not ok:
            raise ShapeError(
                f"{type(system).__name__}.{attr} must be a sequence of {size} strings (one per {what}, "
                f"{dim} = {size}), got {val!r}"
            )


def variable_names(system: Any) -> dict[str, list[str]]:
    """The names and units of a system's states and controls, as figures and tables use them:
    ``state_names`` [n], ``state_units`` [n], ``control_names`` [m], ``control_units`` [m] (lists
    of strings). Missing names are x1..xn and u1..um; missing units are ``""``."""
    n, m = int(system.state_dim), int(system.control_dim)
    _check_names(system, n, m)
    out: dict[str, list[str]] = {}
    for attr, (what, dim) in NAME_ATTRIBUTES.items():
        size = n if dim == "state_dim" else m
        val = getattr(system, attr, None)
        if val is not None:
            out[attr] = [str(v) for v in val]
        elif attr.endswith("_names"):
            out[attr] = [f"{'x' if what == 'state' else 'u'}{i + 1}" for i in range(size)]
        else:
            out[attr] = [""] * size
    return out


@jax.tree_util.register_pytree_node_class
@dataclass(frozen=True, eq=False)
class LinearSystem:
    """Linear time-invariant system ``ẋ = A x + B u``.

    Args:
        A: state matrix [n, n] (1/s).
        B: input matrix [n, m].
    """

    A: jax.Array
    B: jax.Array
    state_dim: int = field(init=False)
    control_dim: int = field(init=False)

    def __post_init__(self) -> None:
        A = as_float_array(self.A, "A")
        B = as_float_array(self.B, "B")
        if A.ndim != 2 or A.shape[0] != A.shape[1]:
            raise ShapeError(f"A must be a square matrix [n, n], got shape {tuple(A.shape)}")
        if B.ndim != 2 or B.shape[0] != A.shape[0]:
            raise ShapeError(
                f"B must have shape [n, m] = ({A.shape[0]}, m) to match A, got shape {tuple(B.shape)}"
            )
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "B", B)
        object.__setattr__(self, "state_dim", int(A.shape[0]))
        object.__setattr__(self, "control_dim", int(B.shape[1]))

    def dynamics(self, x: jax.Array, u: jax.Array, t: jax.Array | float = 0.0) -> jax.Array:
        """``ẋ = A x + B u`` for x [n], u [m]."""
        return self.A @ x + self.B @ u

    def tree_flatten(self):
        return (self.A, self.B), None

    @classmethod
    def tree_unflatten(cls, aux, children):
        obj = object.__new__(cls)
        A, B = children
        object.__setattr__(obj, "A", A)
        object.__setattr__(obj, "B", B)
        shape_a = getattr(A, "shape", None)
        shape_b = getattr(B, "shape", None)
        object.__setattr__(obj, "state_dim", int(shape_a[0]) if shape_a else 0)
        object.__setattr__(obj, "control_dim", int(shape_b[1]) if shape_b and len(shape_b) > 1 else 0)
        return obj

"""Shared machinery of the library's systems: frozen parameter dataclasses as JAX pytrees.

Each library system is a frozen dataclass of floats (its physical parameters, SI units). Equal
parameters give equal, equally hashed systems, so they share compiled code; the dataclass is
registered as a pytree with no leaves (the parameters are static aux data: a change of
parameters recompiles, as for :class:`~minattention.systems.TwoLinkArm`).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import InputValueError

__all__ = ["static_system", "full_state", "check_params", "scalable_parameters", "with_scaled_parameters",
           "with_parameters"]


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


# ----------------------------------------------------------------------------- model mismatch
def _is_real(value: Any) -> bool:
    """A real scalar, a nested tuple of them, or a float array: a value a scale can multiply."""
    if isinstance(value, bool):
        return False
    if isinstance(value, (int, float, np.integer, np.floating)):
        return True
    if isinstance(value, tuple):
        return len(value) > 0 and all(_is_real(v) for v in value)
    dtype = getattr(value, "dtype", None)
    return dtype is not None and np.issubdtype(dtype, np.floating)


def _scaled(value: Any, scale: float) -> Any:
    if isinstance(value, tuple):
        return tuple(_scaled(v, scale) for v in value)
    if isinstance(value, (int, float, np.integer, np.floating)):
        return float(value) * scale
    return value * scale


def _real_fields(obj: Any) -> list[str]:
    """The init fields of dataclass ``obj`` holding real values, less those annotated ``int``
    (counts such as ``DoubleIntegrator.dimension`` are structure, not physics)."""
    names = []
    for f in dataclasses.fields(obj):
        if not f.init or f.type in (int, "int"):
            continue
        if _is_real(getattr(obj, f.name)):
            names.append(f.name)
    return names


def _parameter_owners(system: Any) -> dict[str, tuple[str | None, Any]]:
    """name -> (field of ``system`` that holds it, or None for the system itself; its owner)."""
    if not dataclasses.is_dataclass(system) or isinstance(system, type):
        return {}
    owners: dict[str, tuple[str | None, Any]] = {name: (None, system) for name in _real_fields(system)}
    for f in dataclasses.fields(system):  # a parameter dataclass inside (TwoLinkArm.params: ArmParams)
        inner = getattr(system, f.name, None)
        if f.init and dataclasses.is_dataclass(inner) and not isinstance(inner, type):
            for name in _real_fields(inner):
                owners.setdefault(name, (f.name, inner))
    return owners


def scalable_parameters(system: Any) -> tuple[str, ...]:
    """The names :func:`with_scaled_parameters` accepts for ``system`` (sorted; empty for a
    system that is not a dataclass)."""
    return tuple(sorted(_parameter_owners(system)))


def with_scaled_parameters(system: Any, scales: Mapping[str, float]) -> Any:
    """A copy of ``system`` with named physical parameters multiplied: ``{name: scale}``.

    Works for every library system: the dataclass systems (``mass``, ``length``, ``gravity``,
    ... of :class:`Pendulum`, :class:`CartPole`, ...; a matrix such as
    :class:`LinearSystem`'s ``A`` is scaled elementwise) and :class:`TwoLinkArm`, whose
    parameters live in its :class:`ArmParams` (``M1``, ``M2``, ``L1``, ``L2``, ``S1``, ``S2``,
    ``I1``, ``I2``, ``viscosity``, ``gravity``). Each parameter is scaled on its own: the
    others keep their values (the arm's I1, I2 are inertias about the joints, independent of
    M1, M2). The copy is built through the class's constructor, so its checks apply (e.g. a
    mass matrix that is no longer positive-definite is refused). Use it to model a plant that
    differs from the one a law was designed for; the law itself is unchanged.

    Args:
        system: a dataclass system, or one with a parameter dataclass field.
        scales: parameter name -> factor, each finite and > 0 (1.0 leaves it unchanged).

    Raises:
        InputValueError: an unknown name (the message lists the accepted ones), a factor that
            is not a finite number > 0, or a system without named parameters.
    """
    owners = _owners_or_raise(system, "scale", "with_scaled_parameters")
    checked: dict[str, float] = {}
    for name, scale in dict(scales).items():
        _check_name(system, owners, name)
        ok = isinstance(scale, (int, float, np.integer, np.floating)) and not isinstance(scale, bool)
        if not ok or not math.isfinite(float(scale)) or float(scale) <= 0:
            raise InputValueError(f"the scale of parameter {name!r} must be a finite number > 0, got {scale!r}")
        checked[name] = _scaled(getattr(owners[name][1], name), float(scale))
    return _replaced(system, owners, checked)


def _owners_or_raise(system: Any, verb: str, function: str) -> dict[str, tuple[str | None, Any]]:
    """:func:`_parameter_owners`, or one line saying ``system`` has no named parameters."""
    owners = _parameter_owners(system)
    if not owners:
        raise InputValueError(
            f"{type(system).__name__} has no named parameters to {verb}: {function} needs a dataclass system "
            "(the library's systems) or one holding a parameter dataclass in a field (e.g. params)"
        )
    return owners


def _check_name(system: Any, owners: dict, name: str) -> None:
    if name not in owners:
        raise InputValueError(f"{type(system).__name__} has no parameter {name!r}; accepted: {', '.join(sorted(owners))}")


def _replaced(system: Any, owners: dict, values: dict[str, Any]) -> Any:
    """A copy of ``system`` (through the constructors) with the parameters ``values`` set, in
    the system itself or in its parameter dataclass (:func:`_parameter_owners`)."""
    if not values:
        return system
    outer: dict[str, Any] = {}
    inner: dict[str, dict[str, Any]] = {}
    for name, value in values.items():
        field_name = owners[name][0]
        if field_name is None:
            outer[name] = value
        else:
            inner.setdefault(field_name, {})[name] = value
    for field_name, changes in inner.items():
        outer[field_name] = dataclasses.replace(getattr(system, field_name), **changes)
    return dataclasses.replace(system, **outer)


def _value_like(name: str, current: Any, value: Any) -> Any:
    """``value`` in the structure of the parameter's ``current`` value (a float, a nested tuple
    of floats of the same shape, or an array of the same shape), every entry finite."""
    def bad(why: str) -> InputValueError:
        return InputValueError(f"the value of parameter {name!r} must be {why}, got {value!r}")

    if isinstance(current, tuple) or getattr(current, "dtype", None) is not None and np.ndim(current) > 0:
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise bad(f"finite numbers of shape {np.shape(current)} (like its value {current!r})") from None
        if isinstance(value, bool) or arr.shape != np.shape(current) or not np.all(np.isfinite(arr)):
            raise bad(f"finite numbers of shape {np.shape(current)} (like its value {current!r})")
        if isinstance(current, tuple):
            return _nested_tuple(arr)
        return arr.astype(np.asarray(current).dtype)
    ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
    if not ok or not math.isfinite(float(value)):
        raise bad("a finite number")
    return float(value)


def _nested_tuple(arr: np.ndarray) -> Any:
    return tuple(_nested_tuple(a) for a in arr) if arr.ndim else float(arr)


def with_parameters(system: Any, values: Mapping[str, Any]) -> Any:
    """A copy of ``system`` with named physical parameters *set*: ``{name: value}`` (absolute
    values in the system's own units; :func:`with_scaled_parameters` multiplies them instead).

    The names are those of :func:`scalable_parameters` (the dataclass systems' real fields, the
    arm's :class:`ArmParams`); each value has the structure of the parameter's current value (a
    finite number, or for a matrix such as the arm's ``viscosity`` a nested tuple / array of its
    shape). The others keep their values. The copy is built through the class's constructor,
    so its checks apply (e.g. a mass must stay > 0).

    Raises:
        InputValueError: an unknown name (the message lists the accepted ones), a value that is
            not finite or not of the parameter's shape, a value the constructor refuses, or a
            system without named parameters.
    """
    owners = _owners_or_raise(system, "set", "with_parameters")
    checked: dict[str, Any] = {}
    for name, value in dict(values).items():
        _check_name(system, owners, name)
        checked[name] = _value_like(name, getattr(owners[name][1], name), value)
    try:
        return _replaced(system, owners, checked)
    except InputValueError:
        raise
    except (TypeError, ValueError) as exc:  # a constructor's own check
        shown = ", ".join(f"{k} = {v!r}" for k, v in checked.items())
        raise InputValueError(f"{type(system).__name__} with {shown}: {exc}") from None

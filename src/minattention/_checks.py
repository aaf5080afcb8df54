"""Structural input checks shared by every public entry point (raise at once, never under jit)."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .errors import InputValueError, ShapeError


def _is_tracer(value: Any) -> bool:

    return isinstance(value, jax.core.Tracer)


def pytree_shape_key(tree: Any) -> tuple | None:
    """A hashable key of ``tree``'s structure (treedef, static parts included) and its leaves'
    shapes and dtypes: what a check that only traces on shapes depends on. None when some part is
    unhashable (such a check is never remembered)."""

    try:
        leaves, treedef = jax.tree_util.tree_flatten(tree)
        key = (treedef, tuple((tuple(jnp.shape(x)), str(jnp.result_type(x))) for x in leaves))
        hash(key)
        return key
    except TypeError:
        return None


def remembered_check(memo: dict, key: Any, check: Any) -> None:
    """Run ``check()`` unless ``key`` already passed (is in ``memo``); remember it when it passes
    (failures are not remembered, so they raise again). ``key`` None: always run. At most 256
    keys are kept (the memo is emptied when full)."""
    if key is not None and key in memo:
        return
    check()
    if key is not None:
        if len(memo) >= 256:
            memo.clear()
        memo[key] = True


def as_float_array(value: Any, name: str, shape: tuple | None = None, *, finite: bool = True,
                   host: bool = False) -> Any:
    """Return ``value`` as a float64 array, checking shape (``None`` entries match any size).

    Tracers pass through with only a shape check, so the check is safe inside ``jit``. With
    ``host`` a concrete value comes back as a NumPy array (no device transfer, for checks that
    go on in NumPy); the default is a JAX array.
    """

    if _is_tracer(value):
        arr = value
    else:
        try:
            arr_np = np.asarray(value)
        except Exception as exc:  # pragma: no cover - exotic objects
            raise ShapeError(f"{name} must be an array of floats, got {type(value).__name__}") from exc
        if arr_np.dtype == object or not (
            np.issubdtype(arr_np.dtype, np.floating) or np.issubdtype(arr_np.dtype, np.integer)
        ):
            raise ShapeError(
                f"{name} must be an array of real numbers, got dtype {arr_np.dtype}; "
                "pass a float array"
            )
        if finite and not np.all(np.isfinite(arr_np)):
            bad = int(np.size(arr_np) - np.count_nonzero(np.isfinite(arr_np)))
            raise InputValueError(f"{name} contains {bad} NaN/inf value(s); every entry must be finite")
        arr = np.asarray(arr_np, dtype=np.float64) if host else jnp.asarray(arr_np, dtype=jnp.float64)
    if shape is not None:
        check_shape(arr, name, shape)
    return arr


def check_shape(arr: Any, name: str, shape: tuple) -> None:
    """Raise :class:`ShapeError` unless ``arr.shape`` matches ``shape`` (``None`` = any)."""
    actual = tuple(np.shape(arr))
    ok = len(actual) == len(shape) and all(s is None or s == a for s, a in zip(shape, actual))
    if not ok:
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise ShapeError(f"{name} must have shape {want}, got shape {actual}")


def check_spd(matrix: Any, name: str, *, semi: bool = False) -> np.ndarray:
    """Check that ``matrix`` is a symmetric (semi-)positive-definite square matrix."""
    arr = np.asarray(as_float_array(matrix, name, host=True))
    if arr.ndim != 2 or arr.shape[0] != arr.shape[1]:
        raise ShapeError(f"{name} must be a square matrix, got shape {arr.shape}")
    scale = max(1.0, float(np.max(np.abs(arr))))
    if not np.allclose(arr, arr.T, rtol=0.0, atol=1e-12 * scale):
        raise InputValueError(f"{name} must be symmetric; max |{name} - {name}^T| = {np.max(np.abs(arr - arr.T)):.3g}")
    eig_min = float(np.min(np.linalg.eigvalsh(arr)))
    if (semi and eig_min < -1e-12 * scale) or (not semi and eig_min <= 0.0):
        kind = "positive semi-definite" if semi else "positive-definite"
        raise InputValueError(f"{name} must be {kind}; its smallest eigenvalue is {eig_min:.6g}")
    return arr


def psd_sqrt(matrix: Any) -> np.ndarray:
    """The symmetric square root M^{1/2} [k, k] of a symmetric positive semi-definite matrix
    (eigenvalues below 0 from rounding clipped to 0): M^{1/2} M^{1/2} = M."""
    eigval, eigvec = np.linalg.eigh(np.asarray(matrix, dtype=float))
    return (eigvec * np.sqrt(np.clip(eigval, 0.0, None))) @ eigvec.T


def check_positive(value: Any, name: str, *, integer: bool = False, minimum: float | None = None) -> Any:
    """Check a positive scalar (or integer >= ``minimum``)."""
    if integer:
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise InputValueError(f"{name} must be an integer, got {value!r} ({type(value).__name__})")
        lo = 1 if minimum is None else minimum
        if value < lo:
            raise InputValueError(f"{name} must be >= {lo}, got {value}")
        return int(value)
    try:
        val = float(value)
    except (TypeError, ValueError):
        raise InputValueError(f"{name} must be a real number, got {value!r}") from None
    if not np.isfinite(val):
        raise InputValueError(f"{name} must be finite, got {val}")
    if minimum is None:
        if val <= 0.0:
            raise InputValueError(f"{name} must be > 0, got {val}")
    elif val < minimum:
        raise InputValueError(f"{name} must be >= {minimum}, got {val}")
    return val


def check_choice(value: Any, name: str, allowed: tuple[str, ...]) -> str:
    """Raise :class:`InputValueError` unless ``value`` is one of ``allowed``."""
    if value not in allowed:
        raise InputValueError(f"{name} must be one of {', '.join(map(repr, allowed))}; got {value!r}")
    return value


#: Seeds are 0 <= seed < 2**63 everywhere (API, TOML, CLI): jax.random.PRNGKey takes an int64.
SEED_LIMIT = 2**63


def check_seed(value: Any, name: str = "seed") -> int:
    """One rule for every seed: an integer with 0 <= seed < 2⁶³."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise InputValueError(f"{name} must be an integer 0 <= {name} < 2**63, got {value!r} ({type(value).__name__})")
    if not 0 <= int(value) < SEED_LIMIT:
        raise InputValueError(f"{name} = {int(value)} is out of range; accepted: integers 0 <= {name} < 2**63")
    return int(value)


def check_bound_pair(lower: Any, upper: Any, size: int, lower_name: str, upper_name: str, dim: str):
    """Bounds ``(lower [size], upper [size])`` as float arrays (None: ±inf everywhere). Entries may be
    ±inf (no bound on that component) but not NaN; lower < upper in every component."""

    out = []
    for value, name, fill in ((lower, lower_name, -np.inf), (upper, upper_name, np.inf)):
        if value is None:
            out.append(jnp.asarray(np.full((size,), fill)))  # not jnp.full: weak-typed, a retrace later
            continue
        arr = np.asarray(value, dtype=float) if not _is_tracer(value) else None
        if arr is None:
            raise InputValueError(f"{name} must be concrete numbers, not a traced value")
        if arr.shape != (size,):
            raise ShapeError(f"{name} must have shape [{dim}] = ({size},), got shape {arr.shape}")
        if np.any(np.isnan(arr)):
            raise InputValueError(f"{name} contains NaN at index {int(np.argmax(np.isnan(arr)))}; use -inf/inf for no bound")
        out.append(jnp.asarray(arr))
    lo, hi = np.asarray(out[0]), np.asarray(out[1])
    bad = np.nonzero(lo >= hi)[0]
    if bad.size:
        i = int(bad[0])
        raise InputValueError(f"{lower_name}[{i}] = {lo[i]:g} must be < {upper_name}[{i}] = {hi[i]:g}")
    return out[0], out[1]

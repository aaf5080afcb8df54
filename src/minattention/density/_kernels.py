"""One-dimensional smoothed Dirac delta kernels (Peskin) in units of grid cells.

Shapes: every function maps ``r`` of any shape (a distance measured in *cells*, i.e. divided by
the grid spacing) to an array of the same shape. A kernel is a probability density in ``r``:
``∫ φ(r) dr = 1``, even, with compact support ``|r| ≤ radius``.

* :func:`peskin4_kernel` — Peskin's 4-point kernel (docs/paper-errata-and-choices.md#smoothed-delta)::

      φ(r) = (3 − 2|r| + √(1 + 4|r| − 4r²)) / 8     for |r| ≤ 1,
      φ(r) = (5 − 2|r| − √(−7 + 12|r| − 4r²)) / 8   for 1 ≤ |r| ≤ 2,   0 beyond.

  On the grid it has, for every offset ``r``, unit mass ``Σ_j φ(r − j) = 1``, zero first
  moment ``Σ_j (r − j) φ(r − j) = 0``, even and odd sums of ½ each, and ``Σ_j φ(r − j)² = 3/8``
  (Peskin 2002, §6). Its grid second moment is *not* constant (0.5 … 0.543).

* :func:`cosine_kernel` — the cosine kernel ``φ(r) = (1 + cos(π r / w)) / (2w)`` for ``|r| ≤ w``
  (default ``w = 4`` cells, eight cells across, the paper's "compact support over eight grids").
  On the grid (integer ``w``) it has unit mass for every offset, but its first moment is *not*
  exactly zero: with ``t = frac(r) − ½`` folded to ``(−½, ½]`` it equals
  ``t − sin(π t / w) / (2 sin(π / (2w)))`` (zero only for integer and half-integer offsets;
  at most 0.005 for ``w = 4``). See :func:`cosine_grid_first_moment`.

All functions are pure ``jax.numpy`` (jit/vmap/grad-able). Square roots and logs are guarded
so that gradients stay finite where the kernel vanishes.
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple

import jax.numpy as jnp
import numpy as np

from .._checks import check_positive
from ..errors import InputValueError

__all__ = [
    "peskin4_kernel",
    "peskin4_cdf",
    "cosine_kernel",
    "cosine_cdf",
    "cosine_grid_first_moment",
    "Kernel",
    "get_kernel",
    "KERNELS",
]

KERNELS = ("cosine", "peskin4")


def _safe_sqrt(q):
    # √ of a quadratic that is only used where it is >= 0; clamp so the unused branch of a
    # jnp.where never produces NaN (NaN would leak into gradients through the where).
    # In the branch where each is used the quadratic lies in [1, 2], so clamping at ½ changes
    # nothing there and keeps the gradient of the unused branch finite.
    return jnp.sqrt(jnp.maximum(q, 0.5))


def peskin4_kernel(r):
    """Peskin's 4-point kernel φ(r) (support ``|r| ≤ 2`` cells); same shape as ``r``."""
    a = jnp.abs(jnp.asarray(r, dtype=jnp.float64))
    inner = (3.0 - 2.0 * a + _safe_sqrt(1.0 + 4.0 * a - 4.0 * a * a)) / 8.0
    outer = (5.0 - 2.0 * a - _safe_sqrt(-7.0 + 12.0 * a - 4.0 * a * a)) / 8.0
    return jnp.where(a <= 1.0, inner, jnp.where(a <= 2.0, outer, 0.0))


def _asin_term(s):
    # H(s) = s/2 √(2 − s²) + arcsin(s/√2) = ∫ √(2 − s²) ds  (antiderivative, |s| ≤ 1 used)
    s = jnp.clip(s, -1.0, 1.0)
    return 0.5 * s * jnp.sqrt(2.0 - s * s) + jnp.arcsin(s / math.sqrt(2.0))


def _peskin4_half_cdf(a):
    """G(a) = ∫_0^a φ for a in [0, 2] (closed form: √(1+4r−4r²) = √(2 − (2r−1)²))."""
    h_m1 = _asin_term(-1.0)
    g_in = (3.0 * a - a * a + 0.5 * (_asin_term(2.0 * a - 1.0) - h_m1)) / 8.0
    g1 = (2.0 + 0.5 * (_asin_term(1.0) - h_m1)) / 8.0
    g_out = g1 + (5.0 * (a - 1.0) - (a * a - 1.0) - 0.5 * (_asin_term(2.0 * a - 3.0) - h_m1)) / 8.0
    return jnp.where(a <= 1.0, g_in, jnp.where(a <= 2.0, g_out, 0.5))


def peskin4_cdf(r):
    """Cumulative distribution ∫_{−2}^{r} φ of :func:`peskin4_kernel` (closed form)."""
    r = jnp.asarray(r, dtype=jnp.float64)
    a = jnp.minimum(jnp.abs(r), 2.0)
    return 0.5 + jnp.sign(r) * _peskin4_half_cdf(a)


def cosine_kernel(r, half_width: float = 4.0):
    """Cosine kernel ``(1 + cos(π r / w)) / (2w)`` for ``|r| ≤ w`` cells, 0 beyond."""
    r = jnp.asarray(r, dtype=jnp.float64)
    w = half_width
    return jnp.where(jnp.abs(r) <= w, (1.0 + jnp.cos(jnp.pi * r / w)) / (2.0 * w), 0.0)


def cosine_cdf(r, half_width: float = 4.0):
    """Cumulative distribution of :func:`cosine_kernel`: ``½ + r/(2w) + sin(π r/w)/(2π)``."""
    w = half_width
    r = jnp.clip(jnp.asarray(r, dtype=jnp.float64), -w, w)
    # Clip: rounding can leave the ends a few ulps outside [0, 1].
    return jnp.clip(0.5 + r / (2.0 * w) + jnp.sin(jnp.pi * r / w) / (2.0 * jnp.pi), 0.0, 1.0)


def cosine_grid_first_moment(r, half_width: int = 4):
    """Exact grid first moment ``Σ_j (r − j) φ(r − j)`` of the cosine kernel (integer ``w``).

    Derived by summing the geometric series of ``e^{iπ(r−j)/w}`` over the ``2w`` integers in the
    support: with ``t = r − ⌊r⌋ − ½`` (so ``t ∈ [−½, ½)``) the moment is
    ``t − sin(π t / w) / (2 sin(π / (2w)))``. It is nonzero in general, i.e. the cosine kernel
    does not satisfy Peskin's first-moment condition (the 4-point kernel does).
    """
    r = np.asarray(r, dtype=float)
    w = int(half_width)
    t = r - np.floor(r) - 0.5
    return t - np.sin(np.pi * t / w) / (2.0 * np.sin(np.pi / (2.0 * w)))


class Kernel(NamedTuple):
    """A 1-D kernel with what the densities need to know about it.

    Attributes:
        name: ``"cosine"`` or ``"peskin4"``.
        pdf: ``φ(r)`` (jax function of cells).
        cdf: ``∫_{−radius}^{r} φ``.
        radius: support half-width (cells).
        peak: ``max φ = φ(0)``.
        variance: ``∫ r² φ(r) dr`` (cells²).
        sq_integral: ``∫ φ(r)² dr`` (1/cells).
    """

    name: str
    pdf: Callable
    cdf: Callable
    radius: float
    peak: float
    variance: float
    sq_integral: float


def get_kernel(name: str, half_width: float | None = None) -> Kernel:
    """The :class:`Kernel` called ``name``.

    Args:
        name: ``"cosine"`` (half-width ``w`` cells, default 4) or ``"peskin4"`` (half-width 2,
            fixed: ``half_width`` must be ``None`` or 2).
        half_width: cosine half-width ``w >= 1`` in cells. The grid moment identities hold for
            integer ``w``; other real values give a valid (continuous) density too.

    Raises:
        InputValueError: unknown name, ``half_width < 1``, or a half-width for ``peskin4``.
    """
    if not isinstance(name, str) or name not in KERNELS:
        raise InputValueError(f"kernel must be one of {KERNELS}, got {name!r}")
    if name == "peskin4":
        if half_width is not None and float(half_width) != 2.0:
            raise InputValueError(
                f"the peskin4 kernel has a fixed half-width of 2 cells, got half_width={half_width!r}; "
                "leave half_width=None (or use kernel='cosine' for a wider kernel)"
            )
        # Moments: ∫φ = 1, ∫ r²φ = 11/12 − π/8, ∫φ² = 3/8 (the √-terms cancel; see the tests).
        return Kernel("peskin4", peskin4_kernel, peskin4_cdf, 2.0, 0.5, 11.0 / 12.0 - math.pi / 8.0, 0.375)
    w = 4.0 if half_width is None else check_positive(half_width, "half_width")
    if w < 1.0:
        raise InputValueError(
            f"half_width must be >= 1 cell (the kernel must span at least two cells), got {half_width!r}"
        )
    return Kernel(
        "cosine",
        lambda r: cosine_kernel(r, w),
        lambda r: cosine_cdf(r, w),
        w,
        1.0 / w,
        w * w * (1.0 / 3.0 - 2.0 / math.pi**2),
        3.0 / (4.0 * w),
    )

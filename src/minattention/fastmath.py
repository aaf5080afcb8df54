"""Vectorisable float64 sine and cosine for the particle rollouts.

Why: on XLA's CPU backend ``jnp.sin`` / ``jnp.cos`` of float64 are scalar libm calls (11-13 ns
an element, benchmarks/rollout.py) and a call inside a fused loop stops LLVM from vectorising
the rest of the loop. :func:`sincos` is plain arithmetic (multiplies, adds, rounding, selects)
that XLA fuses and vectorises with the surrounding dynamics.

Method: Cody–Waite reduction ``x = k π/2 + r``, |r| ≲ π/4, with π/2 split in three parts (the
first two of 33 significant bits, so ``k · part`` is exact for |k| < 2^20, i.e. |x| ≲ 1.6e6),
then Taylor polynomials of sin r (to r^17) and cos r (to r^18), whose truncation errors
(< 1e-19 on |r| ≤ π/4) are far below one ulp, and the quadrant ``k mod 4`` picks and signs them.

Accuracy (tests/test_fastmath.py): within 2 ulp of NumPy for |x| ≤ 1e5 (about 1 ulp in
practice). Beyond |x| ≈ 1.6e6 the reduction is no longer exact and the absolute error grows
like |x| · 2^-53 — the result is still the sine of a number within a few ulp of x (backward
stable) but no longer matches libm digit for digit; |r| is clamped so that even there the
values stay in [-1, 1]. NaN and ±inf give NaN. Inputs that are not float64 (after the usual
integer → float promotion) use ``jnp.sin`` / ``jnp.cos``.

Derivatives: :func:`sincos` is a ``jax.custom_jvp`` whose tangent rule (d sin = cos dx,
d cos = −sin dx) calls :func:`sincos` again, so jvp / jacfwd / grad of any order are the
derivatives of the true functions, evaluated with these same kernels.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

__all__ = ["sincos", "sin", "cos"]

# π/2 = _PIO2_1 + _PIO2_2 + _PIO2_3 + O(1e-37); parts 1 and 2 have 33 significant bits.
_PIO2_1 = float.fromhex("0x1.921fb54400000p+0")
_PIO2_2 = float.fromhex("0x1.0b4611a600000p-34")
_PIO2_3 = float.fromhex("0x1.3198a2e037073p-69")
_TWO_OVER_PI = 2.0 / math.pi

# Taylor coefficients: sin r = r + r z Σ_i _SIN[i] z^i, cos r = 1 − z/2 + z² Σ_i _COS[i] z^i
# with z = r², _SIN[i] = (−1)^(i+1)/(2i+3)!, _COS[i] = (−1)^i/(2i+4)!.
_SIN = tuple((-1.0) ** (i + 1) / math.factorial(2 * i + 3) for i in range(8))
_COS = tuple((-1.0) ** i / math.factorial(2 * i + 4) for i in range(8))


def _horner(coeffs, z):
    acc = coeffs[-1]
    for c in coeffs[-2::-1]:
        acc = acc * z + c
    return acc


def _sincos_kernel(x: jax.Array) -> tuple[jax.Array, jax.Array]:
    k = jnp.round(x * _TWO_OVER_PI)
    # k·_PIO2_1 and k·_PIO2_2 are exact (33-bit parts, |k| < 2^20), and x − k·_PIO2_1 is exact
    # by Sterbenz's lemma for k ≠ 0; only the last two subtractions round.
    r = ((x - k * _PIO2_1) - k * _PIO2_2) - k * _PIO2_3
    r = jnp.clip(r, -1.0, 1.0)  # only active where the reduction has failed (|x| > 2^50 or so)
    z = r * r
    sin_r = r + r * z * _horner(_SIN, z)
    # cos r = (1 − z/2) + z² P(z): the correction (1 − w) − hz recovers the rounding error of
    # w = 1 − z/2 so the large leading term costs no extra ulp.
    hz = 0.5 * z
    w = 1.0 - hz
    cos_r = w + (((1.0 - w) - hz) + z * z * _horner(_COS, z))
    # quadrant q = k mod 4: sin x = (s, c, −s, −c)[q], cos x = (c, −s, −c, s)[q]
    q = k - 4.0 * jnp.floor(0.25 * k)
    odd = (q == 1.0) | (q == 3.0)
    s = jnp.where(odd, cos_r, sin_r)
    c = jnp.where(odd, sin_r, cos_r)
    s = jnp.where(q >= 2.0, -s, s)
    c = jnp.where((q == 1.0) | (q == 2.0), -c, c)
    return jnp.where(x == 0.0, x, s), c  # keeps sin(−0) = −0, as libm does


@jax.custom_jvp
def _sincos64(x):
    return _sincos_kernel(x)


@_sincos64.defjvp
def _sincos64_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    s, c = _sincos64(x)
    return (s, c), (c * dx, -s * dx)


def sincos(x) -> tuple[jax.Array, jax.Array]:
    """``(sin x, cos x)`` elementwise (radians in, same shape out), vectorisable for float64.

    Shares the range reduction between the two results; see the module docstring for the
    accuracy and the derivatives.
    """
    x = jnp.asarray(x)
    if not jnp.issubdtype(x.dtype, jnp.inexact):
        x = x.astype(jnp.result_type(float))
    if x.dtype != jnp.float64:
        return jnp.sin(x), jnp.cos(x)
    return _sincos64(x)


def sin(x) -> jax.Array:
    """sin x elementwise (radians); :func:`sincos`'s accuracy and derivatives."""
    return sincos(x)[0]


def cos(x) -> jax.Array:
    """cos x elementwise (radians); :func:`sincos`'s accuracy and derivatives."""
    return sincos(x)[1]

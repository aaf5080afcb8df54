"""The vectorisable float64 sin/cos (minattention.fastmath) against NumPy's libm, its
derivatives, and the two-link arm built on it against the same arm written with jnp.sin/cos."""

from __future__ import annotations

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from minattention import TwoLinkArm
from minattention.fastmath import cos, sin, sincos
from minattention.systems import LibmTrigArm

ULP_BOUND = 2.0  # the accuracy stated in minattention.fastmath's docstring, |x| <= 1e5


def ulp_error(got, want):
    """|got − want| in units of the spacing of float64 at |want| (0 where equal)."""
    got, want = np.asarray(got), np.asarray(want)
    return np.abs(got - want) / np.spacing(np.abs(want))


@pytest.mark.parametrize("scale", [1e-8, 1.0, np.pi, 30.0, 1e3, 1e5])
def test_sincos_within_two_ulp_of_numpy(scale):
    rng = np.random.default_rng(int(scale * 1000) % 2**32)
    x = rng.uniform(-scale, scale, 200_000)
    s, c = jax.jit(sincos)(x)
    assert np.max(ulp_error(s, np.sin(x))) <= ULP_BOUND
    assert np.max(ulp_error(c, np.cos(x))) <= ULP_BOUND


def test_sincos_near_multiples_of_half_pi_and_special_values():
    rng = np.random.default_rng(3)
    k = rng.integers(-60_000, 60_000, 20_000).astype(float)
    x = np.concatenate([k * (np.pi / 2), k * (np.pi / 2) + rng.normal(scale=1e-6, size=k.size)])
    s, c = jax.jit(sincos)(x)
    # near a zero of sin/cos the ulp of the result is tiny; bound the absolute error instead
    # by the error of representing x itself (|x| · 2^-53 rounding of k π/2)
    tol = 2.0 * np.spacing(np.abs(x)) + 2.0 * np.spacing(1.0)
    assert np.all(np.abs(np.asarray(s) - np.sin(x)) <= tol)
    assert np.all(np.abs(np.asarray(c) - np.cos(x)) <= tol)
    special = jnp.array([np.nan, np.inf, -np.inf, 0.0, -0.0, 5e-324, -1e-300])
    s, c = jax.jit(sincos)(special)
    assert np.all(np.isnan(np.asarray(s[:3]))) and np.all(np.isnan(np.asarray(c[:3])))
    np.testing.assert_array_equal(np.asarray(s[3:]), np.sin(np.asarray(special[3:])))
    assert np.signbit(np.asarray(s[4]))  # sin(−0) = −0
    np.testing.assert_array_equal(np.asarray(c[3:]), 1.0)


def test_sincos_huge_arguments_stay_bounded():
    x = np.array([1e7, -3e9, 1e15, 2.0**60, -1e300, 1.7e308])
    s, c = jax.jit(sincos)(x)
    assert np.all(np.abs(np.asarray(s)) <= 1.0 + 1e-15) and np.all(np.abs(np.asarray(c)) <= 1.0 + 1e-15)
    # up to 1e7 the reduction is still accurate to a few ulp of x
    assert abs(float(s[0]) - np.sin(1e7)) <= 4 * np.spacing(1e7)


def test_sin_cos_shapes_dtypes_and_fallbacks():
    x = np.random.default_rng(4).normal(size=(3, 5))
    assert sin(x).shape == cos(x).shape == (3, 5) and sin(x).dtype == jnp.float64
    np.testing.assert_array_equal(np.asarray(sin(x)), np.asarray(sincos(x)[0]))
    assert float(sin(2)) == pytest.approx(np.sin(2.0), rel=1e-15)  # int promotes to float64
    x32 = jnp.asarray(x, jnp.float32)
    assert sin(x32).dtype == jnp.float32  # float32: jnp's own sin
    np.testing.assert_array_equal(np.asarray(sin(x32)), np.asarray(jnp.sin(x32)))


def test_sincos_derivatives_of_all_orders():
    x = jnp.asarray(np.random.default_rng(5).uniform(-20, 20, 64))
    ds = jax.vmap(jax.grad(sin))(x)
    dc = jax.vmap(jax.grad(cos))(x)
    np.testing.assert_allclose(np.asarray(ds), np.cos(np.asarray(x)), rtol=0, atol=4e-16)
    np.testing.assert_allclose(np.asarray(dc), -np.sin(np.asarray(x)), rtol=0, atol=4e-16)
    d2s = jax.vmap(jax.grad(jax.grad(sin)))(x)
    d3c = jax.vmap(jax.jacfwd(jax.jacrev(jax.grad(cos))))(x)
    np.testing.assert_allclose(np.asarray(d2s), -np.sin(np.asarray(x)), rtol=0, atol=4e-16)
    np.testing.assert_allclose(np.asarray(d3c), np.sin(np.asarray(x)), rtol=0, atol=4e-16)
    _, (ts, tc) = jax.jvp(sincos, (x,), (2.0 * jnp.ones_like(x),))
    np.testing.assert_allclose(np.asarray(ts), 2.0 * np.cos(np.asarray(x)), rtol=0, atol=8e-16)
    np.testing.assert_allclose(np.asarray(tc), -2.0 * np.sin(np.asarray(x)), rtol=0, atol=8e-16)


# ---------------------------------------------------------------------------------------------
# The arm: the paper's formulas written with jnp.sin/cos (the implementation before the fast
# trigonometry), against TwoLinkArm.dynamics, mass_matrix and bias and their derivatives.


reference_dynamics = lambda params, x, u: LibmTrigArm(params).dynamics(x, u)  # jnp.sin/cos


@pytest.mark.parametrize("gravity", [0.0, 9.81])
def test_arm_dynamics_and_derivatives_match_jnp_trig(gravity):
    arm = TwoLinkArm(gravity=gravity)
    rng = np.random.default_rng(6)
    X = jnp.asarray(np.concatenate([rng.uniform(-7, 7, (50, 2)), rng.normal(scale=3, size=(50, 2))], 1))
    U = jnp.asarray(rng.normal(scale=2.0, size=(50, 2)))
    ref = lambda x, u: reference_dynamics(arm.params, x, u)
    got, want = jax.vmap(arm.dynamics)(X, U), jax.vmap(ref)(X, U)
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-13, atol=1e-13)
    for jac in (jax.jacfwd, jax.jacrev):
        for argnum in (0, 1):
            g = jax.vmap(jac(arm.dynamics, argnums=argnum))(X, U)
            w = jax.vmap(jac(ref, argnums=argnum))(X, U)
            np.testing.assert_allclose(np.asarray(g), np.asarray(w), rtol=1e-12, atol=1e-12)
    hess = jax.vmap(jax.hessian(lambda x, u: arm.dynamics(x, u)[3]))(X, U)
    hess_ref = jax.vmap(jax.hessian(lambda x, u: ref(x, u)[3]))(X, U)
    np.testing.assert_allclose(np.asarray(hess), np.asarray(hess_ref), rtol=1e-11, atol=1e-11)
    # M q̈ + b = τ with the public mass_matrix and bias
    ddq = jax.vmap(arm.dynamics)(X, U)[:, 2:]
    tau = jax.vmap(lambda x, a: arm.mass_matrix(x[:2]) @ a + arm.bias(x[:2], x[2:]))(X, ddq)
    np.testing.assert_allclose(np.asarray(tau), np.asarray(U), rtol=1e-12, atol=1e-12)


def test_arm_without_gravity_traces_no_gravity_trig():
    """g = 0 is static: the program has exactly one sincos evaluation (of q2) per dynamics call,
    g ≠ 0 a second one (of q1); no libm sin/cos either way."""
    x, u = jnp.ones(4), jnp.ones(2)

    def rounds(arm):
        jaxpr = jax.make_jaxpr(arm.dynamics)(x, u)
        text = str(jaxpr)
        return text.count("custom_jvp_call"), len(re.findall(r"= (sin|cos) ", text))

    assert rounds(TwoLinkArm()) == (1, 0)  # one fast sincos, no libm trig
    assert rounds(TwoLinkArm(gravity=9.81)) == (2, 0)

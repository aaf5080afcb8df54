"""System protocol: autodiff linearization, closed-loop divergence, validate_system, LinearSystem."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from minattention import (
    LinearSystem,
    System,
    TwoLinkArm,
    closed_loop_divergence,
    linearize,
    validate_system,
)
from minattention.errors import InputValueError, ShapeError


def central_jacobian(fn, x, eps=1e-6):
    """Central finite-difference Jacobian of fn: R^k -> R^n at x (NumPy, float64)."""
    x = np.asarray(x, dtype=float)
    cols = []
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = eps * max(1.0, abs(x[i]))
        cols.append((np.asarray(fn(x + e)) - np.asarray(fn(x - e))) / (2 * e[i]))
    return np.stack(cols, axis=-1)


def random_arm_state(rng):
    return np.concatenate([rng.uniform(-np.pi, np.pi, 2), rng.uniform(-5.0, 5.0, 2)])


@pytest.mark.parametrize("g", [0.0, 9.81])
def test_linearize_equals_central_differences(rng, g):
    arm = TwoLinkArm(gravity=g)
    f = jax.jit(arm.dynamics)
    lin = jax.jit(lambda x, u: linearize(arm, x, u))
    for _ in range(8):
        x = random_arm_state(rng)
        u = rng.uniform(-3.0, 3.0, 2)
        A, B = lin(jnp.asarray(x), jnp.asarray(u))
        assert A.shape == (4, 4) and B.shape == (4, 2)
        A_fd = central_jacobian(lambda y: f(jnp.asarray(y), jnp.asarray(u), 0.0), x)
        B_fd = central_jacobian(lambda w: f(jnp.asarray(x), jnp.asarray(w), 0.0), u)
        scale = max(1.0, np.max(np.abs(A_fd)))
        np.testing.assert_allclose(np.asarray(A), A_fd, atol=1e-6 * scale)
        np.testing.assert_allclose(np.asarray(B), B_fd, atol=1e-6 * max(1.0, np.max(np.abs(B_fd))))
        # structure: q̇ is the derivative of q, torques act only on accelerations
        np.testing.assert_array_equal(np.asarray(A[:2]), np.eye(4)[2:])
        np.testing.assert_array_equal(np.asarray(B[:2]), 0.0)
        # B's lower block is M(q)^-1
        Minv = np.linalg.inv(np.asarray(arm.mass_matrix(jnp.asarray(x[:2]))))
        np.testing.assert_allclose(np.asarray(B[2:]), Minv, rtol=1e-12)


def test_linearize_linear_system_is_exact(rng):
    A = rng.normal(size=(3, 3))
    B = rng.normal(size=(3, 2))
    sys = LinearSystem(A, B)
    lin = linearize(sys, jnp.asarray(rng.normal(size=3)), jnp.asarray(rng.normal(size=2)), 0.7)
    np.testing.assert_array_equal(np.asarray(lin.A), A)
    np.testing.assert_array_equal(np.asarray(lin.B), B)
    assert lin._fields == ("A", "B")


@pytest.mark.parametrize("g", [0.0, 9.81])
def test_closed_loop_divergence_is_trace_of_fd_jacobian(rng, g):
    arm = TwoLinkArm(gravity=g)
    f = jax.jit(arm.dynamics)
    div = jax.jit(lambda x, K, v: closed_loop_divergence(arm, x, K, v))
    lin = jax.jit(lambda x, u: linearize(arm, x, u))
    for _ in range(8):
        x = random_arm_state(rng)
        K = rng.normal(scale=20.0, size=(2, 4))
        v = rng.normal(size=2)
        closed = lambda y: f(jnp.asarray(y), jnp.asarray(K @ y + v), 0.0)
        tr_fd = np.trace(central_jacobian(closed, x))
        got = float(div(jnp.asarray(x), jnp.asarray(K), jnp.asarray(v)))
        assert got == pytest.approx(tr_fd, rel=1e-6, abs=1e-6)
        A, B = lin(jnp.asarray(x), jnp.asarray(K @ x + v))
        assert got == pytest.approx(float(np.trace(A + B @ K)), rel=1e-12, abs=1e-12)
        # the feedback changes the divergence: tr(B K) is not small here
        assert abs(got - float(np.trace(A))) > 1e-3


def test_closed_loop_divergence_linear_system(rng):
    A = rng.normal(size=(4, 4))
    B = rng.normal(size=(4, 2))
    K = rng.normal(size=(2, 4))
    got = closed_loop_divergence(LinearSystem(A, B), jnp.asarray(rng.normal(size=4)), K, jnp.ones(2))
    assert float(got) == pytest.approx(np.trace(A + B @ K), rel=1e-13)


class _Sys:
    """A configurable toy system for the validate_system tests."""

    def __init__(self, n=2, m=1, out=None):
        self.state_dim, self.control_dim = n, m
        self._out = out

    def dynamics(self, x, u, t):
        return self._out(x, u, t) if self._out is not None else -x + jnp.sum(u)


def test_validate_system_accepts_valid_systems():
    validate_system(TwoLinkArm())
    validate_system(LinearSystem(np.eye(3), np.ones((3, 1))))
    validate_system(_Sys())
    assert isinstance(TwoLinkArm(), System)
    assert isinstance(LinearSystem(np.eye(2), np.ones((2, 1))), System)


@pytest.mark.parametrize(
    "system,exc,match",
    [
        (object(), TypeError, r"system object lacks 'state_dim'"),
        (_Sys(n=0), ShapeError, r"system\.state_dim must be a positive integer, got 0"),
        (_Sys(n=2.0), ShapeError, r"system\.state_dim must be a positive integer, got 2\.0"),
        (_Sys(n=True), ShapeError, r"system\.state_dim must be a positive integer, got True"),
        (_Sys(m=-1), ShapeError, r"system\.control_dim must be a positive integer, got -1"),
        (
            _Sys(out=lambda x, u, t: jnp.zeros(3)),
            ShapeError,
            r"_Sys\.dynamics\(x, u, t\) must return shape \(2,\) .* got \(3,\)",
        ),
        (
            _Sys(out=lambda x, u, t: jnp.zeros((2, 1))),
            ShapeError,
            r"must return shape \(2,\) .* got \(2, 1\)",
        ),
        (
            _Sys(out=lambda x, u, t: (x[0], x[1])),
            ShapeError,
            r"must return shape \(2,\) .* got tuple",
        ),
        (
            _Sys(out=lambda x, u, t: jnp.zeros(2, dtype=jnp.int32)),
            ShapeError,
            r"_Sys\.dynamics must return floats, got dtype int32",
        ),
        (
            _Sys(out=lambda x, u, t: jnp.zeros(2, dtype=bool)),
            ShapeError,
            r"must return floats, got dtype bool",
        ),
    ],
)
def test_validate_system_rejects(system, exc, match):
    with pytest.raises(exc, match=match):
        validate_system(system)


def test_validate_system_missing_dynamics():
    class NoDyn:
        state_dim, control_dim = 2, 1

    with pytest.raises(TypeError, match=r"system NoDyn lacks 'dynamics'"):
        validate_system(NoDyn())


@pytest.mark.parametrize(
    "A,B,exc,match",
    [
        (np.ones((2, 3)), np.ones((2, 1)), ShapeError, r"A must be a square matrix \[n, n\], got shape \(2, 3\)"),
        (np.ones(3), np.ones((3, 1)), ShapeError, r"A must be a square matrix \[n, n\], got shape \(3,\)"),
        (np.eye(2), np.ones((3, 1)), ShapeError, r"B must have shape \[n, m\] = \(2, m\) to match A, got shape \(3, 1\)"),
        (np.eye(2), np.ones(2), ShapeError, r"B must have shape \[n, m\] = \(2, m\) to match A, got shape \(2,\)"),
        (np.array([[1.0, np.nan], [0.0, 1.0]]), np.ones((2, 1)), InputValueError, r"A contains 1 NaN/inf"),
        (np.eye(2), np.array([[np.inf], [0.0]]), InputValueError, r"B contains 1 NaN/inf"),
        (np.array([["a", "b"], ["c", "d"]]), np.ones((2, 1)), ShapeError, r"A must be an array of real numbers"),
    ],
)
def test_linear_system_bad_matrices(A, B, exc, match):
    with pytest.raises(exc, match=match):
        LinearSystem(A, B)


def test_linear_system_dims_dynamics_and_pytree(rng):
    A = rng.normal(size=(3, 3))
    B = rng.normal(size=(3, 2))
    sys = LinearSystem(A, B)
    assert (sys.state_dim, sys.control_dim) == (3, 2)
    assert sys.A.dtype == jnp.float64
    x, u = rng.normal(size=3), rng.normal(size=2)
    np.testing.assert_allclose(np.asarray(sys.dynamics(jnp.asarray(x), jnp.asarray(u))), A @ x + B @ u, rtol=1e-14)
    # integer matrices are accepted and become float64
    assert LinearSystem(np.eye(2, dtype=int), np.ones((2, 1), dtype=int)).A.dtype == jnp.float64
    leaves, treedef = jax.tree_util.tree_flatten(sys)
    assert len(leaves) == 2
    back = jax.tree_util.tree_unflatten(treedef, leaves)
    assert (back.state_dim, back.control_dim) == (3, 2)
    np.testing.assert_array_equal(np.asarray(back.A), A)
    # traced through jit: A and B are leaves, so a new A does not need a new system type
    f = jax.jit(lambda s, y, w: s.dynamics(y, w))
    sys2 = LinearSystem(2 * A, B)
    np.testing.assert_allclose(np.asarray(f(sys2, x, u)), 2 * A @ x + B @ u, rtol=1e-14)
    # grad with respect to the system's matrices
    gA = jax.grad(lambda s: jnp.sum(s.dynamics(jnp.asarray(x), jnp.asarray(u))))(sys).A
    np.testing.assert_allclose(np.asarray(gA), np.broadcast_to(x, (3, 3)), rtol=1e-14)

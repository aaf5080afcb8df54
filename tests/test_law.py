"""Affine laws: the paper's time-derivative stencils, the time grid, AffineLaw construction,
evaluation, validation and its pytree structure."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from minattention import AffineLaw, time_derivative
from minattention.errors import InputValueError, ShapeError
from minattention.law import check_time_grid

coef = st.floats(-100.0, 100.0, allow_nan=False, allow_infinity=False)


@st.composite
def increasing_grid(draw, min_points=2, max_points=12):
    n = draw(st.integers(min_points, max_points))
    t0 = draw(st.floats(-5.0, 5.0))
    steps = draw(st.lists(st.floats(0.05, 2.0), min_size=n - 1, max_size=n - 1))
    return t0 + np.concatenate([[0.0], np.cumsum(steps)])


@given(increasing_grid(), coef, coef)
def test_stencil_exact_on_linear_functions_everywhere(ts, a, b):
    """Any (non-uniform) grid, every point including the one-sided ends."""
    values = a * ts + b
    d = np.asarray(time_derivative(jnp.asarray(values), jnp.asarray(ts)))
    np.testing.assert_allclose(d, a, atol=1e-10 * (1 + abs(a) + abs(b)) * (1 + np.max(np.abs(ts))))


@given(
    st.integers(3, 14),
    st.floats(0.01, 1.0),
    st.floats(-3.0, 3.0),
    coef.filter(lambda a: abs(a) > 1e-3),
    coef,
    coef,
)
def test_stencil_on_quadratics_uniform_grid(n_pts, h, t0, a, b, c):
    """Exact inside, first-order one-sided at the ends: error exactly ±a h."""
    ts = t0 + h * np.arange(n_pts)
    values = a * ts**2 + b * ts + c
    d = np.asarray(time_derivative(jnp.asarray(values), jnp.asarray(ts)))
    exact = 2 * a * ts + b
    tol = 1e-9 * (abs(a) + abs(b) + abs(c)) * (1 + np.max(np.abs(ts))) ** 2 / h
    np.testing.assert_allclose(d[1:-1], exact[1:-1], atol=tol)
    assert d[0] - exact[0] == pytest.approx(a * h, abs=tol)
    assert d[-1] - exact[-1] == pytest.approx(-a * h, abs=tol)


def test_stencil_end_error_is_first_order():
    errs = []
    for T in (10, 20, 40, 80):
        ts = np.linspace(0.0, 1.0, T + 1)
        d = np.asarray(time_derivative(jnp.asarray(np.exp(2 * ts)), jnp.asarray(ts)))
        exact = 2 * np.exp(2 * ts)
        errs.append((abs(d[0] - exact[0]), abs(d[-1] - exact[-1]), np.max(np.abs(d[1:-1] - exact[1:-1]))))
    errs = np.asarray(errs)
    ratios = errs[:-1] / errs[1:]
    np.testing.assert_allclose(ratios[:, :2], 2.0, rtol=0.1)  # ends: first order
    np.testing.assert_allclose(ratios[:, 2], 4.0, rtol=0.1)  # interior: second order


@given(st.integers(5, 14), st.floats(0.01, 1.0), coef.filter(lambda a: abs(a) > 1e-3), coef, coef)
def test_second_derivative_of_quadratic(n_pts, h, a, b, c):
    """The stencil applied twice gives 2a at points two or more away from the ends."""
    ts = h * np.arange(n_pts)
    values = jnp.asarray(a * ts**2 + b * ts + c)
    d2 = np.asarray(time_derivative(time_derivative(values, jnp.asarray(ts)), jnp.asarray(ts)))
    tol = 1e-8 * (abs(a) + abs(b) + abs(c)) * (1 + ts[-1]) ** 2 / h**2
    np.testing.assert_allclose(d2[2:-2], 2 * a, atol=tol)
    # next to the ends the one-sided first derivative leaks in: 1.5 a, and a at the ends
    assert d2[1] == pytest.approx(1.5 * a, abs=tol)
    assert d2[-2] == pytest.approx(1.5 * a, abs=tol)
    assert d2[0] == pytest.approx(a, abs=tol)
    assert d2[-1] == pytest.approx(a, abs=tol)


def test_stencil_on_arrays_is_entrywise_and_two_points(rng):
    ts = np.cumsum(rng.uniform(0.1, 0.3, 9))
    Z = rng.normal(size=(9, 2, 3))
    d = np.asarray(time_derivative(jnp.asarray(Z), jnp.asarray(ts)))
    assert d.shape == Z.shape
    for i in range(2):
        for j in range(3):
            np.testing.assert_allclose(d[:, i, j], np.asarray(time_derivative(Z[:, i, j], ts)), rtol=1e-14)
    # interior entries are (Z[i+1] - Z[i-1]) / (t[i+1] - t[i-1]) on a non-uniform grid
    np.testing.assert_allclose(d[4], (Z[5] - Z[3]) / (ts[5] - ts[3]), rtol=1e-14)
    # two grid points: both entries are the one slope
    d2 = np.asarray(time_derivative(jnp.array([1.0, 4.0]), jnp.array([0.0, 0.5])))
    np.testing.assert_array_equal(d2, [6.0, 6.0])


def test_centred_stencil_blind_spot_on_alternating_sequence():
    """docs/paper-errata-and-choices.md#centred-stencil: the centred stencil is zero on (−1)^i inside (why the cost uses neighbour differences)."""
    ts = np.linspace(0, 1, 11)
    d = np.asarray(time_derivative(jnp.asarray((-1.0) ** np.arange(11)), jnp.asarray(ts)))
    np.testing.assert_array_equal(d[1:-1], 0.0)
    assert abs(d[0]) == pytest.approx(20.0)


# --------------------------------------------------------------------------------------------
# time grid


@pytest.mark.parametrize(
    "ts,exc,match",
    [
        ([0.0], ShapeError, r"ts must be a 1-D array of at least 2 times, got shape \(1,\)"),
        ([], ShapeError, r"ts must be a 1-D array of at least 2 times, got shape \(0,\)"),
        ([[0.0, 1.0]], ShapeError, r"ts must be a 1-D array of at least 2 times, got shape \(1, 2\)"),
        ([0.0, 0.1, 0.1, 0.3], InputValueError, r"ts must be strictly increasing; ts\[2\] = 0\.1 <= ts\[1\] = 0\.1"),
        ([0.0, 0.2, 0.1], InputValueError, r"ts must be strictly increasing; ts\[2\] = 0\.1 <= ts\[1\] = 0\.2"),
        ([0.0, np.nan], InputValueError, r"ts contains 1 NaN/inf value"),
        (["a", "b"], ShapeError, r"ts must be an array of real numbers"),
    ],
)
def test_check_time_grid_rejects(ts, exc, match):
    with pytest.raises(exc, match=match):
        check_time_grid(ts)


def test_check_time_grid_accepts_and_converts():
    ts = check_time_grid([0, 1, 3])
    assert ts.dtype == jnp.float64
    np.testing.assert_array_equal(np.asarray(ts), [0.0, 1.0, 3.0])
    # tracers are not inspected for monotonicity (no concretisation inside jit)
    out = jax.jit(lambda t: check_time_grid(t) * 2)(jnp.array([0.0, 1.0]))
    np.testing.assert_array_equal(np.asarray(out), [0.0, 2.0])


# --------------------------------------------------------------------------------------------
# AffineLaw


def make_law(rng, T=5, m=2, n=4):
    ts = np.linspace(0.0, 0.5, T + 1)
    return AffineLaw(ts, rng.normal(size=(T + 1, m, n)), rng.normal(size=(T + 1, m)))


def test_affine_law_sizes_and_control(rng):
    law = make_law(rng)
    assert (law.num_intervals, law.control_dim, law.state_dim) == (5, 2, 4)
    assert law.K.dtype == law.v.dtype == law.ts.dtype == jnp.float64
    np.testing.assert_allclose(np.asarray(law.dts), 0.1, rtol=1e-12)
    x = rng.normal(size=4)
    for k in range(6):
        np.testing.assert_allclose(
            np.asarray(law.control(k, jnp.asarray(x))), np.asarray(law.K[k]) @ x + np.asarray(law.v[k]), rtol=1e-14
        )
    xs = rng.normal(size=(3, 7, 4))
    u = np.asarray(law.control(2, jnp.asarray(xs)))
    assert u.shape == (3, 7, 2)
    np.testing.assert_allclose(u, xs @ np.asarray(law.K[2]).T + np.asarray(law.v[2]), rtol=1e-13)
    assert repr(law) == "AffineLaw(T=5, m=2, n=4)"


def test_affine_law_index_at(rng):
    law = make_law(rng)  # grid 0, 0.1, ..., 0.5
    idx = [int(law.index_at(t)) for t in (-1.0, 0.0, 0.05, 0.1, 0.15, 0.4999, 0.5, 7.0)]
    assert idx == [0, 0, 0, 1, 1, 4, 4, 4]


def test_affine_law_derivative_properties(rng):
    law = make_law(rng)
    np.testing.assert_array_equal(np.asarray(law.K_dot), np.asarray(time_derivative(law.K, law.ts)))
    np.testing.assert_array_equal(np.asarray(law.v_dot), np.asarray(time_derivative(law.v, law.ts)))
    np.testing.assert_array_equal(np.asarray(law.K_ddot), np.asarray(time_derivative(law.K_dot, law.ts)))
    np.testing.assert_array_equal(np.asarray(law.v_ddot), np.asarray(time_derivative(law.v_dot, law.ts)))
    # a law linear in time has constant derivatives and zero second derivatives
    ts = np.linspace(0, 1, 6)
    K0, K1 = rng.normal(size=(2, 3)), rng.normal(size=(2, 3))
    lin = AffineLaw(ts, K0 + ts[:, None, None] * K1, np.outer(ts, [1.0, -2.0]))
    np.testing.assert_allclose(np.asarray(lin.K_dot), np.broadcast_to(K1, (6, 2, 3)), atol=1e-12)
    np.testing.assert_allclose(np.asarray(lin.v_dot), np.broadcast_to([1.0, -2.0], (6, 2)), atol=1e-12)
    np.testing.assert_allclose(np.asarray(lin.K_ddot), 0.0, atol=1e-10)


def test_affine_law_constant_replace_to_numpy(rng):
    ts = np.linspace(0.0, 1.0, 4)
    K, v = rng.normal(size=(2, 4)), rng.normal(size=2)
    law = AffineLaw.constant(ts, K, v)
    assert law.K.shape == (4, 2, 4) and law.v.shape == (4, 2)
    np.testing.assert_array_equal(np.asarray(law.K), np.broadcast_to(K, (4, 2, 4)))
    np.testing.assert_array_equal(np.asarray(law.K_dot), 0.0)
    new = law.replace(v=np.zeros((4, 2)))
    np.testing.assert_array_equal(np.asarray(new.v), 0.0)
    np.testing.assert_array_equal(np.asarray(new.K), np.asarray(law.K))
    np.testing.assert_array_equal(np.asarray(law.v), np.broadcast_to(v, (4, 2)))  # original untouched
    d = law.to_numpy()
    assert set(d) == {"t", "K", "v"} and all(isinstance(a, np.ndarray) for a in d.values())
    np.testing.assert_array_equal(d["t"], ts)
    with pytest.raises(AttributeError, match=r"AffineLaw is immutable; use \.replace"):
        law.K = law.K
    with pytest.raises(TypeError, match=r"AffineLaw has fields ts, K, v; got unknown \['w'\]"):
        law.replace(w=1.0)
    with pytest.raises(ShapeError, match=r"v must have shape \(4, 2\), got shape \(4, 3\)"):
        law.replace(v=np.zeros((4, 3)))


@pytest.mark.parametrize(
    "K_shape,v_shape,match",
    [
        ((6, 2), (6, 2), r"K must have shape \[T\+1, m, n\] = \(6, m, n\), got shape \(6, 2\)"),
        ((6, 2, 4, 1), (6, 2), r"K must have shape \[T\+1, m, n\] = \(6, m, n\), got shape \(6, 2, 4, 1\)"),
        ((5, 2, 4), (6, 2), r"K must have shape \(6, \*, \*\), got shape \(5, 2, 4\)"),
        ((6, 2, 4), (5, 2), r"v must have shape \(6, 2\), got shape \(5, 2\)"),
        ((6, 2, 4), (6, 3), r"v must have shape \(6, 2\), got shape \(6, 3\)"),
        ((6, 2, 4), (6,), r"v must have shape \(6, 2\), got shape \(6,\)"),
    ],
)
def test_affine_law_bad_shapes(K_shape, v_shape, match):
    ts = np.linspace(0, 1, 6)
    with pytest.raises(ShapeError, match=match):
        AffineLaw(ts, np.zeros(K_shape), np.zeros(v_shape))


def test_affine_law_bad_values_and_grid():
    ts = np.linspace(0, 1, 3)
    K, v = np.zeros((3, 1, 2)), np.zeros((3, 1))
    K_nan = K.copy()
    K_nan[1, 0, 1] = np.nan
    with pytest.raises(InputValueError, match=r"K contains 1 NaN/inf value\(s\); every entry must be finite"):
        AffineLaw(ts, K_nan, v)
    with pytest.raises(InputValueError, match=r"v contains 3 NaN/inf value"):
        AffineLaw(ts, K, np.full((3, 1), np.inf))
    with pytest.raises(InputValueError, match=r"ts must be strictly increasing; ts\[1\] = 0\.0 <= ts\[0\] = 0\.0"):
        AffineLaw([0.0, 0.0, 1.0], K, v)
    with pytest.raises(ShapeError, match=r"ts must be a 1-D array of at least 2 times, got shape \(1,\)"):
        AffineLaw([0.0], K[:1], v[:1])
    with pytest.raises(ShapeError, match=r"constant law needs K \[m, n\] and v \[m\], got \(1, 2\) and \(2,\)"):
        AffineLaw.constant(ts, np.zeros((1, 2)), np.zeros(2))
    with pytest.raises(ShapeError, match=r"constant law needs K \[m, n\] and v \[m\], got \(3, 1, 2\)"):
        AffineLaw.constant(ts, K, np.zeros(1))
    with pytest.raises(ShapeError, match=r"K must be an array of real numbers, got dtype complex128"):
        AffineLaw(ts, K + 0j, v)


def test_affine_law_is_a_pytree(rng):
    law = make_law(rng)
    leaves, treedef = jax.tree_util.tree_flatten(law)
    assert len(leaves) == 3
    assert [leaf.shape for leaf in leaves] == [(6,), (6, 2, 4), (6, 2)]
    back = jax.tree_util.tree_unflatten(treedef, leaves)
    assert isinstance(back, AffineLaw)
    for a, b in zip(jax.tree_util.tree_leaves(back), leaves):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    doubled = jax.tree_util.tree_map(lambda a: 2 * a, law)
    np.testing.assert_array_equal(np.asarray(doubled.K), 2 * np.asarray(law.K))
    # passes through jit as an argument and can be built from tracers inside jit
    f = jax.jit(lambda L, x: L.control(3, x))
    x = jnp.asarray(rng.normal(size=4))
    np.testing.assert_allclose(np.asarray(f(law, x)), np.asarray(law.control(3, x)), rtol=1e-14)
    g = jax.jit(lambda K, v: AffineLaw(law.ts, K, v).v_dot)
    np.testing.assert_allclose(np.asarray(g(law.K, law.v)), np.asarray(law.v_dot), rtol=1e-14)
    # grad with respect to the law
    grads = jax.grad(lambda L: jnp.sum(L.control(1, x)))(law)
    assert isinstance(grads, AffineLaw)
    np.testing.assert_allclose(np.asarray(grads.v[1]), 1.0)
    np.testing.assert_allclose(np.asarray(grads.K[1]), np.broadcast_to(np.asarray(x), (2, 4)))
    np.testing.assert_array_equal(np.asarray(grads.K[0]), 0.0)

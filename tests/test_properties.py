"""Property tests (hypothesis, derandomized in conftest): kernels, grid indexing, law evaluation."""

import jax.numpy as jnp
import numpy as np
from hypothesis import given
from hypothesis import strategies as st

import minattention as ma
from minattention.density import StateGrid, get_kernel

finite = st.floats(-3.0, 3.0, allow_nan=False, allow_infinity=False)
# Cells are half-open [lower, upper): the upper face of the box is outside.
inside_box = st.floats(-3.0, 3.0, exclude_max=True, allow_nan=False, allow_infinity=False)


@given(st.sampled_from(["cosine", "peskin4"]), st.floats(0.0, 1.0, exclude_max=True),
       st.integers(1, 6))
def test_kernel_has_unit_mass_on_every_shifted_grid(name, offset, half_width):
    kernel = get_kernel(name, None if name == "peskin4" else float(half_width))
    shifts = np.arange(-10, 11) + offset
    mass = float(np.sum(np.asarray(kernel.pdf(jnp.asarray(shifts)))))
    assert abs(mass - 1.0) < 1e-12


@given(st.lists(st.tuples(inside_box, inside_box, inside_box), min_size=1, max_size=20), st.integers(2, 9))
def test_grid_index_round_trip_and_cell_contains_point(points, cells):
    grid = StateGrid([-3.0, -3.0, -3.0], [3.0, 3.0, 3.0], [cells, cells + 1, cells + 2])
    xs = jnp.asarray(points)
    index, inside = grid.cell_index(xs)
    assert bool(jnp.all(inside))
    lin, _ = grid.linear_index(xs)
    np.testing.assert_array_equal(np.asarray(grid.linear_to_index(lin)), np.asarray(index))
    centres = np.asarray(grid.cell_center(index))
    assert np.all(np.abs(centres - np.asarray(xs)) <= np.asarray(grid.spacing) / 2 + 1e-12)


@given(st.integers(1, 3), st.integers(1, 4), st.integers(2, 8), st.integers(0, 2**31 - 1))
def test_law_control_is_affine_in_state(m, n, T, seed):
    rng = np.random.default_rng(seed)
    ts = np.cumsum(rng.uniform(0.01, 0.2, size=T + 1))
    law = ma.AffineLaw(ts, rng.normal(size=(T + 1, m, n)), rng.normal(size=(T + 1, m)))
    x, y = rng.normal(size=n), rng.normal(size=n)
    a = float(rng.normal())
    k = int(rng.integers(0, T + 1))
    lhs = law.control(k, a * x + (1 - a) * y)
    rhs = a * law.control(k, x) + (1 - a) * law.control(k, y)
    np.testing.assert_allclose(lhs, rhs, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(law.control(k, np.zeros(n)), law.v[k], atol=0)
    # index_at finds the interval holding t
    t = float(rng.uniform(ts[0], ts[-1]))
    j = int(law.index_at(t))
    assert ts[j] <= t < ts[j + 1] or (j == T - 1 and t <= ts[-1])

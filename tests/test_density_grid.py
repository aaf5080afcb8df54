"""StateGrid: indexing, centres, outside states, validation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import minattention  # noqa: F401  (float64)
from minattention.density import OUTSIDE, StateGrid
from minattention.paper import paper_arm_grid


def test_paper_arm_grid_geometry():
    g = paper_arm_grid()
    np.testing.assert_allclose(g.spacing, [10 / 256, 10 / 256, 600 / 256, 600 / 256])
    assert g.num_cells == 256**4
    assert g.cell_volume == pytest.approx((10 / 256) ** 2 * (600 / 256) ** 2, rel=1e-14)
    assert g.strides.tolist() == [256**3, 256**2, 256, 1]
    # The largest linear index fits in int64.
    assert g.index_to_linear(np.array([255, 255, 255, 255])) == 256**4 - 1


def test_cell_index_and_centres_roundtrip():
    g = StateGrid([-1.0, 0.0], [1.0, 3.0], [4, 6])
    rng = np.random.default_rng(0)
    x = rng.uniform([-1, 0], [1, 3], size=(500, 2))
    idx, inside = g.cell_index(x)
    assert inside.all()
    centre = g.cell_center(idx)
    # Each state lies within half a cell of its cell's centre.
    assert np.all(np.abs(x - centre) <= 0.5 * g.spacing + 1e-12)
    lin, _ = g.linear_index(x)
    np.testing.assert_array_equal(lin, np.ravel_multi_index(tuple(idx.T), (4, 6)))
    np.testing.assert_array_equal(g.linear_to_index(lin), idx)
    np.testing.assert_allclose(g.centers(1), 0.25 + 0.5 * np.arange(6))
    np.testing.assert_allclose(g.edges(0), [-1.0, -0.5, 0.0, 0.5, 1.0])


def test_outside_states_are_flagged_not_clipped():
    g = StateGrid([0.0, 0.0], [1.0, 1.0], [10, 10])
    x = np.array([[0.05, 0.05], [1.0, 0.5], [-0.01, 0.5], [0.5, 7.3], [np.nan, 0.5], [0.999, 0.0]])
    idx, inside = g.cell_index(x)
    assert inside.tolist() == [True, False, False, False, False, True]
    # Unclipped indices for outside states: upper edge -> 10, below -> -1, far -> 73.
    assert idx[1, 0] == 10 and idx[2, 0] == -1 and idx[3, 1] == 73
    lin, _ = g.linear_index(x)
    assert lin.tolist()[1:5] == [OUTSIDE] * 4
    assert lin[5] == 90


def test_cell_index_is_jittable():
    g = StateGrid([0.0, 0.0], [1.0, 1.0], [10, 10])
    f = jax.jit(lambda x: g.linear_index(x))
    lin, inside = f(jnp.array([[0.55, 0.15], [2.0, 0.1]]))
    assert lin.tolist() == [51, OUTSIDE] and inside.tolist() == [True, False]


@pytest.mark.parametrize(
    "lower, upper, cells, match",
    [
        ([0.0, 1.0], [1.0, 1.0], [2, 2], r"empty or inverted in dimension 1: lower\[1\] = 1.0 >= upper\[1\] = 1.0"),
        ([0.0], [-1.0], [2], r"empty or inverted in dimension 0"),
        ([0.0, 0.0], [1.0, 1.0], [4, 0], r"cells must be >= 1 in every dimension, got cells\[1\] = 0"),
        ([0.0, 0.0], [1.0, 1.0], [4, 2.5], r"cells must be whole numbers, got \[4.0, 2.5\]"),
        ([0.0, 0.0], [1.0, 1.0, 1.0], [4, 4], r"upper must have shape \(2,\)"),
        ([0.0, 0.0], [1.0, 1.0], [4, 4, 4], r"cells must be an integer or an array of shape \(2,\)"),
        ([[0.0]], [[1.0]], [1], r"lower must be a 1-D array"),
        ([0.0] * 4, [1.0] * 4, [2**16] * 4, r"more than the 2\*\*62"),
        ([0.0, np.nan], [1.0, 1.0], [2, 2], r"NaN/inf"),
    ],
)
def test_grid_validation(lower, upper, cells, match):
    with pytest.raises(ValueError, match=match):
        StateGrid(lower, upper, cells)


def test_indexing_errors():
    g = StateGrid([0.0, 0.0], [1.0, 1.0], [10, 20])
    with pytest.raises(ValueError, match=r"cell index 20 is out of range \[0, 20\) in dimension 1"):
        g.cell_center([3, 20])
    with pytest.raises(ValueError, match=r"cell index -1 is out of range \[0, 10\) in dimension 0"):
        g.index_to_linear(np.array([[-1, 0]]))
    with pytest.raises(ValueError, match=r"linear cell index 200 is out of range \[0, 200\)"):
        g.linear_to_index(200)
    with pytest.raises(ValueError, match=r"cell indices must be integers, got dtype float64"):
        g.cell_center([1.0, 2.0])
    with pytest.raises(ValueError, match=r"x must have shape \[\.\.\., 2\] \(states of this grid\), got shape \(5, 3\)"):
        g.cell_index(np.zeros((5, 3)))
    with pytest.raises(ValueError, match=r"dim must be an integer in \[0, 2\), got 2"):
        g.centers(2)

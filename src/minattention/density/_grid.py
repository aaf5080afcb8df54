"""A uniform rectangular grid over a box of the state space.

Shapes: ``n`` states; a grid has ``cells [n]`` cells per dimension over the box
``[lower, upper]`` (both ``[n]``, in state units: rad, rad/s for the arm). States are passed as
``x [..., n]``, integer cell indices as ``index [..., n]``, linear (row-major) indices as
``[...]`` int64.

Cell ``i`` of dimension ``d`` is the half-open interval
``[lower_d + i h_d, lower_d + (i + 1) h_d)`` with spacing ``h_d = (upper_d − lower_d) / cells_d``
(up to floating-point rounding at the edges). A state is *inside* when every coordinate lies in
``[lower, upper)``; states outside the box (and non-finite states) are never wrapped or clipped:
every indexing function returns an ``inside`` mask next to the index.

Linear indices are int64; a grid may have at most 2⁶² cells (the paper's arm grid
``[−5, 5]² × [−300, 300]²`` with 256 cells per dimension has 256⁴ ≈ 4.3·10⁹).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .._checks import as_float_array
from ..errors import InputValueError, ShapeError

__all__ = ["StateGrid", "OUTSIDE"]

#: Linear index given to states outside the box (and to non-finite states).
OUTSIDE = -1

_MAX_CELLS = 2**62


def _xp(x):
    return jnp if isinstance(x, jax.Array) else np


class StateGrid:
    """Uniform grid of ``cells [n]`` cells over the box ``[lower, upper]`` (see module docstring).

    Args:
        lower: lower corner [n] (state units).
        upper: upper corner [n], ``upper > lower`` in every dimension.
        cells: number of cells per dimension [n] (integers >= 1). A scalar is broadcast.

    Raises:
        ShapeError: ``lower``/``upper``/``cells`` are not 1-D of one length n >= 1.
        InputValueError: an empty or inverted box, non-integer or < 1 cells, more than 2⁶² cells.

    Attributes (NumPy, read-only): ``lower``, ``upper`` [n] float64, ``cells`` [n] int64,
    ``spacing`` [n], ``cell_volume`` (float, product of the spacings), ``num_cells`` (int),
    ``strides`` [n] int64 (row-major: the last dimension varies fastest), ``state_dim``.
    """

    def __init__(self, lower: Any, upper: Any, cells: Any) -> None:
        lower = np.asarray(as_float_array(lower, "lower"), dtype=float)
        upper = np.asarray(as_float_array(upper, "upper"), dtype=float)
        if lower.ndim != 1 or lower.shape[0] < 1:
            raise ShapeError(f"lower must be a 1-D array [n] with n >= 1, got shape {lower.shape}")
        n = lower.shape[0]
        if upper.shape != (n,):
            raise ShapeError(f"upper must have shape ({n},) like lower, got shape {upper.shape}")
        cells_arr = np.asarray(cells)
        if cells_arr.ndim == 0:
            cells_arr = np.full((n,), cells_arr)
        if cells_arr.shape != (n,):
            raise ShapeError(f"cells must be an integer or an array of shape ({n},), got shape {cells_arr.shape}")
        if cells_arr.dtype == bool or not (
            np.issubdtype(cells_arr.dtype, np.integer)
            or (np.issubdtype(cells_arr.dtype, np.floating) and np.all(cells_arr == np.round(cells_arr)))
        ):
            raise InputValueError(f"cells must be whole numbers, got {cells_arr.tolist()!r}")
        cells_arr = cells_arr.astype(np.int64)
        if np.any(cells_arr < 1):
            d = int(np.argmax(cells_arr < 1))
            raise InputValueError(
                f"cells must be >= 1 in every dimension, got cells[{d}] = {int(cells_arr[d])}"
            )
        bad = upper <= lower
        if np.any(bad):
            d = int(np.argmax(bad))
            raise InputValueError(
                f"the box is empty or inverted in dimension {d}: lower[{d}] = {float(lower[d])!r} >= "
                f"upper[{d}] = {float(upper[d])!r}; pass lower < upper"
            )
        total = 1
        for c in cells_arr.tolist():
            total *= int(c)
        if total > _MAX_CELLS:
            raise InputValueError(
                f"the grid has {total} cells, more than the 2**62 an int64 linear index can address; "
                "use fewer cells"
            )
        self._lower = lower
        self._upper = upper
        self._cells = cells_arr
        self._spacing = (upper - lower) / cells_arr
        # Row-major strides: the last dimension varies fastest (like np.ravel_multi_index).
        strides = np.ones(n, dtype=np.int64)
        for d in range(n - 2, -1, -1):
            strides[d] = strides[d + 1] * cells_arr[d + 1]
        self._strides = strides
        self._num_cells = total
        for arr in (self._lower, self._upper, self._cells, self._spacing, self._strides):
            arr.setflags(write=False)

    # -- properties
    @property
    def state_dim(self) -> int:
        return int(self._lower.shape[0])

    @property
    def lower(self) -> np.ndarray:
        return self._lower

    @property
    def upper(self) -> np.ndarray:
        return self._upper

    @property
    def cells(self) -> np.ndarray:
        return self._cells

    @property
    def spacing(self) -> np.ndarray:
        """Cell widths ``h = (upper − lower) / cells`` [n]."""
        return self._spacing

    @property
    def cell_volume(self) -> float:
        """``Π h_d`` (product of the state units)."""
        return float(np.prod(self._spacing))

    @property
    def num_cells(self) -> int:
        return self._num_cells

    @property
    def strides(self) -> np.ndarray:
        return self._strides

    def __repr__(self) -> str:
        return (
            f"StateGrid(lower={self._lower.tolist()}, upper={self._upper.tolist()}, "
            f"cells={self._cells.tolist()})"
        )

    def __eq__(self, other: object) -> bool:
        return (
            isinstance(other, StateGrid)
            and np.array_equal(self._lower, other._lower)
            and np.array_equal(self._upper, other._upper)
            and np.array_equal(self._cells, other._cells)
        )

    def __hash__(self) -> int:
        return hash((self._lower.tobytes(), self._upper.tobytes(), self._cells.tobytes()))

    # -- checks
    def _check_states(self, x: Any, name: str = "x"):
        if not isinstance(x, jax.Array):
            x = np.asarray(x, dtype=float)
        if x.ndim < 1 or x.shape[-1] != self.state_dim:
            raise ShapeError(
                f"{name} must have shape [..., {self.state_dim}] (states of this grid), got shape {tuple(x.shape)}"
            )
        return x

    def _check_index(self, index: Any):
        index = np.asarray(index)
        if index.dtype == bool or not np.issubdtype(index.dtype, np.integer):
            raise InputValueError(f"cell indices must be integers, got dtype {index.dtype}")
        if index.ndim < 1 or index.shape[-1] != self.state_dim:
            raise ShapeError(
                f"cell index must have shape [..., {self.state_dim}], got shape {index.shape}"
            )
        out = (index < 0) | (index >= self._cells)
        if np.any(out):
            pos = np.argwhere(out)[0]
            d = int(pos[-1])
            raise InputValueError(
                f"cell index {int(index[tuple(pos)])} is out of range [0, {int(self._cells[d])}) in "
                f"dimension {d}; states outside the box have no cell (see cell_index's inside mask)"
            )
        return index.astype(np.int64)

    # -- indexing
    def contains(self, x: Any):
        """``inside [...]`` bool: ``lower <= x < upper`` in every coordinate (NaN: False)."""
        return self.cell_index(x)[1]

    def cell_index(self, x: Any):
        """Integer cell index of states ``x [..., n]``.

        Returns:
            tuple: ``(index [..., n] int64, inside [...] bool)``. For states outside the box the index
            is the *unclipped* floor index (so at least one entry lies outside ``0..cells−1``);
            non-finite coordinates give ``−2⁶²``. Works on NumPy (host) and JAX arrays (jit-able).
        """
        x = self._check_states(x)
        xp = _xp(x)
        f = xp.floor((x - self._lower) / self._spacing)
        finite = xp.isfinite(f)
        # Inside is decided on the coordinates (cells are half-open [lower, upper)); a state just
        # below the upper face can round to index == cells, which belongs to the last cell.
        ok = finite & (x >= self._lower) & (x < self._upper)
        f = xp.where(ok, xp.clip(f, 0, self._cells - 1), f)
        inside = xp.all(ok, axis=-1)
        # Clamp only the representation (to stay inside int64), never the reported inside mask.
        f = xp.where(finite, xp.clip(f, -float(_MAX_CELLS), float(_MAX_CELLS)), -float(_MAX_CELLS))
        return f.astype(xp.int64), inside

    def linear_index(self, x: Any):
        """Row-major linear cell index of states ``x [..., n]``.

        Returns:
            tuple: ``(linear [...] int64, inside [...] bool)``; ``linear`` is :data:`OUTSIDE` (−1) for
            states outside the box.
        """
        index, inside = self.cell_index(x)
        xp = _xp(index)
        lin = xp.sum(xp.where(inside[..., None], index, 0) * self._strides, axis=-1)
        return xp.where(inside, lin, OUTSIDE), inside

    def index_to_linear(self, index: Any) -> np.ndarray:
        """Linear indices ``[...]`` of integer cell indices ``index [..., n]`` (range-checked)."""
        index = self._check_index(index)
        return np.sum(index * self._strides, axis=-1)

    def linear_to_index(self, linear: Any) -> np.ndarray:
        """Integer cell indices ``[..., n]`` of linear indices ``linear [...]`` (range-checked)."""
        linear = np.asarray(linear)
        if linear.dtype == bool or not np.issubdtype(linear.dtype, np.integer):
            raise InputValueError(f"linear cell indices must be integers, got dtype {linear.dtype}")
        bad = (linear < 0) | (linear >= self._num_cells)
        if np.any(bad):
            val = int(linear[np.unravel_index(int(np.argmax(bad)), linear.shape)] if linear.ndim else linear)
            raise InputValueError(
                f"linear cell index {val} is out of range [0, {self._num_cells}) for {self!r}"
            )
        linear = linear.astype(np.int64)
        return (linear[..., None] // self._strides) % self._cells

    def cell_center(self, index: Any) -> np.ndarray:
        """Centres ``[..., n]`` of the cells with integer indices ``index [..., n]`` (range-checked)."""
        index = self._check_index(index)
        return self._lower + (index + 0.5) * self._spacing

    def linear_center(self, linear: Any) -> np.ndarray:
        """Centres ``[..., n]`` of the cells with linear indices ``linear [...]``."""
        return self.cell_center(self.linear_to_index(linear))

    def centers(self, dim: int) -> np.ndarray:
        """The ``cells[dim]`` cell centres of dimension ``dim`` [cells[dim]]."""
        d = self._check_dim(dim)
        return self._lower[d] + (np.arange(self._cells[d]) + 0.5) * self._spacing[d]

    def edges(self, dim: int) -> np.ndarray:
        """The ``cells[dim] + 1`` cell edges of dimension ``dim``."""
        d = self._check_dim(dim)
        return self._lower[d] + np.arange(self._cells[d] + 1) * self._spacing[d]

    def _check_dim(self, dim: Any) -> int:
        if isinstance(dim, bool) or not isinstance(dim, (int, np.integer)) or not 0 <= dim < self.state_dim:
            raise InputValueError(f"dim must be an integer in [0, {self.state_dim}), got {dim!r}")
        return int(dim)

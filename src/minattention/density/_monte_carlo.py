"""Monte Carlo (particle counting) solution of the Liouville equation: the paper's Algorithm 2.

Shapes: N particles, T intervals (T+1 grid times ``t_k``), n states; trajectories are
``states [N, T+1, n]`` on a :class:`~minattention.density.StateGrid`.

Algorithm 2 draws ``trackmax = N`` initial states from ρ0 (rejection sampling), rolls each one
out under ``u = Kx + v`` and increments ``N_pass(x_i, t_i)`` when the trajectory passes through
the cell centred at ``x_i`` at time ``t_i``. Here:

* "passes through" is read at the grid times: each trajectory's state *at each grid time*
  ``t_k`` is counted once in the cell that holds it (so every particle inside the box adds
  exactly 1 to each time slice, and mass is conserved);
* the printed ``ρ = N_pass / trackmax`` is a probability per cell; the density is
  ``ρ(x_i, t_k) = N_pass(i, k) / (N · |cell|)`` (docs/paper-errata-and-choices.md#algorithm2-density), piecewise
  constant on the cells, an unbiased estimate of the cell average of ρ with standard error
  ``√(p(1 − p)/N) / |cell|`` (p the cell's probability);
* particles outside the box are not wrapped or clipped: they are counted per time in
  ``outside [T+1]`` and carry no density;
* storage is **sparse**: per time, the sorted unique int64 linear indices of the occupied
  cells and their counts (CSR-like ``offsets [T+2]``, ``cells [nnz]``, ``counts [nnz]``), so the
  memory is ``O(N (T+1))`` at most, whatever the grid (256⁴ cells for the arm). No dense grid
  array is ever allocated (only :meth:`MonteCarloDensity.marginal` / ``to_dense`` allocate, and
  they refuse more than ``max_cells``).

Counting runs on the host (NumPy sorting); it is not differentiable (counts are piecewise
constant in the law). For gradients use the characteristic densities.
"""

from __future__ import annotations

import inspect
from typing import Any

import jax
import numpy as np

from .._checks import check_positive
from ..errors import InputValueError, ShapeError
from ..law import AffineLaw
from ..simulate import rollout
from ._grid import StateGrid
from ._initial import InitialDensity

__all__ = ["MonteCarloDensity", "count_particles", "monte_carlo_density"]


class MonteCarloDensity:
    """Sparse particle counts ``N_pass(cell, t_k)`` on a grid, and the density they estimate.

    Built by :func:`count_particles` or :func:`monte_carlo_density`; not meant to be
    constructed by hand.

    Attributes:
        grid: the :class:`StateGrid`.
        num_particles: N (including those outside the box).
        num_times: T+1.
        offsets: [T+2] int64; time ``k``'s cells are ``cells[offsets[k]:offsets[k+1]]``.
        cells: [nnz] int64 linear cell indices, sorted within each time.
        counts: [nnz] int64 particles per occupied cell (>= 1).
        outside: [T+1] int64 particles outside the box at each time.
        ts: [T+1] grid times (s) or ``None``.
    """

    def __init__(self, grid, num_particles, offsets, cells, counts, outside, ts=None):
        self.grid = grid
        self.num_particles = int(num_particles)
        self.offsets = np.asarray(offsets, dtype=np.int64)
        self.cells = np.asarray(cells, dtype=np.int64)
        self.counts = np.asarray(counts, dtype=np.int64)
        self.outside = np.asarray(outside, dtype=np.int64)
        self.ts = None if ts is None else np.asarray(ts, dtype=float)

    def __repr__(self) -> str:
        return (
            f"MonteCarloDensity(N={self.num_particles}, times={self.num_times}, "
            f"occupied cells={self.cells.size}, outside={self.outside.tolist()}, grid={self.grid!r})"
        )

    @property
    def num_times(self) -> int:
        return int(self.outside.shape[0])

    @property
    def nbytes(self) -> int:
        """Bytes held by the sparse arrays."""
        return int(self.offsets.nbytes + self.cells.nbytes + self.counts.nbytes + self.outside.nbytes)

    def _k(self, k: Any) -> int:
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)):
            raise InputValueError(f"time index k must be an integer, got {k!r}")
        T1 = self.num_times
        if not -T1 <= k < T1:
            raise InputValueError(
                f"time index k = {k} is out of range for {T1} grid times (valid: {-T1} .. {T1 - 1})"
            )
        return int(k) % T1

    # -- per-time access
    def occupied(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """``(cells [m_k], counts [m_k])`` of the occupied cells at grid time ``k``."""
        k = self._k(k)
        sl = slice(self.offsets[k], self.offsets[k + 1])
        return self.cells[sl], self.counts[sl]

    def cell_densities(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """``(cells [m_k], ρ [m_k])``: ``ρ = N_pass / (N · |cell|)`` on the occupied cells."""
        cells, counts = self.occupied(k)
        return cells, counts / (self.num_particles * self.grid.cell_volume)

    def count(self, x: Any, k: int) -> np.ndarray:
        """``N_pass`` [...] of the cells holding states ``x [..., n]`` at grid time ``k``
        (0 for unoccupied cells and for states outside the box)."""
        cells, counts = self.occupied(k)
        lin, inside = self.grid.linear_index(np.asarray(x, dtype=float))
        if cells.size == 0:
            return np.zeros(lin.shape, dtype=np.int64)
        pos = np.searchsorted(cells, lin)
        pos_c = np.minimum(pos, cells.size - 1)
        found = inside & (cells[pos_c] == lin)
        return np.where(found, counts[pos_c], 0)

    def probability(self, x: Any, k: int) -> np.ndarray:
        """Probability ``N_pass / N`` [...] of the cell holding each state ``x [..., n]``."""
        return self.count(x, k) / self.num_particles

    def density(self, x: Any, k: int) -> np.ndarray:
        """ρ(x, t_k) [...] = ``N_pass / (N |cell|)`` of the cell holding each ``x [..., n]``
        (0 outside the box and in unoccupied cells)."""
        return self.count(x, k) / (self.num_particles * self.grid.cell_volume)

    def density_at_particles(self, states: Any) -> np.ndarray:
        """ρ at each trajectory's state at each grid time: ``states [M, T+1, n] -> [M, T+1]``."""
        states = np.asarray(states, dtype=float)
        if states.ndim != 3 or states.shape[1] != self.num_times or states.shape[2] != self.grid.state_dim:
            raise ShapeError(
                f"states must have shape [M, {self.num_times}, {self.grid.state_dim}], got shape {states.shape}"
            )
        return np.stack([self.density(states[:, k], k) for k in range(self.num_times)], axis=1)

    # -- totals
    def mass_inside(self) -> np.ndarray:
        """``Σ_cells ρ |cell| = (N − outside) / N`` [T+1]: the probability mass inside the box."""
        inside = np.array(
            [self.counts[self.offsets[k] : self.offsets[k + 1]].sum() for k in range(self.num_times)]
        )
        return inside / self.num_particles

    def outside_fraction(self) -> np.ndarray:
        """Fraction of the particles outside the box at each grid time [T+1]."""
        return self.outside / self.num_particles

    # -- dense views of small pieces
    def marginal(self, k: int, dims: Any, *, max_cells: int = 10**8) -> np.ndarray:
        """Marginal density over the dimensions ``dims`` at time ``k`` as a dense array of shape
        ``cells[dims]`` (units: 1 / Π h_dims). Refuses more than ``max_cells`` cells."""
        dims = [self.grid._check_dim(d) for d in np.atleast_1d(dims).tolist()]
        if len(set(dims)) != len(dims):
            raise InputValueError(f"dims must be distinct, got {dims}")
        shape = tuple(int(self.grid.cells[d]) for d in dims)
        size = int(np.prod(shape, dtype=object))
        if size > max_cells:
            raise InputValueError(
                f"the marginal over dims {dims} has {size} cells > max_cells = {max_cells}; "
                "pick fewer dimensions or raise max_cells"
            )
        cells, counts = self.occupied(k)
        out = np.zeros(size, dtype=float)
        if cells.size:
            idx = self.grid.linear_to_index(cells)[:, dims]
            flat = np.ravel_multi_index(tuple(idx.T), shape)
            np.add.at(out, flat, counts)
        h = float(np.prod(self.grid.spacing[dims]))
        return out.reshape(shape) / (self.num_particles * h)

    def to_dense(self, k: int, *, max_cells: int = 10**7) -> np.ndarray:
        """ρ(·, t_k) on every cell as an array of shape ``grid.cells`` (small grids only)."""
        return self.marginal(k, list(range(self.grid.state_dim)), max_cells=max_cells)

    # -- combining chunks
    def merge(self, *others: "MonteCarloDensity") -> "MonteCarloDensity":
        """Counts of this and ``others`` pooled (particles simulated in chunks)."""
        parts = (self,) + others
        for o in others:
            if not isinstance(o, MonteCarloDensity):
                raise TypeError(f"can only merge MonteCarloDensity objects, got {type(o).__name__}")
            if o.grid != self.grid or o.num_times != self.num_times:
                raise InputValueError(
                    f"cannot merge counts on different grids/time grids: {self.grid!r} with "
                    f"{self.num_times} times vs {o.grid!r} with {o.num_times} times"
                )
        cells_k, counts_k = [], []
        for k in range(self.num_times):
            c = np.concatenate([p.occupied(k)[0] for p in parts])
            w = np.concatenate([p.occupied(k)[1] for p in parts])
            u, inv = np.unique(c, return_inverse=True)
            cells_k.append(u)
            counts_k.append(np.bincount(inv, weights=w, minlength=u.size).astype(np.int64))
        return _assemble(
            self.grid,
            sum(p.num_particles for p in parts),
            cells_k,
            counts_k,
            sum(p.outside for p in parts),
            self.ts,
        )


def _assemble(grid, num_particles, cells_k, counts_k, outside, ts):
    sizes = np.array([c.size for c in cells_k], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    cells = np.concatenate(cells_k) if cells_k else np.zeros(0, np.int64)
    counts = np.concatenate(counts_k) if counts_k else np.zeros(0, np.int64)
    return MonteCarloDensity(grid, num_particles, offsets, cells, counts, outside, ts)


def count_particles(states: Any, grid: StateGrid, ts: Any = None) -> MonteCarloDensity:
    """Algorithm 2's counting step: ``N_pass(cell, t_k)`` from trajectories.

    Args:
        states: particle states [N, T+1, n] (e.g. ``rollout(...).states``), or [N, n] for a
            single time.
        grid: the :class:`StateGrid` (its n must match).
        ts: optional grid times [T+1] (s), stored for reference.

    Returns:
        :class:`MonteCarloDensity` (sparse counts; see the module docstring).
    """
    if not isinstance(grid, StateGrid):
        raise TypeError(f"grid must be a StateGrid, got {type(grid).__name__}")
    states = np.asarray(states, dtype=float)
    if states.ndim == 2:
        states = states[:, None, :]
    if states.ndim != 3 or states.shape[2] != grid.state_dim or states.shape[0] < 1:
        raise ShapeError(
            f"states must have shape [N, T+1, {grid.state_dim}] (or [N, {grid.state_dim}]) with N >= 1 "
            f"to match the grid, got shape {states.shape}"
        )
    N, T1, _ = states.shape
    if ts is not None:
        ts = np.asarray(ts, dtype=float)
        if ts.shape != (T1,):
            raise ShapeError(f"ts must have shape ({T1},) to match states, got shape {ts.shape}")
    cells_k, counts_k, outside = [], [], np.zeros(T1, dtype=np.int64)
    # One time slice at a time: O(N) temporary memory, and np.unique sorts the linear indices.
    for k in range(T1):
        lin, inside = grid.linear_index(states[:, k])
        outside[k] = N - int(np.count_nonzero(inside))
        u, c = np.unique(lin[inside], return_counts=True)
        cells_k.append(u.astype(np.int64))
        counts_k.append(c.astype(np.int64))
    return _assemble(grid, N, cells_k, counts_k, outside, ts)


def monte_carlo_density(
    system: Any,
    law: AffineLaw,
    initial_density: InitialDensity,
    grid: StateGrid,
    key: jax.Array,
    num_particles: int,
    *,
    sampler: str | None = None,
    chunk_size: int = 65536,
    substeps: int = 1,
) -> MonteCarloDensity:
    """Algorithm 2 end to end: sample ρ0, roll out under ``law``, count on ``grid``.

    Particles are processed in chunks of ``chunk_size`` (chunk ``c`` uses the key
    ``fold_in(key, c)``), so memory stays at ``O(chunk_size (T+1) n)`` for the trajectories plus
    the sparse counts; the result depends on ``chunk_size`` only through the random streams.

    Args:
        system: as for :func:`minattention.rollout`.
        law: as for :func:`minattention.rollout`.
        initial_density: ρ0 (an :class:`InitialDensity`).
        grid: the :class:`StateGrid`.
        key: ``jax.random`` key.
        num_particles: trackmax = N.
        sampler: ``method`` passed to ``initial_density.sample`` (``"rejection"``, the paper's
            sampler, or ``"exact"``, for densities whose ``sample`` takes a ``method``, such as
            :class:`SmoothedDelta`). ``None`` (default): ``"rejection"`` where ``sample`` takes
            a method (Algorithm 2 as printed, with the fixed acceptance test), else the
            density's own sampler (Gaussian, empirical).
        chunk_size: particles per rollout chunk.
        substeps: RK4 steps per interval.
    """
    num_particles = check_positive(num_particles, "num_particles", integer=True)
    chunk_size = check_positive(chunk_size, "chunk_size", integer=True)
    if not isinstance(initial_density, InitialDensity):
        raise TypeError(f"initial_density must be an InitialDensity, got {type(initial_density).__name__}")
    takes_method = "method" in inspect.signature(initial_density.sample).parameters
    if sampler is None:
        sampler = "rejection" if takes_method else None
    elif not takes_method:
        raise InputValueError(
            f"{type(initial_density).__name__}.sample takes no method, got sampler={sampler!r}; "
            "pass sampler=None"
        )
    parts = []
    done, c = 0, 0
    while done < num_particles:
        m = min(chunk_size, num_particles - done)
        sub = jax.random.fold_in(key, c)
        opts = {} if sampler is None else {"method": sampler}
        x0s = initial_density.sample(sub, m, **opts)
        states = rollout(system, law, x0s, substeps=substeps).states
        part = count_particles(states, grid, np.asarray(law.ts))
        parts.append(part)
        done += m
        c += 1
    # One merge at the end: each time slice is sorted once over all chunks.
    return parts[0].merge(*parts[1:]) if len(parts) > 1 else parts[0]

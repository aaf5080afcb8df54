"""Liouville densities: grids, initial densities, Monte Carlo (Algorithm 2) and characteristics.

Shapes: N particles, T intervals (T+1 grid times), n states. See the private modules:

* :mod:`._grid` — :class:`StateGrid` (cell indices, centres, spacing; the paper's arm grid is :func:`minattention.paper.paper_arm_grid`);
* :mod:`._kernels` — Peskin's 4-point and the cosine smoothed-delta kernels;
* :mod:`._initial` — :class:`InitialDensity` and its implementations, the rejection sampler;
* :mod:`._mixture` — :class:`GaussianMixture` (a multi-modal density, e.g. a target);
* :mod:`._monte_carlo` — sparse particle counts ``N_pass`` and ``ρ = N_pass / (N |cell|)``;
* :mod:`._characteristic` — ``ρ(x_k, t_k) = ρ0(x_0) exp(log_density_change[k])``.
"""

from ._characteristic import CharacteristicDensity, characteristic_density
from ._grid import OUTSIDE, StateGrid
from ._initial import (
    EmpiricalDensity,
    GaussianDensity,
    InitialDensity,
    SmoothedDelta,
    inverse_cdf,
    rejection_sample,
)
from ._mixture import GaussianMixture
from ._kernels import (
    cosine_cdf,
    cosine_grid_first_moment,
    cosine_kernel,
    get_kernel,
    Kernel,
    peskin4_cdf,
    peskin4_kernel,
)
from ._monte_carlo import MonteCarloDensity, count_particles, monte_carlo_density

__all__ = [
    "StateGrid",
    "OUTSIDE",
    "InitialDensity",
    "SmoothedDelta",
    "GaussianDensity",
    "EmpiricalDensity",
    "GaussianMixture",
    "rejection_sample",
    "inverse_cdf",
    "Kernel",
    "get_kernel",
    "peskin4_kernel",
    "peskin4_cdf",
    "cosine_kernel",
    "cosine_cdf",
    "cosine_grid_first_moment",
    "MonteCarloDensity",
    "count_particles",
    "monte_carlo_density",
    "CharacteristicDensity",
    "characteristic_density",
]

"""Will a run fit in memory? An estimate from the sizes alone, checked before anything is built.

Shapes: N particles, T intervals (T+1 grid points), n states, m controls, Z = b (m n + m) solver
variables (b spline coefficients per entry, b = T+1 without a basis), s RK4 substeps.

The arrays a run keeps, in float64 (8 bytes):

* rollouts: states [N, T+1, n] of the particle cloud, for every evaluation of η, both laws'
  clouds for ``law.npz`` and the figures (``particles``, ``particles0``), and, for the
  reverse-mode solvers (L-BFGS, descent, Algorithm 1), the tape of every RK4 substep
  ([N, T·s, n] per stage);
* Gauss–Newton's fused normal equations: the sensitivities [N, n, Z] carried through the time
  scan (and their products with the step Jacobians), and JᵀJ [Z, Z] blocks per grid point
  (measured: the per-interval growth of the peak is ~1.4 Z² doubles);
* smaller terms (the initial law's per-time arrays, the density grid's [N] cell indices) are
  inside the calibrated copies;
* a fixed part: Python, jax/XLA and the compiled programs.

The constants below were calibrated against the peak resident set size (``/usr/bin/time -v``)
of ``minattention solve`` runs of Experiment 1 (see ``docs/troubleshooting.md``,
"Memory"); the estimate is then multiplied by :data:`SAFETY_FACTOR`. A run is refused when the
estimate exceeds the memory available now (``MemAvailable`` of ``/proc/meminfo``, else the
physical memory).
"""

from __future__ import annotations

import os

from .errors import InputValueError

__all__ = ["estimate_run_bytes", "available_memory_bytes", "check_run_memory", "format_bytes", "SAFETY_FACTOR"]

#: Fixed part (bytes): interpreter, jax/XLA, compiled programs (measured 0.61 GB at N = 256, T = 40).
BASE_BYTES = 600e6
#: float64 copies of the cloud [N, T+1, n] alive at the peak (rollouts, both laws' clouds, figures).
CLOUD_COPIES = 4.0
#: float64 copies of the sensitivities [N, n, Z] alive at the peak of the fused normal equations.
SENSITIVITY_COPIES = 4.0
#: float64 [Z, Z] blocks per grid point at the peak (the per-step JᵀJ contributions of the scan).
PER_STEP_NORMAL_BLOCKS = 1.5
#: Multiplies the estimate. Calibration (peak RSS of ``minattention solve``, Experiment 1, 2
#: Gauss–Newton iterations, no figures; 2-core machine): N, T = 256, 40: 0.61 GB (model 0.62);
#: 4096, 40: 0.79 (0.72); 16384, 40: 1.05 (1.03); 256, 400: 0.72 (0.74); 2048, 400: 0.83 (0.87).
#: With the factor every estimate is >= 1.37 × the measured peak. The reverse-mode tape
#: (``4 · substeps`` cloud copies, L-BFGS/descent/Algorithm 1) is an uncalibrated upper guess.
SAFETY_FACTOR = 1.5


def estimate_run_bytes(particles: int, intervals: int, n: int = 4, m: int = 2, *, substeps: int = 1,
                       num_basis: int | None = 16, reverse_mode: bool = False) -> float:
    """Estimated peak memory (bytes, safety factor included) of a run (module docstring).

    Args:
        particles: N; intervals: T; n, m: state and control dimensions; substeps: s.
        num_basis: spline coefficients per entry (None: one per grid point).
        reverse_mode: the solver differentiates by reverse mode (keeps the RK4 tape).
    """
    N, T1 = float(particles), float(intervals) + 1.0
    b = T1 if num_basis is None else float(min(num_basis, T1))
    Z = b * (m * n + m)
    tape = 4.0 * max(int(substeps), 1) if reverse_mode else 1.0
    cloud = CLOUD_COPIES * tape * N * T1 * n
    sensitivities = SENSITIVITY_COPIES * N * n * Z
    per_step = PER_STEP_NORMAL_BLOCKS * T1 * Z * Z
    return SAFETY_FACTOR * (BASE_BYTES + 8.0 * (cloud + sensitivities + per_step))


def available_memory_bytes() -> tuple[float, float]:
    """(available now, physical total) in bytes (``/proc/meminfo``, else ``sysconf``)."""
    total = available = None
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                key, _, rest = line.partition(":")
                if key in ("MemTotal", "MemAvailable"):
                    value = float(rest.split()[0]) * 1024.0
                    total, available = (value, available) if key == "MemTotal" else (total, value)
    except OSError:
        pass
    if total is None:
        try:
            total = float(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
        except (ValueError, OSError, AttributeError):  # pragma: no cover - exotic platforms
            total = float("inf")
    return (available if available is not None else total), total


def format_bytes(value: float) -> str:
    for unit, size in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6)):
        if value >= size:
            return f"{value / size:.1f} {unit}"
    return f"{value / 1e3:.0f} kB"


def check_run_memory(particles: int, intervals: int, n: int = 4, m: int = 2, *, substeps: int = 1,
                     num_basis: int | None = 16, reverse_mode: bool = False,
                     keys: tuple[str, str] = ("num_particles", "intervals (len(ts) - 1)")) -> float:
    """Raise :class:`~minattention.errors.InputValueError` when the estimate of
    :func:`estimate_run_bytes` exceeds the memory available; returns the estimate (bytes).

    ``keys`` name N and T the way the caller's user set them (``--particles``,
    ``[density] particles``, ``[task] intervals``, ``num_particles``): the message names the one
    that grew most from the paper's sizes (N = 256, T = 40), its value, the estimate and the
    machine's memory.
    """
    need = estimate_run_bytes(particles, intervals, n, m, substeps=substeps, num_basis=num_basis,
                              reverse_mode=reverse_mode)
    available, total = available_memory_bytes()
    if need <= available:
        return need
    particle_growth = particles / 256.0
    time_growth = (intervals / 40.0) ** (2 if num_basis is None else 1)
    key, value = (keys[0], particles) if particle_growth >= time_growth else (keys[1], intervals)
    other = f"{keys[1]} = {intervals}" if key == keys[0] else f"{keys[0]} = {particles}"
    raise InputValueError(
        f"{key} = {value} is too large for this machine: the run needs about {format_bytes(need)} of memory "
        f"(with {other}), {format_bytes(available)} is available ({format_bytes(total)} in all); lower {key}"
    )

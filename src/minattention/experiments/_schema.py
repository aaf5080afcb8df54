"""The schema of experiment configurations: value checkers, the frozen dataclasses of the seven
tables, and the table → (dataclass, key → checker) map that parsing, overrides and the config
reference all read (see :mod:`._config` for the file format)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from .. import paper
from ._system import SystemConfig

# ------------------------------------------------------------------------------------- checkers
class _Bad(Exception):
    """A value that does not fit; ``str`` is what is accepted."""


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _float(lo: float | None = None, hi: float | None = None, *, open_lo: bool = False) -> Callable:
    if lo is None:
        desc = "a finite number"
    elif open_lo:
        desc = f"a finite number > {lo:g}"
    else:
        desc = f"a finite number >= {lo:g}"
    if hi is not None:
        desc += f" and <= {hi:g}"

    def check(x):
        if not _is_number(x) or not math.isfinite(x):
            raise _Bad(desc)
        if lo is not None and (x <= lo if open_lo else x < lo):
            raise _Bad(desc)
        if hi is not None and x > hi:
            raise _Bad(desc)
        return float(x)

    check.desc = desc
    return check


def _int(lo: int | None = None, hi: int | None = None, hi_text: str | None = None) -> Callable:
    desc = "an integer" if lo is None else f"an integer >= {lo}"
    if hi is not None:
        desc += f" and <= {hi_text or hi}"

    def check(x):
        if isinstance(x, bool) or not isinstance(x, int):
            raise _Bad(desc)
        if (lo is not None and x < lo) or (hi is not None and x > hi):
            raise _Bad(desc)
        return int(x)

    check.desc = desc
    return check


def _bool() -> Callable:
    def check(x):
        if not isinstance(x, bool):
            raise _Bad("true or false")
        return x

    check.desc = "true or false"
    return check


def _choice(*allowed: str) -> Callable:
    desc = "one of " + ", ".join(repr(a) for a in allowed)

    def check(x):
        if not isinstance(x, str) or x not in allowed:
            raise _Bad(desc)
        return x

    check.desc = desc
    return check


def _vector(n: int, item: Callable | None = None, what: str = "numbers") -> Callable:
    item = item or _float()
    desc = f"a list of {n} {what}"

    def check(x):
        if not isinstance(x, list) or len(x) != n:
            raise _Bad(desc)
        try:
            return tuple(item(e) for e in x)
        except _Bad:
            raise _Bad(desc) from None

    check.desc = desc
    return check


def _matrix(n: int, *, semi: bool, allow_diagonal: bool = True) -> Callable:
    kind = "positive semi-definite" if semi else "positive-definite"
    desc = f"a symmetric {kind} {n}x{n} matrix (a list of {n} lists of {n} numbers)"
    if allow_diagonal:
        desc += f" or its diagonal (a list of {n} numbers)"

    def check(x):
        if not isinstance(x, list) or len(x) != n:
            raise _Bad(desc)
        if allow_diagonal and all(_is_number(e) for e in x):
            rows = [[float(x[i]) if i == j else 0.0 for j in range(n)] for i in range(n)]
        elif all(isinstance(r, list) and len(r) == n and all(_is_number(e) for e in r) for r in x):
            rows = [[float(e) for e in r] for r in x]
        else:
            raise _Bad(desc)
        arr = np.array(rows)
        if not np.all(np.isfinite(arr)) or not np.allclose(arr, arr.T, rtol=0, atol=1e-12 * max(1.0, np.abs(arr).max())):
            raise _Bad(desc)
        eig = float(np.min(np.linalg.eigvalsh(arr)))
        if (semi and eig < -1e-12 * max(1.0, np.abs(arr).max())) or (not semi and eig <= 0):
            raise _Bad(desc + f" (smallest eigenvalue here: {eig:.4g})")
        return tuple(tuple(r) for r in rows)

    check.desc = desc
    return check


def _number_or_matrix(n: int) -> Callable:
    """A number >= 0 (times the identity) or a symmetric PSD n×n matrix or its diagonal (an
    effort weight R)."""
    matrix = _matrix(n, semi=True)
    desc = "a finite number >= 0 (times the identity) or " + matrix.desc

    def check(x):
        if _is_number(x):
            if not math.isfinite(x) or x < 0:
                raise _Bad(desc)
            return float(x)
        try:
            return matrix(x)
        except _Bad as exc:  # keeps the smallest eigenvalue of a matrix that is not PSD
            raise _Bad("a finite number >= 0 (times the identity) or " + str(exc)) from None

    check.desc = desc
    return check


def _named_or_matrix(n: int, names: tuple[str, ...], names_desc: str) -> Callable:
    """A reading's name from ``names`` or a symmetric PSD n×n matrix (a P_f)."""
    matrix = _matrix(n, semi=True)
    desc = names_desc + matrix.desc

    def check(x):
        if isinstance(x, str):
            if x in names:
                return x
            raise _Bad(desc)
        try:
            return matrix(x)
        except _Bad:
            raise _Bad(desc) from None

    check.desc = desc
    return check


def _p_f() -> Callable:
    names = ("position", "printed", "end_effector")
    return _named_or_matrix(4, names, "one of " + ", ".join(repr(a) for a in names) + ", or ")


def _spline() -> Callable:
    desc = "'auto', 'none' or an integer >= 4 (clamped cubic B-spline coefficients per entry of K, v)"

    def check(x):
        if isinstance(x, str) and x in ("auto", "none"):
            return x
        if isinstance(x, int) and not isinstance(x, bool) and x >= 4:
            return int(x)
        raise _Bad(desc)

    check.desc = desc
    return check


def _int_or_auto(lo: int) -> Callable:
    desc = f"'auto' or an integer >= {lo}"

    def check(x):
        if x == "auto":
            return x
        if isinstance(x, int) and not isinstance(x, bool) and x >= lo:
            return int(x)
        raise _Bad(desc)

    check.desc = desc
    return check


def _any_vector() -> Callable:
    desc = "a list of numbers (one per state)"

    def check(x):
        if not isinstance(x, list) or not x or not all(_is_number(e) and math.isfinite(e) for e in x):
            raise _Bad(desc)
        return tuple(float(e) for e in x)

    check.desc = desc
    return check


def _any_matrix() -> Callable:
    """A symmetric positive-definite n×n matrix or its diagonal, for any n (checked against the
    state dimension later)."""
    desc = "a symmetric positive-definite matrix (a list of n lists of n numbers) or its diagonal (a list of n numbers > 0)"

    def check(x):
        if not isinstance(x, list) or not x:
            raise _Bad(desc)
        return _matrix(len(x), semi=False)(x)  # its own message names n and the smallest eigenvalue

    check.desc = desc
    return check


def _bound_vector(n: int, fill: float) -> Callable:
    """A list of n bounds: numbers, ±inf where a component has no bound (TOML: ``inf``/``-inf``;
    JSON's null, which is how a run folder stores an infinite bound, reads as ``fill``)."""
    desc = f"a list of {n} numbers (inf or -inf where a component has no bound; no NaN)"

    def check(x):
        if not isinstance(x, list) or len(x) != n:
            raise _Bad(desc)
        out = []
        for e in x:
            if e is None:
                out.append(fill)
            elif _is_number(e) and not math.isnan(e):
                out.append(float(e))
            else:
                raise _Bad(desc)
        return tuple(out)

    check.desc = desc
    return check


def _optional(inner: Callable) -> Callable:
    def check(x):
        return None if x is None else inner(x)

    check.desc = inner.desc
    return check


# --------------------------------------------------------------------------------- dataclasses
_ARM_DEFAULTS = paper.ARM_PARAMETERS
_PAPER_LOWER = tuple(paper.STATE_LOWER.tolist())
_PAPER_UPPER = tuple(paper.STATE_UPPER.tolist())


@dataclass(frozen=True)
class ArmConfig:
    """``[arm]``: the two-link arm (:class:`~minattention.ArmParams`, SI units)."""

    gravity: float = 0.0
    M1: float = _ARM_DEFAULTS["M1"]
    M2: float = _ARM_DEFAULTS["M2"]
    L1: float = _ARM_DEFAULTS["L1"]
    L2: float = _ARM_DEFAULTS["L2"]
    S1: float = _ARM_DEFAULTS["S1"]
    S2: float = _ARM_DEFAULTS["S2"]
    I1: float = _ARM_DEFAULTS["I1"]
    I2: float = _ARM_DEFAULTS["I2"]
    viscosity: tuple = paper.ARM_VISCOSITY


@dataclass(frozen=True)
class TaskConfig:
    """``[task]``: start state, goal φ_f = (X, Y, Ẋ, Ẏ), horizon T, grid intervals, IK branch."""

    x_init: tuple
    goal: tuple
    horizon: float = paper.HORIZON
    intervals: int = paper.INTERVALS
    elbow: str = "down"


@dataclass(frozen=True)
class GridConfig:
    """``[grid]``: the state box X and its cells (the density's grid spacing h = box / cells)."""

    state_lower: tuple = _PAPER_LOWER
    state_upper: tuple = _PAPER_UPPER
    cells: tuple = paper.GRID_CELLS


@dataclass(frozen=True)
class DensityConfig:
    """``[density]``: the smoothed Dirac delta ρ0 at x_init and its Monte Carlo particles."""

    kernel: str = "cosine"
    half_width: float | None = None  # None: the kernel's default (4 cosine, 2 peskin4), resolved on load
    #: ρ0's half-width per state (state units); None: resolved on load to half_width cells when
    #: half_width is given, else to 1/64 of the box width (the paper's 4 cells of 256)
    spread: tuple | None = None
    particles: int = 256
    seed: int = 0


@dataclass(frozen=True)
class InitialLawConfig:
    """``[initial_law]``: TV-LQR weights of (K0, v0) and the iLQR settings."""

    P_f: Any = "position"
    R: tuple = tuple(tuple(r) for r in paper.R.tolist())
    lqr_method: str = "discrete"
    max_iterations: Any = "auto"  # "auto": max(200, 25 * intervals)
    tolerance: float = 1e-10


@dataclass(frozen=True)
class CostConfig:
    """``[cost]``: the attention functional η (:class:`~minattention.AttentionProblem`)."""

    gamma: float = paper.TERMINAL_WEIGHT
    attention_domain: str = "density"
    time_derivative: str = "total"
    time_stencil: str = "difference"
    attention_weight: float = 1.0
    state_attention_weight: float = 1.0
    time_attention_weight: float = 1.0
    substeps: int = 1
    control_weight: Any = 0.0


@dataclass(frozen=True)
class SolverConfig:
    """``[solver]``: :func:`~minattention.solve` options (ε0 = step_size, ε_tol = tolerance)."""

    method: str = "gradient"
    optimizer: str = "gauss_newton"
    epsilon0: float = paper.EPSILON0
    epsilon_tol: float = paper.EPSILON_TOL
    max_iterations: int = 500
    max_halvings: int = 30
    rescale: bool = True
    spline_basis: Any = "auto"
    history_size: int = 10
    paper_update: str = "printed"
    line_search_exit: str = "accepted"
    density_solver: str = "characteristic"


def _positive_vector() -> Callable:
    desc = "a list of numbers > 0"

    def check(x):
        if not isinstance(x, list) or not x or not all(_is_number(e) and math.isfinite(e) and e > 0 for e in x):
            raise _Bad(desc)
        return tuple(float(e) for e in x)

    check.desc = desc
    return check


def _rows(what: str) -> Callable:
    """A list of rows, each a list of the same number of finite numbers (``[[K×n]]``)."""
    desc = f"a list of {what}, each a list of n numbers (one per state)"

    def check(x):
        if not isinstance(x, list) or not x or not all(isinstance(r, list) and r for r in x):
            raise _Bad(desc)
        if any(len(r) != len(x[0]) for r in x):
            i = next(i for i, r in enumerate(x) if len(r) != len(x[0]))
            raise _Bad(desc + f" (row 0 has {len(x[0])} entries, row {i} has {len(x[i])})")
        if not all(_is_number(e) and math.isfinite(e) for r in x for e in r):
            raise _Bad(desc)
        return tuple(tuple(float(e) for e in r) for r in x)

    check.desc = desc
    return check


def _matrices() -> Callable:
    """One symmetric positive-definite matrix (or its diagonal) per mixture component."""
    desc = ("a list of K symmetric positive-definite n x n matrices (lists of n lists of n numbers) "
            "or of their diagonals (lists of n numbers > 0), one per component")

    def check(x):
        if not isinstance(x, list) or not x:
            raise _Bad(desc)
        out = []
        for k, c in enumerate(x):
            if not isinstance(c, list) or not c:
                raise _Bad(desc + f" (entry {k} is not a list)")
            try:
                out.append(_matrix(len(c), semi=False)(c))
            except _Bad as exc:
                raise _Bad(desc + f" (entry {k} is not {exc})") from None
        return tuple(out)

    check.desc = desc
    return check


def _number_or_positive_vector() -> Callable:
    desc = "a number > 0 (every state) or a list of numbers > 0 (one per state)"

    def check(x):
        if _is_number(x):
            if not math.isfinite(x) or x <= 0:
                raise _Bad(desc)
            return float(x)
        try:
            return _positive_vector()(x)
        except _Bad:
            raise _Bad(desc) from None

    check.desc = desc
    return check


#: [target] density -> (keys it needs, keys it accepts besides density).
TARGET_KEYS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "none": ((), ()),
    "gaussian": (("mean", "covariance"), ("mean", "covariance")),
    "smoothed_delta": (("mean",), ("mean", "spacing", "kernel")),
    "mixture": (("weights", "means", "covariances"), ("weights", "means", "covariances")),
    "empirical": (("samples",), ("samples", "bandwidth")),
}


@dataclass(frozen=True)
class TargetConfig:
    """``[target]``: a density ψ to match ρ(x, T) to instead of the goal φ_f (η's terminal term
    becomes γ ∫(ρ_T − ψ)² dx; ``[task] goal`` still drives the initial law). ``density``:
    ``"none"`` (default: the goal), ``"gaussian"`` (``mean`` [n], ``covariance`` [[n×n]] or its
    diagonal), ``"smoothed_delta"`` (centre ``mean`` [n], ``spacing`` [n], default the grid's,
    ``kernel`` as in ``[density]``), ``"mixture"`` (a Gaussian mixture: ``weights`` [K] > 0,
    normalised; ``means`` [[K×n]]; ``covariances`` [[K×n×n]] or per-component diagonals
    [[K×n]]) or ``"empirical"`` (the Gaussian kernel density estimate of ``samples`` [[M×n]]
    with kernel standard deviation ``bandwidth`` [n] or one number, in state units; left out:
    Scott's rule, H = M^(−2/(n+4)) × the samples' covariance)."""

    density: str = "none"
    mean: tuple | None = None
    covariance: tuple | None = None
    spacing: tuple | None = None
    kernel: str = "cosine"
    weights: tuple | None = None
    means: tuple | None = None
    covariances: tuple | None = None
    samples: tuple | None = None
    bandwidth: Any = None

    def problem(self, n: int) -> str | None:
        """What is wrong with this table for a system of n states (one line starting with
        ``[target]``), or None: the keys its density needs and accepts, their sizes (n per
        state, K per component), values that only make sense together."""
        needs, allowed = TARGET_KEYS[self.density]
        for key in ("mean", "covariance", "spacing", "weights", "means", "covariances", "samples", "bandwidth"):
            value = getattr(self, key)
            if key in needs and value is None:
                return f"[target] density = {self.density!r} needs [target] {key}"
            if key not in allowed and value is not None:
                return (f"[target] {key} = {_fmt(_listed(value))}: not used by density = {self.density!r}; "
                        f"accepted with it: {', '.join(k for k in allowed if k != 'kernel') or 'no other key'}")
        for key in ("mean", "covariance", "spacing"):
            value = getattr(self, key)
            if value is not None and len(value) != n:
                return f"[target] {key} = {_fmt(_listed(value))}: expected {n} entries (one per state), got {len(value)}"
        if self.spacing is not None and min(self.spacing) <= 0:
            return f"[target] spacing = {list(self.spacing)}: expected numbers > 0"
        if self.density == "mixture":
            k = len(self.weights)
            for key in ("means", "covariances"):
                value = getattr(self, key)
                if len(value) != k:
                    return (f"[target] {key} = {_fmt(_listed(value))}: expected K = {k} entries (one per weight), "
                            f"got {len(value)}")
            for key in ("means", "covariances"):
                value = getattr(self, key)
                if len(value[0]) != n or any(len(c) != n for c in value):
                    bad = next(i for i, c in enumerate(value) if len(c) != n)
                    return (f"[target] {key} = {_fmt(_listed(value))}: expected {n} entries per component (one per "
                            f"state), entry {bad} has {len(value[bad])}")
        if self.density == "empirical":
            m = len(self.samples)
            if len(self.samples[0]) != n:
                return (f"[target] samples = {_fmt(_listed(self.samples))}: expected rows of {n} numbers (one per "
                        f"state), got {len(self.samples[0])}")
            if isinstance(self.bandwidth, tuple) and len(self.bandwidth) != n:
                return (f"[target] bandwidth = {_fmt(list(self.bandwidth))}: expected {n} entries (one per state) or "
                        f"one number, got {len(self.bandwidth)}")
            if self.bandwidth is None:
                cov = np.cov(np.array(self.samples), rowvar=False, ddof=1).reshape(n, n) if m > 1 else np.zeros((n, n))
                if m <= n or float(np.min(np.linalg.eigvalsh(cov))) <= 1e-12 * max(1.0, float(np.abs(cov).max())):
                    return (f"[target] samples: {m} samples of {n} states have a singular covariance, so Scott's rule "
                            "gives no kernel; give [target] bandwidth (the kernel's standard deviation per state)")
        return None


@dataclass(frozen=True)
class LimitsConfig:
    """``[limits]``: bounds on the controls [m] and on chosen state components [n] over the
    whole particle cloud (±inf where a component is unbounded; a missing key: no bounds on that
    side), how control bounds are honoured (``method``: "penalty" or "saturation") and the
    penalty weight (:class:`~minattention.AttentionProblem`'s ``control_lower`` ...
    ``bound_weight``, ``control_bound_method``)."""

    control_lower: tuple | None = None
    control_upper: tuple | None = None
    state_lower: tuple | None = None
    state_upper: tuple | None = None
    method: str = "penalty"
    weight: float = 1e6
    tolerance: float = 0.01  # of each bound's magnitude, judged on held-out particles
    presolve: str = "penalty"

    @property
    def active(self) -> bool:
        """Whether any bound is given."""
        return any(getattr(self, k) is not None for k in ("control_lower", "control_upper", "state_lower", "state_upper"))


@dataclass(frozen=True)
class StudyConfig:
    """``[study]``: the goal region of ``minattention sweep CONFIG --goals N``: each case's goal
    φ_f is drawn uniformly in the box [goal_lower, goal_upper] of output space ([p] each; a
    component with lower = upper is fixed). Left out: the system's ``sample_goals`` hook."""

    goal_lower: tuple | None = None
    goal_upper: tuple | None = None

    @property
    def active(self) -> bool:
        """Whether a goal region is given."""
        return self.goal_lower is not None


@dataclass(frozen=True)
class ExperimentConfig:
    """A whole experiment (see the module docstring). ``source`` is the file it came from."""

    name: str
    description: str
    arm: ArmConfig
    task: TaskConfig
    grid: GridConfig
    density: DensityConfig
    initial_law: InitialLawConfig
    cost: CostConfig
    solver: SolverConfig
    target: TargetConfig = TargetConfig()
    limits: LimitsConfig = LimitsConfig()
    source: str = "<dict>"
    system: SystemConfig = SystemConfig()
    study: StudyConfig = StudyConfig()

    @property
    def ts(self) -> np.ndarray:
        """The time grid [intervals + 1] on [0, horizon] (s)."""
        return np.linspace(0.0, self.task.horizon, self.task.intervals + 1)


_SCHEMA: dict[str, tuple[type, dict[str, Callable]]] = {
    "arm": (ArmConfig, {
        "gravity": _float(),
        **{k: _float(0.0, open_lo=True) for k in ("M1", "M2", "L1", "L2", "I1", "I2")},
        "S1": _float(), "S2": _float(),
        "viscosity": _matrix(2, semi=True, allow_diagonal=False),
    }),
    "task": (TaskConfig, {
        "x_init": _vector(4), "goal": _vector(4),
        "horizon": _float(0.0, open_lo=True), "intervals": _int(1),
        "elbow": _choice("down", "up"),
    }),
    "grid": (GridConfig, {
        "state_lower": _vector(4), "state_upper": _vector(4),
        "cells": _vector(4, _int(1), "integers >= 1"),
    }),
    "density": (DensityConfig, {
        "kernel": _choice("cosine", "peskin4"), "half_width": _optional(_float(1.0)),
        "spread": _optional(_vector(4, _float(0.0, open_lo=True), "numbers > 0")),
        "particles": _int(1), "seed": _int(0, 2**63 - 1, "2**63 - 1"),
    }),
    "initial_law": (InitialLawConfig, {
        "P_f": _p_f(), "R": _matrix(2, semi=False),
        "lqr_method": _choice("discrete", "continuous"),
        "max_iterations": _int_or_auto(1), "tolerance": _float(0.0, open_lo=True),
    }),
    "cost": (CostConfig, {
        "gamma": _float(0.0, open_lo=True),
        "attention_domain": _choice("density", "box"),
        "time_derivative": _choice("total", "partial"),
        "time_stencil": _choice("difference", "centred"),
        "attention_weight": _float(0.0), "state_attention_weight": _float(0.0),
        "time_attention_weight": _float(0.0), "substeps": _int(1), "control_weight": _number_or_matrix(2),
    }),
    "solver": (SolverConfig, {
        "method": _choice("gradient", "paper"), "optimizer": _choice("gauss_newton", "lbfgs", "descent"),
        "epsilon0": _float(0.0, open_lo=True), "epsilon_tol": _float(0.0, open_lo=True),
        "max_iterations": _int(0), "max_halvings": _int(0), "rescale": _bool(), "spline_basis": _spline(),
        "history_size": _int(1), "paper_update": _choice("printed", "corrected"),
        "line_search_exit": _choice("accepted", "printed"),
        "density_solver": _choice("characteristic", "monte_carlo"),
    }),
    "target": (TargetConfig, {
        "density": _choice("none", "gaussian", "smoothed_delta", "mixture", "empirical"),
        "mean": _optional(_any_vector()),
        "covariance": _optional(_any_matrix()), "spacing": _optional(_any_vector()),
        "kernel": _choice("cosine", "peskin4"),
        "weights": _optional(_positive_vector()), "means": _optional(_rows("K means (one per component)")),
        "covariances": _optional(_matrices()), "samples": _optional(_rows("M samples")),
        "bandwidth": _optional(_number_or_positive_vector()),
    }),
    "limits": (LimitsConfig, {
        "control_lower": _optional(_bound_vector(2, -math.inf)), "control_upper": _optional(_bound_vector(2, math.inf)),
        "state_lower": _optional(_bound_vector(4, -math.inf)), "state_upper": _optional(_bound_vector(4, math.inf)),
        "method": _choice("penalty", "saturation"), "weight": _float(0.0, open_lo=True),
        "tolerance": _float(0.0, open_lo=True), "presolve": _choice("penalty", "unbounded", "none"),
    }),
    "study": (StudyConfig, {"goal_lower": _optional(_vector(4)), "goal_upper": _optional(_vector(4))}),
}
_TOP_LEVEL = ("name", "description", "system", *_SCHEMA)
#: Python's spelling of a key, accepted in its table as well: table -> {alias: key}. An alias is
#: the keyword of the same option in Python (AttentionProblem, the solver objects, solve); the
#: file's spelling stays the one written back (config.json, config_to_toml).
ALIASES: dict[str, dict[str, str]] = {
    "grid": {"grid_cells": "cells"},
    "density": {"num_particles": "particles"},
    "cost": {"terminal_weight": "gamma"},
    "solver": {"step_size": "epsilon0", "tolerance": "epsilon_tol", "history": "history_size",
               "update": "paper_update", "density": "density_solver"},
    "limits": {"state_limit_lower": "state_lower", "state_limit_upper": "state_upper",
               "control_bound_method": "method", "bound_weight": "weight", "bound_tolerance": "tolerance"},
    "target": {"kernel_std": "bandwidth"},
}
#: Tables and keys that only the arm has.
ARM_ONLY = {"arm": None, "task": ("elbow",)}
#: Cells per dimension of the default grid of a system other than the arm.
GENERAL_CELLS = 64
#: ρ0's default half-width as a fraction of the state box's width (the paper's 4 cells of 256).
SPREAD_FRACTION = 1.0 / 64


def _p_f_general(n: int) -> Callable:
    return _named_or_matrix(n, ("output",), "'output' (J_phi^T W J_phi) or ")


def schema_for(n: int, m: int, p: int, arm: bool) -> dict[str, tuple[type, dict[str, Callable]]]:
    """The schema with vector lengths of a system with n states, m controls, p outputs (the
    arm's is :data:`_SCHEMA`, n = p = 4, m = 2)."""
    if arm:
        return _SCHEMA
    out = {table: (cls, dict(fields)) for table, (cls, fields) in _SCHEMA.items()}
    out["task"][1].update(x_init=_vector(n), goal=_vector(p))
    out["grid"][1].update(state_lower=_vector(n), state_upper=_vector(n), cells=_vector(n, _int(1), "integers >= 1"))
    out["initial_law"][1].update(P_f=_p_f_general(n), R=_matrix(m, semi=False))
    out["density"][1].update(spread=_optional(_vector(n, _float(0.0, open_lo=True), "numbers > 0")))
    out["cost"][1].update(control_weight=_number_or_matrix(m))
    out["limits"][1].update(control_lower=_optional(_bound_vector(m, -math.inf)), control_upper=_optional(_bound_vector(m, math.inf)),
                            state_lower=_optional(_bound_vector(n, -math.inf)), state_upper=_optional(_bound_vector(n, math.inf)))
    out["study"][1].update(goal_lower=_optional(_vector(p)), goal_upper=_optional(_vector(p)))
    return out


def _listed(value: Any) -> Any:
    """A tuple (of tuples) as the lists the file wrote, for a message; anything else as it is."""
    return [_listed(v) for v in value] if isinstance(value, tuple) else value


def _fmt(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 120 else text[:117] + "..."


def _keys(names) -> str:
    return ", ".join(sorted(names))



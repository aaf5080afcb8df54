"""Experiment configurations (TOML) as validated, frozen dataclasses.

An experiment file has seven tables; every key is listed below with its type and default. Only
``[task] x_init`` and ``[task] goal`` are required; everything else defaults to the paper's
Experiment 1 setting (Section IV; values the paper leaves out: docs/paper-errata-and-choices.md#missing-values). The shipped
files ``experiment1.toml`` and ``experiment2.toml`` spell every key out.

::

    name = "experiment1"             # optional; default: the file's stem
    description = "..."              # optional

    [arm]          gravity (m/s², 0), M1 M2 L1 L2 S1 S2 I1 I2, viscosity [[2x2]] (ArmParams)
    [task]         x_init [4] (rad, rad/s; required), goal φ_f [4] (m, m/s; required),
                   horizon T (s, 0.5), intervals (40), elbow ("down" | "up")
    [grid]         state_lower [4], state_upper [4] (the box X), cells [4] (256 each)
    [density]      kernel ("cosine" | "peskin4"), half_width (cells; 4), particles (256), seed (0)
    [initial_law]  P_f ("position" | "printed" | "end_effector" | [[4x4]] | [4] diagonal),
                   R ([[2x2]] | [2] diagonal), lqr_method, max_iterations, tolerance (iLQR)
    [cost]         gamma (1e6), attention_domain, time_derivative, time_stencil,
                   attention_weight, state_attention_weight, time_attention_weight, substeps
    [solver]       method ("gradient" | "paper"), optimizer, epsilon0 (2e-3), epsilon_tol
                   (5e-5), max_iterations (500), max_halvings, rescale, spline_basis ("auto" |
                   "none" = K, v at the grid points | integer), history_size,
                   paper_update, line_search_exit, density_solver

Every problem is reported as a :class:`~minattention.errors.ConfigError` whose message names the
file, the key (``[table] key``), the value found and what is accepted.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from .. import paper
from ..errors import ConfigError

__all__ = [
    "ExperimentConfig",
    "ArmConfig",
    "TaskConfig",
    "GridConfig",
    "DensityConfig",
    "InitialLawConfig",
    "CostConfig",
    "SolverConfig",
    "BuiltExperiment",
    "load_config",
    "parse_config",
    "config_to_dict",
    "config_from_dict",
    "config_to_toml",
    "config_hash",
    "experiment_config",
    "experiment_path",
    "with_overrides",
    "build_solver",
    "build_experiment",
    "SHIPPED_EXPERIMENTS",
]

SHIPPED_EXPERIMENTS = (1, 2)
_REQUIRED = object()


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


def _p_f() -> Callable:
    names = ("position", "printed", "end_effector")
    matrix = _matrix(4, semi=True)
    desc = "one of " + ", ".join(repr(a) for a in names) + ", or " + matrix.desc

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
    particles: int = 256
    seed: int = 0


@dataclass(frozen=True)
class InitialLawConfig:
    """``[initial_law]``: TV-LQR weights of (K0, v0) and the iLQR settings."""

    P_f: Any = "position"
    R: tuple = tuple(tuple(r) for r in paper.R.tolist())
    lqr_method: str = "discrete"
    max_iterations: int = 100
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
    source: str = "<dict>"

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
        "particles": _int(1), "seed": _int(0, 2**63 - 1, "2**63 - 1"),
    }),
    "initial_law": (InitialLawConfig, {
        "P_f": _p_f(), "R": _matrix(2, semi=False),
        "lqr_method": _choice("discrete", "continuous"),
        "max_iterations": _int(1), "tolerance": _float(0.0, open_lo=True),
    }),
    "cost": (CostConfig, {
        "gamma": _float(0.0, open_lo=True),
        "attention_domain": _choice("density", "box"),
        "time_derivative": _choice("total", "partial"),
        "time_stencil": _choice("difference", "centred"),
        "attention_weight": _float(0.0), "state_attention_weight": _float(0.0),
        "time_attention_weight": _float(0.0), "substeps": _int(1),
    }),
    "solver": (SolverConfig, {
        "method": _choice("gradient", "paper"), "optimizer": _choice("gauss_newton", "lbfgs", "descent"),
        "epsilon0": _float(0.0, open_lo=True), "epsilon_tol": _float(0.0, open_lo=True),
        "max_iterations": _int(0), "max_halvings": _int(0), "rescale": _bool(), "spline_basis": _spline(),
        "history_size": _int(1), "paper_update": _choice("printed", "corrected"),
        "line_search_exit": _choice("accepted", "printed"),
        "density_solver": _choice("characteristic", "monte_carlo"),
    }),
}
_TOP_LEVEL = ("name", "description", *_SCHEMA)


def _fmt(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 120 else text[:117] + "..."


def _keys(names) -> str:
    return ", ".join(sorted(names))


# ------------------------------------------------------------------------------------- parsing
def parse_config(data: Mapping[str, Any], source: str = "<dict>", *, default_name: str = "experiment") -> ExperimentConfig:
    """Validate a parsed TOML mapping and return an :class:`ExperimentConfig`.

    Raises:
        ConfigError: unknown or missing keys, wrong types or values; the message starts with
            ``source`` and names the key, the value and what is accepted.
    """
    if not isinstance(data, Mapping):
        raise ConfigError(f"{source}: the configuration must be a TOML table, got {type(data).__name__}")
    unknown = [k for k in data if k not in _TOP_LEVEL]
    if unknown:
        raise ConfigError(
            f"{source}: unknown key {unknown[0]!r} at the top level; accepted: {_keys(_TOP_LEVEL)}"
        )
    name = data.get("name", default_name)
    if not isinstance(name, str) or not name:
        raise ConfigError(f"{source}: name = {_fmt(name)}: expected a non-empty string")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise ConfigError(f"{source}: description = {_fmt(description)}: expected a string")
    sections = {}
    for table, (cls, fields) in _SCHEMA.items():
        raw = data.get(table, {})
        if not isinstance(raw, Mapping):
            raise ConfigError(
                f"{source}: {table} = {_fmt(raw)}: expected a table [{table}] with keys {_keys(fields)}"
            )
        bad = [k for k in raw if k not in fields]
        if bad:
            raise ConfigError(
                f"{source}: unknown key {bad[0]!r} in [{table}]; accepted keys: {_keys(fields)}"
            )
        values = {}
        for f in dataclasses.fields(cls):
            check = fields[f.name]
            if f.name in raw:
                try:
                    values[f.name] = check(raw[f.name])
                except _Bad as exc:
                    got = type(raw[f.name]).__name__
                    raise ConfigError(
                        f"{source}: [{table}] {f.name} = {_fmt(raw[f.name])} ({got}): expected {exc}"
                    ) from None
            elif f.default is dataclasses.MISSING:
                raise ConfigError(
                    f"{source}: missing required key {f.name!r} in [{table}]; expected {check.desc}"
                )
        sections[table] = cls(**values)
    cfg = ExperimentConfig(name=name, description=description, source=source, **sections)
    _check_consistency(cfg)
    if cfg.density.half_width is None:  # resolve the kernel's default half-width (cells)
        w = 2.0 if cfg.density.kernel == "peskin4" else 4.0
        cfg = dataclasses.replace(cfg, density=dataclasses.replace(cfg.density, half_width=w))
    return cfg


def _check_consistency(cfg: ExperimentConfig) -> None:
    """Checks across keys: box, x_init inside it, kernel half-width, reachable goal, mass matrix."""
    src = cfg.source
    lo, hi = np.array(cfg.grid.state_lower), np.array(cfg.grid.state_upper)
    if np.any(hi <= lo):
        raise ConfigError(
            f"{src}: [grid] state_upper = {list(cfg.grid.state_upper)} must exceed state_lower = "
            f"{list(cfg.grid.state_lower)} in every dimension"
        )
    h = (hi - lo) / np.array(cfg.grid.cells)
    kernel, w = cfg.density.kernel, cfg.density.half_width
    if kernel == "peskin4" and w not in (None, 2.0):
        raise ConfigError(
            f"{src}: [density] half_width = {w!r}: the 'peskin4' kernel has the fixed half-width 2 "
            "(leave half_width out or set it to 2)"
        )
    radius = (2.0 if kernel == "peskin4" else (4.0 if w is None else w)) * h
    x0 = np.array(cfg.task.x_init)
    if np.any(x0 - radius < lo) or np.any(x0 + radius > hi):
        raise ConfigError(
            f"{src}: [task] x_init = {list(cfg.task.x_init)}: the initial density's support "
            f"(x_init ± {radius.tolist()}) must lie inside the state box [{lo.tolist()}, {hi.tolist()}]"
        )
    L1, L2 = cfg.arm.L1, cfg.arm.L2
    r = math.hypot(cfg.task.goal[0], cfg.task.goal[1])
    if not (abs(L1 - L2) + 1e-9 < r < L1 + L2 - 1e-9):
        raise ConfigError(
            f"{src}: [task] goal = {list(cfg.task.goal)}: the hand position is {r:.4g} m from the "
            f"shoulder; the arm reaches only {abs(L1 - L2):.4g} m < r < {L1 + L2:.4g} m"
        )
    sb = cfg.solver.spline_basis
    if isinstance(sb, int):
        if cfg.solver.method != "gradient":
            raise ConfigError(
                f"{src}: [solver] spline_basis = {sb}: B-spline coefficients apply to method = 'gradient' only "
                f"(method is {cfg.solver.method!r}); use 'auto' or 'none'"
            )
        if sb > cfg.task.intervals + 1:
            raise ConfigError(
                f"{src}: [solver] spline_basis = {sb}: at most intervals + 1 = {cfg.task.intervals + 1} coefficients"
            )
    try:
        _arm_params(cfg)
    except Exception as exc:  # InputValueError from ArmParams
        raise ConfigError(f"{src}: [arm] {exc}") from None


def load_config(path: str | Path) -> ExperimentConfig:
    """Read and validate an experiment TOML file (see the module docstring for the format)."""
    path = Path(path)
    try:
        text = path.read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such configuration file") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the configuration file: {exc.strerror or exc}") from None
    try:
        data = tomllib.loads(text.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not UTF-8 text ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: invalid TOML: {exc}") from None
    return parse_config(data, str(path), default_name=path.stem)


def experiment_path(number: int) -> Path:
    """Path of a shipped experiment file (``experiment1.toml``, ``experiment2.toml``)."""
    if number not in SHIPPED_EXPERIMENTS:
        raise ConfigError(f"experiment {number!r}: expected one of {list(SHIPPED_EXPERIMENTS)}")
    return Path(str(resources.files("minattention.experiments") / f"experiment{number}.toml"))


def experiment_config(number: int) -> ExperimentConfig:
    """The paper's Experiment ``number`` (1 or 2) as shipped in the package."""
    return load_config(experiment_path(number))


# ------------------------------------------------------------------------------- (de)serialise
def _plain(value: Any) -> Any:
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    return value


def config_to_dict(cfg: ExperimentConfig) -> dict[str, Any]:
    """The config as a JSON/TOML-friendly nested dict (tuples become lists; None is kept)."""
    out: dict[str, Any] = {"name": cfg.name, "description": cfg.description}
    for table in _SCHEMA:
        section = getattr(cfg, table)
        out[table] = {f.name: _plain(getattr(section, f.name)) for f in dataclasses.fields(section)}
    return out


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value) if isinstance(value, int) or math.isfinite(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, str):
        return json.dumps(value)  # a TOML basic string is a JSON string
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} to TOML")


def config_to_toml(cfg: ExperimentConfig) -> str:
    """The config as TOML text that :func:`load_config` reads back to an equal config (keys whose
    value is None, i.e. resolved defaults, are left out)."""
    data = config_to_dict(cfg)
    lines = [f"name = {_toml_value(data['name'])}", f"description = {_toml_value(data['description'])}"]
    for table in _SCHEMA:
        lines += ["", f"[{table}]"]
        lines += [f"{key} = {_toml_value(value)}" for key, value in data[table].items() if value is not None]
    return "\n".join(lines) + "\n"


def config_from_dict(data: Mapping[str, Any], source: str = "<dict>") -> ExperimentConfig:
    """Inverse of :func:`config_to_dict` (``None`` values are treated as absent)."""
    clean = {
        k: ({kk: vv for kk, vv in v.items() if vv is not None} if isinstance(v, Mapping) else v)
        for k, v in data.items()
    }
    return parse_config(clean, source)


def config_hash(cfg: ExperimentConfig) -> str:
    """SHA-256 of the config's canonical JSON (its source file excluded)."""
    text = json.dumps(config_to_dict(cfg), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


_OVERRIDES = {
    "x_init": ("task", "x_init"),
    "goal": ("task", "goal"),
    "particles": ("density", "particles"),
    "seed": ("density", "seed"),
    "method": ("solver", "method"),
    "max_iterations": ("solver", "max_iterations"),
    "tolerance": ("solver", "epsilon_tol"),
    "step_size": ("solver", "epsilon0"),
    "optimizer": ("solver", "optimizer"),
    "gravity": ("arm", "gravity"),
    "elbow": ("task", "elbow"),
}


def with_overrides(cfg: ExperimentConfig, source: str = "command line", **changes: Any) -> ExperimentConfig:
    """A copy of ``cfg`` with some values replaced, validated like the file's values.

    Keys: ``x_init``, ``goal``, ``particles``, ``seed``, ``method``, ``max_iterations``, ``tolerance`` (ε_tol),
    ``step_size`` (ε0), ``optimizer``, ``gravity``, ``elbow``; ``None`` values are ignored.
    """
    data = config_to_dict(cfg)
    for key, value in changes.items():
        if value is None:
            continue
        if key not in _OVERRIDES:
            raise ConfigError(f"{source}: unknown override {key!r}; accepted: {_keys(_OVERRIDES)}")
        table, field = _OVERRIDES[key]
        try:
            _SCHEMA[table][1][field](value)
        except _Bad as exc:
            raise ConfigError(f"{source}: {key} = {_fmt(value)}: expected {exc}") from None
        data[table][field] = value
    new = config_from_dict(data, cfg.source)
    return dataclasses.replace(new, name=cfg.name, description=cfg.description)


# ------------------------------------------------------------------------------------ building
@dataclass(frozen=True)
class BuiltExperiment:
    """What :func:`build_experiment` makes from a config.

    Attributes:
        config: the :class:`ExperimentConfig`.
        system: the :class:`~minattention.TwoLinkArm`.
        ts: time grid [T+1] (s).
        density: ρ0, a :class:`~minattention.density.SmoothedDelta` at x_init.
        problem: the :class:`~minattention.AttentionProblem`.
        initial_law_kwargs: keyword arguments of :func:`~minattention.initial_law`
            (``initial_law(**initial_law_kwargs)``).
        solve_kwargs: keyword arguments of :func:`~minattention.solve` (``solver``, the solver
            object of ``[solver]``; ``tolerance``; ``max_iterations``).
    """

    config: ExperimentConfig
    system: Any
    ts: np.ndarray
    density: Any
    problem: Any
    initial_law_kwargs: dict
    solve_kwargs: dict


def _arm_params(cfg: ExperimentConfig):
    from ..systems import ArmParams

    a = cfg.arm
    return ArmParams(
        M1=a.M1, M2=a.M2, L1=a.L1, L2=a.L2, S1=a.S1, S2=a.S2, I1=a.I1, I2=a.I2,
        viscosity=a.viscosity, gravity=a.gravity,
    )


def build_solver(s: SolverConfig):
    """The solver object of a ``[solver]`` table (:class:`~minattention.GaussNewton`, ...)."""
    from .._solve import LBFGS, Descent, GaussNewton, PaperAlgorithm1

    basis = None if s.spline_basis == "none" else s.spline_basis
    if s.method == "paper":
        return PaperAlgorithm1(update=s.paper_update, line_search_exit=s.line_search_exit,
                               density=s.density_solver, step_size=s.epsilon0, max_halvings=s.max_halvings)
    if s.optimizer == "gauss_newton":
        return GaussNewton(spline_basis=basis, max_halvings=s.max_halvings)
    if s.optimizer == "lbfgs":
        return LBFGS(history=s.history_size, rescale=s.rescale, step_size=s.epsilon0, spline_basis=basis,
                     max_halvings=s.max_halvings)
    return Descent(step_size=s.epsilon0, rescale=s.rescale, spline_basis=basis, max_halvings=s.max_halvings)


def build_experiment(cfg: ExperimentConfig) -> BuiltExperiment:
    """Build (system, ρ0, AttentionProblem, initial-law and solve arguments) from a config.

    ρ0 is the smoothed delta at ``x_init`` with the spacing ``(state_upper − state_lower) /
    cells`` of ``[grid]`` (for the paper's grid: exactly :func:`~minattention.paper_arm_initial_density`).
    The iLQR terminal weight of the initial law is ``gamma · I`` on (X, Y, Ẋ, Ẏ), the same γ as η.
    """
    from ..density import SmoothedDelta
    from ..problem import AttentionProblem
    from ..systems import TwoLinkArm

    system = TwoLinkArm(_arm_params(cfg))
    ts = cfg.ts
    lo, hi = np.array(cfg.grid.state_lower), np.array(cfg.grid.state_upper)
    spacing = (hi - lo) / np.array(cfg.grid.cells, dtype=float)
    density = SmoothedDelta(np.array(cfg.task.x_init), spacing, kernel=cfg.density.kernel,
                            half_width=cfg.density.half_width)
    c = cfg.cost
    problem = AttentionProblem(
        system, ts, density, np.array(cfg.task.goal),
        terminal_weight=c.gamma, state_lower=lo, state_upper=hi, grid_cells=tuple(cfg.grid.cells),
        attention_weight=c.attention_weight, state_attention_weight=c.state_attention_weight,
        time_attention_weight=c.time_attention_weight, attention_domain=c.attention_domain,
        time_derivative=c.time_derivative, time_stencil=c.time_stencil,
        num_particles=cfg.density.particles, seed=cfg.density.seed, substeps=c.substeps,
    )
    il = cfg.initial_law
    P_f = il.P_f if isinstance(il.P_f, str) else np.array(il.P_f)
    initial_law_kwargs = dict(
        system=system, x_init=np.array(cfg.task.x_init), goal=np.array(cfg.task.goal), ts=ts,
        elbow=cfg.task.elbow, P_f=P_f, R=np.array(il.R), terminal_weight=c.gamma * np.eye(4),
        lqr_method=il.lqr_method, substeps=c.substeps, max_iterations=il.max_iterations,
        tolerance=il.tolerance,
    )
    solve_kwargs = dict(solver=build_solver(cfg.solver), tolerance=cfg.solver.epsilon_tol,
                        max_iterations=cfg.solver.max_iterations)
    return BuiltExperiment(cfg, system, ts, density, problem, initial_law_kwargs, solve_kwargs)

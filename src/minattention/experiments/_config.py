"""Experiment configurations (TOML) as validated, frozen dataclasses.

An experiment file has up to eight tables; every key is listed below with its type and default. Only
``[task] x_init`` and ``[task] goal`` are required; everything else defaults to the paper's
Experiment 1 setting (Section IV; values the paper leaves out: docs/paper-errata-and-choices.md#missing-values). The shipped
files ``experiment1.toml`` and ``experiment2.toml`` spell every key out.

::

    name = "experiment1"             # optional; default: the file's stem
    description = "..."              # optional

    [system]       name ("arm" default | "double_integrator" | "pendulum" | "cartpole" |
                   "unicycle" | "planar_quadrotor") or file/module + class, and [system.params]
                   (see :mod:`._system`); for a system other than the arm the vectors below have
                   its n / p / m entries, [task] horizon and intervals are required, the box
                   defaults to its state_box, cells to 64, P_f to "output", R to I
    [arm]          gravity (m/s², 0), M1 M2 L1 L2 S1 S2 I1 I2, viscosity [[2x2]] (ArmParams)
    [task]         x_init [4] (rad, rad/s; required), goal φ_f [4] (m, m/s; required),
                   horizon T (s, 0.5), intervals (40), elbow ("down" | "up")
    [grid]         state_lower [4], state_upper [4] (the box X), cells [4] (256 each)
    [density]      kernel ("cosine" | "peskin4"), half_width (cells; 4), spread ([n], rho0's
                   half-width in state units; default half_width cells when half_width is given,
                   else 1/64 of the box width), particles (256), seed (0)
    [initial_law]  P_f ("position" | "printed" | "end_effector" | [[4x4]] | [4] diagonal),
                   R ([[2x2]] | [2] diagonal), lqr_method, max_iterations ("auto" = max(200,
                   25 intervals) | integer), tolerance (iLQR)
    [cost]         gamma (1e6), attention_domain, time_derivative, time_stencil,
                   attention_weight, state_attention_weight, time_attention_weight, substeps,
                   control_weight (0 | [[m x m]] | [m] diagonal: R of the effort term of eta)
    [solver]       method ("gradient" | "paper"), optimizer, epsilon0 (2e-3), epsilon_tol
                   (5e-5), max_iterations (500), max_halvings, rescale, spline_basis ("auto" |
                   "none" = K, v at the grid points | integer), history_size,
                   paper_update, line_search_exit, density_solver
    [target]       density ("none" = the goal | "gaussian" | "smoothed_delta" | "mixture" |
                   "empirical"), mean [n], covariance ([[n x n]] | [n] diagonal; gaussian),
                   spacing ([n]; smoothed_delta, default the grid's), kernel (smoothed_delta),
                   weights [K], means [[K x n]], covariances (mixture), samples [[M x n]],
                   bandwidth (empirical): match rho(x, T) to this density psi, gamma * integral
                   (rho_T - psi)^2 dx (needs optimizer "lbfgs" or "descent"); the initial law
                   heads for psi's mean
    [limits]       control_lower [m], control_upper [m] (N·m for the arm), state_lower [n],
                   state_upper [n] (inf / -inf: no bound on a component), method ("penalty" |
                   "saturation": the plant applies sat(K x + v)), weight (1e6), tolerance
                   (0.05 of a bound's width; beyond it: status bounds_not_met), presolve
                   ("penalty" | "unbounded" | "none": a saturated run's first stage): bounds over the
                   whole cloud; the initial law's iLQR is then box-constrained

Every problem is reported as a :class:`~minattention.errors.ConfigError` whose message names the
file, the key (``[table] key``), the value found and what is accepted.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from .._initial_law import resolve_output
from ..errors import ConfigError
from ._build import BuiltExperiment, arm_params, build_experiment, build_solver, system_of
from ._schema import (
    ALIASES,
    GENERAL_CELLS,
    SPREAD_FRACTION,
    schema_for,
    _SCHEMA,
    _TOP_LEVEL,
    ArmConfig,
    CostConfig,
    DensityConfig,
    ExperimentConfig,
    GridConfig,
    InitialLawConfig,
    SolverConfig,
    LimitsConfig,
    StudyConfig,
    TargetConfig,
    TaskConfig,
    _Bad,
    _fmt,
    _keys,
)
from ._system import SystemConfig, load_system, parse_system, system_to_dict

__all__ = [
    "ExperimentConfig",
    "ArmConfig",
    "TaskConfig",
    "GridConfig",
    "DensityConfig",
    "InitialLawConfig",
    "CostConfig",
    "SolverConfig",
    "TargetConfig",
    "LimitsConfig",
    "StudyConfig",
    "BuiltExperiment",
    "SystemConfig",
    "system_of",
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
    sc = parse_system(data.get("system"), source)
    schema, defaults, required = _SCHEMA, {}, {}
    if not sc.is_arm:
        schema, defaults, required = _general_schema(data, sc, source)
    sections = {}
    for table, (cls, fields) in schema.items():
        raw = data.get(table, {})
        if not isinstance(raw, Mapping):
            raise ConfigError(
                f"{source}: {table} = {_fmt(raw)}: expected a table [{table}] with keys {_keys(fields)}"
            )
        raw, written = _unaliased(raw, table, fields, source)
        bad = [k for k in raw if k not in fields]
        if bad:
            aliases = ALIASES.get(table, {})
            also = f" (also: {', '.join(f'{a} = {k}' for a, k in aliases.items())})" if aliases else ""
            raise ConfigError(
                f"{source}: unknown key {bad[0]!r} in [{table}]; accepted keys: {_keys(fields)}{also}"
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
                        f"{source}: [{table}] {written.get(f.name, f.name)} = {_fmt(raw[f.name])} ({got}): expected {exc}"
                    ) from None
            elif f.name in required.get(table, ()):
                raise ConfigError(
                    f"{source}: missing required key {f.name!r} in [{table}] (required for system "
                    f"{sc.label}: {required[table][f.name]}); expected {check.desc}"
                )
            elif f.name in defaults.get(table, {}):
                values[f.name] = defaults[table][f.name]
            elif f.default is dataclasses.MISSING:
                raise ConfigError(
                    f"{source}: missing required key {f.name!r} in [{table}]; expected {check.desc}"
                )
        sections[table] = cls(**values)
    cfg = _resolve_density(ExperimentConfig(name=name, description=description, source=source, system=sc, **sections))
    _check_consistency(cfg)
    return cfg


def _resolve_density(cfg: ExperimentConfig) -> ExperimentConfig:
    """ρ0's kernel half-width (cells; the kernel's default) and its ``spread`` (state units): as
    given; else ``half_width`` cells of the grid when half_width is given; else
    :data:`SPREAD_FRACTION` of the box width, independent of ``[grid] cells``."""
    d = cfg.density
    w = d.half_width if d.half_width is not None else (2.0 if d.kernel == "peskin4" else 4.0)
    spread = d.spread
    if spread is None:
        lo, hi = np.array(cfg.grid.state_lower), np.array(cfg.grid.state_upper)
        width = hi - lo
        spread = w * width / np.array(cfg.grid.cells) if d.half_width is not None else SPREAD_FRACTION * width
        spread = tuple(float(v) for v in spread)
    return dataclasses.replace(cfg, density=dataclasses.replace(d, half_width=w, spread=spread))


def _unaliased(raw: Mapping[str, Any], table: str, fields, source: str) -> tuple[dict, dict]:
    """``raw`` with Python's spelling of a key (:data:`ALIASES`) replaced by the file's, and
    {key: the spelling written} for the messages; both spellings at once are refused."""
    aliases = {a: k for a, k in ALIASES.get(table, {}).items() if a not in fields and k in fields}
    out, written = dict(raw), {}
    for alias, key in aliases.items():
        if alias in out:
            if key in out:
                raise ConfigError(f"{source}: [{table}] {alias} and {key} are one option (Python and file spellings); "
                                  "give one of them")
            out[key] = out.pop(alias)
            written[key] = alias
    return out, written


def _general_schema(data: Mapping[str, Any], sc, source: str):
    """(schema, defaults, required) of a system other than the arm: vector lengths from its n,
    m, p; the box from its ``state_box``; cells 64; P_f "output", R = I; horizon and intervals
    required; the arm-only [arm] and [task] elbow refused."""

    if "arm" in data:
        raise ConfigError(f"{source}: [arm] applies to the arm only, not to system {sc.label}; "
                          "give its parameters in [system.params]")
    task = data.get("task", {})
    if isinstance(task, Mapping) and "elbow" in task:
        raise ConfigError(f"{source}: [task] elbow applies to the arm only, not to system {sc.label}")
    system = load_system(sc, source)
    n, m = int(system.state_dim), int(system.control_dim)
    p = resolve_output(system)[1]
    box = getattr(system, "state_box", None)
    defaults = {"grid": {"cells": (GENERAL_CELLS,) * n},
                "initial_law": {"P_f": "output", "R": tuple(tuple(float(i == j) for j in range(m)) for i in range(m))}}
    required = {"task": {"horizon": "no default horizon", "intervals": "no default grid"}}
    if box is not None:
        defaults["grid"].update(state_lower=tuple(float(v) for v in box[0]), state_upper=tuple(float(v) for v in box[1]))
    else:
        reason = f"{type(system).__name__} has no state_box"
        required["grid"] = {"state_lower": reason, "state_upper": reason}
    return schema_for(n, m, p, arm=False), defaults, required


def _check_consistency(cfg: ExperimentConfig) -> None:
    """Checks across keys (of a configuration whose density is resolved): box, x_init inside it,
    kernel half-width, reachable goal, mass matrix."""
    src = cfg.source
    lo, hi = np.array(cfg.grid.state_lower), np.array(cfg.grid.state_upper)
    if np.any(hi <= lo):
        raise ConfigError(
            f"{src}: [grid] state_upper = {list(cfg.grid.state_upper)} must exceed state_lower = "
            f"{list(cfg.grid.state_lower)} in every dimension"
        )
    kernel, w = cfg.density.kernel, cfg.density.half_width
    if kernel == "peskin4" and w not in (None, 2.0):
        raise ConfigError(
            f"{src}: [density] half_width = {w!r}: the 'peskin4' kernel has the fixed half-width 2 "
            "(leave half_width out or set it to 2)"
        )
    _check_study(cfg)
    radius = np.array(cfg.density.spread)  # resolved (_resolve_density)
    x0 = np.array(cfg.task.x_init)
    if np.any(x0 - radius < lo) or np.any(x0 + radius > hi):
        raise ConfigError(
            f"{src}: [task] x_init = {list(cfg.task.x_init)}: the initial density's support "
            f"(x_init ± {radius.tolist()}) must lie inside the state box [{lo.tolist()}, {hi.tolist()}]"
        )
    if not cfg.system.is_arm:
        _check_solver(cfg)
        return
    L1, L2 = cfg.arm.L1, cfg.arm.L2
    r = math.hypot(cfg.task.goal[0], cfg.task.goal[1])
    if not (abs(L1 - L2) + 1e-9 < r < L1 + L2 - 1e-9):
        raise ConfigError(
            f"{src}: [task] goal = {list(cfg.task.goal)}: the hand position is {r:.4g} m from the "
            f"shoulder; the arm reaches only {abs(L1 - L2):.4g} m < r < {L1 + L2:.4g} m"
        )
    _check_solver(cfg)
    try:
        arm_params(cfg)
    except Exception as exc:  # InputValueError from ArmParams
        raise ConfigError(f"{src}: [arm] {exc}") from None


def _check_study(cfg: ExperimentConfig) -> None:
    """[study]: goal_lower and goal_upper together, lower <= upper in every component."""
    src, st = cfg.source, cfg.study
    if (st.goal_lower is None) != (st.goal_upper is None):
        given, missing = ("goal_lower", "goal_upper") if st.goal_upper is None else ("goal_upper", "goal_lower")
        raise ConfigError(f"{src}: [study] {given} needs {missing} too (the goal region is the box between them)")
    if st.goal_lower is not None:
        bad = [i for i, (a, b) in enumerate(zip(st.goal_lower, st.goal_upper)) if not a <= b]
        if bad:
            i = bad[0]
            raise ConfigError(
                f"{src}: [study] goal_lower[{i}] = {st.goal_lower[i]:g} must be <= goal_upper[{i}] = "
                f"{st.goal_upper[i]:g} (goal_lower = {_fmt(list(st.goal_lower))}, goal_upper = {_fmt(list(st.goal_upper))})"
            )


def _check_solver(cfg: ExperimentConfig) -> None:
    src = cfg.source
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
    _check_target(cfg, len(cfg.grid.state_lower))
    _check_limits(cfg)
    if cfg.solver.method == "paper" and np.any(np.asarray(cfg.cost.control_weight) != 0):
        raise ConfigError(
            f"{src}: [cost] control_weight = {_fmt(_plain(cfg.cost.control_weight))}: the effort term cannot be "
            "minimised by [solver] method = 'paper' (the paper's update has none); use method = 'gradient' or 0"
        )


def _check_limits(cfg: ExperimentConfig) -> None:
    """[limits]: each lower below its upper; saturation needs control bounds; a solver that honours them."""
    src, lim = cfg.source, cfg.limits
    for lo_key, hi_key in (("control_lower", "control_upper"), ("state_lower", "state_upper")):
        lo, hi = getattr(lim, lo_key), getattr(lim, hi_key)
        if lo is not None and hi is not None:
            bad = [i for i, (a, b) in enumerate(zip(lo, hi)) if not a < b]
            if bad:
                i = bad[0]
                raise ConfigError(
                    f"{src}: [limits] {lo_key}[{i}] = {lo[i]:g} must be < {hi_key}[{i}] = {hi[i]:g} "
                    f"({lo_key} = {_fmt(list(lo))}, {hi_key} = {_fmt(list(hi))})"
                )
    controls = [v for v in (lim.control_lower, lim.control_upper) if v is not None]
    if lim.method == "saturation" and not any(math.isfinite(x) for v in controls for x in v):
        raise ConfigError(
            f"{src}: [limits] method = 'saturation' needs finite control bounds: give [limits] control_lower "
            "and/or control_upper, or use method = 'penalty'"
        )
    if lim.active and cfg.solver.method == "paper":
        raise ConfigError(
            f"{src}: [limits] cannot be honoured by [solver] method = 'paper' (the paper's update has no bound "
            "term); use method = 'gradient'"
        )


def _check_target(cfg: ExperimentConfig, n: int) -> None:
    """[target]: the keys its density kind needs, of the state dimension n; a solver that applies."""
    src, t = cfg.source, cfg.target
    problem = t.problem(n)  # the keys of its density kind and their sizes (TargetConfig.problem)
    if problem is not None:
        raise ConfigError(f"{src}: {problem}")
    if t.density != "none" and (cfg.solver.method == "paper" or cfg.solver.optimizer == "gauss_newton"):
        what = "method = 'paper'" if cfg.solver.method == "paper" else "optimizer = 'gauss_newton'"
        raise ConfigError(
            f"{src}: [target] density = {t.density!r} cannot be solved with [solver] {what}: the "
            "density term is not a sum of squares; set [solver] method = 'gradient' and optimizer = 'lbfgs' (or 'descent')"
        )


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
    """The config as a JSON/TOML-friendly nested dict (tuples become lists; None is kept).

    The arm's configurations have no ``system`` key (as before the ``[system]`` table existed);
    other systems have ``system`` and neither ``arm`` nor ``[task] elbow``."""
    out: dict[str, Any] = {"name": cfg.name, "description": cfg.description}
    general = not cfg.system.is_arm
    if general:
        out["system"] = system_to_dict(cfg.system)
    for table in _SCHEMA:
        if general and table == "arm":
            continue
        if table == "limits" and cfg.limits == LimitsConfig():
            continue  # no bounds: the dict (and config_hash) of an unbounded config as before [limits]
        if table == "study" and cfg.study == StudyConfig():
            continue  # no goal region: the dict (and config_hash) as before [study]
        section = getattr(cfg, table)
        out[table] = {f.name: _plain(getattr(section, f.name)) for f in dataclasses.fields(section)
                      if not (general and table == "task" and f.name == "elbow")
                      and not (table == "target" and f.name in _LATER_TARGET_KEYS and getattr(section, f.name) is None)}
    return out


#: [target] keys added after the first release: left out of the dict (and config_hash) while
#: unset, so a configuration without them saves and hashes as before (a run folder resumes).
_LATER_TARGET_KEYS = ("weights", "means", "covariances", "samples", "bandwidth")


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
    if "system" in data:
        sysd = dict(data["system"])
        params = sysd.pop("params", {})
        lines += ["", "[system]"] + [f"{key} = {_toml_value(value)}" for key, value in sysd.items()]
        if params:
            lines += ["", "[system.params]"] + [f"{key} = {_toml_value(value)}" for key, value in params.items()]
    for table in _SCHEMA:
        if table not in data:
            continue
        lines += ["", f"[{table}]"]
        lines += [f"{key} = {_toml_value(value)}" for key, value in data[table].items() if value is not None]
    return "\n".join(lines) + "\n"


#: The keys a run folder's ``config.json`` adds to the configuration (the application writes them).
SAVED_KEYS = ("hash", "source")


def config_from_saved(saved: Mapping[str, Any], source: str = "<config.json>") -> ExperimentConfig:
    """The configuration of a run folder's ``config.json`` (:func:`config_to_dict` plus its
    ``hash`` and ``source``, which are left out)."""
    return config_from_dict({k: v for k, v in saved.items() if k not in SAVED_KEYS}, source)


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


def _schema_of(cfg: ExperimentConfig):
    if cfg.system.is_arm:
        return _SCHEMA

    system = system_of(cfg)
    return schema_for(system.state_dim, system.control_dim, resolve_output(system)[1], arm=False)


def with_overrides(cfg: ExperimentConfig, source: str = "command line", **changes: Any) -> ExperimentConfig:
    """A copy of ``cfg`` with some values replaced, validated like the file's values.

    Keys: ``x_init``, ``goal``, ``particles``, ``seed``, ``method``, ``max_iterations``, ``tolerance`` (ε_tol),
    ``step_size`` (ε0), ``optimizer``, ``gravity``, ``elbow``; ``None`` values are ignored. ``method =
    "paper"`` resets an integer ``spline_basis`` to ``"auto"`` (Algorithm 1 updates grid values).
    """
    data = config_to_dict(cfg)
    for key, value in changes.items():
        if value is None:
            continue
        if key not in _OVERRIDES:
            raise ConfigError(f"{source}: unknown override {key!r}; accepted: {_keys(_OVERRIDES)}")
        table, field = _OVERRIDES[key]
        if table not in data or field not in data[table]:
            raise ConfigError(f"{source}: {key} applies to the arm only, not to system {cfg.system.label}")
        try:
            _schema_of(cfg)[table][1][field](value)
        except _Bad as exc:
            raise ConfigError(f"{source}: {key} = {_fmt(value)}: expected {exc}") from None
        data[table][field] = value
    if changes.get("method") == "paper" and isinstance(data["solver"].get("spline_basis"), int):
        data["solver"]["spline_basis"] = "auto"  # Algorithm 1 updates grid values: a basis size does not apply
    new = config_from_dict(data, cfg.source)
    return dataclasses.replace(new, name=cfg.name, description=cfg.description)



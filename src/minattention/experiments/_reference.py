"""What each configuration key means: the commented template (``minattention config
--template``) and the config reference page of the documentation, both generated from the
schema (``_SCHEMA``: tables, keys, checkers and their ``desc``; the dataclass defaults) so they
cannot drift from what the loader accepts.

:data:`KEY_DOCS` adds a short meaning (with units) per key. A key of ``_SCHEMA`` without an entry
is still listed, with what the loader accepts and its default; ``tests/test_config_reference.py``
asks for an entry for every key.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import re
from pathlib import Path
from typing import Any

import numpy as np

from .._initial_law import resolve_output
from ..errors import ConfigError, InputValueError
from ..systems import variable_names
from ._config import _toml_value, config_to_dict, experiment_config
from ._schema import ALIASES, ExperimentConfig, GENERAL_CELLS, _SCHEMA, schema_for
from ._system import LIBRARY_NAMES, load_system, parse_system, system_to_dict

__all__ = ["KEY_DOCS", "config_template", "config_reference_markdown", "system_config_template", "parse_system_spec"]

_E = "docs/paper-errata-and-choices.md"

#: table -> key -> meaning (units; where the value comes from).
KEY_DOCS: dict[str, dict[str, str]] = {
    "arm": {
        "gravity": "gravitational acceleration along +X (m/s²); 0: horizontal plane, as in the paper",
        "M1": "mass of link 1 (kg)", "M2": "mass of link 2 (kg)",
        "L1": "length of link 1 (m)", "L2": "length of link 2 (m)",
        "S1": "joint 1 to the centre of mass of link 1 (m)", "S2": "joint 2 to the centre of mass of link 2 (m)",
        "I1": "inertia of link 1 about its joint (kg m²)", "I2": "inertia of link 2 about its joint (kg m²)",
        "viscosity": "joint viscous friction matrix B, 2x2 (N m s/rad)",
    },
    "task": {
        "x_init": "start state (q1, q2, q̇1, q̇2) in rad, rad/s (required)",
        "goal": "goal hand state φ_f = (X, Y, Ẋ, Ẏ) in m, m/s (required)",
        "horizon": "final time T (s)",
        "intervals": "number of time intervals of the grid (T+1 grid points)",
        "elbow": "inverse-kinematics branch of the iLQR reference motion ('down': q2 > 0)",
    },
    "grid": {
        "state_lower": "lower corner of the state box X (rad, rad, rad/s, rad/s)",
        "state_upper": "upper corner of the state box X",
        "cells": "grid cells per dimension (the density's spacing h = box / cells)",
    },
    "density": {
        "kernel": "kernel of the smoothed Dirac delta ρ0 at x_init",
        "half_width": "support half-width of ρ0 in kernel cells (empty: the kernel's default, 4 cosine, 2 peskin4)",
        "spread": "ρ0's support half-width per state, in state units (empty: half_width grid cells when "
                  "half_width is given, else 1/64 of the box width; independent of cells)",
        "particles": "Monte Carlo particles N drawn from ρ0 (trackmax)",
        "seed": "seed of the particle draw (the same seed gives the same particles)",
    },
    "initial_law": {
        "P_f": f"TV-LQR terminal weight: 'position' = diag(1e5, 1e5, 1, 1), 'printed' = the paper's "
               f"diag(1e5, 1, 1e5, 1), 'end_effector', or a matrix ({_E}#pf-ordering)",
        "R": "TV-LQR control weight (2x2 or its diagonal)",
        "lqr_method": "Riccati recursion of the TV-LQR law: 'discrete' (of the RK4 step) or 'continuous'",
        "max_iterations": "iLQR iteration cap of the reference motion (\"auto\": max(200, 25 intervals); iLQR "
                          "stops earlier at its own convergence test, and the run says when the cap stopped it)",
        "tolerance": "iLQR stops when the predicted relative decrease falls below this",
    },
    "cost": {
        "gamma": "terminal weight γ of E‖φ(x_T) − φ_f‖²_W in η, W = diag(1/s²) with s the output's scale "
                 "(the arm: W = I); iLQR's terminal weight is γ W too",
        "attention_domain": f"'density': attention weighted by ρ (from the particles); 'box': ∫ over X, "
                            f"as printed ({_E}#attention-domain)",
        "time_derivative": f"'total': du/dt = K̇x + K f + v̇ along trajectories; 'partial': K̇x + v̇ "
                           f"({_E}#time-derivative)",
        "time_stencil": f"'difference': exact ∫ for u linear between grid points; 'centred': printed, "
                        f"blind to zig-zag ({_E}#centred-stencil)",
        "attention_weight": "weight of both attention terms",
        "state_attention_weight": "weight of ∫∫ρ‖∂u/∂x‖²",
        "time_attention_weight": "weight of ∫∫ρ‖∂u/∂t‖²",
        "substeps": "RK4 steps per time interval",
        "control_weight": "R of the optional effort term Σ_k Δt_k mean_i uᵀRu of η over the applied (for "
                          "method = \"saturation\": saturated) controls, units of η per u² per s; a number r "
                          "means r·I; 0: none, the paper's η",
    },
    "target": {
        "density": "the density ψ that ρ(x, T) is matched to: \"none\" (the goal φ_f instead), "
                   "\"gaussian\", \"smoothed_delta\", \"mixture\" (Gaussian mixture) or \"empirical\" (kernel "
                   "density estimate of samples); the terminal term becomes γ ∫(ρ_T − ψ)² dx",
        "mean": "ψ's mean (gaussian) or centre (smoothed_delta) [n], in state units",
        "covariance": "ψ's covariance [n × n] (or its diagonal [n]), in state units squared (gaussian)",
        "spacing": "ψ's kernel spacing h [n] per state (smoothed_delta); default the grid's spacing",
        "kernel": "ψ's kernel (smoothed_delta): \"cosine\" or \"peskin4\"",
        "weights": "mixture: the components' weights w [K] (> 0; normalised to sum 1)",
        "means": "mixture: the components' means μ_k [[K × n]], in state units",
        "covariances": "mixture: the components' covariances Σ_k [[K × n × n]] (or their diagonals "
                       "[[K × n]]), in state units squared; ∫ψ² = Σ_ij w_i w_j N(μ_i; μ_j, Σ_i + Σ_j)",
        "samples": "empirical: the samples x_j [[M × n]] of ψ = (1/M) Σ_j N(x; x_j, H), in state units",
        "bandwidth": "empirical: the kernel's standard deviation h per state ([n] or one number, state "
                     "units; H = diag(h²)); left out: Scott's rule H = M^(−2/(n+4)) × the samples' "
                     "covariance (needs M > n); ∫ψ² = (1/M²) Σ_ij N(x_i; x_j, 2H)",
    },
    "limits": {
        "control_lower": "lower bound [m] on each control component over the whole cloud (N·m for the arm; -inf: none)",
        "control_upper": "upper bound [m] on each control component (inf: none)",
        "state_lower": "lower limit [n] on chosen state components (joint angles, velocities; -inf: none)",
        "state_upper": "upper limit [n] on chosen state components (inf: none)",
        "method": "how control bounds are honoured: \"penalty\" (a smooth penalty on the particles) or "
                  "\"saturation\" (the plant applies sat(K x + v))",
        "weight": "weight w of the bound penalty w Σ_k Δt_k mean_i ‖violation‖² in η",
        "tolerance": "a converged solve whose law breaks a bound on N held-out particles (seed + 1) by more "
                     "than this fraction of the bound's magnitude max(|lower|, |upper|) ends with status "
                     "bounds_not_met (the detail gives the tolerance in the bound's units)",
        "presolve": "with method = \"saturation\": the first stage the bounded solve starts from: \"penalty\" "
                    "(the same bounds as a penalty), \"unbounded\" (no control bounds) or \"none\" (the initial law)",
    },
    "solver": {
        "method": "'gradient': exact gradient of η (see optimizer); 'paper': Algorithm 1",
        "optimizer": "with method 'gradient': 'gauss_newton' (Levenberg–Marquardt on η = ‖r‖², the "
                     "default), 'lbfgs', 'descent' (the paper's line search on the exact gradient)",
        "epsilon0": "first step size ε0 (lbfgs, descent, paper)",
        "epsilon_tol": "stop when |Δη|/η ≤ epsilon_tol (the paper's rule)",
        "max_iterations": "iteration cap (0: evaluate the start law only)",
        "max_halvings": "step halvings (damping increases for gauss_newton) before a line search fails",
        "rescale": "lbfgs, descent: scale the first step by the gradient norm",
        "spline_basis": f"'auto': 16 clamped cubic B-spline coefficients per entry of K(t), v(t); 'none': "
                        f"every grid value (in Python None or 'none', the same); or a count ({_E}#parametrisation)",
        "history_size": "lbfgs: number of stored correction pairs",
        "paper_update": f"method 'paper': 'printed' or 'corrected' sign of the update ({_E}#algorithm1-signs)",
        "line_search_exit": f"method 'paper': 'accepted' (η must fall) or 'printed' ({_E}#line-search-exit)",
        "density_solver": f"method 'paper': ρ along trajectories, 'characteristic' or 'monte_carlo' "
                          f"({_E}#algorithm2-density)",
    },
}

KEY_DOCS["study"] = {
    "goal_lower": "sweep --goals: lower corner [p] of the goal region in output space (φ_f drawn uniformly "
                  "between goal_lower and goal_upper; left out: the system's sample_goals hook)",
    "goal_upper": "sweep --goals: upper corner [p] of the goal region (>= goal_lower in every component)",
}

_TOP_DOCS = {
    "name": "the experiment's name (output lines, result.json); default: the file's stem",
    "description": "free text, copied into result.json",
}


def _table_doc(table: str) -> str:
    doc = (_SCHEMA[table][0].__doc__ or "").strip().splitlines()
    text = re.sub(r":\w+:`~?(?:[\w.]*\.)?(\w+)`", r"\1", doc[0] if doc else "")
    return text.split(":", 1)[1].strip() if text.startswith("``[") and ":" in text else text


def _default(cls: type, key: str) -> Any:
    for f in dataclasses.fields(cls):
        if f.name == key:
            if f.default is not dataclasses.MISSING:
                return f.default
            if f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
                return f.default_factory()  # type: ignore[misc]
            return dataclasses.MISSING
    return dataclasses.MISSING


def _plain(value: Any) -> Any:
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    return value


def config_template(cfg: ExperimentConfig | None = None) -> str:
    """A commented TOML configuration that :func:`~minattention.experiments.load_config` reads
    back to ``cfg`` (default: Experiment 1). Every key of every table is written with its value,
    what it means and what is accepted; keys whose value is resolved on load are commented out."""

    cfg = cfg if cfg is not None else experiment_config(1)
    data = config_to_dict(cfg)
    lines = [
        "# minattention experiment configuration. Run it with",
        "#     minattention solve THIS_FILE.toml --out DIR",
        "# Every key is optional except [task] x_init and goal; a missing key takes the default shown",
        "# in the documentation's config reference (docs/config-reference.md).",
        "",
        f"name = {_toml_value(data['name'])}   # {_TOP_DOCS['name']}",
        f"description = {_toml_value(data['description'])}",
    ]
    for table, (cls, checkers) in _SCHEMA.items():
        lines += ["", f"# ---- {_table_doc(table)}", f"[{table}]"]
        docs = KEY_DOCS.get(table, {})
        for key, check in checkers.items():
            meaning = docs.get(key, "")
            accepted = getattr(check, "desc", "")
            comment = "; ".join(x for x in (meaning, f"accepted: {accepted}" if accepted else "") if x)
            # a table that config_to_dict leaves out when default ([limits] without bounds): its defaults
            section = data[table] if table in data else {f.name: _plain(getattr(cls(), f.name)) for f in dataclasses.fields(cls)}
            value = section.get(key)
            lines.append(f"# {comment}")
            if value is None:
                why = {"limits": "no bound", "study": "no goal region"}.get(table, "resolved on load")
                lines.append(f"# {key} = ...   (left out: {why})")
            else:
                lines.append(f"{key} = {_toml_value(value)}")
    return "\n".join(lines) + "\n"


def _md(text: str) -> str:
    return str(text).replace("|", "\\|")


def _code(value: Any) -> str:

    if value is dataclasses.MISSING:
        return "required"
    if value is None:
        return "resolved on load"
    return "`" + _md(_toml_value(_plain(value))) + "`"


def config_reference_markdown() -> str:
    """The config reference as Markdown: one table per ``[table]`` of the schema (key,
    default, accepted values, meaning)."""
    lines = [
        "# Config reference",
        "",
        "*Generated from the configuration schema (`minattention.experiments._schema._SCHEMA`) when the",
        "documentation is built: it lists exactly what the loader accepts.*",
        "",
        "An experiment file is TOML with the top-level keys `name` and `description` and one table per",
        "section below. Only `[task] x_init` and `[task] goal` are required; every other key defaults",
        "to the paper's Experiment 1 setting. An unknown key, a wrong type or a value out of range is",
        "refused with one line naming the file, `[table] key`, the value and what is accepted.",
        "`minattention config --template [--experiment N]` prints a complete commented file.",
        "",
        "| top-level key | meaning |",
        "|---|---|",
    ]
    lines += [f"| `{k}` | {_md(v)} |" for k, v in _TOP_DOCS.items()]
    for table, (cls, checkers) in _SCHEMA.items():
        anchor = table.replace("_", "-")
        lines += ["", f"## `[{table}]` {{#{anchor}}}", "", _md(_table_doc(table)), "",
                  "| key | default | accepted | meaning |", "|---|---|---|---|"]
        docs = KEY_DOCS.get(table, {})
        for key, check in checkers.items():
            lines.append(f"| `{key}` | {_code(_default(cls, key))} | {_md(getattr(check, 'desc', ''))} | "
                         f"{_md(docs.get(key, ''))} |")
        if ALIASES.get(table):
            lines += ["", "Also accepted, Python's spelling of the same option: " + ", ".join(
                f"`{alias}` for `{key}`" for alias, key in ALIASES[table].items()) + "."]
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------ a template for any system
def parse_system_spec(spec: str):
    """The :class:`SystemConfig` of ``minattention config --template --system SPEC``: a library
    name (``pendulum``, ...), ``FILE.py:CLASS`` (a path, absolute or relative to the current
    folder) or ``MODULE:CLASS``. A ConfigError line otherwise."""

    spec = str(spec).strip()
    if spec in LIBRARY_NAMES:
        return parse_system({"name": spec}, "--system")
    where, sep, cls = spec.rpartition(":")
    if not sep or not where or not cls:
        raise ConfigError(
            f"--system {spec!r}: expected a library system ({', '.join(LIBRARY_NAMES)}), FILE.py:CLASS or MODULE:CLASS"
        )

    key = "file" if where.endswith(".py") or Path(where).is_file() else "module"
    return parse_system({key: where, "class": cls}, "command line")


def _vector_text(values) -> str:

    return _toml_value([float(v) for v in values])


def system_config_template(sc, source: str = "--system") -> str:
    """A commented TOML configuration for the system of ``sc`` (a
    :class:`~minattention.experiments.SystemConfig`; the arm: :func:`config_template`).

    Every key of every table is listed with what it means and accepts, its vectors sized to the
    system's n states, m controls and p outputs. Active lines: ``[system]``, ``[task] horizon``
    and ``intervals`` (required for a system other than the arm) and the ``[grid]`` box when the
    system has a ``state_box``. ``[task] x_init`` and ``goal`` are commented out, marked
    REQUIRED (so is the box of a system without ``state_box``); every other key is commented out
    with its default, so the loader's defaults for the system apply until it is uncommented.
    Uncommenting x_init and goal gives a file that :func:`~minattention.experiments.load_config`
    reads."""

    if sc.is_arm:
        return config_template()
    system = load_system(sc, source)
    kind = type(system).__name__
    n, m = int(system.state_dim), int(system.control_dim)
    output, p = resolve_output(system)
    names = variable_names(system)

    def labelled(kind_: str) -> str:
        pairs = zip(names[f"{kind_}_names"], names[f"{kind_}_units"])
        return ", ".join(f"{a} ({u})" if u else a for a, u in pairs)

    states, controls = labelled("state"), labelled("control")
    full = _is_full_state(output, n, p)
    box = getattr(system, "state_box", None)
    schema = schema_for(n, m, p, arm=False)
    meanings = {
        "task": {
            "x_init": f"start state [{n}]: {states}",
            "goal": (f"goal state φ_f [{p}]: {states}" if full else f"goal φ_f = output(x_T) [{p}] of {kind}.output"),
            "horizon": "final time T (s); required for a system other than the arm",
            "intervals": "number of time intervals of the grid (T+1 grid points); required for a system other than the arm",
        },
        "grid": {
            "state_lower": f"lower corner of the state box X [{n}] ({states})",
            "state_upper": f"upper corner of the state box X [{n}]",
            "cells": f"grid cells per dimension [{n}] (the density's spacing h = box / cells; default {GENERAL_CELLS})",
        },
        "initial_law": {
            "P_f": "TV-LQR terminal weight: 'output' (J_φᵀ W J_φ, the default) or an n x n matrix",
            "R": f"control weight of iLQR and TV-LQR ({m}x{m} or its diagonal; default the identity)",
        },
        "limits": {
            "control_lower": f"lower bound [{m}] on each control ({controls}) over the whole cloud (-inf: none)",
            "control_upper": f"upper bound [{m}] on each control (inf: none)",
            "state_lower": f"lower limit [{n}] on chosen states ({states}; -inf: none)",
            "state_upper": f"upper limit [{n}] on chosen states (inf: none)",
        },
    }
    samples = {  # what a commented-out key shows where its default is sized by the system
        ("task", "x_init"): [0.0] * n, ("task", "goal"): [0.0] * p,
        ("grid", "state_lower"): [-1.0] * n, ("grid", "state_upper"): [1.0] * n,
        ("grid", "cells"): [GENERAL_CELLS] * n,
        ("initial_law", "P_f"): "output", ("initial_law", "R"): [[float(i == j) for j in range(m)] for i in range(m)],
        ("limits", "control_lower"): [-math.inf] * m, ("limits", "control_upper"): [math.inf] * m,
        ("limits", "state_lower"): [-math.inf] * n, ("limits", "state_upper"): [math.inf] * n,
    }
    sysd = system_to_dict(sc)
    params = sysd.pop("params", {})
    if sc.name is not None:
        label = sc.name
    else:

        label = Path(sc.file).stem if sc.file else str(sc.module).rpartition(".")[2]
    plural = lambda k, word: f"{k} {word}{'' if k == 1 else 's'}"
    lines = [
        f"# minattention experiment configuration for {sc.label}",
        f"# ({plural(n, 'state')}: {states}; {plural(m, 'control')}: {controls}; the goal on {plural(p, 'output')}).",
        "# Fill in the lines marked REQUIRED ([task] x_init and goal), then run it with",
        "#     minattention solve THIS_FILE.toml --out DIR",
        "# A commented-out key takes its default, shown (docs/config-reference.md); uncomment it to change it.",
        "",
        f"name = {_toml_value(label)}   # {_TOP_DOCS['name']}",
        f"description = {_toml_value('')}",
        "",
        "# ---- which system: a library name, or file (absolute, or relative to this file) / module and class",
        "[system]",
    ]
    lines += [f"{key} = {_toml_value(value)}" for key, value in sysd.items()]
    lines += ["", f"[system.params]   # keyword arguments of {kind}(...); the defaults shown"]
    lines += _param_lines(system, params)
    for table, (cls, checkers) in schema.items():
        if table == "arm":
            continue
        doc = "start state, goal φ_f, horizon T, grid intervals." if table == "task" else _table_doc(table)
        lines += ["", f"# ---- {doc}", f"[{table}]"]
        for key, check in checkers.items():
            if table == "task" and key == "elbow":
                continue
            meaning = meanings.get(table, {}).get(key) or KEY_DOCS.get(table, {}).get(key, "")
            accepted = getattr(check, "desc", "")
            lines.append("# " + "; ".join(x for x in (meaning, f"accepted: {accepted}" if accepted else "") if x))
            if table == "task" and key in ("x_init", "goal"):
                lines.append(f"# {key} = {_toml_value(samples[(table, key)])}   # REQUIRED: uncomment and set it")
            elif table == "task" and key in ("horizon", "intervals"):
                lines.append(f"{key} = {_toml_value(2.0 if key == 'horizon' else 40)}")
            elif table == "grid" and key in ("state_lower", "state_upper"):
                if box is not None:
                    lines.append(f"{key} = {_vector_text(box[0 if key == 'state_lower' else 1])}   # {kind}.state_box")
                else:
                    lines.append(f"# {key} = {_toml_value(samples[(table, key)])}   # REQUIRED: {kind} has no "
                                 "state_box; uncomment and set the box")
            elif (table, key) in samples:
                lines.append(f"# {key} = {_toml_value(samples[(table, key)])}")
            else:
                value = _default(cls, key)
                if value is None or value is dataclasses.MISSING:
                    why = {"limits": "no bound", "target": "used with a target density only",
                           "study": "no goal region"}.get(table, "resolved on load")
                    lines.append(f"# {key} = ...   (left out: {why})")
                else:
                    lines.append(f"# {key} = {_toml_value(_plain(value))}")
    return "\n".join(lines) + "\n"


def _is_full_state(output, n: int, p: int) -> bool:
    """Whether φ(x) = x (the goal is a state), checked at one point."""
    if p != n:
        return False

    x = np.linspace(0.3, 0.7, n) * np.arange(1, n + 1)
    try:
        return bool(np.allclose(np.asarray(output(x)), x))
    except Exception:
        return False


def _param_lines(system, given: dict) -> list[str]:
    """Commented ``name = default`` lines of the system class's constructor parameters whose
    defaults TOML can write (numbers, booleans, strings, lists of numbers)."""


    out = []
    try:
        sig = inspect.signature(type(system))
    except (TypeError, ValueError):
        return out
    for prm in sig.parameters.values():
        if prm.kind not in (prm.POSITIONAL_OR_KEYWORD, prm.KEYWORD_ONLY):
            continue
        value = given.get(prm.name, prm.default)
        try:
            text = None if value is inspect.Parameter.empty or value is None else _toml_value(_plain(value))
        except TypeError:
            text = None
        out.append(f"# {prm.name} = {text}" if text is not None else f"# {prm.name} = ...   (no default TOML can write)")
    return out


def template_for(system_spec: str | None = None, experiment: int | None = None) -> str:
    """The text of ``minattention config --template [--system SPEC] [--experiment N]``: the
    template of a system given as ``SPEC`` (:func:`system_config_template`), else of the paper's
    Experiment ``N`` (default 1; :func:`config_template`)."""

    if system_spec is not None:
        sc = parse_system_spec(system_spec)
        if not sc.is_arm:
            if experiment is not None:
                raise InputValueError(f"--experiment applies to the arm's template only, not with --system {system_spec}")
            return system_config_template(sc)
    return config_template(experiment_config(int(experiment or 1)))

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
import re
from typing import Any

from ._schema import _SCHEMA, ExperimentConfig

__all__ = ["KEY_DOCS", "config_template", "config_reference_markdown"]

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
        "half_width": "support half-width of ρ0 in grid cells (empty: the kernel's default, 4 cosine, 2 peskin4)",
        "particles": "Monte Carlo particles N drawn from ρ0 (trackmax)",
        "seed": "seed of the particle draw (the same seed gives the same particles)",
    },
    "initial_law": {
        "P_f": f"TV-LQR terminal weight: 'position' = diag(1e5, 1e5, 1, 1), 'printed' = the paper's "
               f"diag(1e5, 1, 1e5, 1), 'end_effector', or a matrix ({_E}#pf-ordering)",
        "R": "TV-LQR control weight (2x2 or its diagonal)",
        "lqr_method": "Riccati recursion of the TV-LQR law: 'discrete' (of the RK4 step) or 'continuous'",
        "max_iterations": "iLQR iteration cap of the reference motion",
        "tolerance": "iLQR stops when the predicted relative decrease falls below this",
    },
    "cost": {
        "gamma": "terminal weight γ of E‖φ(x_T) − φ_f‖² in η",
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
    },
    "target": {
        "density": "the density ψ that ρ(x, T) is matched to: \"none\" (the goal φ_f instead), "
                   "\"gaussian\" or \"smoothed_delta\"; the terminal term becomes γ ∫(ρ_T − ψ)² dx",
        "mean": "ψ's mean (gaussian) or centre (smoothed_delta) [n], in state units",
        "covariance": "ψ's covariance [n × n] (or its diagonal [n]), in state units squared (gaussian)",
        "spacing": "ψ's kernel spacing h [n] per state (smoothed_delta); default the grid's spacing",
        "kernel": "ψ's kernel (smoothed_delta): \"cosine\" or \"peskin4\"",
    },
    "limits": {
        "control_lower": "lower bound [m] on each control component over the whole cloud (N·m for the arm; -inf: none)",
        "control_upper": "upper bound [m] on each control component (inf: none)",
        "state_lower": "lower limit [n] on chosen state components (joint angles, velocities; -inf: none)",
        "state_upper": "upper limit [n] on chosen state components (inf: none)",
        "method": "how control bounds are honoured: \"penalty\" (a smooth penalty on the particles) or "
                  "\"saturation\" (the plant applies sat(K x + v))",
        "weight": "weight w of the bound penalty w Σ_k Δt_k mean_i ‖violation‖² in η",
        "tolerance": "a converged solve still breaking a bound by more than this fraction of the bound's "
                     "width on its particles ends with status bounds_not_met",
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
                        f"every grid value; or a count ({_E}#parametrisation)",
        "history_size": "lbfgs: number of stored correction pairs",
        "paper_update": f"method 'paper': 'printed' or 'corrected' sign of the update ({_E}#algorithm1-signs)",
        "line_search_exit": f"method 'paper': 'accepted' (η must fall) or 'printed' ({_E}#line-search-exit)",
        "density_solver": f"method 'paper': ρ along trajectories, 'characteristic' or 'monte_carlo' "
                          f"({_E}#algorithm2-density)",
    },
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
    from ._config import _toml_value, config_to_dict, experiment_config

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
                lines.append(f"# {key} = ...   (left out: {'no bound' if table == 'limits' else 'resolved on load'})")
            else:
                lines.append(f"{key} = {_toml_value(value)}")
    return "\n".join(lines) + "\n"


def _md(text: str) -> str:
    return str(text).replace("|", "\\|")


def _code(value: Any) -> str:
    from ._config import _toml_value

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
    return "\n".join(lines) + "\n"

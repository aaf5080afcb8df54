"""Shared by the zoo tests: solve a configuration with the defaults, as ``minattention solve``
does (the application's run, no files), and check what a user is promised."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from minattention.experiments import load_config
from minattention.app.run import run_experiment
from minattention.systems import output_scale

ROOT = Path(__file__).resolve().parents[1]
#: the start may cost at most this many times the TV-LQR law it comes from (issue: within 2x)
START_RATIO = 2.0


def solve_config(relative: str):
    """(config, result.json content) of a default run of the config at ``relative`` (repo root)."""
    cfg = load_config(ROOT / relative)
    run = run_experiment(cfg, None, figures=False)
    return cfg, run, run.to_json()


def check_zoo_case(relative: str, relative_error: float = 1e-2) -> dict:
    """Solve and assert: converged (a status that is not a stall or a bound breach), the start
    within START_RATIO of the TV-LQR law, iLQR converged, and the nominal terminal output error
    within ``relative_error`` of the output's scale in every component. Returns the numbers."""
    cfg, run, result = solve_config(relative)
    assert result["result"] == "converged", (relative, result["status"])
    assert result["converged"] is True
    assert result["start"]["eta_ratio_to_initial_law"] <= START_RATIO, result["start"]
    assert result["initial_law"]["ilqr_converged"], result["initial_law"]
    history = np.asarray(result["cost_history"])
    assert np.all(np.diff(history) < 0) and history[-1] < history[0]
    assert history[-1] < result["cost_terms"]["initial_law"]["total"]  # better than the law it came from
    problem = run.built.problem
    scale = output_scale(problem.system, problem.output, problem.state_lower, problem.state_upper)
    x_T = np.asarray(run.final.nominal_states)[-1]
    error = np.asarray(problem.output(x_T)) - np.asarray(problem.goal)
    assert np.all(np.abs(error) <= relative_error * scale), (relative, error, scale)
    return {"name": cfg.name, "iterations": result["iterations"], "start": result["cost_terms"]["start"]["total"],
            "initial_law": result["cost_terms"]["initial_law"]["total"], "final": history[-1],
            "error": float(np.linalg.norm(error))}

"""Experiment configurations: the shipped TOML files and the validator's error messages."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest

import minattention as ma
from minattention.errors import ConfigError
from minattention.experiments import (
    build_experiment,
    config_from_dict,
    config_hash,
    config_to_dict,
    experiment_config,
    experiment_path,
    load_config,
    parse_config,
    with_overrides,
)

EXP1_TEXT = experiment_path(1).read_text()


def write(tmp_path: Path, text: str, name: str = "user.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def edited(old: str, new: str) -> str:
    """Experiment 1's text with one line replaced (the line must exist)."""
    assert re.search(old, EXP1_TEXT, flags=re.M), old
    return re.sub(old, new, EXP1_TEXT, count=1, flags=re.M)


# ------------------------------------------------------------------------------ shipped files
def test_experiment1_holds_the_papers_values():
    cfg = experiment_config(1)
    assert cfg.name == "experiment1"
    assert cfg.task.x_init == (0.0, 0.0, 0.0, 0.0)
    assert cfg.task.goal == (-0.26, 0.40, 0.0, 0.0)
    assert cfg.task.horizon == 0.5 and cfg.task.intervals == 40
    assert cfg.grid.state_lower == (-5.0, -5.0, -300.0, -300.0)
    assert cfg.grid.state_upper == (5.0, 5.0, 300.0, 300.0)
    assert cfg.grid.cells == (256,) * 4
    assert cfg.density.kernel == "cosine" and cfg.density.half_width == 4.0
    assert cfg.initial_law.R == ((0.4, 0.0), (0.0, 1.3565))
    assert cfg.cost.gamma == 1e6
    assert cfg.solver.epsilon0 == 2e-3 and cfg.solver.epsilon_tol == 5e-5
    np.testing.assert_allclose(cfg.ts, np.linspace(0, 0.5, 41), rtol=0, atol=0)


def test_experiment2_differs_from_experiment1_only_in_the_task():
    one, two = config_to_dict(experiment_config(1)), config_to_dict(experiment_config(2))
    assert two["task"]["x_init"] == [0.1, -0.1, 0.0, 0.0]
    assert two["task"]["goal"] == [-0.32, 0.27, 0.0, 0.0]
    differing = {t for t in one if one[t] != two[t]}
    assert differing == {"name", "description", "task"}


def test_build_uses_the_papers_density_and_problem_settings():
    built = build_experiment(experiment_config(1))
    ref = ma.paper_arm_initial_density(np.zeros(4))
    np.testing.assert_array_equal(np.asarray(built.density.spacing), np.asarray(ref.spacing))
    np.testing.assert_array_equal(np.asarray(built.density.center), np.asarray(ref.center))
    assert built.density.kernel == ref.kernel and built.density.radius == ref.radius == 4
    p = built.problem
    assert p.num_particles == 256 and p.seed == 0 and p.terminal_weight == 1e6
    assert (p.attention_domain, p.time_derivative, p.time_stencil) == ("density", "total", "difference")
    np.testing.assert_array_equal(np.asarray(p.goal), [-0.26, 0.40, 0.0, 0.0])
    kw = built.initial_law_kwargs
    assert kw["elbow"] == "down" and kw["P_f"] == "position"
    np.testing.assert_array_equal(kw["R"], np.diag([0.4, 1.3565]))
    assert built.solve_kwargs == dict(solver=ma.GaussNewton(spline_basis=16, max_halvings=30), tolerance=5e-5,
                                      max_iterations=500)
    assert tuple(p.grid_cells) == (256, 256, 256, 256) and p.grid == ma.paper.paper_arm_grid()


@pytest.mark.parametrize(
    "overrides, solver",
    [
        (dict(method="paper"), ma.PaperAlgorithm1(update="printed", line_search_exit="accepted", density="characteristic",
                                                  step_size=2e-3, max_halvings=30)),
        (dict(optimizer="lbfgs"), ma.LBFGS(history=10, rescale=True, step_size=2e-3, spline_basis=16)),
        (dict(optimizer="descent", step_size=1e-3), ma.Descent(step_size=1e-3, rescale=True, spline_basis=16)),
    ],
)
def test_the_solver_table_builds_the_solver_object(overrides, solver):
    assert build_experiment(with_overrides(experiment_config(1), **overrides)).solve_kwargs["solver"] == solver


def test_dict_round_trip_and_hash_are_stable():
    cfg = experiment_config(2)
    back = config_from_dict(config_to_dict(cfg), cfg.source)
    assert back == cfg
    assert config_hash(back) == config_hash(cfg)
    assert config_hash(with_overrides(cfg, particles=17)) != config_hash(cfg)


def test_a_minimal_user_file_gets_the_defaults(tmp_path):
    path = write(tmp_path, '[task]\nx_init = [0, 0, 0, 0]\ngoal = [-0.26, 0.40, 0, 0]\n', "mine.toml")
    cfg = load_config(path)
    ref = experiment_config(1)
    assert cfg.name == "mine"  # default: the file's stem
    for table in ("arm", "grid", "density", "cost"):
        assert getattr(cfg, table) == getattr(ref, table), table
    # iLQR's cap defaults to "auto" (max(200, 25 T)); the shipped file spells the 100 it was measured with
    assert dataclasses.replace(cfg.initial_law, max_iterations=100) == ref.initial_law
    assert cfg.initial_law.max_iterations == "auto" and ref.initial_law.max_iterations == 100
    assert build_experiment(cfg).initial_law_kwargs["max_iterations"] == 1000
    # left out, every [solver] key is the solver's own default, as in the shipped files but for
    # the basis: "auto" (the shipped file keeps the 16 it was measured with)
    assert dataclasses.replace(cfg.solver, spline_basis=16) == ref.solver and cfg.solver.spline_basis == "auto"
    assert cfg.task.x_init == (0.0, 0.0, 0.0, 0.0)  # integers accepted as floats


def test_matrix_and_diagonal_forms_are_accepted(tmp_path):
    text = edited(r'^P_f = "position"', "P_f = [[1e5, 0, 0, 0], [0, 1e5, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]")
    text = text.replace("R = [0.4, 1.3565]", "R = [[0.4, 0.0], [0.0, 1.3565]]")
    cfg = load_config(write(tmp_path, text))
    assert cfg.initial_law.P_f == ((1e5, 0, 0, 0), (0, 1e5, 0, 0), (0, 0, 1, 0), (0, 0, 0, 1))
    assert cfg.initial_law.R == experiment_config(1).initial_law.R
    np.testing.assert_array_equal(build_experiment(cfg).initial_law_kwargs["P_f"], np.diag([1e5, 1e5, 1, 1]))


def test_overrides_change_only_their_key():
    cfg = experiment_config(1)
    new = with_overrides(cfg, particles=32, seed=3, method="paper", max_iterations=7, tolerance=1e-3)
    assert (new.density.particles, new.density.seed) == (32, 3)
    assert (new.solver.method, new.solver.max_iterations, new.solver.epsilon_tol) == ("paper", 7, 1e-3)
    assert dataclasses.replace(new, density=cfg.density, solver=cfg.solver) == cfg
    assert with_overrides(cfg, particles=None) == cfg


# -------------------------------------------------------------------------------- bad configs
@pytest.mark.parametrize(
    "old, new, pattern",
    [
        (r"^epsilon0 = 2e-3", "epsilon0 = 2e-3\nepsilon = 1.0",
         r"unknown key 'epsilon' in \[solver\]; accepted keys: density_solver, epsilon0, epsilon_tol, "),
        (r"^\[solver\]", "[solvers]",
         r"unknown key 'solvers' at the top level; accepted: arm, cost, density, description, grid, initial_law"),
        (r"^goal = .*$", "", r"missing required key 'goal' in \[task\]; expected a list of 4 numbers"),
        (r"^x_init = .*$", "", r"missing required key 'x_init' in \[task\]"),
        (r"^intervals = 40", 'intervals = "40"', r"\[task\] intervals = '40' \(str\): expected an integer >= 1"),
        (r"^intervals = 40", "intervals = 40.0", r"\[task\] intervals = 40.0 \(float\): expected an integer >= 1"),
        (r"^gamma = 1e6", "gamma = true", r"\[cost\] gamma = True \(bool\): expected a finite number > 0"),
        (r"^gamma = 1e6", "gamma = -1.0", r"\[cost\] gamma = -1.0 \(float\): expected a finite number > 0"),
        (r"^horizon = 0.5", "horizon = 0", r"\[task\] horizon = 0 \(int\): expected a finite number > 0"),
        (r"^x_init = .*$", "x_init = [0.0, 0.0, 0.0]", r"\[task\] x_init = \[0.0, 0.0, 0.0\] \(list\): expected a list of 4 numbers"),
        (r"^method = .*$", 'method = "newton"', r"\[solver\] method = 'newton' \(str\): expected one of 'gradient', 'paper'"),
        (r"^elbow = .*$", 'elbow = "left"', r"\[task\] elbow = 'left' \(str\): expected one of 'down', 'up'"),
        (r'^P_f = "position"', 'P_f = "diagonal"',
         r"\[initial_law\] P_f = 'diagonal' \(str\): expected one of 'position', 'printed', 'end_effector', or a symmetric"),
        (r"^R = .*$", "R = [0.4, -1.0]", r"\[initial_law\] R = \[0.4, -1.0\] \(list\): expected a symmetric positive-definite 2x2"),
        (r"^particles = 256", "particles = 0", r"\[density\] particles = 0 \(int\): expected an integer >= 1"),
        (r"^cells = .*$", "cells = [256, 256, 256, 0]", r"\[grid\] cells = .*expected a list of 4 integers >= 1"),
        (r"^kernel = .*$", 'kernel = "peskin4"', r"\[density\] half_width = 4.0: the 'peskin4' kernel has the fixed half-width 2"),
        (r"^x_init = .*$", "x_init = [4.95, 0.0, 0.0, 0.0]", r"\[task\] x_init = \[4.95, 0.0, 0.0, 0.0\]: the initial density's support"),
        (r"^goal = .*$", "goal = [0.7, 0.0, 0.0, 0.0]", r"\[task\] goal = \[0.7, 0.0, 0.0, 0.0\]: .* the arm reaches only 0.03 m < r < 0.63 m"),
        (r"^state_upper = .*$", "state_upper = [5.0, -5.0, 300.0, 300.0]", r"\[grid\] state_upper = .* must exceed state_lower"),
        (r"^rescale = true", 'rescale = "yes"', r"\[solver\] rescale = 'yes' \(str\): expected true or false"),
        (r'^spline_basis = 16', "spline_basis = 2",
         r"\[solver\] spline_basis = 2 \(int\): expected 'auto', 'none' or an integer >= 4"),
        (r'^spline_basis = 16', "spline_basis = 50", r"\[solver\] spline_basis = 50: at most intervals \+ 1 = 41"),
        (r'^spline_basis = 16', 'spline_basis = 16\nmethod = "paper"', r"invalid TOML: Cannot overwrite a value \(at line \d+"),
        (r"^\[arm\]", "arm = 3\n[arm_]", r"unknown key 'arm_' at the top level|arm = 3: expected a table"),
    ],
)
def test_bad_values_name_file_key_value_and_what_is_accepted(tmp_path, old, new, pattern):
    path = write(tmp_path, edited(old, new))
    with pytest.raises(ConfigError, match=pattern) as info:
        load_config(path)
    assert str(info.value).startswith(f"{path}: "), "the message must start with the file name"


def test_spline_basis_is_for_the_gradient_method_only(tmp_path):
    text = edited(r'^spline_basis = 16', "spline_basis = 16").replace('method = "gradient"', 'method = "paper"')
    with pytest.raises(ConfigError, match=r"\[solver\] spline_basis = 16: B-spline coefficients apply to method = 'gradient' only"):
        load_config(write(tmp_path, text))
    cfg = load_config(write(tmp_path, edited(r'^spline_basis = 16', 'spline_basis = "auto"')))
    assert build_experiment(cfg).solve_kwargs["solver"].spline_basis == "auto"
    assert build_experiment(experiment_config(1)).solve_kwargs["solver"].spline_basis == 16  # as measured
    # the command line's --method paper on Experiment 1 drops the basis size (grid values)
    assert with_overrides(experiment_config(1), method="paper").solver.spline_basis == "auto"
    none = load_config(write(tmp_path, edited(r'^spline_basis = 16', 'spline_basis = "none"')))
    assert build_experiment(none).solve_kwargs["solver"].spline_basis is None  # "none": grid values


def test_table_given_as_a_value(tmp_path):
    path = write(tmp_path, 'solver = "fast"\n[task]\nx_init = [0, 0, 0, 0]\ngoal = [-0.26, 0.40, 0, 0]\n')
    with pytest.raises(ConfigError, match=r"solver = 'fast': expected a table \[solver\] with keys .*epsilon0"):
        load_config(path)


def test_invalid_toml_and_missing_file(tmp_path):
    path = write(tmp_path, "[task\nx_init = [0, 0, 0, 0]\n")
    with pytest.raises(ConfigError, match=rf"{re.escape(str(path))}: invalid TOML: "):
        load_config(path)
    with pytest.raises(ConfigError, match=r"nothere.toml: no such configuration file"):
        load_config(tmp_path / "nothere.toml")


def test_mass_matrix_check_is_reported_as_a_config_error(tmp_path):
    path = write(tmp_path, edited(r"^I2 = 0.045", "I2 = 0.0001"))
    with pytest.raises(ConfigError, match=r"\[arm\] .*not positive-definite"):
        load_config(path)


def test_override_values_are_validated():
    cfg = experiment_config(1)
    with pytest.raises(ConfigError, match=r"command line: particles = 0: expected an integer >= 1"):
        with_overrides(cfg, particles=0)
    with pytest.raises(ConfigError, match=r"method = 'newton': expected one of 'gradient', 'paper'"):
        with_overrides(cfg, method="newton")
    with pytest.raises(ConfigError, match=r"unknown override 'colour'; accepted: "):
        with_overrides(cfg, colour="blue")


def test_parse_config_rejects_a_non_table():
    with pytest.raises(ConfigError, match=r"<x>: the configuration must be a TOML table, got list"):
        parse_config([1, 2], "<x>")


def test_configs_are_frozen():
    cfg = experiment_config(1)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.task.goal = (0.0, 0.5, 0.0, 0.0)

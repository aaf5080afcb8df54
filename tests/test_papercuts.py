"""The papercuts of issue 24: state and control names (and units) on the system protocol, used by
the figures; the control bounds and "applied" / "commanded" on the control figures; every term
of η in the printed breakdown and the progress lines; one spelling of each option in Python and
TOML; ``minattention config --template --system FILE:CLASS``."""

from __future__ import annotations

import re
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

import minattention as ma
from minattention.app.figures import general as plots_general, plots
from minattention.errors import ConfigError, InputValueError, ShapeError
from minattention.experiments import load_config, parse_config
from minattention.app.metrics import eta_line, variable_labels
from minattention.systems import LIBRARY, validate_system, variable_names

from conftest import Gaussian

ZOO = Path(__file__).parent / "zoo"


# ------------------------------------------------------------------------------ names, units
@pytest.mark.parametrize("name", sorted(LIBRARY))
def test_every_library_system_names_its_states_and_controls_with_units(name):
    system = LIBRARY[name]()
    validate_system(system)
    info = variable_names(system)
    n, m = system.state_dim, system.control_dim
    assert [len(info[k]) for k in ("state_names", "state_units", "control_names", "control_units")] == [n, n, m, m]
    assert all(info["state_units"]) and all(info["control_units"])  # every library coordinate has a unit
    assert not any(re.fullmatch(r"[xu]\d+", s) for s in info["state_names"])  # its own names, not x1..


def test_a_system_without_names_reads_x1_and_u1():
    info = variable_names(ma.LinearSystem([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]]))
    assert info == {"state_names": ["x1", "x2"], "state_units": ["", ""], "control_names": ["u1"],
                    "control_units": [""]}


class _Named:
    """A 2-state, 1-control system whose naming attributes the tests set."""

    state_dim = 2
    control_dim = 1

    def __init__(self, **attrs):
        for key, value in attrs.items():
            setattr(self, key, value)

    def dynamics(self, x, u, t):
        return jnp.stack([x[1], u[0]])


@pytest.mark.parametrize("attr, value, match", [
    ("state_names", ("q",), r"_Named\.state_names must be a sequence of 2 strings \(one per state, state_dim = 2\), got \('q',\)"),
    ("state_names", "qv", r"_Named\.state_names must be a sequence of 2 strings .*got 'qv'"),
    ("state_units", ("m", 1), r"_Named\.state_units must be a sequence of 2 strings .*got \('m', 1\)"),
    ("control_names", ("F", "G"), r"_Named\.control_names must be a sequence of 1 strings \(one per control, control_dim = 1\)"),
    ("control_units", 3, r"_Named\.control_units must be a sequence of 1 strings .*got 3"),
])
def test_bad_names_or_units_are_refused_in_one_line_naming_the_value(attr, value, match):
    with pytest.raises(ShapeError, match=match):
        validate_system(_Named(**{attr: value}))


def test_good_names_pass_and_none_means_absent():
    validate_system(_Named(state_names=["q", "q̇"], state_units=("m", "m/s"), control_names=("F",), control_units=None))


def test_a_config_with_bad_names_stops_with_one_line(tmp_path):
    (tmp_path / "sys.py").write_text(
        "import jax.numpy as jnp\n"
        "class S:\n"
        "    state_dim = 2\n    control_dim = 1\n    state_names = ('q', 'v', 'extra')\n"
        "    def dynamics(self, x, u, t):\n        return jnp.stack([x[1], u[0]])\n")
    (tmp_path / "c.toml").write_text(
        '[system]\nfile = "sys.py"\nclass = "S"\n[task]\nx_init = [0.0, 0.0]\ngoal = [1.0, 0.0]\n'
        "horizon = 1.0\nintervals = 10\n[grid]\nstate_lower = [-3.0, -3.0]\nstate_upper = [3.0, 3.0]\n")
    with pytest.raises(ConfigError, match=r"S\.state_names must be a sequence of 2 strings .*got \('q', 'v', 'extra'\)"):
        load_config(tmp_path / "c.toml")


def test_a_run_records_the_names_and_units_for_its_figures():
    from minattention.app.run import _plot_info

    info = _plot_info(ma.systems.CartPole(), np.array([1.0, 3.0, 0.0, 0.0]), 4)
    assert info["state_names"] == ["p", "θ", "ṗ", "θ̇"] and info["state_units"] == ["m", "rad", "m/s", "rad/s"]
    assert info["control_names"] == ["F"] and info["control_units"] == ["N"] and info["plot_coordinates"] == [0, 1]


# ----------------------------------------------------------------------------------- figures
def _general_run(m: int = 1, bounds: dict | None = None, named: bool = True):
    """A consistent (law, result) pair of a 2-state pendulum-like run (no solve)."""
    t = np.linspace(0.0, 2.0, 21)
    x0 = np.stack([np.pi * t / 2, np.full_like(t, np.pi / 2)], axis=1)
    x = x0 + 0.05 * np.sin(t)[:, None]
    K0 = -np.ones((21, m, 2))
    v0 = 2.5 * np.cos(2 * t)[:, None] * np.ones((1, m))
    u0 = (np.einsum("kmn,kn->km", K0, x0) + v0)[:-1]
    u = 0.8 * u0
    particles = x[None] + 0.01 * np.random.default_rng(0).standard_normal((6, 21, 2))
    law = dict(t=t, K=0.8 * K0, v=0.8 * v0, x=x, u=u, K0=K0, v0=v0, x0=x0, u0=u0, x_init=x0[0],
               goal_state=x0[-1], goal=x0[-1], particles=particles, particles0=particles)
    system = {"name": "pendulum", "state_dim": 2, "control_dim": m, "plot_coordinates": [0, 1]}
    if named:
        system.update(state_names=["θ", "θ̇"], state_units=["rad", "rad/s"],
                      control_names=["τ", "F"][:m], control_units=["N·m", ""][:m])
    result = {"experiment": "pendulum", "system": system, "cost_history": [3.0, 1.0]}
    if bounds is not None:
        result["bounds"] = bounds
    return law, result


def _dashed_levels(ax) -> list[float]:
    return sorted(float(line.get_ydata()[0]) for line in ax.get_lines()
                  if line.get_linestyle() == "--" and np.ptp(line.get_ydata()) == 0)


def test_state_and_cloud_figures_label_the_states_with_names_and_units():
    law, result = _general_run()
    fig = plots_general.states_figure(law, result)
    axes = [ax for ax in fig.axes if ax.get_visible()]
    assert [ax.get_ylabel() for ax in axes] == ["θ (rad)", "θ̇ (rad/s)"]
    assert [ax.get_title() for ax in axes] == ["θ (rad)", "θ̇ (rad/s)"]
    cloud = plots_general.cloud_figure(law, result)
    assert {(ax.get_xlabel(), ax.get_ylabel()) for ax in cloud.axes} == {("θ (rad)", "θ̇ (rad/s)")}


def test_without_names_the_figures_fall_back_to_x1_and_u1():
    law, result = _general_run(named=False)
    axes = [ax for ax in plots_general.states_figure(law, result).axes if ax.get_visible()]
    assert [ax.get_ylabel() for ax in axes] == ["x1", "x2"]
    controls = plots_general.controls_figure(law, result)
    assert controls.axes[0].get_ylabel() == "u1, commanded (= applied)"


def test_an_unbounded_control_figure_says_commanded_and_draws_no_bound():
    law, result = _general_run(m=2)
    fig = plots_general.controls_figure(law, result)
    assert [fig.axes[i].get_ylabel() for i in range(2)] == ["τ (N·m), commanded (= applied)", "F, commanded (= applied)"]
    assert fig.axes[0].get_title() == "τ (N·m) on the nominal path"
    assert _dashed_levels(fig.axes[0]) == [] and _dashed_levels(fig.axes[1]) == []


def test_a_saturated_control_figure_draws_its_bounds_and_says_applied(tmp_path):
    # result.json stores an infinite bound as null: the second control has only an upper bound
    bounds = {"method": "saturation", "control_lower": [-2.0, None], "control_upper": [2.0, 3.0]}
    law, result = _general_run(m=2, bounds=bounds)
    fig = plots_general.controls_figure(law, result)
    assert fig.axes[0].get_ylabel() == "τ (N·m), applied" and fig.axes[1].get_ylabel() == "F, applied"
    assert _dashed_levels(fig.axes[0]) == [-2.0, 2.0] and _dashed_levels(fig.axes[1]) == [3.0]
    assert "bound" in [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert "applied u = sat(Kx + v)" in fig._suptitle.get_text()
    (png,) = plots_general.fig_controls(law, result, tmp_path, formats=("png",))
    assert png.stat().st_size > 10_000


def test_a_penalty_bound_figure_draws_the_bounds_and_says_commanded_equals_applied():
    bounds = {"method": "penalty", "control_lower": [-2.0], "control_upper": [2.0],
              "state_lower": [None, None], "state_upper": [None, None]}
    law, result = _general_run(bounds=bounds)
    ax = plots_general.controls_figure(law, result).axes[0]
    assert ax.get_ylabel() == "τ (N·m), commanded (= applied)" and _dashed_levels(ax) == [-2.0, 2.0]


def test_the_arm_control_figure_draws_the_bounds_and_says_applied():
    from test_plots import synthetic_run

    result, law, _ = synthetic_run()
    result["bounds"] = {"method": "saturation", "control_lower": [-11.0, -6.0], "control_upper": [11.0, 6.0]}
    fig = plots.fig2_figure(law, result)
    assert fig.axes[0].get_ylabel() == "$u_1$ (N·m), applied"
    assert _dashed_levels(fig.axes[0]) == [-11.0, 11.0] and _dashed_levels(fig.axes[1]) == [-6.0, 6.0]
    result.pop("bounds")
    assert plots.fig2_figure(law, result).axes[1].get_ylabel() == "$u_2$ (N·m), commanded (= applied)"


def test_variable_labels_of_an_old_result_keep_its_names():
    # a result.json written before units: its names (with units inside) are kept as they are
    old = {"system": {"state_names": ["θ (rad)", "θ̇ (rad/s)"]}}
    assert variable_labels(old, "state", 2) == ["θ (rad)", "θ̇ (rad/s)"]
    assert variable_labels(old, "control", 1) == ["u1"]


# ------------------------------------------------------------------------- η's printed terms
def _printed_terms(line: str) -> dict[str, float]:
    return {k: float(v) for k, v in re.findall(r"([A-Za-z_]+) ([-+0-9.e]+)", line.split("(", 1)[1])}


def test_the_printed_breakdown_shows_every_term_and_they_add_up_to_the_total():
    terms = {"total": 2.8e7, "terminal": 1.2e5, "state_attention": 4.0e4, "time_attention": 8.0e4,
             "bounds": 2.756e7, "effort": 2.0e3, "future_term": 8.0e3}
    terms["total"] = sum(v for k, v in terms.items() if k != "total")
    line = eta_line("final", terms)
    printed = _printed_terms(line)
    assert list(printed) == ["terminal", "attn_x", "attn_t", "bounds", "effort", "future_term"]
    assert sum(printed.values()) == pytest.approx(terms["total"], rel=1e-4)
    assert float(line.split()[2]) == pytest.approx(terms["total"], rel=1e-5)


def test_the_unbounded_breakdown_reads_as_before():
    line = eta_line("final", {"total": 593.234, "terminal": 14.326, "state_attention": 28.058,
                              "time_attention": 550.85, "bounds": 0.0})
    assert line == "  eta  final                    5.93234e+02 (terminal 1.4326e+01, attn_x 2.8058e+01, attn_t 5.5085e+02)"


def test_progress_lines_of_a_bounded_solve_show_the_bound_term_and_add_up():
    system = ma.LinearSystem([[0.0, 1.0], [-1.0, -0.2]], [[0.0], [1.0]])
    problem = ma.AttentionProblem(system, jnp.linspace(0.0, 1.0, 9), Gaussian([0.0, 0.0], [0.05, 0.05]),
                                  goal=[0.5, 0.0], output=lambda x: x, terminal_weight=50.0,
                                  state_lower=[-10.0, -10.0], state_upper=[10.0, 10.0], num_particles=16, seed=1,
                                  control_upper=[0.3], bound_weight=100.0)
    law = ma.AffineLaw.constant(problem.ts, jnp.array([[-1.0, -0.5]]), jnp.array([0.5]))
    records = []
    solution = ma.solve(problem, law, ma.GaussNewton(spline_basis="none"), max_iterations=3, progress=records.append)
    iterations = [r for r in records if type(r) is ma.GaussNewtonRecord]
    assert iterations and solution.final_terms["bounds"] > 0
    for rec in iterations:
        line = rec.line()
        assert "bounds" in line
        printed = {k: float(v) for k, v in re.findall(r"(terminal|attn_x|attn_t|bounds|effort) ([-+0-9.e]+)", line)}
        assert sum(printed.values()) == pytest.approx(rec.eta, rel=1e-3)


# ------------------------------------------------------------------------ one spelling each
@pytest.mark.parametrize("solver", [ma.GaussNewton, ma.LBFGS, ma.Descent])
def test_spline_basis_none_is_accepted_in_python_as_in_toml(solver):
    assert solver(spline_basis="none").spline_basis is None
    assert solver(spline_basis="none") == solver(spline_basis=None)
    assert solver(spline_basis=np.int64(8)).spline_basis == 8


def test_a_bad_spline_basis_lists_every_accepted_value():
    with pytest.raises(InputValueError, match=r"spline_basis must be 'auto', None \(or 'none': the grid values\) "
                                              r"or an integer >= 4 .*got 'None'"):
        ma.GaussNewton(spline_basis="None")


_ARM_TASK = {"x_init": [0.0, 0.0, 0.0, 0.0], "goal": [-0.26, 0.40, 0.0, 0.0]}


def test_toml_accepts_the_python_spelling_of_an_option():
    file_spelling = parse_config({"task": _ARM_TASK, "solver": {"epsilon0": 1e-3, "epsilon_tol": 1e-6, "history_size": 4},
                                  "density": {"particles": 32}, "cost": {"gamma": 1e5},
                                  "limits": {"control_upper": [5.0, 5.0], "method": "saturation", "weight": 10.0}})
    python_spelling = parse_config({"task": _ARM_TASK, "solver": {"step_size": 1e-3, "tolerance": 1e-6, "history": 4},
                                    "density": {"num_particles": 32}, "cost": {"terminal_weight": 1e5},
                                    "limits": {"control_upper": [5.0, 5.0], "control_bound_method": "saturation",
                                               "bound_weight": 10.0}})
    assert python_spelling == file_spelling


def test_both_spellings_at_once_or_a_bad_value_under_the_python_spelling_are_refused():
    with pytest.raises(ConfigError, match=r"\[solver\] step_size and epsilon0 are one option"):
        parse_config({"task": _ARM_TASK, "solver": {"step_size": 1e-3, "epsilon0": 1e-3}})
    with pytest.raises(ConfigError, match=r"\[solver\] step_size = -1 \(int\): expected a finite number > 0"):
        parse_config({"task": _ARM_TASK, "solver": {"step_size": -1}})
    with pytest.raises(ConfigError, match=r"unknown key 'steps' in \[solver\]; accepted keys: .*\(also: step_size = epsilon0"):
        parse_config({"task": _ARM_TASK, "solver": {"steps": 1}})


# ------------------------------------------------------------------- a template for any system
def _fill(template: str, x_init: str, goal: str) -> str:
    text, n = re.subn(r"^# x_init = .*$", f"x_init = {x_init}", template, flags=re.M)
    text, k = re.subn(r"^# goal = .*$", f"goal = {goal}", text, flags=re.M)
    assert n == k == 1
    return text


def test_the_template_of_a_users_system_loads_once_x_init_and_goal_are_filled(tmp_path, capsys):
    from minattention.app.cli import main

    spec = f"{ZOO / 'van_der_pol.py'}:VanDerPol"
    assert main(["config", "--template", "--system", spec]) == 0
    template = capsys.readouterr().out
    assert "[arm]" not in template and "elbow" not in template
    assert re.search(r"^# x_init = \[0\.0, 0\.0\]   # REQUIRED", template, re.M)  # sized to n = 2
    assert re.search(r"^horizon = ", template, re.M) and re.search(r"^intervals = ", template, re.M)
    assert re.search(r"^state_lower = \[-4\.0, -6\.0\]", template, re.M)  # its state_box
    assert re.search(r"^# control_lower = \[-inf\]$", template, re.M)  # sized to m = 1
    path = tmp_path / "vdp.toml"
    path.write_text(template)
    with pytest.raises(ConfigError, match=r"missing required key 'x_init' in \[task\]"):
        load_config(path)  # not before they are filled in
    path.write_text(_fill(template, "[0.5, 0.0]", "[-1.0, 0.0]"))
    cfg = load_config(path)
    assert cfg.task.x_init == (0.5, 0.0) and cfg.task.goal == (-1.0, 0.0)
    assert cfg.system.class_name == "VanDerPol" and cfg.grid.state_lower == (-4.0, -6.0)
    assert (cfg.task.horizon, cfg.task.intervals) == (2.0, 40)


def test_the_template_of_a_system_without_state_box_marks_the_box_required(tmp_path, capsys):
    from minattention.app.cli import main

    example = Path(__file__).parents[1] / "examples" / "my_system.py"
    assert main(["config", "--template", "--system", f"{example}:MySystem"]) == 0
    template = capsys.readouterr().out
    assert re.search(r"^# state_lower = \[-1\.0, -1\.0\]   # REQUIRED: MySystem has no state_box", template, re.M)
    assert re.search(r"^# goal = \[0\.0\]   # REQUIRED", template, re.M)  # p = 1: the goal is on output(x)
    path = tmp_path / "my.toml"
    path.write_text(_fill(template, "[0.0, 0.0]", "[1.0]"))
    with pytest.raises(ConfigError, match=r"missing required key 'state_lower' in \[grid\].*MySystem has no state_box"):
        load_config(path)


def test_the_template_of_a_library_system_by_name(tmp_path, capsys):
    from minattention.app.cli import main

    assert main(["config", "--template", "--system", "pendulum"]) == 0
    template = capsys.readouterr().out
    assert 'name = "pendulum"' in template and "θ (rad), θ̇ (rad/s)" in template
    path = tmp_path / "p.toml"
    path.write_text(_fill(template, "[0.0, 0.0]", "[3.141592653589793, 0.0]"))
    assert load_config(path).system.name == "pendulum"


def test_template_system_errors_are_one_line(capsys):
    from minattention.app.cli import main

    assert main(["config", "--template", "--system", "nosuch"]) == 2
    assert "expected a library system" in capsys.readouterr().err
    assert main(["config", "--template", "--system", "pendulum", "--experiment", "2"]) == 2
    assert "--experiment applies to the arm's template only" in capsys.readouterr().err

"""A user's own system, from Python and from a TOML [system] table; every bad input is one clear
ConfigError line naming the file and what is wrong."""

import json
import textwrap
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

import minattention as ma
from minattention.errors import ConfigError
from minattention.experiments import build_experiment, config_to_toml, load_config, parse_config, with_overrides
from minattention.systems import NotTraceableError

from conftest import run_cli

EXAMPLES = Path(__file__).parents[1] / "examples"

GOOD = """
from dataclasses import dataclass
import jax.numpy as jnp

@dataclass(frozen=True)
class Spring:
    mass: float = 1.0
    stiffness: float = 4.0
    state_dim = 2
    control_dim = 1

    def dynamics(self, x, u, t):
        return jnp.stack([x[1], (u[0] - self.stiffness * x[0]) / self.mass])
"""

TASK = """
[task]
x_init = [0.0, 0.0]
goal = [1.0, 0.0]
horizon = 1.0
intervals = 10

[grid]
state_lower = [-3.0, -10.0]
state_upper = [3.0, 10.0]
cells = [128, 128]
"""


def write(tmp_path, source=GOOD, system='file = "spring.py"\nclass = "Spring"', params="", task=TASK):
    (tmp_path / "spring.py").write_text(textwrap.dedent(source))
    cfg = tmp_path / "cfg.toml"
    cfg.write_text(f"[system]\n{system}\n" + (f"[system.params]\n{params}\n" if params else "") + task)
    return cfg


class PlainSpring:
    """A user system as a plain class (hashed by identity), with an output."""

    state_dim, control_dim = 2, 1

    def dynamics(self, x, u, t):
        return jnp.stack([x[1], u[0] - 4.0 * x[0]])

    def output(self, x):
        return x[:1]


def test_python_path_initial_law_problem_solve_and_rollout():
    system = PlainSpring()
    ts = np.linspace(0.0, 1.0, 11)
    init = ma.initial_law(system, [0.0, 0.0], [1.0], ts)
    assert init.ilqr.converged and abs(init.terminal_error[0]) < 1e-4
    density = ma.SmoothedDelta(np.zeros(2), np.array([0.01, 0.01]))
    problem = ma.AttentionProblem(system, ts, density, [1.0], state_lower=[-3, -10], state_upper=[3, 10],
                                  num_particles=8)
    sol = ma.solve(problem, init.law, max_iterations=3)
    assert sol.iterations >= 1 and sol.eta_history[-1] < sol.eta_history[0]
    assert ma.rollout(system, sol.law, np.zeros((2, 2))).states.shape == (2, 11, 2)


def test_toml_path_builds_the_users_system_with_its_params(tmp_path):
    cfg = load_config(write(tmp_path, params="stiffness = 9.0"))
    built = build_experiment(cfg)
    assert type(built.system).__name__ == "Spring" and built.system.stiffness == 9.0
    assert built.problem.state_dim == 2 and cfg.grid.cells == (128, 128)
    assert cfg.system.file == str((tmp_path / "spring.py").resolve())
    again = parse_config(__import__("tomllib").loads(config_to_toml(cfg)), str(tmp_path / "cfg.toml"))
    assert again == cfg and build_experiment(again).system is built.system  # one object per file and params


def test_library_name_and_its_defaults(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text('[system]\nname = "pendulum"\n[task]\nx_init = [0.0, 0.0]\ngoal = [3.14, 0.0]\nhorizon = 2.0\nintervals = 40\n')
    cfg = load_config(path)
    lo, hi = ma.Pendulum().state_box
    assert cfg.grid.state_lower == tuple(lo) and cfg.grid.state_upper == tuple(hi) and cfg.grid.cells == (64, 64)
    assert cfg.initial_law.P_f == "output" and cfg.initial_law.R == ((1.0,),)
    with pytest.raises(ConfigError, match=r"elbow applies to the arm only, not to system pendulum"):
        with_overrides(cfg, elbow="up")


@pytest.mark.parametrize("source, system, params, task, match", [
    (GOOD, 'file = "nope.py"\nclass = "Spring"', "", TASK, r"cfg.toml: \[system\] file = '.*nope.py': no such file"),
    (GOOD, 'file = "spring.py"\nclass = "Sprong"', "", TASK, r"cfg.toml: \[system\] file = '.*spring.py' has no class 'Sprong' \(it defines: Spring\)"),
    (GOOD, 'module = "no_such_module_xyz"\nclass = "Spring"', "", TASK, r"\[system\] module = 'no_such_module_xyz': cannot import it \(ModuleNotFoundError"),
    (GOOD, 'file = "spring.py"', "", TASK, r"\[system\] file = 'spring.py' needs class ="),
    (GOOD + "\nraise RuntimeError('boom')\n", 'file = "spring.py"\nclass = "Spring"', "", TASK,
     r"\[system\] file = '.*spring.py' raised RuntimeError while loading: boom"),
    (GOOD.replace("def dynamics", "def dynamic"), 'file = "spring.py"\nclass = "Spring"', "", TASK,
     r"cfg.toml: \[system\] file = '.*spring.py': Spring is not a system: system Spring lacks 'dynamics'"),
    (GOOD.replace("jnp.stack([x[1], ", "jnp.stack([x[1], x[0], "), 'file = "spring.py"\nclass = "Spring"', "", TASK,
     r"Spring.dynamics\(x, u, t\) must return shape \(2,\) .* got \(3,\)"),
    (GOOD.replace("import jax.numpy as jnp", "import jax.numpy as jnp\nimport numpy as np").replace("jnp.stack", "np.stack"),
     'file = "spring.py"\nclass = "Spring"', "", TASK,
     r"cfg.toml: \[system\] file = '.*spring.py': Spring.dynamics is not traceable by JAX: it calls NumPy on a traced array"),
    (GOOD.replace("        return jnp.stack", "        if x[0] > 0:\n            u = -u\n        return jnp.stack"),
     'file = "spring.py"\nclass = "Spring"', "", TASK,
     r"Spring.dynamics is not traceable by JAX: it uses Python control flow \(if/while/and/or\) on a traced value"),
    (GOOD, 'file = "spring.py"\nclass = "Spring"', "massss = 2.0", TASK,
     r"cfg.toml: \[system.params\] massss = 2.0: Spring\(\) takes no parameter 'massss'; it takes: mass, stiffness"),
    (GOOD.replace("@dataclass(frozen=True)", "@dataclass"), 'file = "spring.py"\nclass = "Spring"', "", TASK,
     r"Spring is not hashable"),
    (GOOD, 'file = "spring.py"\nclass = "Spring"', "", TASK.replace("horizon = 1.0\n", ""),
     r"missing required key 'horizon' in \[task\] \(required for system Spring from .*spring.py: no default horizon\)"),
    (GOOD, 'file = "spring.py"\nclass = "Spring"', "", TASK.split("[grid]")[0],
     r"missing required key 'state_lower' in \[grid\] \(required for system .*: Spring has no state_box\)"),
    (GOOD, 'file = "spring.py"\nclass = "Spring"', "", TASK.replace("goal = [1.0, 0.0]", "goal = [1.0, 0.0, 0.0, 0.0]"),
     r"\[task\] goal = \[1.0, 0.0, 0.0, 0.0\] \(list\): expected a list of 2 numbers"),
    (GOOD, 'file = "spring.py"\nclass = "Spring"', "", TASK + "\n[arm]\ngravity = 9.81\n",
     r"\[arm\] applies to the arm only, not to system Spring"),
    (GOOD, 'name = "pendulum"\nfile = "spring.py"', "", TASK, r"give either name .* or file/module and class, not both"),
    (GOOD, 'name = "rocket"', "", TASK, r"\[system\] name = 'rocket': expected one of 'arm', 'double_integrator'"),
])
def test_bad_input_is_one_clear_config_error(tmp_path, source, system, params, task, match):
    with pytest.raises(ConfigError, match=match) as info:
        load_config(write(tmp_path, source, system, params, task))
    assert "\n" not in str(info.value)


def test_python_path_reports_untraceable_dynamics():
    class NumpyDynamics(PlainSpring):
        def dynamics(self, x, u, t):
            return np.array([x[1], u[0]])

    with pytest.raises(NotTraceableError, match=r"NumpyDynamics.dynamics is not traceable by JAX: it calls NumPy"):
        ma.initial_law(NumpyDynamics(), [0.0, 0.0], [1.0], np.linspace(0, 1, 11))


def test_the_shipped_user_example_loads():
    cfg = load_config(EXAMPLES / "my_system.toml")
    built = build_experiment(cfg)
    assert type(built.system).__name__ == "MySystem" and built.problem.goal.shape == (1,)


@pytest.mark.slow
def test_cli_solves_a_user_system_and_redraws_its_figures(tmp_path):
    cfg = write(tmp_path, task=TASK + "\n[density]\nparticles = 16\n[solver]\nmax_iterations = 30\n")
    out = tmp_path / "out"
    proc = run_cli("solve", str(cfg), "--out", str(out), "--quiet", "--no-gif")
    assert proc.returncode == 0, proc.stderr
    result = json.loads((out / "result.json").read_text())
    assert result["system"]["class"] == "Spring" and result["system"]["state_dim"] == 2
    assert result["terminal_error_output"]["nominal"] < 1e-2 and "terminal_error_position_m" not in result
    for stem in ("states", "controls", "feedforward_feedback", "cost", "cloud"):
        assert (out / f"{stem}.png").exists()
    with np.load(out / "law.npz") as law:
        assert law["goal_state"].shape == (2,) and "joint_goal" not in law.files
    (out / "cloud.png").unlink()
    proc = run_cli("plot", str(out), "--no-gif")
    assert proc.returncode == 0, proc.stderr
    assert (out / "cloud.png").exists()
    bad = write(tmp_path, GOOD.replace("jnp.stack", "__import__('numpy').stack"))
    proc = run_cli("solve", str(bad), "--out", str(tmp_path / "bad"))
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and "not traceable by JAX" in proc.stderr


@pytest.mark.parametrize("path", sorted((EXAMPLES / "systems").glob("*.toml")), ids=lambda p: p.stem)
def test_every_example_config_builds(path):
    """The configs of the README's systems table (each measured to converge by
    benchmarks/systems_table.py) load and build their problem."""
    built = build_experiment(load_config(path))
    assert built.problem.state_dim == built.system.state_dim and not built.config.system.is_arm

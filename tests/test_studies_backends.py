"""Studies over any configuration (:mod:`minattention.app.studies`): every backend gives equal
cases for a system other than the arm, the backends never import their caller, ``sweep --param
NAME=LO:HI:N`` solves one case per value, and the general pieces under it
(:func:`~minattention.systems._base.with_parameters`,
:func:`~minattention.experiments.with_parameter_values`, the case drawers)."""

from __future__ import annotations

import ast
import json
from pathlib import Path

import numpy as np
import pytest

import minattention as ma
from minattention.app.cli import main
from minattention.errors import InputValueError
from minattention.experiments import (
    config_hash,
    experiment_config,
    goal_cases,
    goal_study,
    load_config,
    parameter_cases,
    with_parameter_values,
)
from minattention.systems._base import scalable_parameters, with_parameters

ROOT = Path(__file__).resolve().parents[1]
STUDIES = ROOT / "src" / "minattention" / "app" / "studies"
PENDULUM = ROOT / "examples" / "systems" / "pendulum.toml"
# few particles and iterations: the backends must agree, not converge
SMALL = ["--particles", "8", "--max-iterations", "10", "--quiet"]


def _sweep(argv: list[str], out: Path) -> dict:
    code = main(["sweep", *argv, "--out", str(out), *SMALL])
    data = json.loads((out / "sweep.json").read_text())
    assert data["complete"] is True
    assert code == (0 if data["summary"]["all_converged"]["holds"] else 1)
    return data


# ------------------------------------------------------------------------------- backends
@pytest.mark.slow
def test_every_backend_gives_equal_cases_of_a_pendulum_goal_sweep(tmp_path):
    """``minattention sweep examples/systems/pendulum.toml --goals 8``: the goals come from the
    pendulum's sample_goals hook (the file has no [study] table)."""
    pytest.importorskip("ray")
    argv = [str(PENDULUM), "--goals", "8", "--seed", "2"]
    runs = {b: _sweep(argv + ["--backend", b] + (["--workers", "2"] if b == "ray" else []), tmp_path / b)
            for b in ("sequential", "batch", "ray")}
    expected = goal_cases(load_config(PENDULUM), 8, 2)
    seq = runs["sequential"]["cases"]
    assert [c["goal"] for c in seq] == [c["goal"] for c in expected]
    for backend in ("batch", "ray"):
        assert runs[backend]["summary"]["backend"] == backend
        for a, b in zip(seq, runs[backend]["cases"], strict=True):
            assert "error" not in a and "error" not in b, (a.get("error"), b.get("error"))
            assert (b["case"], b["goal"], b["x_init"]) == (a["case"], a["goal"], a["x_init"])
            assert (b["result"], b["iterations"], b["converged"]) == (a["result"], a["iterations"], a["converged"])
            for key in ("eta_initial", "eta_final"):
                assert b[key] == pytest.approx(a[key], rel=1e-9), (backend, key)
            assert b["output_error"] == pytest.approx(a["output_error"], rel=1e-7)
    # the ray workers run the sequential case function: bit-equal rows
    for a, b in zip(seq, runs["ray"]["cases"]):
        assert (b["eta_initial"], b["eta_final"], b["output_error"]) == (a["eta_initial"], a["eta_final"], a["output_error"])
    table = (tmp_path / "ray" / "sweep.md").read_text()
    assert "backend ray" in table and "| case | goal φ_f | converged |" in table


def test_backends_never_import_their_caller():
    """A backend receives the case function; importing a study (goals, attention) would be a cycle
    in the design even where Python tolerates it."""
    for name in ("backends.py", "ray_backend.py"):
        tree = ast.parse((STUDIES / name).read_text())
        imported = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                imported.add(("." * node.level) + (node.module or ""))
            elif isinstance(node, ast.Import):
                imported.update(a.name for a in node.names)
        assert not {m for m in imported if m.endswith("goals") or m.endswith("attention")}, (name, imported)


def test_the_studies_package_names_no_system():
    """What differs per system comes from the configuration's GoalStudy / Report."""
    words = ("is_arm", ".arm.", "elbow", "L1", "end_effector")
    for path in sorted(STUDIES.glob("*.py")):
        text = path.read_text()
        assert not [w for w in words if w in text], path.name


# ------------------------------------------------------------------------------ --param
@pytest.mark.slow
def test_param_sweep_of_the_pendulum_mass(tmp_path):
    out = tmp_path / "mass"
    data = _sweep([str(PENDULUM), "--param", "mass=0.8:1.2:3"], out)
    cases, s = data["cases"], data["summary"]
    assert [c["parameters"] for c in cases] == [{"mass": 0.8}, {"mass": 1.0}, {"mass": 1.2}]
    assert s["parameter"] == {"name": "mass", "lower": 0.8, "upper": 1.2, "count": 3, "values": [0.8, 1.0, 1.2]}
    assert s["cases"] == 3 and "seed" not in s and "goal_region" not in s
    cfg = load_config(PENDULUM)
    for c in cases:
        assert "error" not in c, c.get("error")
        assert c["x_init"] == list(cfg.task.x_init) and c["goal"] == list(cfg.task.goal)
    etas = [c["eta_final"] for c in cases]
    assert len({round(e, 9) for e in etas}) == 3, etas  # another mass, another problem
    assert len({c["eta_initial"] for c in cases}) == 3
    table = (out / "sweep.md").read_text()
    assert "| case | mass | goal φ_f |" in table and "3 values of mass from 0.8 to 1.2 of pendulum" in table
    rows = [ln for ln in table.splitlines() if ln.startswith("| ") and not ln.startswith("| case")]
    assert [r.split("|")[2].strip() for r in rows] == ["0.8", "1", "1.2"]
    assert (out / "sweep.png").stat().st_size > 10_000 and (out / "sweep.pdf").exists()


@pytest.mark.parametrize("spec, message", [
    ("mas=0.8:1.2:3", "Pendulum has no parameter 'mas'; accepted: damping, gravity, length, mass"),
    ("mass=1.2:0.8:3", "LO = 1.2 must be <= HI = 0.8"),
    ("mass=0.8:1.2:0", "N = 0 must be >= 1"),
    ("mass=0.8:1.2:x", "N = 'x' is not an integer"),
    ("mass=0.8:1.2", "the range has three fields LO:HI:N, got 2"),
    ("mass=0.8:inf:2", "HI = 'inf' is not a finite number"),
    ("mass", "expected NAME=LO:HI:N"),
    ("mass=0:1:2", "Pendulum.mass must be a finite positive number, got 0.0"),
])
def test_a_bad_param_spec_is_one_line_and_exit_2(tmp_path, capsys, spec, message):
    out = tmp_path / "s"
    code = main(["sweep", str(PENDULUM), "--param", spec, "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert err[0].startswith("minattention: error: ") and f"--param {spec!r}" in err[0] and message in err[0]
    assert not out.exists()


def test_param_takes_no_seed_and_not_goals_too(tmp_path, capsys):
    assert main(["sweep", str(PENDULUM), "--param", "mass=1:2:2", "--seed", "3", "--out", str(tmp_path / "s")]) == 2
    assert "--seed applies to --goals only" in capsys.readouterr().err
    with pytest.raises(SystemExit) as info:
        main(["sweep", "--param", "M2=1:2:2", "--goals", "2", "--out", str(tmp_path / "s")])
    assert info.value.code == 2
    assert "not allowed with argument" in capsys.readouterr().err


def test_the_arm_parameter_is_checked_without_a_config(tmp_path, capsys):
    assert main(["sweep", "--param", "M9=0.8:1.2:3", "--out", str(tmp_path / "s")]) == 2
    line = capsys.readouterr().err.strip()
    assert "TwoLinkArm has no parameter 'M9'; accepted: I1, I2, L1, L2, M1, M2, S1, S2, gravity, viscosity" in line


def test_parameter_range_values():
    from minattention.app.studies.goals import parse_parameter_range

    assert parse_parameter_range("M2=0.8:1.2:5") == ("M2", (0.8, 0.9, 1.0, 1.1, 1.2))
    assert parse_parameter_range(" mass = 2:2:1") == ("mass", (2.0,))
    assert parse_parameter_range("g=-1:1:3") == ("g", (-1.0, 0.0, 1.0))


# ----------------------------------------------------------------- the general pieces
def test_with_parameters_sets_values_and_keeps_the_others():
    p = ma.Pendulum()
    q = with_parameters(p, {"mass": 2, "damping": 0.1})
    assert (q.mass, q.damping, q.length, q.gravity) == (2.0, 0.1, p.length, p.gravity) and type(q.mass) is float
    assert with_parameters(p, {}) is p
    arm = with_parameters(ma.TwoLinkArm(), {"M2": 0.8, "viscosity": [[0.1, 0.0], [0.0, 0.1]]})
    assert arm.params.M2 == 0.8 and arm.params.viscosity == ((0.1, 0.0), (0.0, 0.1))
    assert arm.params.M1 == ma.ArmParams().M1 and arm == ma.TwoLinkArm(ma.ArmParams(M2=0.8, viscosity=((0.1, 0.0), (0.0, 0.1))))
    assert set(scalable_parameters(arm)) >= {"M2", "viscosity"}
    with pytest.raises(InputValueError, match="Pendulum has no parameter 'mas'; accepted: damping, gravity, length, mass"):
        with_parameters(p, {"mas": 1.0})
    with pytest.raises(InputValueError, match="must be a finite number, got nan"):
        with_parameters(p, {"mass": float("nan")})
    with pytest.raises(InputValueError, match="must be a finite number, got True"):
        with_parameters(p, {"mass": True})
    with pytest.raises(InputValueError, match=r"finite numbers of shape \(2, 2\)"):
        with_parameters(ma.TwoLinkArm(), {"viscosity": 1.0})
    with pytest.raises(InputValueError, match="Pendulum.mass must be a finite positive number"):
        with_parameters(p, {"mass": -1.0})  # the constructor's own check


def test_with_parameter_values_writes_the_configuration():
    cfg = load_config(PENDULUM)
    new = with_parameter_values(cfg, {"mass": 1.5})
    assert dict(new.system.params)["mass"] == 1.5 and new.name == cfg.name and config_hash(new) != config_hash(cfg)
    assert with_parameter_values(cfg, {}) is cfg
    arm = with_parameter_values(experiment_config(1), {"M2": 1.2})
    assert arm.arm.M2 == 1.2 and arm.arm.M1 == experiment_config(1).arm.M1
    with pytest.raises(InputValueError, match="accepted: damping, gravity, length, mass"):
        with_parameter_values(cfg, {"inertia": 1.0})


def test_parameter_cases_keep_the_start_and_goal():
    cfg = experiment_config(1)
    cases = parameter_cases(cfg, "M2", [0.9, 1.1])
    assert cases == [{"case": i, "x_init": list(cfg.task.x_init), "goal": list(cfg.task.goal), "elbow": cfg.task.elbow,
                      "parameters": {"M2": v}} for i, v in enumerate([0.9, 1.1])]
    with pytest.raises(InputValueError, match="must be a finite positive number"):
        parameter_cases(cfg, "M2", [1.0, 0.0])


def test_the_arm_goal_cases_are_todays():
    """The annulus pairs of Experiment 1 are pinned: the same seed gives the same cases as before
    they moved into minattention.experiments."""
    cases = goal_cases(experiment_config(1), 2, 5)
    assert cases == [
        {"case": 0, "x_init": [1.232659883296931, 1.3297513465928061, 0.0, 0.0],
         "goal": [0.08288478644585254, -0.36222815154485727, 0.0, 0.0], "elbow": "down"},
        {"case": 1, "x_init": [0.7310081100626078, -2.5926109546957417, 0.0, 0.0],
         "goal": [-0.3125558175896527, -0.09139220902306334, 0.0, 0.0], "elbow": "up"},
    ]
    study = goal_study(experiment_config(1))
    np.testing.assert_allclose(study.start_output(cases[0])[2:], 0.0, atol=1e-15)  # at rest
    assert 0.15 <= np.hypot(*study.start_output(cases[0])[:2]) <= 0.58
    assert study.region() is None and goal_study(load_config(PENDULUM)).region() == {"sampler": "Pendulum.sample_goals"}


def test_a_user_system_parameter_goes_to_its_system_params():
    from minattention.app.studies.goals import case_config
    from minattention.experiments import build_experiment

    cfg = load_config(ROOT / "tests" / "zoo" / "van_der_pol.toml")
    cases = parameter_cases(cfg, "mu", [0.5, 1.5])
    assert [c["parameters"] for c in cases] == [{"mu": 0.5}, {"mu": 1.5}] and all("elbow" not in c for c in cases)
    built = build_experiment(case_config(cases[1], cfg, 8, 3, "gradient"))
    assert type(built.system).__name__ == "VanDerPol" and built.system.mu == 1.5
    assert dict(built.config.system.params) == {"mu": 1.5}
    with pytest.raises(InputValueError, match="VanDerPol has no parameter 'nu'; accepted: mu"):
        parameter_cases(cfg, "nu", [1.0])

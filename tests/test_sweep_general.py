"""``minattention sweep CONFIG --goals N`` for a system other than the arm: goals drawn in the
configuration's ``[study]`` region (seeded), rows written, the sequential and batch backends
give equal rows, and a configuration without a goal region is refused in one line (exit 2)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from minattention.app.cli import main
from minattention.experiments import load_config
from minattention.app.studies.goals import goal_cases

ROOT = Path(__file__).resolve().parents[1]
PENDULUM = ROOT / "examples" / "systems" / "pendulum.toml"
#: a configuration without a goal region: no [study] table, and DoubleIntegrator has no sample_goals
NO_REGION = ROOT / "examples" / "systems" / "double_integrator.toml"
LOWER, UPPER = [2.8, -0.2], [3.4, 0.2]


@pytest.fixture
def study_config(tmp_path):
    path = tmp_path / "pendulum_study.toml"
    shutil.copy(PENDULUM, path)
    with path.open("a") as f:
        f.write(f"\n[study]\ngoal_lower = {LOWER}\ngoal_upper = {UPPER}\n")
    return path


def test_goals_lie_in_the_region_and_are_seeded(study_config):
    cfg = load_config(study_config)
    a, b, c = goal_cases(cfg, 4, 7), goal_cases(cfg, 4, 7), goal_cases(cfg, 4, 8)
    assert a == b and a != c
    goals = np.array([case["goal"] for case in a])
    assert goals.shape == (4, 2) and np.all(goals >= LOWER) and np.all(goals <= UPPER)
    assert all(case["x_init"] == list(cfg.task.x_init) for case in a)  # only the goal moves
    assert [case["case"] for case in a] == [0, 1, 2, 3] and all("elbow" not in case for case in a)


def test_study_table_is_validated(tmp_path):
    from minattention.errors import ConfigError

    path = tmp_path / "bad.toml"
    for table, match in (("goal_lower = [2.8, -0.2]\n", r"\[study\] goal_lower needs goal_upper"),
                         ("goal_lower = [2.8, 0.3]\ngoal_upper = [3.4, 0.2]\n", r"goal_lower\[1\] = 0.3 must be <="),
                         ("goal_lower = [2.8]\ngoal_upper = [3.4]\n", r"\[study\] goal_lower = \[2.8\].*a list of 2")):
        path.write_text(PENDULUM.read_text() + "\n[study]\n" + table)
        with pytest.raises(ConfigError, match=match):
            load_config(path)


def test_no_region_is_one_line_and_exit_2(tmp_path, capsys):
    out = tmp_path / "s"
    code = main(["sweep", str(NO_REGION), "--goals", "2", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2, err
    assert len(err) == 1 and "needs a goal region" in err[0]
    assert "[study] table with goal_lower and goal_upper" in err[0] and "sample_goals(rng, num)" in err[0]
    assert not out.exists()


def _sweep(config, out, backend):
    code = main(["sweep", str(config), "--goals", "4", "--particles", "16", "--max-iterations", "30", "--seed", "3",
                 "--out", str(out), "--backend", backend, "--quiet"])
    data = json.loads((out / "sweep.json").read_text())
    assert code == (0 if data["summary"]["all_converged"]["holds"] else 1)
    return data


@pytest.mark.slow
def test_sequential_and_batch_give_equal_rows(study_config, tmp_path):
    seq = _sweep(study_config, tmp_path / "seq", "sequential")
    bat = _sweep(study_config, tmp_path / "bat", "batch")
    assert seq["complete"] and bat["complete"] and len(seq["cases"]) == len(bat["cases"]) == 4
    expected = goal_cases(load_config(study_config), 4, 3)
    for want, a, b in zip(expected, seq["cases"], bat["cases"]):
        assert "error" not in a and "error" not in b, (a.get("error"), b.get("error"))
        assert a["goal"] == b["goal"] == want["goal"]
        assert np.all(np.array(a["goal"]) >= LOWER) and np.all(np.array(a["goal"]) <= UPPER)
        assert (a["result"], a["iterations"], a["converged"]) == (b["result"], b["iterations"], b["converged"])
        assert b["eta_final"] == pytest.approx(a["eta_final"], rel=1e-8)
        assert b["eta_initial"] == pytest.approx(a["eta_initial"], rel=1e-8)
        assert b["output_error"] == pytest.approx(a["output_error"], rel=1e-6)
        assert a["output_error"] >= 0 and a["initial_law_output_error"] >= 0
    s = seq["summary"]
    assert s["config"] == "pendulum" and s["goal_region"] == {"lower": LOWER, "upper": UPPER}
    assert s["cases"] == 4 and s["converged"] + s["not_converged"] + s["failed_with_error"] == 4
    assert s["all_converged"]["solves"] == 4 and "by_elbow" not in s
    table = (tmp_path / "bat" / "sweep.md").read_text()
    rows = [ln for ln in table.splitlines() if ln.startswith("| ") and not ln.startswith("| case")]
    assert "backend batch" in table and len(rows) == 4
    assert (tmp_path / "seq" / "sweep.png").stat().st_size > 10_000 and (tmp_path / "seq" / "sweep.pdf").exists()

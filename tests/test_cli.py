"""The ``minattention`` command line end to end: exit codes, files, result.json schema, plot, sweep.

Runs use 16 particles and a loose tolerance so the whole file stays within about a minute; child
processes share a JAX compilation cache in the session's temporary folder.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import minattention as ma
from minattention.app.cli import main
from minattention.app.metrics import LAW_KEYS, crossings, feedforward_feedback, measure_claims
from minattention.experiments import ARM_REPORT

EXE = Path(sys.executable).with_name("minattention")
ROOT = Path(__file__).resolve().parents[1]
FIGURES = ("fig1", "fig2", "fig3", "fig5_feedforward_feedback")


def run_cli(args, cache_dir: Path, timeout: float = 400) -> subprocess.CompletedProcess:
    cmd = [str(EXE)] if EXE.exists() else [sys.executable, "-m", "minattention.app.cli"]
    env = dict(os.environ, MINATTENTION_CACHE_DIR=str(cache_dir), JAX_PLATFORMS="cpu")
    return subprocess.run(cmd + [str(a) for a in args], capture_output=True, text=True, timeout=timeout, env=env)


@pytest.fixture(scope="session")
def cache_dir(tmp_path_factory) -> Path:
    path = tmp_path_factory.getbasetemp() / "jax-cache"
    path.mkdir(exist_ok=True)
    return path


@pytest.fixture(scope="module")
def run1(tmp_path_factory, cache_dir):
    """A small, converging ``reproduce --experiment 1`` with figures and checkpoints."""
    out = tmp_path_factory.mktemp("cli") / "exp1"
    proc = run_cli(["reproduce", "--experiment", "1", "--out", out, "--particles", 16, "--seed", 3,
                    "--tolerance", 3e-3, "--max-iterations", 40, "--checkpoint-every", 5], cache_dir)
    return out, proc


# ----------------------------------------------------------------------------- a full run
@pytest.mark.slow
def test_reproduce_exits_0_and_writes_every_file(run1):
    out, proc = run1
    assert proc.returncode == 0, proc.stderr[-2000:]
    names = {p.name for p in out.iterdir()}
    expected = {"config.json", "checkpoint.npz", "law.npz", "result.json", "arm.gif"}
    expected |= {f"{s}.{e}" for s in FIGURES for e in ("png", "pdf")}
    assert expected <= names
    assert "fig4.png" not in names  # fig4 is Experiment 2's
    assert not [n for n in names if n.endswith(".tmp") or ".part" in n]


@pytest.mark.slow
def test_progress_is_one_line_per_iteration_and_claims_are_printed(run1):
    out, proc = run1
    result = json.loads((out / "result.json").read_text())
    iteration_lines = [ln for ln in proc.stderr.splitlines() if "] iter " in ln and " eta " in ln]
    accepted = [ln for ln in iteration_lines if "(rejected)" not in ln]
    assert len(accepted) == result["iterations"] >= 1
    for text in ("claim: path reaches the goal", "claim: cost falls every accepted iteration",
                 "claim: feedforward dominates early", "runtime: initial_law"):
        assert text in proc.stdout
    assert "Traceback" not in proc.stderr


@pytest.mark.slow
def test_result_json_schema(run1):
    out, _ = run1
    r = json.loads((out / "result.json").read_text())
    assert r["experiment"] == "experiment1" and r["solver"]["solver"] == "gauss_newton"
    assert r["converged"] is True and r["result"] == "converged" and r["status"].startswith(ma.Status.CONVERGED.message)
    assert isinstance(r["iterations"], int) and r["iterations"] >= 1
    eta = np.array(r["cost_history"])
    assert eta.shape == (r["iterations"] + 1,) and np.all(np.diff(eta) < 0)
    assert set(r["cost_terms"]) == {"initial_law", "start", "final"}
    for when in ("initial_law", "start", "final"):
        t = r["cost_terms"][when]
        assert set(t) == {"total", "terminal", "state_attention", "time_attention", "bounds", "effort"}
        assert t["effort"] == 0.0  # no control_weight: the paper's eta
        assert t["total"] == pytest.approx(t["terminal"] + t["state_attention"] + t["time_attention"] + t["bounds"], rel=1e-12)
    assert r["cost_terms"]["start"]["total"] == eta[0] and r["cost_terms"]["final"]["total"] == eta[-1]
    for key in ("terminal_error_position_m", "terminal_error_velocity_mps"):
        e = r[key]
        assert {"nominal", "particle_mean", "initial_law_nominal", "initial_law_particle_mean"} <= set(e)
        assert all(isinstance(v, float) and v >= 0 for v in e.values())
    ff = r["feedforward_feedback"]
    assert len(ff["t_s"]) == len(ff["v_norm"]) == len(ff["Kx_norm"]) == 40  # applied samples k < T only
    assert max(ff["t_s"]) < 0.5
    assert ff["crossing_time_s"] is None or 0.0 <= ff["crossing_time_s"] <= 0.5
    assert set(r["runtime_s"]) == {"initial_law", "solve", "rollouts", "figures"} and min(r["runtime_s"].values()) > 0
    assert r["particles"] == 16 and r["seed"] == 3
    assert set(r["versions"]) >= {"minattention", "jax", "numpy", "python"}
    assert r["versions"]["minattention"] == ma.__version__
    c = r["claims"]
    assert set(c) == {"reaches_goal", "cost_decreases", "feedforward_to_feedback"}
    assert c["reaches_goal"]["nominal_position_error_mm"] == pytest.approx(1e3 * r["terminal_error_position_m"]["nominal"])
    assert c["cost_decreases"]["every_accepted_iteration"] is True
    assert c["cost_decreases"]["decreasing_iterations"] == r["iterations"]
    assert r["config"]["density"]["particles"] == 16
    assert json.loads((out / "config.json").read_text())["solver"]["epsilon_tol"] == 3e-3


def _documented_keys(section: str) -> list[str]:
    """The keys of a table in docs/results-files.md (first column, back-quoted; ``a``, ``b`` rows
    give two keys), from the heading ``section`` to the next heading."""
    import re

    text = (Path(__file__).resolve().parents[1] / "docs" / "results-files.md").read_text(encoding="utf-8")
    body = text.split(section, 1)[1].split("\n#", 1)[0]
    keys = []
    for line in body.splitlines():
        if line.startswith("| `"):
            keys += re.findall(r"`([A-Za-z_0-9]+)`", line.split("|")[1])
    return keys


@pytest.mark.slow
def test_result_json_and_law_npz_have_exactly_the_documented_keys(run1):
    out, _ = run1
    r = json.loads((out / "result.json").read_text())
    assert sorted(r) == sorted(_documented_keys("## `result.json`"))
    assert sorted(r["claims"]) == sorted(_documented_keys("### `claims`"))
    with np.load(out / "law.npz") as data:
        assert sorted(data.files) == sorted(_documented_keys("## `law.npz`"))  # the arm's: all of them
        assert set(data.files) - set(LAW_KEYS) == {"joint_goal"}  # every run's keys, and the arm's own


@pytest.mark.slow
def test_law_npz_matches_a_fresh_rollout_and_result_json(run1):
    out, _ = run1
    with np.load(out / "law.npz") as data:
        law = {k: data[k] for k in data.files}
    assert set(LAW_KEYS) <= set(law)
    assert law["t"].shape == (41,) and law["K"].shape == (41, 2, 4) and law["v"].shape == (41, 2)
    assert law["x"].shape == (41, 4) and law["u"].shape == (40, 2) and law["particles"].shape == (16, 41, 4)
    assert law["K0"].shape == (41, 2, 4) and law["x_star"].shape == (41, 4) and law["u_star"].shape == (40, 2)
    arm = ma.TwoLinkArm()
    states = np.asarray(ma.rollout(arm, ma.AffineLaw(law["t"], law["K"], law["v"]), law["x_init"][None]).states[0])
    np.testing.assert_allclose(states, law["x"], rtol=1e-12, atol=1e-12)
    r = json.loads((out / "result.json").read_text())
    err = np.linalg.norm(np.asarray(arm.end_effector(states[-1]))[:2] - law["goal"][:2])
    assert err == pytest.approx(r["terminal_error_position_m"]["nominal"], rel=1e-9)
    np.testing.assert_array_equal(law["eta"], np.array(r["cost_history"]))
    np.testing.assert_allclose(law["x_star"][0], [0, 0, 0, 0])
    np.testing.assert_allclose(arm.end_effector(law["joint_goal"]), [-0.26, 0.40, 0, 0], atol=1e-12)


@pytest.mark.slow
def test_plot_redraws_the_same_figures_from_saved_files(run1, capsys):
    out, _ = run1
    before = {s: (out / f"{s}.png").read_bytes() for s in FIGURES}
    for s in FIGURES:
        (out / f"{s}.png").unlink()
        (out / f"{s}.pdf").unlink()
    gif = (out / "arm.gif").stat().st_mtime_ns
    # the parent folder holds this run folder: a folder of run folders is redrawn run by run
    assert main(["plot", str(out.parent), "--no-gif"]) == 0
    for s in FIGURES:
        assert (out / f"{s}.png").read_bytes() == before[s], s
        assert (out / f"{s}.pdf").stat().st_size > 1000
    assert (out / "arm.gif").stat().st_mtime_ns == gif  # --no-gif leaves the animation alone
    assert "fig1.png" in capsys.readouterr().out


# ------------------------------------------------------------------------------ bad input
def one_line(err: str) -> str:
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


@pytest.mark.slow
def test_bad_config_exits_2_with_one_line_naming_file_and_key(tmp_path, cache_dir):
    cfg = tmp_path / "bad.toml"
    cfg.write_text('[task]\nx_init = [0, 0, 0, 0]\ngoal = [-0.26, 0.40, 0, 0]\nspeed = 3\n')
    proc = run_cli(["solve", cfg, "--out", tmp_path / "o"], cache_dir)
    assert proc.returncode == 2
    line = one_line(proc.stderr)
    assert str(cfg) in line and "unknown key 'speed' in [task]" in line and "accepted keys: elbow, goal" in line


def test_debug_adds_the_traceback(tmp_path, capsys):
    cfg = tmp_path / "bad.toml"
    cfg.write_text('[task]\nx_init = [0, 0, 0, 0]\n')
    assert main(["solve", str(cfg), "--out", str(tmp_path / "o"), "--debug"]) == 2
    err = capsys.readouterr().err
    assert "missing required key 'goal' in [task]" in err and "Traceback" in err


# A user's system that blows up at the start of every solve: the extra state c (c' = 0) is 0 on
# the nominal path from x_init, so iLQR and TV-LQR are finite, but the particles of rho0 have
# c != 0, where the dynamics are NaN; eta is non-finite under any law.
BLOWUP_SYSTEM = """
from dataclasses import dataclass
import jax.numpy as jnp

@dataclass(frozen=True)
class Blowup:
    state_dim = 3
    control_dim = 1

    def dynamics(self, x, u, t):
        bad = jnp.where(x[2] == 0.0, 0.0, jnp.nan)
        return jnp.stack([x[1], u[0] - 4.0 * x[0] + bad, 0.0 * x[2]])

    def output(self, x):
        return x[:1]
"""
BLOWUP_CONFIG = """name = "blowup"
[system]
file = "blowup.py"
class = "Blowup"
[task]
x_init = [0.0, 0.0, 0.0]
goal = [1.0]
horizon = 1.0
intervals = 10
[grid]
state_lower = [-3.0, -10.0, -1.0]
state_upper = [3.0, 10.0, 1.0]
cells = [16, 16, 16]
[density]
particles = 4
"""


def _blowup_config(tmp_path: Path) -> Path:
    (tmp_path / "blowup.py").write_text(BLOWUP_SYSTEM)
    cfg = tmp_path / "blowup.toml"
    cfg.write_text(BLOWUP_CONFIG)
    return cfg


@pytest.mark.parametrize("existing", [False, True], ids=["new-folder", "existing-folder"])
def test_a_run_that_fails_on_input_leaves_nothing_in_out_and_can_be_rerun(tmp_path, capsys, existing):
    """The initial law blows up at the start of the solve (exit 2, one line): the run removes what
    it created, the folders themselves when it created them (two levels here), only its own files
    when the folder existed (the user's file stays); the same command then runs again without
    --overwrite and fails the same way, not with "holds a previous run"."""
    cfg = _blowup_config(tmp_path)
    out = tmp_path / "runs" / "blowup"
    if existing:
        out.mkdir(parents=True)
        (out / "notes.txt").write_text("mine")
    argv = ["solve", str(cfg), "--out", str(out), "--quiet", "--no-figures"]
    for attempt in range(2):  # the rerun is not refused
        assert main(argv) == 2
        line = one_line(capsys.readouterr().err)
        assert line.startswith("minattention: error: input: ") and "non-finite" in line, line
        assert "previous run" not in line
        if existing:
            assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]
        else:
            assert not (tmp_path / "runs").exists()


def test_a_run_that_fails_on_input_after_overwrite_leaves_no_run_behind(tmp_path, capsys):
    """--overwrite removes the old run; the failed new one leaves none of its files either, so the
    next run needs no --overwrite."""
    cfg = _blowup_config(tmp_path)
    out = tmp_path / "o"
    out.mkdir()
    (out / "config.json").write_text("{}")
    (out / "result.json").write_text("{}")
    assert main(["solve", str(cfg), "--out", str(out), "--quiet", "--no-figures"]) == 2
    assert "holds a previous run" in one_line(capsys.readouterr().err)
    assert main(["solve", str(cfg), "--out", str(out), "--quiet", "--no-figures", "--overwrite"]) == 2
    assert "non-finite" in one_line(capsys.readouterr().err)
    assert list(out.iterdir()) == []
    assert main(["solve", str(cfg), "--out", str(out), "--quiet", "--no-figures"]) == 2
    assert "previous run" not in one_line(capsys.readouterr().err)


def test_a_run_that_iterated_and_did_not_converge_keeps_its_files(tmp_path, capsys):
    out = tmp_path / "capped"
    argv = ["solve", str(ROOT / "examples" / "systems" / "double_integrator.toml"), "--out", str(out),
            "--particles", "8", "--max-iterations", "1", "--no-figures", "--quiet"]
    assert main(argv) == 1
    assert "did not converge" in capsys.readouterr().err
    assert {"config.json", "result.json", "law.npz", "checkpoint.npz"} <= {p.name for p in out.iterdir()}


@pytest.mark.parametrize(
    "args, message",
    [
        (["reproduce", "--experiment", "1", "--out", "{file}/sub"], "a part of its path is a file"),
        (["reproduce", "--experiment", "1", "--out", "{file}"], "exists and is not a folder"),
        (["reproduce", "--experiment", "1", "--out", "{tmp}/o", "--resume"], "--resume: no checkpoint"),
        (["reproduce", "--experiment", "1", "--out", "{tmp}/o", "--particles", "0"], "particles = 0: expected an integer >= 1"),
        (["reproduce", "--experiment", "1", "--out", "{tmp}/o", "--checkpoint-every", "-1"], "--checkpoint-every must be >= 0"),
        (["solve", "{tmp}/missing.toml", "--out", "{tmp}/o"], "missing.toml: no such configuration file"),
        (["plot", "{tmp}"], "no result.json in"),
        (["plot", "{file}"], "is not a folder"),
        (["sweep", "--goals", "0", "--out", "{tmp}/s"], "--goals must be >= 1"),
    ],
)
def test_bad_input_exits_2_with_one_line(tmp_path, capsys, args, message):
    regular = tmp_path / "regular_file"
    regular.write_text("not a folder")
    argv = [a.format(file=regular, tmp=tmp_path) for a in args]
    assert main(argv) == 2
    line = one_line(capsys.readouterr().err)
    assert line.startswith("minattention: error: ") and message in line


@pytest.mark.parametrize(
    "args, message",
    [
        (["reproduce", "--experiment", "1", "--out", "o", "--method", "newton"], "invalid choice: 'newton'"),
        (["reproduce", "--experiment", "3", "--out", "o"], "invalid choice: '3'"),
        (["solve", "--out", "o"], "the following arguments are required: CONFIG.toml"),
        (["reproduce", "--experiment", "1", "--out", "o", "--particles", "many"], "invalid int value: 'many'"),
        (["frobnicate"], "invalid choice: 'frobnicate'"),
    ],
)
def test_usage_errors_exit_2_with_one_line(capsys, args, message):
    with pytest.raises(SystemExit) as info:
        main(args)
    assert info.value.code == 2
    line = one_line(capsys.readouterr().err)
    assert message in line and "--help" in line


@pytest.mark.parametrize("command", [[], ["reproduce"], ["solve"], ["plot"], ["sweep"]])
def test_help_on_every_command(capsys, command):
    with pytest.raises(SystemExit) as info:
        main(command + ["--help"])
    assert info.value.code == 0
    text = capsys.readouterr().out
    assert text.startswith("usage: minattention")
    for flag in {"reproduce": ("--experiment", "--method", "--particles", "--seed", "--checkpoint-every",
                               "--resume", "--quiet", "--debug"),
                 "solve": ("CONFIG.toml", "--out", "--resume"), "plot": ("DIR",),
                 "sweep": ("--goals", "--out", "--seed")}.get(command[0] if command else "", ("reproduce", "sweep")):
        assert flag in text
    assert "--pause-after" not in text  # test-only options stay hidden


# ---------------------------------------------------------------------------------- sweep
@pytest.mark.slow
def test_sweep_writes_json_table_and_figure(tmp_path, cache_dir):
    out = tmp_path / "sweep"
    proc = run_cli(["sweep", "--goals", 2, "--out", out, "--particles", 8, "--max-iterations", 3, "--seed", 5], cache_dir)
    data = json.loads((out / "sweep.json").read_text())
    assert data["complete"] is True and len(data["cases"]) == 2
    s = data["summary"]
    # 3 iterations: a case that did not converge makes the sweep exit 1 (as `solve`), every file written
    failed = [c for c in data["cases"] if not c.get("converged")]
    assert s["all_converged"] == {"holds": not failed, "solves": 2, "not_converged": [
        {"case": c["case"], "result": c.get("result", "error")} for c in failed]}
    assert proc.returncode == (1 if failed else 0), proc.stderr[-2000:]
    if failed:
        last = proc.stderr.strip().splitlines()[-1]
        assert last.startswith(f"minattention: error: goal sweep: {len(failed)} of 2 cases did not converge: case ")
        assert f"(results written to {out})" in last
    assert s["cases"] == 2 and s["converged"] + s["not_converged"] + s["failed_with_error"] == 2
    assert s["by_elbow"] == {"down": {"cases": 1, "converged": s["by_elbow"]["down"]["converged"]},
                             "up": {"cases": 1, "converged": s["by_elbow"]["up"]["converged"]}}
    arm = ma.TwoLinkArm()
    for case in data["cases"]:
        assert "error" not in case, case.get("error")
        assert case["iterations"] <= 3 and case["position_error_mm"] >= 0
        r = np.hypot(*case["goal"][:2])
        assert 0.15 <= r <= 0.58
        x = np.array(case["x_init"])
        start = np.asarray(arm.end_effector(x))[:2]
        assert 0.15 <= np.hypot(*start) <= 0.58 and np.linalg.norm(start - np.array(case["goal"][:2])) >= 0.1
        assert (x[1] > 0) == (case["elbow"] == "down")  # the start pose is on the case's elbow branch
    table = (out / "sweep.md").read_text()
    rows = [ln for ln in table.splitlines() if ln.startswith("| ") and not ln.startswith("| case")]
    assert [r.split("|")[2].strip() for r in rows] == ["down", "up"]
    assert (out / "sweep.png").stat().st_size > 10_000 and (out / "sweep.pdf").exists()
    assert "Converged:" in proc.stdout


def test_sweep_cases_are_seeded():
    from minattention.app.studies.goals import draw_cases

    a, b, c = draw_cases(6, 1), draw_cases(6, 1), draw_cases(6, 2)
    assert a == b and a != c
    assert [x["elbow"] for x in a] == ["down", "up"] * 3


# -------------------------------------------------------------------- measured quantities
def test_crossings_are_interpolated_and_directed():
    t = np.array([0.0, 1.0, 2.0, 3.0])
    a = np.array([2.0, 1.0, 0.0, 2.0])
    b = np.array([0.0, 0.0, 1.0, 1.0])
    got = crossings(t, a, b)
    assert got == [{"t": pytest.approx(1.5), "to": "b"}, {"t": pytest.approx(2.5), "to": "a"}]
    assert crossings(t, a + 10, b) == []


def test_feedforward_feedback_and_claims_on_known_numbers():
    t = np.linspace(0, 1, 5)
    K = np.zeros((5, 1, 1))
    K[:, 0, 0] = [0.0, 1.0, 2.0, 3.0, 4.0]
    v = np.array([[4.0], [3.0], [2.0], [1.0], [0.0]])
    x = np.ones((5, 1))
    ff = feedforward_feedback(t, K, v, x)
    assert ff["crossing_time_s"] == pytest.approx(0.5)
    assert ff["first_quarter"] == {"mean_v_norm": 3.5, "mean_Kx_norm": 0.5}
    # the last quarter holds the applied sample t = 0.75 only: t = T = 1 is never applied
    assert ff["last_quarter"] == {"mean_v_norm": 1.0, "mean_Kx_norm": 3.0}
    assert len(ff["t_s"]) == len(ff["v_norm"]) == 4
    result = {"terminal_error_position_m": {"nominal": 0.002, "particle_mean": 0.003, "initial_law_nominal": 0.05},
              "cost_history": [3.0, 2.0, 2.0], "feedforward_feedback": ff}
    c = measure_claims(result, ARM_REPORT)
    assert c["reaches_goal"]["nominal_position_error_mm"] == pytest.approx(2.0)
    assert c["reaches_goal"]["within_threshold"] is True
    assert c["cost_decreases"]["every_accepted_iteration"] is False
    assert c["cost_decreases"]["non_decreasing_iterations"] == 1
    f = c["feedforward_to_feedback"]
    assert f["feedforward_dominates_first_quarter"] and f["feedback_dominates_last_quarter"]
    assert f["feedforward_fades"] and f["feedback_grows"] and f["crossing_time_s"] == pytest.approx(0.5)
    assert f["crossings_s"] == [pytest.approx(0.5)]


def test_claims_leave_out_the_never_applied_grid_point_t_T():
    """K and v at t = T do not change a single claim number (u has T samples)."""
    t = np.linspace(0, 0.5, 41)
    rng = np.random.default_rng(0)
    K, v, x = rng.normal(size=(41, 2, 4)), rng.normal(size=(41, 2)), rng.normal(size=(41, 4))
    K2, v2 = K.copy(), v.copy()
    K2[-1] *= 1e3
    v2[-1] = 1e6
    a, b = feedforward_feedback(t, K, v, x), feedforward_feedback(t, K2, v2, x)
    for key in ("first_quarter", "last_quarter", "crossings", "crossing_time_s"):
        assert a[key] == b[key], key
    np.testing.assert_array_equal(a["t_s"], t[:40])


def test_every_crossing_is_reported():
    t = np.linspace(0, 1, 6)
    K = np.zeros((6, 1, 1))
    K[:, 0, 0] = [0.0, 3.0, 0.0, 3.0, 0.0, 9.0]
    v = np.ones((6, 1))
    ff = feedforward_feedback(t, K, v, np.ones((6, 1)))
    assert [c["overtakes"] for c in ff["crossings"]] == ["feedback", "feedforward", "feedback", "feedforward"]
    assert ff["crossing_time_s"] == ff["crossings"][0]["t_s"]

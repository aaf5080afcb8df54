"""The attention–accuracy study (``sweep CONFIG --attention-weights``, :mod:`minattention.app.studies.attention`):
parsing, the scale s, the s = 1 anchor, the trade-off, warm starts, compilation, files and the CLI."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

import minattention as ma
from minattention.app.cli import main
from minattention.errors import InputValueError
from minattention.experiments import build_experiment, experiment_config, load_config, with_overrides
from minattention.app.studies.goals import (
    ATTENTION_SWEEP_CSV,
    ATTENTION_SWEEP_FILE,
    ATTENTION_SWEEP_LAWS,
    ATTENTION_SWEEP_TABLE,
    parse_attention_weights,
    run_attention_sweep,
    scaled_attention_problem,
)

from conftest import count_compilations

ROOT = Path(__file__).resolve().parents[1]
DOUBLE_INTEGRATOR = ROOT / "examples" / "systems" / "double_integrator.toml"
EXPERIMENT1 = ROOT / "src" / "minattention" / "experiments" / "experiment1.toml"
ARM_WEIGHTS = "0.01,0.1,10"


def one_line(err: str) -> str:
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


@pytest.fixture(scope="module")
def arm_cfg():
    """Experiment 1 with 8 particles (every other setting as shipped)."""
    return with_overrides(experiment_config(1), particles=8)


@pytest.fixture(scope="module")
def arm_warm(arm_cfg):
    return run_attention_sweep(arm_cfg, ARM_WEIGHTS, quiet=True)


@pytest.fixture(scope="module")
def arm_cold(arm_cfg, arm_warm):
    return run_attention_sweep(arm_cfg, ARM_WEIGHTS, warm_start="none", quiet=True)


# ------------------------------------------------------------------------------------- parsing
def test_a_range_is_log_spaced_with_both_ends_exact():
    w = np.array(parse_attention_weights("1e-3:1e1:12"))
    assert w.shape == (12,) and w[0] == 1e-3 and w[-1] == 10.0
    np.testing.assert_allclose(np.diff(np.log(w)), np.log(1e4) / 11, rtol=1e-12)
    np.testing.assert_allclose(w, 1e-3 * 1e4 ** (np.arange(12) / 11), rtol=1e-14)
    assert parse_attention_weights("1e-3:1e1:5") == (1e-3, 1e-2, 0.1, 1.0, 10.0)  # whole decades exact
    assert parse_attention_weights("0.5:2:2") == (0.5, 2.0)


def test_a_list_is_sorted_and_a_sequence_is_accepted():
    assert parse_attention_weights("10, 0.1,1") == (0.1, 1.0, 10.0)
    assert parse_attention_weights([3, 0.2]) == (0.2, 3.0)
    assert parse_attention_weights("1.0000000000000002") == (1.0,)  # the configured problem, not a neighbour


@pytest.mark.parametrize("spec, message", [
    ("1e1:1e-3:12", r"'1e1:1e-3:12': LO = 10 must be < HI = 0\.001"),
    ("1:1:3", r"LO = 1 must be < HI = 1"),
    ("0:1:3", r"LO = '0' is not a finite number > 0"),
    ("-1:1:3", r"LO = '-1' is not a finite number > 0"),
    ("1e-3:-2:3", r"HI = '-2' is not a finite number > 0"),
    ("nan:1:3", r"LO = 'nan' is not a finite number > 0"),
    ("1e-3:inf:3", r"HI = 'inf' is not a finite number > 0"),
    ("1e-3:1e1:1", r"COUNT = 1 must be >= 2"),
    ("1e-3:1e1:2.5", r"COUNT = '2.5' is not an integer"),
    ("1e-3:1e1", r"a range has three fields LO:HI:COUNT, got 2"),
    ("a:1:3", r"LO = 'a' is not a number"),
    ("0.1,x", r"weight 2 = 'x' is not a number"),
    ("0.1,0,1", r"weight 2 = '0' is not a finite number > 0"),
    ("0.1,0.1", r"weight 0\.1 is given more than once"),
    ("", r"no weights given"),
])
def test_bad_weights_name_the_value_and_the_accepted_form(spec, message):
    with pytest.raises(InputValueError, match=message) as info:
        parse_attention_weights(spec, "--attention-weights")
    assert str(info.value).startswith(f"--attention-weights = {spec!r}: ")
    assert "accepted: LO:HI:COUNT" in str(info.value) and "comma list" in str(info.value)
    assert "\n" not in str(info.value)


# ---------------------------------------------------------------------------------- the scale s
def test_the_scale_multiplies_both_attention_terms_only(arm_cfg):
    built = build_experiment(arm_cfg)
    init = ma.initial_law(**built.initial_law_kwargs)
    base = ma.attention_terms(built.problem, init.law)
    scaled = ma.attention_terms(scaled_attention_problem(built.problem, 0.25), init.law)
    assert float(scaled.terminal) == float(base.terminal)
    np.testing.assert_allclose(float(scaled.state_attention), 0.25 * float(base.state_attention), rtol=1e-13)
    np.testing.assert_allclose(float(scaled.time_attention), 0.25 * float(base.time_attention), rtol=1e-13)
    assert np.array_equal(np.asarray(scaled_attention_problem(built.problem, 0.25).particles),
                          np.asarray(built.problem.particles))


def test_a_weight_s_is_the_terminal_weight_gamma_over_s(arm_cfg, arm_warm):
    """η_s / s has γ/s as its terminal weight and attention weight 1: the same minimisers, and the
    same Gauss–Newton iterates (Marquardt's step and |Δη|/η are invariant to a scale of η)."""
    built = build_experiment(arm_cfg)
    init = ma.initial_law(**built.initial_law_kwargs)
    at_s = ma.solve(scaled_attention_problem(built.problem, 0.1), init.law, **built.solve_kwargs)
    at_gamma = ma.solve(built.problem.replace(terminal_weight=built.problem.terminal_weight / 0.1), init.law,
                        **built.solve_kwargs)
    assert at_s.iterations == at_gamma.iterations
    assert at_s.eta / 0.1 == pytest.approx(at_gamma.eta, rel=1e-6)  # rounding, through ill-conditioned steps
    K_s, K_gamma = np.asarray(at_s.law.K), np.asarray(at_gamma.law.K)
    assert np.max(np.abs(K_s - K_gamma)) <= 1e-5 * np.max(np.abs(K_gamma))


# ------------------------------------------------------------------------------------ the study
def test_s_1_is_the_plain_solve_of_the_configuration(arm_cfg, arm_warm, arm_cold):
    built = build_experiment(arm_cfg)
    init = ma.initial_law(**built.initial_law_kwargs)
    plain = ma.solve(built.problem, init.law, **built.solve_kwargs)
    conf, sol = arm_warm.configured, arm_warm.configured_solution
    assert conf.configured and conf.weight == 1.0 and conf.start == "tv-lqr" and conf.order == 0
    assert conf.iterations == plain.iterations and conf.result == plain.result.name.lower()
    assert conf.eta == pytest.approx(plain.eta, rel=1e-12)
    np.testing.assert_allclose(np.asarray(sol.law.K), np.asarray(plain.law.K), rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(np.asarray(sol.law.v), np.asarray(plain.law.v), rtol=1e-10, atol=1e-10)
    assert arm_warm.summary["configured"]["eta"] == conf.eta
    # the chain passes s = 1 too, from its neighbour above; cold, its s = 1 point is this solve
    assert [p.weight for p in arm_warm.points] == [0.01, 0.1, 1.0, 10.0]
    assert arm_warm.point(1.0).start == "s=10" and arm_warm.point(1.0).configured
    assert arm_cold.point(1.0).eta == conf.eta and arm_cold.point(1.0).iterations == conf.iterations


def test_the_trade_off_is_monotone_on_the_converged_arm_solves(arm_warm):
    """For exact minimisers of η_s = terminal + s·A, (s₂ − s₁)(A₂ − A₁) ≤ 0 and the terminal term
    grows with s; it holds for these converged solves (deterministic: fixed particles)."""
    pts = arm_warm.points
    assert all(p.converged for p in pts), [p.status for p in pts]
    att = np.array([p.attention for p in pts])
    term = np.array([p.terminal for p in pts])
    assert np.all(np.diff(att) <= 0) and np.all(np.diff(term) >= 0)
    # computed over the chain's four points and the configured solve (s = 1 from TV-LQR)
    assert arm_warm.summary["monotone"] == {"holds": True, "points_checked": 5, "configured_checked": True,
                                            "chain_holds": True, "violations": []}
    assert arm_warm.summary["all_converged"] == {"holds": True, "solves": 5, "not_converged": []}
    # the study spans a real trade-off: more than an order of magnitude of terminal cost
    assert term[-1] > 10 * term[0]
    for p in pts:  # attention achieved is the solved attention divided by s
        assert p.attention == pytest.approx((p.state_attention + p.time_attention) / p.weight, rel=1e-12)
        assert p.error_cloud_p95 >= 0 and p.error_nominal >= 0


def _pt(weight, attention, terminal, result="converged"):
    """A point of the study as the summary sees it (no solve: the claims are computed from these)."""
    from minattention.app.studies.attention import AttentionPoint

    return AttentionPoint(weight=weight, configured=weight == 1.0, order=0, start="tv-lqr", result=result,
                          converged=result == "converged", attention=attention, terminal=terminal)


def test_the_monotone_claim_includes_the_configured_solve_and_names_the_offending_pairs():
    """The issue's case: a monotone chain, and a configured solve (s = 1 from TV-LQR) that beats it
    (less attention than the chain's s = 10 point, less terminal cost than its s = 0.1 point). The
    claim is false, and each broken pair is named with its rows and values."""
    from minattention.app.studies.attention import _monotone, _violation_text

    chain = [_pt(0.1, 700.0, 1.0), _pt(1.0, 600.0, 5.0), _pt(10.0, 500.0, 20.0)]
    assert _monotone(chain) == {"holds": True, "points_checked": 3, "configured_checked": False,
                                "chain_holds": True, "violations": []}
    mono = _monotone(chain, _pt(1.0, 71.0, 0.5))
    assert mono["holds"] is False and mono["chain_holds"] is True
    assert mono["points_checked"] == 4 and mono["configured_checked"] is True
    assert [(v["from"], v["from_row"], v["to"], v["to_row"], v["quantity"]) for v in mono["violations"]] == [
        (0.1, "chain", 1.0, "configured", "terminal"),  # s grows, the terminal term falls (1 -> 0.5)
        (1.0, "configured", 10.0, "chain", "attention"),  # s grows, the attention rises (71 -> 500)
    ]
    assert mono["violations"][0]["decrease"] == pytest.approx(0.5)
    assert mono["violations"][1]["increase"] == pytest.approx(429.0)
    assert _violation_text(mono["violations"][1]) == ("s = 1 (configured from TV-LQR) → s = 10: attention 71 → 500 "
                                                      "rises")


def test_the_monotone_claim_is_false_for_a_chain_that_breaks_it_and_skips_unconverged_points():
    from minattention.app.studies.attention import _monotone

    chain = [_pt(0.1, 100.0, 1.0), _pt(1.0, 200.0, 0.5), _pt(10.0, 50.0, 30.0)]
    mono = _monotone(chain, _pt(1.0, 150.0, 2.0))
    assert mono["holds"] is False and mono["chain_holds"] is False
    chain_pairs = [(v["from"], v["to"], v["quantity"]) for v in mono["violations"] if v["to_row"] == "chain"
                   and v["from_row"] == "chain"]
    assert chain_pairs == [(0.1, 1.0, "attention"), (0.1, 1.0, "terminal")]
    # an unconverged point is no minimiser: it is left out of the check (and fails the other claim)
    ok = _monotone([_pt(0.1, 100.0, 1.0), _pt(1.0, 1e6, 0.0, result="max_iterations"), _pt(10.0, 50.0, 30.0)])
    assert ok == {"holds": True, "points_checked": 2, "configured_checked": False, "chain_holds": True,
                  "violations": []}
    # an unconverged configured solve is not checked either; one solve left: not checked, not "holds"
    single = _monotone(chain[:1], _pt(1.0, 1e6, 0.0, result="stalled"))
    assert single["configured_checked"] is False and single["holds"] is None and single["chain_holds"] is None


def test_the_all_converged_claim_is_computed_from_every_status():
    from minattention.app.studies.attention import _all_converged, not_converged_line

    rows = [("chain", _pt(0.1, 1.0, 1.0)), ("chain", _pt(10.0, 1.0, 1.0, result="max_iterations")),
            ("chain", _pt(1.0, 1.0, 1.0, result="error")), ("configured", _pt(1.0, 1.0, 1.0, result="stalled"))]
    claim = _all_converged(rows)
    assert claim == {"holds": False, "solves": 4, "not_converged": [
        {"row": "chain", "weight": 10.0, "result": "max_iterations"}, {"row": "chain", "weight": 1.0, "result": "error"},
        {"row": "configured", "weight": 1.0, "result": "stalled"}]}
    assert not_converged_line({"all_converged": claim}) == (
        "3 of 4 solves did not converge: s = 10 (max_iterations), s = 1 (error), s = 1 configured from TV-LQR (stalled)")
    assert not_converged_line({"all_converged": _all_converged(rows[:1])}) is None


def test_the_goal_sweep_counts_every_case_that_did_not_converge():
    from minattention.app.studies.goals import _summary, not_converged_line

    cases = [{"case": 0, "elbow": "down", "converged": True, "result": "converged", "position_error_mm": 1.0,
              "within_threshold": True},
             {"case": 1, "elbow": "up", "converged": False, "result": "max_iterations", "position_error_mm": 9.0,
              "within_threshold": False},
             {"case": 2, "elbow": "down", "error": "InputValueError: boom"}]
    summary = _summary(cases, {})
    assert summary["all_converged"] == {"holds": False, "solves": 3, "not_converged": [
        {"case": 1, "result": "max_iterations"}, {"case": 2, "result": "error"}]}
    assert not_converged_line(summary) == "2 of 3 cases did not converge: case 1 (max_iterations), case 2 (error)"
    assert not_converged_line(_summary(cases[:1], {})) is None


def test_warm_starts_need_fewer_iterations_than_cold_starts(arm_warm, arm_cold):
    assert [p.weight for p in arm_cold.points] == [p.weight for p in arm_warm.points]
    assert all(p.start == "tv-lqr" for p in arm_cold.points)
    assert [p.start for p in arm_warm.points] == ["s=0.1", "s=1", "s=10", "tv-lqr"]  # from large to small
    assert [p.order for p in arm_warm.points] == [4, 3, 2, 1]
    chain = lambda sweep: sum(p.iterations for p in sweep.points)
    assert chain(arm_warm) < chain(arm_cold), (chain(arm_warm), chain(arm_cold))
    assert arm_warm.summary["total_iterations"] == chain(arm_warm) + arm_warm.configured.iterations
    # the largest weight starts from TV-LQR in both: the same solve
    assert arm_warm.point(10.0).iterations == arm_cold.point(10.0).iterations


def test_new_weights_compile_nothing(arm_cfg, arm_warm):
    with count_compilations() as counter:
        again = run_attention_sweep(arm_cfg, "0.03,3", quiet=True)
    assert len(again.points) == 3 and again.configured.converged
    assert len(counter) == 0, f"{len(counter)} compilations for new weights"


def test_another_system_writes_every_file_and_shows_unconverged_points(tmp_path):
    """The double integrator with a cap of 2 iterations: no point converges, every one is a row,
    in the summary and in the table (never dropped)."""
    cfg = with_overrides(load_config(DOUBLE_INTEGRATOR), particles=16)
    capped = run_attention_sweep(cfg, "0.1:10:3", max_iterations=2, quiet=True)
    assert [p.weight for p in capped.points] == [0.1, 1.0, 10.0]
    assert capped.summary["converged"] == 0
    assert [d["weight"] for d in capped.summary["not_converged"]] == [0.1, 1.0, 10.0]
    assert all(d["result"] == "max_iterations" for d in capped.summary["not_converged"])
    assert capped.markdown.count("| max_iterations |") == 4  # the three points and the configured solve
    assert "configured problem from TV-LQR: NOT converged (max_iterations)" in capped.markdown
    full = run_attention_sweep(cfg, "0.1:10:3", tmp_path, quiet=True)
    assert full.summary["error_unit"] == "output units" and full.summary["system"] == "double_integrator"
    assert all(p.converged for p in full.points)
    data = json.loads((tmp_path / ATTENTION_SWEEP_FILE).read_text())
    assert data["complete"] is True and len(data["points"]) == 3 and data["configured"]["start"] == "tv-lqr"
    assert data["summary"]["wall_time_s"] > 0 and data["reference"]["attention"] > 0
    rows = list(csv.DictReader((tmp_path / ATTENTION_SWEEP_CSV).open()))
    assert [(r["row"], float(r["weight"])) for r in rows] == [("chain", 0.1), ("chain", 1.0), ("chain", 10.0),
                                                              ("configured", 1.0)]
    assert float(rows[1]["eta"]) == pytest.approx(full.point(1.0).eta, rel=1e-12)
    assert float(rows[3]["eta"]) == pytest.approx(full.configured.eta, rel=1e-12)
    assert "TV-LQR (start)" in (tmp_path / ATTENTION_SWEEP_TABLE).read_text()
    laws = np.load(tmp_path / ATTENTION_SWEEP_LAWS)
    assert laws["K"].shape[0] == 3 and np.array_equal(laws["weights"], [0.1, 1.0, 10.0])
    np.testing.assert_array_equal(laws["K"][1], np.asarray(full.solutions[1].law.K))
    np.testing.assert_array_equal(laws["K_configured"], np.asarray(full.configured_solution.law.K))
    assert (tmp_path / "attention_sweep.png").stat().st_size > 10_000 and (tmp_path / "attention_sweep.pdf").exists()
    for p in full.points:  # the output distance ‖φ(x_T) − φ_f‖ of the full state
        assert p.error_nominal >= 0 and p.error_cloud_p95 >= p.error_cloud_mean * 0.5


def test_a_configuration_without_attention_is_refused():
    cfg = with_overrides(load_config(DOUBLE_INTEGRATOR), particles=4)
    import dataclasses

    cfg = dataclasses.replace(cfg, cost=dataclasses.replace(cfg.cost, attention_weight=0.0))
    with pytest.raises(InputValueError, match="has no attention to scale"):
        run_attention_sweep(cfg, "0.1,10", quiet=True)
    with pytest.raises(InputValueError, match="backend = 'batch': the attention sweep is a warm-start chain"):
        run_attention_sweep(cfg, "0.1,10", backend="batch")


# ------------------------------------------------------------------------------------------ CLI
@pytest.mark.parametrize("spec, message", [
    ("1e1:1e-3:12", "LO = 10 must be < HI = 0.001"),
    ("0:1:3", "LO = '0' is not a finite number > 0"),
    ("1e-3:1e1:1", "COUNT = 1 must be >= 2"),
    ("nan:1:3", "LO = 'nan' is not a finite number > 0"),
    ("one:ten:5", "LO = 'one' is not a number"),
])
def test_cli_bad_weights_exit_2_with_one_line(tmp_path, capsys, spec, message):
    out = tmp_path / "s"
    code = main(["sweep", str(DOUBLE_INTEGRATOR), f"--attention-weights={spec}", "--out", str(out)])
    line = one_line(capsys.readouterr().err)
    assert code == 2 and line.startswith("minattention: error: input: --attention-weights = ")
    assert message in line and "accepted: LO:HI:COUNT" in line
    assert not out.exists()  # checked before anything is created


@pytest.mark.parametrize("args, message", [
    (["--goals", "2", "--attention-weights", "0.1:1:3"], "argument --attention-weights: not allowed with argument --goals"),
    ([], "one of the arguments --goals --attention-weights is required"),
])
def test_cli_goals_and_attention_weights_are_one_or_the_other(tmp_path, capsys, args, message):
    with pytest.raises(SystemExit) as info:
        main(["sweep", *args, "--out", str(tmp_path / "s")])
    assert info.value.code == 2
    assert message in one_line(capsys.readouterr().err)


@pytest.mark.parametrize("args, message", [
    (["--attention-weights", "0.1:1:3"], "--attention-weights needs the configuration to sweep"),
    # a configuration's goal sweep needs its goal region ([study] or the system's sample_goals hook)
    ([str(DOUBLE_INTEGRATOR), "--goals", "2"], "sweep --goals needs a goal region"),
    (["--goals", "2", "--warm-start", "none"], "--warm-start applies to --attention-weights only"),
    ([str(DOUBLE_INTEGRATOR), "--attention-weights", "0.1:1:3", "--backend", "batch"], "--backend batch applies to --goals only"),
    ([str(DOUBLE_INTEGRATOR), "--attention-weights", "0.1:1:3", "--seed", "3"], "--seed applies to --goals only"),
    ([str(DOUBLE_INTEGRATOR), "--attention-weights", "0.1:1:3", "--particles", "0"], "--particles must be >= 1"),
])
def test_cli_options_of_the_other_study_exit_2(tmp_path, capsys, args, message):
    code = main(["sweep", *args, "--out", str(tmp_path / "s")])
    line = one_line(capsys.readouterr().err)
    assert code == 2 and message in line
    assert not (tmp_path / "s").exists()


def test_cli_runs_the_study_and_refuses_its_folder_without_overwrite(tmp_path, capsys):
    out = tmp_path / "study"
    argv = ["sweep", str(DOUBLE_INTEGRATOR), "--attention-weights", "0.1,10", "--particles", "8", "--out", str(out)]
    assert main(argv + ["--quiet"]) == 0
    captured = capsys.readouterr()
    assert "# Attention sweep: double_integrator" in captured.out and "| **1** | s=10 |" in captured.out
    assert "| 1, configured problem from TV-LQR (= solve CONFIG) | tv-lqr |" in captured.out
    assert captured.err == ""  # --quiet
    assert json.loads((out / ATTENTION_SWEEP_FILE).read_text())["complete"] is True
    assert main(argv) == 2
    assert "holds a previous sweep (attention_sweep.csv" in one_line(capsys.readouterr().err)
    assert main(argv + ["--overwrite"]) == 0
    err = capsys.readouterr().err
    assert err.count("s = ") == 4 and "[4/4" in err  # a line per solve: the configured one and 3 weights
    assert "configured problem: s = 1 (from tv-lqr)" in err


def test_cli_exits_1_naming_the_points_that_did_not_converge_and_writes_every_file(tmp_path, capsys):
    """One iteration per solve: no point converges. Every file is written, the table printed, and
    the command exits 1 (as `solve` does) with one line naming each unconverged solve."""
    out = tmp_path / "capped"
    argv = ["sweep", str(DOUBLE_INTEGRATOR), "--attention-weights", "0.1,10", "--particles", "8",
            "--max-iterations", "1", "--out", str(out), "--quiet"]
    assert main(argv) == 1
    captured = capsys.readouterr()
    line = one_line(captured.err)
    data = json.loads((out / ATTENTION_SWEEP_FILE).read_text())
    claim = data["summary"]["all_converged"]
    assert claim["holds"] is False and claim["solves"] == 4 and len(claim["not_converged"]) == 4
    assert line.startswith("minattention: error: attention sweep: 4 of 4 solves did not converge: s = 0.1 (")
    assert "s = 1 configured from TV-LQR (" in line and f"(results written to {out})" in line
    assert "every solve converged: NO (4 of 4)" in captured.out
    assert data["summary"]["monotone"]["holds"] is None  # no converged solve: nothing to compare, not "yes"
    assert "monotone over the 0 converged solves: not checked" in captured.out
    assert data["complete"] is True
    for name in (ATTENTION_SWEEP_CSV, ATTENTION_SWEEP_TABLE, ATTENTION_SWEEP_LAWS, "attention_sweep.png"):
        assert (out / name).is_file(), name


def test_the_folder_policy_knows_every_file_of_the_study():
    from minattention.app.files import _SWEEP_FILES, SWEEP_MARKERS
    from minattention.app.studies.attention import ATTENTION_SWEEP_FILES

    assert set(ATTENTION_SWEEP_FILES) <= set(_SWEEP_FILES) and ATTENTION_SWEEP_FILE in SWEEP_MARKERS

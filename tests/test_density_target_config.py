"""A density target from a configuration, on a system other than the arm (issue 26): the run
writes its files, its initial law heads for ψ's mean with the P_f factor of least η, and the
final cloud sits on ψ (mean within σ, spread within 2 σ)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import minattention as ma
from minattention.app.cli import main
from minattention.experiments import build_experiment, load_config
from minattention.lqr import tvlqr

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "examples" / "systems" / "double_integrator_target.toml"


def test_the_initial_law_keeps_the_p_f_factor_of_least_eta():
    built = build_experiment(load_config(CONFIG))
    kw = built.initial_law_kwargs
    init = ma.initial_law(**kw)
    np.testing.assert_allclose(np.asarray(init.states)[-1], np.asarray(built.problem.target_density.mean), atol=1e-3)
    full = init.P_f / init.P_f_scale
    etas = {}
    for k in range(11):  # the ladder the score chooses from, recomputed here
        law = tvlqr(built.system, built.ts, init.states, init.controls, P_f=10.0**-k * full, R=np.asarray(kw["R"]).reshape(1, 1)).law
        etas[10.0**-k] = float(ma.attention_terms(built.problem, law).total)
    assert init.P_f_scale == pytest.approx(min(etas, key=etas.get))
    assert etas[init.P_f_scale] < 1e-3 * etas[1.0]  # the full weight squeezes the cloud far below ψ's spread


@pytest.mark.slow
@pytest.mark.parametrize("config", [CONFIG, ROOT / "examples" / "systems" / "double_integrator_2d_target.toml"],
                         ids=["2 states", "4 states"])
def test_a_density_target_configuration_runs_and_reaches_psi(tmp_path, config):
    out = tmp_path / "run"
    assert main(["solve", str(config), "--out", str(out), "--no-gif", "--quiet"]) == 0
    result = json.loads((out / "result.json").read_text())
    law = np.load(out / "law.npz")
    target = load_config(config).target
    mean, sigma = np.asarray(target.mean), np.sqrt(np.diag(np.asarray(target.covariance, dtype=float)))  # ψ's σ: 0.1
    assert result["result"] == "converged" and result["system"]["output_dim"] == mean.shape[0]
    assert result["cost_terms"]["final"]["total"] < result["cost_terms"]["start"]["total"]
    check = result["density_target"]
    assert check["held_out"]["value"] < 0.25 * check["held_out_history"][0]["value"]  # a quarter of the start's at most
    final = law["particles"][:, -1]
    assert np.all(np.abs(final.mean(axis=0) - mean) < sigma)
    assert np.all(final.std(axis=0) < 2 * sigma) and np.all(final.std(axis=0) > 0.5 * sigma)


@pytest.mark.slow
def test_the_mixture_configuration_splits_the_cloud_into_both_modes(tmp_path):
    """examples/density_mixture.toml: the cubic spring's cloud at rest at the origin, ψ a
    two-mode mixture at x = ∓1: both modes are reached from the shipped configuration."""
    out = tmp_path / "run"
    assert main(["solve", str(ROOT / "examples" / "density_mixture.toml"), "--out", str(out), "--no-gif", "--quiet"]) == 0
    check = json.loads((out / "result.json").read_text())["density_target"]
    assert check["held_out"]["value"] < 0.25 * check["held_out_history"][0]["value"]
    x = np.load(out / "law.npz")["particles"][:, -1, 0]
    for mode in (-1.0, 1.0):  # ψ puts 50 % at each; a third of the cloud within ±0.5 m of each mode at least
        assert np.mean(np.abs(x - mode) < 0.5) > 1 / 3, mode

"""The zoo, part 2: systems written in tests/zoo from the docs as a new user would (an
underactuated double pendulum, a 6-state spring chain, a forced Van der Pol oscillator), and two
with control bounds, each solved from its configuration with the defaults."""

import pytest

from zoo_check import check_zoo_case

USER = [
    "tests/zoo/double_pendulum.toml",
    "tests/zoo/spring_chain.toml",
    "tests/zoo/van_der_pol.toml",
    "tests/zoo/pendulum_bounded.toml",
    "tests/zoo/spring_chain_bounded.toml",
]


@pytest.mark.slow
@pytest.mark.parametrize("config", USER, ids=lambda p: p.split("/")[-1].removesuffix(".toml"))
def test_user_system_converges_from_its_defaults(config):
    check_zoo_case(config)


@pytest.mark.slow
def test_a_six_state_density_target_that_runs_away_from_psi_says_so(tmp_path):
    """The spring chain steered to a Gaussian ψ (σ = 5 cm, 5 cm/s) around its goal state: the
    initial law puts the cloud's mean on ψ's (overlap ~0.7), but the L2 match then lowers
    ∫(ρ_T − ψ)² fastest by spreading the cloud away from ψ (its start is narrower than ψ along
    the chain's rigid motion); the status says the target was missed, never CONVERGED.
    (Reaching ψ here needs a moment stage first: issue 26, open.)"""
    import json
    from pathlib import Path

    from minattention.app.cli import main

    config = Path(__file__).parent / "zoo" / "spring_chain_target.toml"
    out = tmp_path / "run"
    assert main(["solve", str(config), "--out", str(out), "--no-gif", "--quiet"]) == 1
    result = json.loads((out / "result.json").read_text())
    check = result["density_target"]
    assert result["result"] == "target_missed" and not result["converged"]
    assert check["held_out_history"][0]["overlap"] > 0.3 and check["held_out"]["overlap"] < 0.1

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

"""The zoo, part 1: the five library systems and the arm, each solved from its configuration
with the defaults (issue: first contact). Part 2 (test_zoo_user.py) holds systems written in
tests/zoo as a user would."""

import pytest

from zoo_check import check_zoo_case

LIBRARY = [
    "examples/systems/double_integrator.toml",
    "examples/systems/pendulum.toml",
    "examples/systems/cartpole.toml",
    "examples/systems/unicycle.toml",
    "examples/systems/planar_quadrotor.toml",
    "tests/zoo/arm.toml",  # the arm from a minimal file: every default, spline_basis "auto" included
]


@pytest.mark.slow
@pytest.mark.parametrize("config", LIBRARY, ids=lambda p: p.split("/")[-1].removesuffix(".toml"))
def test_library_system_converges_from_its_defaults(config):
    check_zoo_case(config)

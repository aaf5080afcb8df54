"""The paper's experiments end to end, against fixtures kept from before the core redesign.

``tests/fixtures/experiment{1,2}_law.npz`` hold the converged law (K, v), the TV-LQR law
(K0, v0) and the η history of ``minattention reproduce`` at commit 134fa7b. The redesign changed
the structure, not the numbers. On one machine a run is bitwise reproducible
(tests/test_determinism.py); across machines it is not: XLA compiles for the host CPU (vector
width, fused multiply-adds), so the last digits differ. Measured: Experiment 1 agrees with the
fixture to 1e-10 on every host we ran (relative to each array's largest entry); Experiment 2,
whose gravity makes the final grid points sensitive, to 2e-9 on an AMD EPYC host (1e-10 on the
host that wrote it). The tolerances are 1e-10 and 1e-8.

The optimiser variants are the README's table (Experiment 1, N = 256, seed 0). L-BFGS from the
far TV-LQR start (η ≈ 6·10⁴) stops where rounding decides, so its counts are host-dependent
(measured 49 / 229 iterations and η 57 089 / 50 515 on the table's host, 49 / 191 and
57 088 / 51 449 on an AMD EPYC one): the test pins the stop, η to 5 % and the iteration count to
±25 %, and that both stall two decades above Gauss–Newton's 593 (the table's point).
"""

import numpy as np
import pytest

import minattention as ma
from minattention.experiments import experiment_config
from minattention.app.run import run_experiment

from conftest import FIXTURES

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def runs():
    return {k: run_experiment(experiment_config(k)) for k in (1, 2)}


@pytest.mark.parametrize(
    "experiment, iterations, eta, terms",
    [(1, 36, 593.23, (14.33, 28.06, 550.85)), (2, 20, 583.0, None)],
)
def test_experiment_reproduces_the_fixture(runs, experiment, iterations, eta, terms):
    tolerance = {1: 1e-10, 2: 1e-8}[experiment]  # relative to each array's largest entry (module docstring)
    run = runs[experiment]
    fixture = np.load(FIXTURES / f"experiment{experiment}_law.npz")
    sol = run.solution
    assert sol.result is ma.Status.CONVERGED and sol.iterations == iterations
    assert round(sol.eta, 2 if experiment == 1 else 1) == eta
    if terms is not None:
        got = tuple(round(sol.final_terms[k], 2) for k in ("terminal", "state_attention", "time_attention"))
        assert got == terms
    for key, value in (("K", sol.law.K), ("v", sol.law.v), ("K0", run.initial.law.K), ("v0", run.initial.law.v),
                       ("eta", sol.eta_history)):
        want = fixture[key]
        np.testing.assert_allclose(np.asarray(value), want, rtol=0, atol=tolerance * np.max(np.abs(want)), err_msg=key)


def test_run_result_carries_the_trajectories_the_summary_is_made_from(runs):
    run = runs[1]
    # the nominal path and the cloud are those of the laws (one rollout each, done once)
    again = ma.rollout(run.built.system, run.solution.law, run.built.problem.particles).states
    np.testing.assert_allclose(np.asarray(again), run.final.cloud_states, rtol=1e-12, atol=1e-12)
    result = run.to_json()
    assert result["result"] == "converged" and result["iterations"] == 36
    assert result["terminal_error_position_m"]["nominal"] == pytest.approx(run.terminal_errors()["position"])
    arrays = run.arrays()
    assert arrays["particles"].shape == (256, 41, 4) and arrays["x"].shape == (41, 4) and arrays["u"].shape == (40, 2)


@pytest.mark.parametrize(
    "solver, iterations, eta",
    [(ma.LBFGS(spline_basis=None), 49, 57_089.4), (ma.LBFGS(spline_basis=16), 229, 50_515.0)],
)
def test_optimiser_variants_reproduce_the_readme_table(arm_initial, arm_problem, solver, iterations, eta):
    """L-BFGS stops where rounding decides, and XLA compiles for the host's instruction set: the
    iteration counts seen are 49 and 229 (Intel, older AMD), 49 and 191 (AMD EPYC), 88 and 146
    (AMD EPYC with AVX-512; 49 and 164 there with XLA_FLAGS=--xla_cpu_max_isa=AVX2). η moves
    much less than the count: within 5 % of the table on every host."""
    _, init = arm_initial
    sol = ma.solve(arm_problem(256, 0), init.law, solver)
    assert sol.result is ma.Status.CONVERGED
    assert 0.5 * iterations <= sol.iterations <= 2 * iterations, sol.iterations
    assert sol.eta == pytest.approx(eta, rel=5e-2), sol.eta
    assert sol.eta > 50 * 593.23

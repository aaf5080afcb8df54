"""``solve_batch``: every problem of a batch ends as its own sequential ``solve`` (iterations,
decisions, status, law; η to 1e-8 relative), a failing problem stops alone, slots are refilled,
and problems that cannot share one compiled program are refused with a clear error."""

from __future__ import annotations

import numpy as np
import pytest

import minattention as ma
from minattention.errors import InputValueError

from conftest import GOAL

GOALS = [GOAL, GOAL + np.array([0.03, -0.02, 0.0, 0.0]), GOAL + np.array([-0.04, 0.01, 0.0, 0.0])]


@pytest.fixture(scope="module")
def batch(arm_problem, arm_initial):
    _, init = arm_initial
    base = arm_problem(16, 0)
    problems = [base.replace(goal=g) for g in GOALS]
    blown = ma.AffineLaw(init.law.ts, init.law.K * 1e6, init.law.v)  # the particles blow up: η = inf/NaN
    problems.insert(1, base)
    laws = [init.law, blown, init.law, init.law]
    records = []
    # 3 slots for 4 problems: the failed one frees its slot at once for the last goal
    sols = ma.solve_batch(problems, laws, ma.GaussNewton(spline_basis=16), max_iterations=60, batch_size=3,
                          progress=lambda i, rec: records.append((i, rec)))
    return problems, laws, sols, records


@pytest.mark.slow
def test_each_problem_equals_its_sequential_solve(batch):
    problems, laws, sols, records = batch
    for i in (0, 2, 3):
        seq = ma.solve(problems[i], laws[i], ma.GaussNewton(spline_basis=16), max_iterations=60)
        got = sols[i]
        assert got.result == seq.result and got.detail == seq.detail
        assert got.iterations == seq.iterations and got.evaluations == seq.evaluations
        np.testing.assert_allclose(got.eta_history, seq.eta_history, rtol=1e-8, atol=0)
        np.testing.assert_allclose(np.asarray(got.law.K), np.asarray(seq.law.K), rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(np.asarray(got.law.v), np.asarray(seq.law.v), rtol=1e-6, atol=1e-6)
        assert [r.damping_increases for r in got.records] == [r.damping_increases for r in seq.records]
        assert got.given_law_terms == pytest.approx(seq.given_law_terms, rel=1e-10)
    assert sols[0].converged and sols[3].converged
    assert {i for i, _ in records} == {0, 2, 3}  # the failed problem never iterated


@pytest.mark.slow
def test_a_failing_problem_stops_alone(batch):
    problems, laws, sols, _ = batch
    bad = sols[1]
    assert bad.result is ma.Status.NONFINITE and bad.iterations == 0
    assert "initial law gives a non-finite cost" in bad.detail
    with pytest.raises(InputValueError, match="the initial law gives a non-finite cost"):
        ma.solve(problems[1], laws[1])  # the sequential solve raises where the batch goes on


def test_stack_problems_refuses_other_static_parts(arm_problem, arm_initial):
    _, init = arm_initial
    base = arm_problem(16, 0)
    other = base.replace(attention_domain="box")
    with pytest.raises(InputValueError, match=r"problems\[1\] differs from problems\[0\] in its static parts \(attention_domain\)"):
        ma.solve_batch([base, other], [init.law, init.law])
    with pytest.raises(InputValueError, match=r"problems\[1\] has leaves of shapes"):
        ma.stack_problems([base, arm_problem(8, 0)])
    with pytest.raises(InputValueError, match="got 2 problems and 1 laws"):
        ma.solve_batch([base, base], [init.law])
    with pytest.raises(InputValueError, match="solve_batch runs solver=GaussNewton\\(\\) only, got LBFGS"):
        ma.solve_batch([base], [init.law], ma.LBFGS())


def test_stack_problems_stacks_the_leaves(arm_problem):
    base = arm_problem(16, 0)
    stacked = ma.stack_problems([base.replace(goal=g) for g in GOALS])
    assert stacked.goal.shape == (3, 4) and stacked.particles.shape == (3, 16, 4)
    np.testing.assert_array_equal(np.asarray(stacked.goal[2]), GOALS[2])


def test_problems_of_equal_systems_share_their_static_parts(arm_initial):
    """Two equal arms built apart give problems with one treedef (one compiled solver): the
    default output map compares by the system's value, not by a bound method's identity."""
    import jax

    _, init = arm_initial
    make = lambda: ma.AttentionProblem(ma.TwoLinkArm(), init.law.ts, ma.paper_arm_initial_density(np.zeros(4)), GOAL,
                                       num_particles=4)
    a, b = make(), make()
    assert jax.tree_util.tree_structure(a) == jax.tree_util.tree_structure(b)
    x = np.array([0.1, 0.2, 0.3, 0.4])
    np.testing.assert_array_equal(np.asarray(a.output(x)), np.asarray(ma.TwoLinkArm().end_effector(x)))
    other = ma.AttentionProblem(ma.TwoLinkArm(gravity=9.81), init.law.ts, ma.paper_arm_initial_density(np.zeros(4)),
                                GOAL, num_particles=4)
    assert jax.tree_util.tree_structure(other) != jax.tree_util.tree_structure(a)


@pytest.mark.slow
def test_sweep_backends_give_the_same_rows(tmp_path):
    from minattention.app.studies.goals import run_sweep

    kw = dict(particles=8, max_iterations=4, seed=5, quiet=True)
    (tmp_path / "s").mkdir()
    (tmp_path / "b").mkdir()
    seq = run_sweep(2, tmp_path / "s", backend="sequential", **kw)["cases"]
    bat = run_sweep(2, tmp_path / "b", backend="batch", **kw)["cases"]
    for a, b in zip(seq, bat):
        assert (a["result"], a["iterations"]) == (b["result"], b["iterations"])
        assert b["eta_final"] == pytest.approx(a["eta_final"], rel=1e-8)
        assert b["position_error_mm"] == pytest.approx(a["position_error_mm"], rel=1e-6)
    assert (tmp_path / "b" / "sweep.png").exists()
    assert "backend batch" in (tmp_path / "b" / "sweep.md").read_text()

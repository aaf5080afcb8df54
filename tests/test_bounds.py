"""Control and state bounds over the particle cloud: the penalty term of η, its gradient, the
saturated plant u = sat(K x + v), the violation report, validation, box-constrained iLQR and
the bounded initial law."""

import jax.numpy as jnp
import numpy as np
import pytest

import minattention as ma
from minattention import AttentionProblem, GaussNewton, attention_terms, bound_violations, exact_gradient

from conftest import Gaussian


def _problem(**kw):
    system = ma.LinearSystem([[0.0, 1.0], [-1.0, -0.2]], [[0.0], [1.0]])
    ts = jnp.linspace(0.0, 1.0, 9)
    base = dict(goal=[0.5, 0.0], output=lambda x: x, terminal_weight=50.0, state_lower=[-10.0, -10.0],
                state_upper=[10.0, 10.0], num_particles=16, seed=1)
    base.update(kw)
    return AttentionProblem(system, ts, Gaussian([0.0, 0.0], [0.05, 0.05]), **base)


def test_an_unbounded_problem_has_no_bound_term():
    problem = _problem()
    law = ma.AffineLaw.constant(problem.ts, jnp.array([[-1.0, -0.5]]), jnp.array([0.5]))
    terms = attention_terms(problem, law)
    assert float(terms.bounds) == 0.0
    assert float(terms.total) == float(terms.terminal + terms.state_attention + terms.time_attention)
    assert not problem.has_control_bounds and not problem.has_state_bounds
    assert np.all(np.isinf(np.asarray(problem.control_upper)))


def test_control_penalty_is_the_integral_of_the_squared_excess():
    # K = 0: every particle applies u = v = 2 at every applied time; the bound 1.5 is exceeded by 0.5
    problem = _problem(control_upper=[1.5], bound_weight=40.0)
    law = ma.AffineLaw.constant(problem.ts, jnp.zeros((1, 2)), jnp.array([2.0]))
    expected = 40.0 * 1.0 * 0.5**2  # w Σ_k Δt_k (excess)² over T = 1 s
    assert float(attention_terms(problem, law).bounds) == pytest.approx(expected, rel=1e-12)
    report = bound_violations(problem, law)
    np.testing.assert_allclose(report["control_max"], [0.5], rtol=1e-12)
    assert report["control_fraction"] == 1.0 and report["state_fraction"] == 0.0


def test_state_limits_penalise_only_the_limited_component():
    # u = 0, x2 decays from ~0: limit x2 <= -1 (violated by ~1 everywhere), x1 unlimited
    problem = _problem(state_limit_lower=[-np.inf, -np.inf], state_limit_upper=[np.inf, -1.0], bound_weight=1.0)
    law = ma.AffineLaw.constant(problem.ts, jnp.zeros((1, 2)), jnp.zeros(1))
    states = np.asarray(ma.rollout(problem.system, law, problem.particles).states)
    excess = np.maximum(states[:, 1:, 1] + 1.0, 0.0)
    expected = np.sum(np.diff(np.asarray(problem.ts))[None, :] * excess**2) / problem.num_particles
    assert float(attention_terms(problem, law).bounds) == pytest.approx(expected, rel=1e-12)
    assert bound_violations(problem, law)["state_max"][0] == 0.0


def test_gradient_with_active_bounds_matches_central_differences():
    problem = _problem(control_lower=[-0.3], control_upper=[0.4], bound_weight=100.0)
    rng = np.random.default_rng(2)
    law = ma.AffineLaw.constant(problem.ts, jnp.array([[-1.0, -0.5]]), jnp.array([0.5]))
    law = law.replace(v=law.v + 0.1 * rng.normal(size=law.v.shape))
    _, gK, gv = exact_gradient(problem, law)
    total = lambda lw: float(attention_terms(problem, lw).total)
    h = 1e-6
    for k in (0, 3, 7):
        e = jnp.zeros_like(law.v).at[k, 0].set(h)
        fd = (total(law.replace(v=law.v + e)) - total(law.replace(v=law.v - e))) / (2 * h)
        assert float(gv[k, 0]) == pytest.approx(fd, rel=1e-5, abs=1e-8)


def test_gauss_newton_pulls_the_cloud_inside_the_bounds():
    free = _problem()
    law = ma.AffineLaw.constant(free.ts, jnp.array([[-1.0, -0.5]]), jnp.array([0.5]))
    unbounded = ma.solve(free, law, GaussNewton(), max_iterations=100, tolerance=1e-10)
    bound = 0.6 * float(np.max(np.abs(np.asarray(ma.rollout(free.system, unbounded.law, free.particles).controls))))
    bounded = free.replace(control_lower=[-bound], control_upper=[bound], bound_weight=1e6)
    before = bound_violations(bounded, unbounded.law)
    sol = ma.solve(bounded, unbounded.law, GaussNewton(), max_iterations=200, tolerance=1e-10)
    after = bound_violations(bounded, sol.law)
    assert before["control_max"][0] > 0.05 * bound
    assert after["control_max"][0] < 1e-2 * before["control_max"][0]
    assert np.all(np.diff(sol.eta_history) < 0) and sol.final_terms["bounds"] < 1e-2 * sol.initial_terms["bounds"]


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        (dict(control_lower=[1.0], control_upper=[0.5]), ma.InputValueError, r"control_lower\[0\] = 1 must be < control_upper\[0\] = 0.5"),
        (dict(control_upper=[1.0, 2.0]), ma.ShapeError, r"control_upper must have shape \[m\] = \(1,\), got shape \(2,\)"),
        (dict(control_upper=[np.nan]), ma.InputValueError, r"control_upper contains NaN at index 0; use -inf/inf for no bound"),
        (dict(state_limit_lower=[0.0, 1.0], state_limit_upper=[1.0, 1.0]), ma.InputValueError,
         r"state_limit_lower\[1\] = 1 must be < state_limit_upper\[1\] = 1"),
        (dict(state_limit_upper=[1.0]), ma.ShapeError, r"state_limit_upper must have shape \[n\] = \(2,\)"),
        (dict(control_upper=[1.0], bound_weight=0.0), ma.InputValueError, r"bound_weight must be > 0, got 0.0"),
    ],
)
def test_bad_bounds_are_clear_errors(kwargs, error, match):
    with pytest.raises(error, match=match):
        _problem(**kwargs)


@pytest.mark.parametrize("bounds", [dict(control_lower=[-0.3], control_upper=[0.4]),
                                    dict(state_limit_lower=[-np.inf, 0.02], state_limit_upper=[0.05, np.inf]),
                                    dict(control_lower=[-0.3], control_upper=[0.4], control_bound_method="saturation")],
                         ids=["penalty", "state", "saturation"])
def test_fused_normal_equations_with_bounds_equal_forward_mode_autodiff(bounds):
    from conftest import assert_fused_normal_equations_match, coefficients, law_of_coefficients

    problem = _problem(bound_weight=300.0, **bounds)
    basis = ma.spline_basis_matrix(problem.ts, 5)
    rng = np.random.default_rng(3)
    law = ma.AffineLaw.constant(problem.ts, jnp.array([[-1.0, -0.5]]), jnp.array([0.5]))
    z = coefficients(basis, law.K, law.v) + 0.2 * rng.normal(size=5 * 3)
    K, v = law_of_coefficients(basis, z, 1, 2)
    law = ma.AffineLaw(problem.ts, K, v)
    if problem.saturates:  # active: the plant clips some commanded controls
        assert 0.05 < bound_violations(problem, law)["saturated_fraction"] < 0.95
    else:
        assert float(attention_terms(problem, law).bounds) > 0  # active
    assert_fused_normal_equations_match(problem, K, v, basis, z)


# ------------------------------------------------------------------------- the saturated plant
def test_saturated_rollout_applies_the_clipped_control():
    from minattention.simulate import held_step

    problem = _problem(control_lower=[-0.3], control_upper=[0.4], control_bound_method="saturation")
    law = ma.AffineLaw.constant(problem.ts, jnp.array([[-1.0, -0.5]]), jnp.array([0.5]))
    law = law.replace(v=law.v + 1.0 * np.sin(np.arange(9.0))[:, None])
    res = ma.rollout(problem.system, law, problem.particles[:3], control_limits=problem.control_limits)
    # the same plant by hand: clip the commanded control, hold it over the interval
    x = np.asarray(problem.particles[:3])
    for k in range(8):
        u = np.clip(x @ np.asarray(law.K[k]).T + np.asarray(law.v[k]), -0.3, 0.4)
        np.testing.assert_allclose(np.asarray(res.controls[:, k]), u, rtol=1e-14, atol=1e-15)
        x = np.stack([np.asarray(held_step(problem.system, jnp.asarray(xi), jnp.asarray(ui), problem.ts[k],
                                              problem.ts[k + 1] - problem.ts[k])) for xi, ui in zip(x, u)])
        np.testing.assert_allclose(np.asarray(res.states[:, k + 1]), x, rtol=1e-14, atol=1e-15)
    assert np.any(np.asarray(res.controls) == 0.4) and np.any(np.asarray(res.controls) == -0.3)


def test_a_fully_saturated_law_moves_the_density_like_the_open_loop():
    # v far outside the box: every component is clipped, so the feedback K has no effect on the
    # flow and the volume change is the open-loop one (a K-independent, exact property)
    system = ma.LinearSystem([[0.0, 1.0], [-1.0, -0.2]], [[0.0], [1.0]])
    ts = jnp.linspace(0.0, 1.0, 9)
    x0s = jnp.array([[0.1, 0.0], [0.0, 0.2], [-0.1, 0.1]])
    limits = (jnp.array([-0.3]), jnp.array([0.4]))
    law = ma.AffineLaw.constant(ts, jnp.array([[-3.0, -2.0]]), jnp.array([50.0]))
    sat = ma.rollout(system, law, x0s, with_log_density=True, control_limits=limits)
    open_loop = ma.rollout(system, ma.AffineLaw.constant(ts, jnp.zeros((1, 2)), jnp.array([0.4])), x0s, with_log_density=True)
    np.testing.assert_allclose(sat.states, open_loop.states, rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(sat.log_density_change, open_loop.log_density_change, rtol=1e-13, atol=1e-14)
    unsat = ma.rollout(system, law, x0s, with_log_density=True)
    assert not np.allclose(unsat.log_density_change, open_loop.log_density_change)


def test_saturated_arm_rollout_agrees_on_both_paths(arm_problem):
    problem = arm_problem(8, 0)
    law = ma.AffineLaw.constant(problem.ts, 30.0 * jnp.ones((2, 4)), jnp.array([5.0, -3.0]))
    limits = (jnp.array([-4.0, -2.0]), jnp.array([6.0, 2.5]))
    a = ma.rollout(problem.system, law, problem.particles, with_log_density=True, control_limits=limits, path="components")
    b = ma.rollout(problem.system, law, problem.particles, with_log_density=True, control_limits=limits, path="generic")
    u = np.asarray(a.controls)
    assert np.all(u >= np.array([-4.0, -2.0])) and np.all(u <= np.array([6.0, 2.5])) and np.any(u == 2.5)
    np.testing.assert_allclose(a.states, b.states, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(a.log_density_change, b.log_density_change, rtol=1e-9, atol=1e-10)


def test_saturation_reports_no_violation_and_how_often_it_clips():
    problem = _problem(control_lower=[-0.3], control_upper=[0.4], control_bound_method="saturation")
    law = ma.AffineLaw.constant(problem.ts, jnp.array([[-1.0, -0.5]]), jnp.array([0.5]))
    report = bound_violations(problem, law)
    assert report["control_max"][0] == 0.0 and report["control_fraction"] == 0.0
    penalty = bound_violations(problem.replace(control_bound_method="penalty"), law)
    assert penalty["control_fraction"] > 0 and penalty["saturated_fraction"] == 0.0
    # the saturated plant clips where the commanded control leaves the box (its own states)
    assert 0.0 < report["saturated_fraction"] <= 1.0
    # no control penalty in η: the plant never exceeds the box
    assert float(attention_terms(problem, law).bounds) == 0.0


def test_gauss_newton_solves_a_saturated_problem_inside_the_box():
    free = _problem()
    law = ma.AffineLaw.constant(free.ts, jnp.array([[-1.0, -0.5]]), jnp.array([0.5]))
    unbounded = ma.solve(free, law, GaussNewton(), max_iterations=100, tolerance=1e-10)
    peak = float(np.max(np.abs(np.asarray(ma.rollout(free.system, unbounded.law, free.particles).controls))))
    bounded = free.replace(control_lower=[-0.6 * peak], control_upper=[0.6 * peak], control_bound_method="saturation")
    sol = ma.solve(bounded, unbounded.law, GaussNewton(), max_iterations=200, tolerance=1e-10)
    assert sol.result == ma.Status.CONVERGED
    assert np.all(np.diff(sol.eta_history) <= 0)
    report = bound_violations(bounded, sol.law)
    assert report["control_max"][0] == 0.0 and report["saturated_fraction"] > 0
    # the saturated plant under the converged law is what η judged: η equals its rollout's terms
    assert float(attention_terms(bounded, sol.law).total) == pytest.approx(sol.eta_history[-1], rel=1e-12)


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        (dict(control_bound_method="saturation"), ma.InputValueError,
         r"control_bound_method='saturation' needs finite control bounds \(control_lower/control_upper\)"),
        (dict(control_upper=[1.0], control_bound_method="clip"), ma.InputValueError, r"control_bound_method"),
    ],
)
def test_bad_bound_methods_are_clear_errors(kwargs, error, match):
    with pytest.raises(error, match=match):
        _problem(**kwargs)


def test_the_paper_algorithm_refuses_bounds():
    problem = _problem(control_upper=[1.0])
    law = ma.AffineLaw.constant(problem.ts, jnp.array([[-1.0, -0.5]]), jnp.array([0.5]))
    with pytest.raises(ma.InputValueError, match=r"PaperAlgorithm1\(\) cannot honour control or state bounds"):
        ma.solve(problem, law, ma.PaperAlgorithm1())


def test_rollout_control_limits_are_checked():
    system = ma.LinearSystem([[0.0, 1.0], [-1.0, -0.2]], [[0.0], [1.0]])
    law = ma.AffineLaw.constant(jnp.linspace(0, 1, 3), jnp.zeros((1, 2)), jnp.zeros(1))
    with pytest.raises(ma.InputValueError, match=r"control_limits\[0\] \(lower\)\[0\] = 1 must be < control_limits\[1\] \(upper\)\[0\] = 0"):
        ma.rollout(system, law, jnp.zeros(2), control_limits=([1.0], [0.0]))
    with pytest.raises(ma.InputValueError, match=r"control_limits must be a pair \(lower \[m\], upper \[m\]\) or None"):
        ma.rollout(system, law, jnp.zeros(2), control_limits=[1.0])


# ------------------------------------------------------------------ box-constrained iLQR, start
def _di_ilqr(**kw):
    from jax.tree_util import Partial

    system = ma.LinearSystem([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]])
    ts = np.linspace(0.0, 1.0, 21)
    term = Partial(lambda g, x: 100.0 * jnp.sum((x - g) ** 2), jnp.array([1.0, 0.0]))
    args = (system, ts, np.zeros(2))
    return args, dict(terminal_cost=term, control_cost_weight=0.01 * np.eye(1)), ma.ilqr(*args, terminal_cost=term,
                                                                                        control_cost_weight=0.01 * np.eye(1), **kw)


def test_box_ilqr_solves_the_box_constrained_quadratic_program():
    import scipy.optimize as so

    from minattention.initialization import cost_gradient, trajectory_cost

    args, costs, free = _di_ilqr()
    limit = 0.6 * float(np.max(np.abs(np.asarray(free.controls))))
    _, _, boxed = _di_ilqr(control_lower=[-limit], control_upper=[limit])
    assert boxed.converged and float(np.max(np.abs(np.asarray(boxed.controls)))) <= limit
    # a linear system with a quadratic cost and a box: a convex QP; L-BFGS-B solves it independently
    f = lambda U: float(trajectory_cost(*args, U.reshape(-1, 1), **costs))
    g = lambda U: np.asarray(cost_gradient(*args, U.reshape(-1, 1), **costs)).ravel()
    ref = so.minimize(f, np.zeros(20), jac=g, method="L-BFGS-B", bounds=[(-limit, limit)] * 20,
                      options=dict(ftol=1e-15, gtol=1e-12, maxiter=5000))
    np.testing.assert_allclose(np.asarray(boxed.controls).ravel(), ref.x, atol=1e-8)
    assert boxed.cost == pytest.approx(ref.fun, rel=1e-10)
    assert np.sum(np.abs(np.asarray(boxed.controls)) >= limit - 1e-12) >= 4  # the box is active


def test_box_ilqr_with_an_inactive_box_is_the_unbounded_solution():
    _, _, free = _di_ilqr()
    _, _, wide = _di_ilqr(control_lower=[-1e3], control_upper=[1e3])
    np.testing.assert_allclose(wide.controls, free.controls, rtol=1e-9, atol=1e-10)


def test_box_ilqr_rejects_bad_boxes():
    with pytest.raises(ma.InputValueError, match=r"control_lower\[0\] = 2 must be < control_upper\[0\] = 1"):
        _di_ilqr(control_lower=[2.0], control_upper=[1.0])


def test_bounded_initial_law_respects_the_box_on_its_nominal_path(arm_initial):
    arm, free = arm_initial
    peak = np.max(np.abs(np.asarray(free.controls)), axis=0)
    lower, upper = -0.6 * peak, 0.6 * peak
    from conftest import GOAL, X_INIT

    init = ma.initial_law(arm, X_INIT, GOAL, control_lower=lower, control_upper=upper)
    U = np.asarray(init.controls)
    assert np.all(U >= lower - 1e-12) and np.all(U <= upper + 1e-12) and np.any(np.isclose(np.abs(U), upper))
    # the TV-LQR law reproduces the bounded reference on its nominal path (K x* + v = u*)
    nominal = ma.rollout(arm, init.law, jnp.asarray(X_INIT))
    np.testing.assert_allclose(np.asarray(nominal.controls[0]), U, atol=1e-9)
    # box iLQR converges slowly on the arm (measured: ~170 iterations against ~10 unbounded);
    # within the default 100 the hand is already at the goal
    assert init.ilqr.iterations == 100 and init.position_error < 1e-3
    assert init.ilqr.cost < 1e-3 * init.ilqr.cost_history[0]


def test_bounds_that_cannot_be_met_end_in_their_own_status():
    # the goal 0.5 needs |u| ~ 1 in 1 s; with |u| <= 0.05 and the goal weighted far above the
    # penalty the law must break the bound to approach the goal: not a silent CONVERGED
    free = _problem(terminal_weight=1e6)
    law = ma.AffineLaw.constant(free.ts, jnp.array([[-1.0, -0.5]]), jnp.array([0.5]))
    bounded = free.replace(control_lower=[-0.05], control_upper=[0.05], bound_weight=1e2)
    sol = ma.solve(bounded, law, GaussNewton(), max_iterations=200, tolerance=1e-10)
    assert sol.result is ma.Status.BOUNDS_NOT_MET and not sol.converged
    assert "control 0 exceeds its bound by" in sol.detail and "x the tolerance" in sol.detail
    assert bound_violations(bounded, sol.law)["control_max"][0] > 0.05 * 0.1
    with pytest.raises(ma.SolveError, match="the law still breaks the bounds"):
        ma.solve(bounded, law, GaussNewton(), max_iterations=200, tolerance=1e-10, throw=True)
    # a tolerance wide enough accepts the same law as converged
    loose = bounded.replace(bound_tolerance=1e6)
    assert ma.solve(loose, law, GaussNewton(), max_iterations=200, tolerance=1e-10).result is ma.Status.CONVERGED


def test_limits_table_builds_the_bounded_problem_and_its_start(tmp_path):
    import math

    from minattention.experiments import build_experiment, config_hash, config_to_toml, experiment_config, load_config
    from minattention.experiments import LimitsConfig
    import dataclasses

    base = experiment_config(1)
    cfg = dataclasses.replace(base, limits=LimitsConfig(control_lower=(-11.0, -math.inf), control_upper=(11.0, 6.0),
                                                        method="saturation", tolerance=0.1))
    path = tmp_path / "limits.toml"
    path.write_text(config_to_toml(cfg))
    assert "[limits]" in path.read_text() and "-inf" in path.read_text()
    loaded = load_config(path)
    assert loaded.limits == cfg.limits and config_hash(loaded) != config_hash(base)
    built = build_experiment(loaded)
    assert built.problem.saturates and built.problem.bound_tolerance == 0.1
    np.testing.assert_array_equal(np.asarray(built.problem.control_upper), [11.0, 6.0])
    np.testing.assert_array_equal(built.initial_law_kwargs["control_lower"], [-11.0, -np.inf])
    assert "[limits]" not in config_to_toml(base)  # an unbounded config reads and hashes as before


@pytest.mark.parametrize(
    "limits, match",
    [
        ("control_lower = [1.0, 0.0]\ncontrol_upper = [0.5, 1.0]", r"\[limits\] control_lower\[0\] = 1 must be < control_upper\[0\] = 0.5"),
        ("control_upper = [1.0]", r"\[limits\] control_upper = \[1.0\] \(list\): expected a list of 2 numbers \(inf or -inf where"),
        ("control_upper = [nan, 1.0]", r"\[limits\] control_upper = \[nan, 1.0\] \(list\): expected a list of 2 numbers"),
        ("state_lower = [0.0, 0.0, 0.0]", r"\[limits\] state_lower = \[0.0, 0.0, 0.0\] \(list\): expected a list of 4 numbers"),
        ('method = "saturation"', r"\[limits\] method = 'saturation' needs finite control bounds"),
        ('method = "clip"\ncontrol_upper = [1.0, 1.0]', r"\[limits\] method = 'clip' \(str\): expected one of 'penalty', 'saturation'"),
        ("weight = 0.0\ncontrol_upper = [1.0, 1.0]", r"\[limits\] weight = 0.0 \(float\): expected a finite number > 0"),
    ],
)
def test_bad_limits_tables_are_clear_config_errors(tmp_path, limits, match):
    from minattention.experiments import config_to_toml, experiment_config, load_config

    path = tmp_path / "bad.toml"
    path.write_text(config_to_toml(experiment_config(1)) + "\n[limits]\n" + limits + "\n")
    with pytest.raises(ma.ConfigError, match=match):
        load_config(path)


@pytest.mark.parametrize("presolve", ["penalty", "unbounded", "none"])
def test_a_saturated_run_starts_from_its_first_stage(presolve):
    import dataclasses

    from minattention.experiments import LimitsConfig, experiment_config, with_overrides
    from minattention.app.run import run_experiment

    base = with_overrides(experiment_config(1), particles=16, max_iterations=60)
    cfg = dataclasses.replace(base, limits=LimitsConfig(control_lower=(-8.0, -4.0), control_upper=(8.0, 4.0),
                                                        method="saturation", presolve=presolve))
    run = run_experiment(cfg)
    problem = run.built.problem
    assert problem.saturates
    if presolve == "none":
        assert run.presolve is None and run.solution.initial_law is run.initial.law
    else:
        assert run.presolve is not None and run.solution.initial_law is run.presolve.law
        first = run.presolve.final_terms
        assert (first["bounds"] > 0) == (presolve == "penalty")  # the penalty stage carries the bound term
    # the applied controls of the converged law stay in the box, on the nominal path and the cloud
    u = np.concatenate([run.final.nominal_controls[None], np.asarray(ma.rollout(
        problem.system, run.solution.law, problem.particles, control_limits=problem.control_limits).controls)])
    assert np.all(np.abs(u[..., 0]) <= 8.0) and np.all(np.abs(u[..., 1]) <= 4.0)
    report = run.to_json()["bounds"]
    assert report["method"] == "saturation" and report["violations"]["control_max"] == [0.0, 0.0]
    # result.json reports the kept trajectories: the same numbers as a fresh rollout's report
    direct = ma.bound_violations(problem, run.solution.law)
    assert report["violations"]["saturated_fraction"] == pytest.approx(direct["saturated_fraction"], abs=1e-12)
    assert report["initial_law_violations"]["saturated_fraction"] == pytest.approx(
        ma.bound_violations(problem, run.initial.law)["saturated_fraction"], abs=1e-12)
    assert (report["presolve"] is None) == (presolve == "none")

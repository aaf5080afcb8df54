"""First contact: a start never much worse than the law it comes from, defaults computed from the
system, and statuses that do not flatter (stalls, bounds judged out of sample)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

import minattention as ma
from minattention._solve._driver import _judge_bounds, bound_scale, held_out_particles
from minattention._solve._gauss_newton import STALL_DAMPING, cut_short_text
from minattention import project_law, spline_basis_matrix
from minattention._solve._objective import AUTO_START_RATIO, auto_basis_sizes, choose_start
from minattention._solve._runner import STALL_STRIKES, stopping_rule
from minattention.experiments import build_experiment, load_config
from minattention.systems import output_scale, scaled_terminal_matrix

ROOT = Path(__file__).resolve().parents[1]


def _built(relative: str, **density):
    cfg = load_config(ROOT / relative)
    if density:
        cfg = dataclasses.replace(cfg, density=dataclasses.replace(cfg.density, **density))
    return build_experiment(cfg)


# ---------------------------------------------------------------------------- the start
def test_auto_sizes_end_at_one_coefficient_per_grid_point_which_reproduces_the_law():
    assert auto_basis_sizes(41) == (16, 24, 36, 41)
    assert auto_basis_sizes(10) == (10,) and auto_basis_sizes(17) == (16, 17)
    ts = np.linspace(0.0, 1.0, 41)
    rng = np.random.default_rng(0)
    law = ma.AffineLaw(ts, rng.normal(size=(41, 2, 3)), rng.normal(size=(41, 2)))
    exact = project_law(law, spline_basis_matrix(ts, 41))
    np.testing.assert_allclose(np.asarray(exact.K), np.asarray(law.K), atol=1e-9)
    np.testing.assert_allclose(np.asarray(exact.v), np.asarray(law.v), atol=1e-9)
    coarse = project_law(law, spline_basis_matrix(ts, 16))
    assert np.max(np.abs(np.asarray(coarse.K) - np.asarray(law.K))) > 0.1  # a projection loses detail


def test_auto_takes_more_coefficients_where_16_lose_the_laws_behaviour():
    """The pendulum swing-up: its TV-LQR law projected on 16 splines costs 2.3x the law (the
    issue's 'poor start'); "auto" keeps adding coefficients until the start is within 1.5x."""
    built = _built("examples/systems/pendulum.toml")
    init = ma.initial_law(**built.initial_law_kwargs)
    sixteen = choose_start(built.problem, init.law, 16)
    assert sixteen.ratio > 2.0
    auto = choose_start(built.problem, init.law, "auto")
    assert auto.num_basis > 16 and auto.ratio <= AUTO_START_RATIO
    assert [b for b, _ in auto.tried] == list(auto_basis_sizes(41)[: len(auto.tried)])
    assert all(eta > AUTO_START_RATIO * auto.given_terms["total"] for _, eta in auto.tried[:-1])
    # the solve starts there, says so and reports both η
    records = []
    sol = ma.solve(built.problem, init.law, max_iterations=0, progress=records.append)
    assert sol.spline_basis == auto.num_basis and sol.start_tried == auto.tried
    assert sol.initial_terms["total"] == pytest.approx(auto.start_terms["total"], rel=1e-9)
    assert sol.given_law_terms["total"] == pytest.approx(auto.given_terms["total"], rel=1e-12)
    start = records[0]
    assert isinstance(start, ma.StartRecord) and start.spline_basis == auto.num_basis
    assert start.line().startswith("start  eta ") and "x the given law's" in start.line()
    assert f"spline_basis {auto.num_basis}; rejected 16: " in start.line()


def test_a_start_that_blows_up_names_the_initial_law_and_what_to_change():
    system = ma.LinearSystem([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]])
    ts = np.linspace(0.0, 1.0, 11)
    problem = ma.AttentionProblem(system, ts, ma.SmoothedDelta(np.zeros(2), np.array([0.02, 0.02])), [1.0, 0.0],
                                  state_lower=[-5, -5], state_upper=[5, 5], num_particles=8)
    law = ma.AffineLaw.constant(ts, jnp.array([[1e150, 1e150]]), jnp.array([0.0]))
    with pytest.raises(ma.InputValueError, match=r"the initial law gives a non-finite cost \(eta = (nan|inf)\) as given "
                       r"to solve, before any projection: 8 of 8 particles blow up under it \(largest gain \|K\| 1e\+150\); "
                       r".*\[initial_law\] P_f.*\[density\] spread"):
        ma.solve(problem, law)


def test_the_cloud_check_lowers_p_f_until_the_double_pendulum_cloud_survives():
    built = _built("tests/zoo/double_pendulum.toml")
    kwargs = dict(built.initial_law_kwargs)
    cloud = np.asarray(built.problem.particles)
    checked = ma.initial_law(**kwargs)
    assert checked.P_f_scale < 1.0
    free = ma.initial_law(**{k: v for k, v in kwargs.items() if k not in ("cloud", "state_box")})
    assert free.P_f_scale == 1.0
    lower, upper = np.asarray(built.problem.state_lower), np.asarray(built.problem.state_upper)

    def escaped(law):
        states = np.asarray(ma.rollout(built.system, law, cloud).states)
        with np.errstate(invalid="ignore"):
            return int(np.sum(~np.all(np.isfinite(states) & (states >= lower) & (states <= upper), axis=(1, 2))))

    assert escaped(free.law) > 0 and escaped(checked.law) == 0
    # the largest factor that works: ten times more loses particles
    ten = ma.tvlqr(built.system, built.ts, checked.states, checked.controls, P_f=10 * checked.P_f,
                   R=np.asarray(kwargs["R"]))
    assert escaped(ten.law) > 0
    np.testing.assert_allclose(checked.P_f, checked.P_f_scale * free.P_f, rtol=1e-12)


# ---------------------------------------------------------------------------- defaults
def test_output_scale_is_the_boxs_half_width_or_the_systems_own():
    pend = ma.Pendulum()
    lo, hi = pend.state_box
    np.testing.assert_allclose(output_scale(pend, ma.systems.full_state, lo, hi), [2 * np.pi, 4 * np.pi])
    # a non-linear output: sin over a box wider than a period ranges over [-1, 1]
    np.testing.assert_allclose(output_scale(pend, lambda x: jnp.sin(x[:1]), lo, hi), [1.0], rtol=1e-3)
    assert output_scale(ma.TwoLinkArm(), None, np.zeros(4), np.ones(4)).tolist() == [1.0] * 4  # its own

    class Bad:
        output_scale = (1.0, -2.0)

    with pytest.raises(ma.InputValueError, match=r"Bad.output_scale must be a vector \[p\] of positive finite numbers"):
        output_scale(Bad(), None, np.zeros(2), np.ones(2))


def test_the_default_terminal_matrix_weighs_each_output_by_its_scale():
    pend = ma.Pendulum()
    ts = np.linspace(0.0, 2.0, 11)
    rho0 = ma.SmoothedDelta(np.zeros(2), np.array([0.05, 0.1]))
    problem = ma.AttentionProblem(pend, ts, rho0, [np.pi, 0.0], num_particles=4)
    np.testing.assert_allclose(np.asarray(problem.terminal_matrix), np.diag([1 / (2 * np.pi) ** 2, 1 / (4 * np.pi) ** 2]))
    np.testing.assert_allclose(np.asarray(problem.terminal_matrix),
                               scaled_terminal_matrix(pend, problem.output, *pend.state_box))
    given = ma.AttentionProblem(pend, ts, rho0, [np.pi, 0.0], num_particles=4, terminal_matrix=np.eye(2))
    np.testing.assert_array_equal(np.asarray(given.terminal_matrix), np.eye(2))
    arm = ma.AttentionProblem(ma.TwoLinkArm(), np.linspace(0, 0.5, 5),
                              ma.paper_arm_initial_density(), ma.paper.EXPERIMENT1_GOAL, num_particles=4)
    np.testing.assert_array_equal(np.asarray(arm.terminal_matrix), np.eye(4))  # the paper's identity


def test_rho0_spread_is_its_own_setting_independent_of_the_grid_cells(tmp_path):
    text = (ROOT / "tests/zoo/van_der_pol.toml").read_text().replace('file = "van_der_pol.py"',
                                                                       f'file = "{ROOT / "tests/zoo/van_der_pol.py"}"')
    coarse = load_config(_write(tmp_path, "a.toml", text + "\n[grid]\ncells = [16, 16]\n"))
    fine = load_config(_write(tmp_path, "b.toml", text + "\n[grid]\ncells = [512, 512]\n"))
    box = np.array([8.0, 12.0])  # VanDerPol.state_box widths
    assert coarse.density.spread == fine.density.spread == pytest.approx(tuple(box / 64))
    d = build_experiment(fine).density
    np.testing.assert_allclose(np.asarray(d.spacing) * d.radius, box / 64)
    given = load_config(_write(tmp_path, "c.toml", text + "\n[density]\nspread = [0.1, 0.2]\n"))
    np.testing.assert_allclose(np.asarray(build_experiment(given).density.spacing) * 4, [0.1, 0.2])
    legacy = load_config(_write(tmp_path, "d.toml", text + "\n[grid]\ncells = [128, 128]\n[density]\nhalf_width = 2.0\n"))
    assert legacy.density.spread == pytest.approx(tuple(2.0 * box / 128))  # half_width cells of the grid, as before
    with pytest.raises(ma.ConfigError, match=r"\[density\] spread = \[0.1\] \(list\): expected a list of 2 numbers > 0"):
        load_config(_write(tmp_path, "e.toml", text + "\n[density]\nspread = [0.1]\n"))
    paper = load_config(ROOT / "tests/zoo/arm.toml")  # the arm: 4 cells of 256 = 1/64 of the box, the paper's
    np.testing.assert_allclose(np.asarray(build_experiment(paper).density.spacing), np.asarray(ma.paper_arm_initial_density().spacing))


def test_a_hanging_cart_pole_is_a_natural_start(tmp_path):
    text = "[system]\nname = \"cartpole\"\n[task]\nx_init = [0.0, 0.0, 0.0, 0.0]\ngoal = [0.5, 0.0, 0.0, 0.0]\nhorizon = 2.0\nintervals = 20\n"
    cfg = load_config(_write(tmp_path, "hang.toml", text))
    lo, hi = np.array(cfg.grid.state_lower), np.array(cfg.grid.state_upper)
    assert lo[1] < -0.5 and hi[1] > np.pi + 0.5  # hanging (0) and upright (pi) well inside
    assert build_experiment(cfg).problem.num_particles == 256


def _write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    return path


# ---------------------------------------------------------------------------- statuses
class _State:
    stalls = 0


def test_the_stopping_rule_calls_five_cut_short_small_changes_a_stall_not_convergence():
    state = _State()
    assert stopping_rule(state, 1e-2, 5e-5, None) is None
    assert stopping_rule(state, 1e-6, 5e-5, None)[0] is ma.Status.CONVERGED
    for strike in range(1, STALL_STRIKES):
        assert stopping_rule(state, 1e-6, 5e-5, "cut") is None and state.stalls == strike
    status, detail = stopping_rule(state, 1e-6, 5e-5, "damping mu 20")
    assert status is ma.Status.STALLED and not status.converged
    assert f"on {STALL_STRIKES} steps in a row, each cut short: damping mu 20" in detail
    state.stalls = 3
    assert stopping_rule(state, 1e-2, 5e-5, None) is None and state.stalls == 0  # a real step resets
    assert "not a minimum" in ma.Status.STALLED.message and "spline_basis" in ma.Status.STALLED.message


def test_a_damped_step_is_cut_short_only_while_the_model_still_predicts_a_decrease():
    gn = np.diag([2.0, 1.0])
    grad_half = np.array([1.0, -0.5])  # far from the minimum: the undamped model predicts 0.75 of eta = 1
    dd = np.diag(gn).copy()
    assert cut_short_text(0.5 * STALL_DAMPING, gn, grad_half, dd, 1e-3, 1.0, 5e-5) is None  # lightly damped
    text = cut_short_text(100.0, gn, grad_half, dd, 1e-3, 1.0, 5e-5)
    assert text is not None and "damping mu 1.000e+02 >= 1" in text and "predicts a relative decrease of 7.500e-01" in text
    at_minimum = np.array([1e-9, 0.0])
    assert cut_short_text(100.0, gn, at_minimum, dd, 1e-3, 1.0, 5e-5) is None  # nothing left to gain


def test_bound_scale_is_the_bounds_magnitude():
    np.testing.assert_array_equal(bound_scale([-2.5, -np.inf, 0.0, -np.inf], [2.5, 4.0, 0.0, np.inf]), [2.5, 4.0, 1.0, 1.0])


def test_bounds_are_judged_on_held_out_particles():
    """A law that keeps the bound on the solve's own particles but not on fresh draws of ρ0 is
    not called converged."""
    system = ma.LinearSystem([[-1.0]], [[1.0]])  # x' = -x + u
    ts = np.linspace(0.0, 1.0, 11)
    rho0 = ma.SmoothedDelta(np.zeros(1), np.array([0.05]))
    law = ma.AffineLaw.constant(ts, jnp.array([[-5.0]]), jnp.array([0.0]))  # u = -5 x: |u| is largest at t = 0
    for seed in range(50):
        free = ma.AttentionProblem(system, ts, rho0, [0.0], state_lower=[-5], state_upper=[5], num_particles=16, seed=seed)
        own = float(np.max(np.abs(5 * np.asarray(free.particles))))
        fresh = float(np.max(np.abs(5 * held_out_particles(free))))
        if fresh > 1.2 * own:
            break
    else:
        pytest.fail("no seed gave held-out particles reaching further than the problem's own")
    assert held_out_particles(free).shape == (16, 1)
    bound = 1.1 * own  # met on the own particles (|u| is largest at t = 0), broken on the fresh ones
    bounded = free.replace(control_lower=[-bound], control_upper=[bound], bound_tolerance=1e-3)
    assert ma.bound_violations(bounded, law)["control_max"][0] == 0.0
    sol = ma.solve(bounded, law, ma.GaussNewton(), max_iterations=0)
    judged = _judge_bounds(bounded, dataclasses.replace(sol, result=ma.Status.CONVERGED, detail="rule held"))
    assert judged.result is ma.Status.BOUNDS_NOT_MET
    assert "on 16 held-out particles control 0 exceeds its bound by" in judged.detail
    assert f"(tolerance {1e-3 * bound:.4g} in the bound's units" in judged.detail and "(0 % of the solve's own)" in judged.detail
    lenient = bounded.replace(bound_tolerance=1.0)  # 100 % of the bound
    assert _judge_bounds(lenient, dataclasses.replace(sol, result=ma.Status.CONVERGED)).result is ma.Status.CONVERGED


@pytest.mark.slow
def test_a_saturated_swing_up_that_stalls_is_not_called_converged():
    """The issue's pendulum: |u| <= 2.5 N m (a quarter of m g l) in 5 s; the saturated stage's
    steps are cut short by the clipping's kinks. It used to end 'converged'."""
    from zoo_check import solve_config

    cfg, run, result = solve_config("tests/zoo/pendulum_stalls.toml")
    assert result["result"] in ("stalled", "max_iterations") and not result["converged"]
    if result["result"] == "stalled":
        assert "each cut short" in result["status"]


def test_a_resumed_auto_solve_keeps_the_basis_it_was_started_on(tmp_path):
    """A run whose second stage fixed the basis to its first stage's (a saturated plant) resumes
    with "auto" on that basis, and ends where the uninterrupted solve ends."""
    system = ma.LinearSystem([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]])
    ts = np.linspace(0.0, 1.0, 11)
    problem = ma.AttentionProblem(system, ts, ma.SmoothedDelta(np.zeros(2), np.array([0.02, 0.02])), [1.0, 0.0],
                                  state_lower=[-5, -5], state_upper=[5, 5], num_particles=8)
    law = ma.AffineLaw.constant(ts, jnp.array([[-4.0, -3.0]]), jnp.array([4.0]))
    fixed = ma.GaussNewton(spline_basis=8)
    ckpt = tmp_path / "ckpt.npz"
    ma.solve(problem, law, fixed, checkpoint=ckpt, max_iterations=2, tolerance=1e-14)
    resumed = ma.solve(problem, law, ma.GaussNewton(), resume=ckpt, max_iterations=5, tolerance=1e-14)
    whole = ma.solve(problem, law, fixed, max_iterations=5, tolerance=1e-14)
    assert resumed.spline_basis == 8 and resumed.iterations == whole.iterations == 5
    np.testing.assert_allclose(resumed.eta_history, whole.eta_history, rtol=1e-12)

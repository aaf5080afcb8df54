"""Robustness evaluation of a saved law (``minattention.app.evaluate``): the rollout's control noise, the
plant's scaled parameters, the widened ρ0, and ``evaluate_run`` / ``minattention evaluate`` on
small run folders of the arm (Experiment 1, 16 particles) and of the pendulum (few iterations).
"""

from __future__ import annotations

import json
import math
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import minattention as ma
from minattention.app.cli import main
from minattention.app.evaluate import evaluate_run, write_evaluation
from minattention.experiments import load_config, with_overrides
from minattention.app.run import run_experiment
from minattention.systems import scalable_parameters, with_scaled_parameters

from conftest import FIXTURES, GOAL, X_INIT  # noqa: F401

EXAMPLES = FIXTURES.parents[1] / "examples" / "systems"


# ------------------------------------------------------------------------------- run folders
@pytest.fixture(scope="module")
def arm_run(tmp_path_factory, write_config_module):
    """A finished small Experiment 1 run folder (16 particles, seed 3, loose tolerance)."""
    out = tmp_path_factory.mktemp("ev") / "exp1"
    out.mkdir()
    cfg = write_config_module(particles=16, seed=3, tolerance=3e-3, max_iterations=40)
    run_experiment(cfg, out, figures=False, checkpoint_every=0)
    return out


@pytest.fixture(scope="module")
def pendulum_run(tmp_path_factory):
    """A pendulum run folder of 3 iterations (not converged: its laws are still laws to judge)."""
    out = tmp_path_factory.mktemp("ev") / "pendulum"
    out.mkdir()
    cfg = with_overrides(load_config(EXAMPLES / "pendulum.toml"), particles=16, max_iterations=3)
    run_experiment(cfg, out, figures=False, checkpoint_every=0)
    return out


@pytest.fixture(scope="module")
def write_config_module():
    from minattention.experiments import experiment_config

    return lambda **overrides: with_overrides(experiment_config(1), **overrides)


# ---------------------------------------------------------------------------- control noise
def _law(rng, T=20, m=2, n=4):
    ts = np.linspace(0.0, 0.25, T + 1)
    return ma.AffineLaw(ts, 0.1 * rng.normal(size=(T + 1, m, n)), rng.normal(size=(T + 1, m)))


@pytest.mark.parametrize("path", ["components", "generic"])
def test_zero_control_noise_is_no_noise_bit_for_bit(rng, path):
    law = _law(rng)
    x0s = X_INIT + 0.01 * rng.normal(size=(6, 4))
    for log_density in (False, True):
        a = ma.rollout(ma.TwoLinkArm(), law, x0s, path=path, with_log_density=log_density)
        b = ma.rollout(ma.TwoLinkArm(), law, x0s, path=path, with_log_density=log_density,
                       control_noise=np.zeros((6, 20, 2)))
        assert np.array_equal(a.states, b.states) and np.array_equal(a.controls, b.controls)
        if log_density:
            assert np.array_equal(a.log_density_change, b.log_density_change)


def test_control_noise_is_added_to_the_held_control_on_both_paths(rng):
    law = _law(rng)
    x0s = X_INIT + 0.01 * rng.normal(size=(6, 4))
    w = 0.3 * rng.normal(size=(6, 20, 2))
    soa = ma.rollout(ma.TwoLinkArm(), law, x0s, path="components", control_noise=w)
    gen = ma.rollout(ma.TwoLinkArm(), law, x0s, path="generic", control_noise=w)
    np.testing.assert_allclose(soa.states, gen.states, rtol=0, atol=1e-12)
    # the applied control is K x + v + w, and the states follow it: roll the same particles with the
    # noise folded into a per-particle feedforward, one particle at a time
    u = np.einsum("kmn,ikn->ikm", np.asarray(law.K)[:-1], np.asarray(soa.states)[:, :-1]) + np.asarray(law.v)[None, :-1] + w
    np.testing.assert_allclose(soa.controls, u, rtol=0, atol=1e-12)
    for i in range(2):
        own = law.replace(v=law.v + np.concatenate([w[i], w[i, -1:]]))
        np.testing.assert_allclose(ma.rollout(ma.TwoLinkArm(), own, x0s[i]).states[0], soa.states[i], rtol=0, atol=1e-12)
    assert np.max(np.abs(np.asarray(soa.states) - np.asarray(ma.rollout(ma.TwoLinkArm(), law, x0s).states))) > 1e-4


def test_control_noise_of_the_wrong_shape_is_refused(rng):
    law = _law(rng)
    with pytest.raises(ma.ShapeError, match=r"control_noise must have shape \(3, 20, 2\), got shape \(3, 21, 2\)"):
        ma.rollout(ma.TwoLinkArm(), law, np.tile(X_INIT, (3, 1)), control_noise=np.zeros((3, 21, 2)))
    with pytest.raises(ma.InputValueError, match="control_noise contains 1 NaN/inf"):
        bad = np.zeros((3, 20, 2))
        bad[0, 0, 0] = np.nan
        ma.rollout(ma.TwoLinkArm(), law, np.tile(X_INIT, (3, 1)), control_noise=bad)


# ----------------------------------------------------------------------- scaled parameters
@pytest.mark.parametrize("system", [ma.TwoLinkArm(), ma.TwoLinkArm(gravity=9.81), ma.Pendulum(damping=0.3),
                                    ma.CartPole(), ma.DoubleIntegrator(dimension=2), ma.PlanarQuadrotor()])
def test_unit_scales_leave_the_dynamics_unchanged(system, rng):
    same = with_scaled_parameters(system, {name: 1.0 for name in scalable_parameters(system)})
    assert same == system and type(same) is type(system)
    x, u = rng.normal(size=system.state_dim), rng.normal(size=system.control_dim)
    assert np.array_equal(same.dynamics(x, u), system.dynamics(x, u))


def test_doubling_a_mass_halves_the_acceleration_as_physics_says(rng):
    x, u = np.array([0.3, -0.7, 0.2, 0.5]), np.array([1.5, -2.0])
    di, heavy = ma.DoubleIntegrator(dimension=2), with_scaled_parameters(ma.DoubleIntegrator(dimension=2), {"mass": 2.0})
    np.testing.assert_allclose(heavy.dynamics(x, u)[2:], 0.5 * di.dynamics(x, u)[2:], rtol=1e-15)
    np.testing.assert_array_equal(heavy.dynamics(x, u)[:2], di.dynamics(x, u)[:2])
    # pendulum, m l² θ̈ = u − m g l sin θ: doubling m halves the torque's share of θ̈, not gravity's
    p, p2 = ma.Pendulum(), with_scaled_parameters(ma.Pendulum(), {"mass": 2.0})
    s = np.array([0.4, 0.0])
    gravity = -9.81 * np.sin(0.4)
    np.testing.assert_allclose(p2.dynamics(s, np.array([3.0]))[1], 3.0 / 2.0 + gravity, rtol=1e-14)
    np.testing.assert_allclose(p.dynamics(s, np.array([3.0]))[1], 3.0 + gravity, rtol=1e-14)


def test_the_arms_parameters_are_scaled_inside_its_params():
    arm = with_scaled_parameters(ma.TwoLinkArm(), {"M2": 1.2, "viscosity": 2.0})
    base = ma.ArmParams()
    assert isinstance(arm, ma.TwoLinkArm) and arm.params.M2 == pytest.approx(1.2 * base.M2)
    assert arm.params.M1 == base.M1 and arm.params.I2 == base.I2
    np.testing.assert_allclose(arm.params.viscosity, 2.0 * np.asarray(base.viscosity))
    # M2 enters the mass matrix m11 through M2 L1²  and  2 M2 L1 S2 cos q2
    q = np.array([0.2, 0.9])
    dm11 = 0.2 * base.M2 * (base.L1**2 + 2 * base.L1 * base.S2 * np.cos(0.9))
    np.testing.assert_allclose(arm.mass_matrix(q)[0, 0] - ma.TwoLinkArm().mass_matrix(q)[0, 0], dm11, rtol=1e-12)
    # docs/evaluate.md: with gravity 0, M1 enters no term (I1 carries the upper link's inertia)
    x, u = np.array([0.2, 0.9, 1.0, -2.0]), np.array([0.5, -0.3])
    assert np.array_equal(with_scaled_parameters(ma.TwoLinkArm(), {"M1": 1.2}).dynamics(x, u), ma.TwoLinkArm().dynamics(x, u))
    assert not np.array_equal(with_scaled_parameters(ma.TwoLinkArm(gravity=9.81), {"M1": 1.2}).dynamics(x, u),
                              ma.TwoLinkArm(gravity=9.81).dynamics(x, u))


def test_bad_parameter_names_and_scales_are_refused():
    with pytest.raises(ma.InputValueError, match=r"TwoLinkArm has no parameter 'mass'; accepted: I1, I2, L1, L2, M1, M2, "
                                                 r"S1, S2, gravity, viscosity"):
        with_scaled_parameters(ma.TwoLinkArm(), {"mass": 1.2})
    with pytest.raises(ma.InputValueError, match=r"CartPole has no parameter 'M2'; accepted: cart_mass, gravity, length, pole_mass"):
        with_scaled_parameters(ma.CartPole(), {"M2": 1.2})
    assert "dimension" not in scalable_parameters(ma.DoubleIntegrator())  # a count, not physics
    for scale in (0.0, -1.0, float("nan"), float("inf"), True):
        with pytest.raises(ma.InputValueError, match=r"the scale of parameter 'mass' must be a finite number > 0"):
            with_scaled_parameters(ma.Pendulum(), {"mass": scale})
    with pytest.raises(ma.InputValueError, match="object has no named parameters to scale"):
        with_scaled_parameters(object(), {"mass": 1.2})


# ------------------------------------------------------------------------------- widened ρ0
@pytest.mark.parametrize("density", [
    ma.SmoothedDelta(X_INIT, np.array([0.04, 0.04, 2.3, 2.3])),
    ma.GaussianDensity(np.array([0.5, -1.0]), np.array([[0.04, 0.01], [0.01, 0.09]])),
    ma.EmpiricalDensity(np.random.default_rng(5).normal(size=(300, 3)) * [1.0, 2.0, 0.5] + 4.0),
], ids=["smoothed_delta", "gaussian", "empirical"])
def test_widened_density_scales_the_sample_covariance_by_the_square(density):
    scale, N = 2.5, 20000
    wide = density.widened(scale)
    assert type(wide) is type(density)
    np.testing.assert_allclose(wide.mean, density.mean, rtol=0, atol=1e-12)
    np.testing.assert_allclose(wide.covariance, scale**2 * np.asarray(density.covariance), rtol=1e-12, atol=1e-15)
    x = np.asarray(wide.sample(jax.random.PRNGKey(1), N))
    x0 = np.asarray(density.sample(jax.random.PRNGKey(2), N))
    c, c0 = np.cov(x, rowvar=False), np.cov(x0, rowvar=False)
    sd = np.sqrt(np.outer(np.diag(c0), np.diag(c0)))
    # entries of a sample covariance scatter by ~ sd·sqrt(2/N); 6 of those for the pair
    np.testing.assert_array_less(np.abs(c - scale**2 * c0), 6 * scale**2 * sd * math.sqrt(2.0 / N) * 2)


def test_a_density_that_cannot_be_widened_says_so():
    class Uniform(ma.InitialDensity):
        state_dim = 1
        mean = jnp.zeros(1)
        covariance = jnp.eye(1) / 12

        def log_pdf(self, x):
            return jnp.zeros(x.shape[:-1])

        def sample(self, key, num):
            return jax.random.uniform(key, (num, 1)) - 0.5

    with pytest.raises(ma.InputValueError, match="Uniform cannot be widened: widened\\(scale\\) is implemented by SmoothedDelta"):
        Uniform().widened(2.0)
    with pytest.raises(ma.InputValueError, match="scale must be > 0, got 0.0"):
        ma.GaussianDensity(np.zeros(1), np.eye(1)).widened(0.0)


# ------------------------------------------------------------------------------ evaluate_run
def test_the_solves_own_particles_and_seed_reproduce_the_runs_cloud_statistics(arm_run):
    result = json.loads((arm_run / "result.json").read_text())
    law = np.load(arm_run / "law.npz")
    ev = evaluate_run(arm_run, particles=16, seed=3)
    assert ev.seed == ev.solve_seed == 3 and ev.solve_particles == 16 and not ev.perturbed
    np.testing.assert_array_equal(ev.converged.cloud_states, law["particles"])
    np.testing.assert_array_equal(ev.initial.cloud_states, law["particles0"])
    np.testing.assert_array_equal(ev.converged.nominal_states, law["x"])
    pos = result["terminal_error_position_m"]
    assert ev.converged.nominal_error == pytest.approx(1e3 * pos["nominal"], rel=1e-12)
    assert ev.converged.mean == pytest.approx(1e3 * pos["particle_mean"], rel=1e-12)
    assert ev.converged.max == pytest.approx(1e3 * pos["particle_max"], rel=1e-12)
    assert ev.initial.nominal_error == pytest.approx(1e3 * pos["initial_law_nominal"], rel=1e-12)
    assert ev.initial.mean == pytest.approx(1e3 * pos["initial_law_particle_mean"], rel=1e-12)
    assert ev.converged.eta["total"] == pytest.approx(result["cost_terms"]["final"]["total"], rel=1e-9)
    assert ev.initial.eta["total"] == pytest.approx(result["cost_terms"]["initial_law"]["total"], rel=1e-9)


def test_default_seed_is_fresh_and_stated(arm_run):
    ev = evaluate_run(arm_run, particles=32)
    assert ev.seed == 4 and ev.solve_seed == 3
    data = ev.to_json()
    assert data["evaluation"]["seed"] == 4 and data["evaluation"]["solve_seed"] == 3
    assert data["evaluation"]["fresh_particles"] is True and data["evaluation"]["perturbation"] == "none"
    assert "32 fresh particles from ρ0 (seed 4; the solve drew 16 with seed 3)" in ev.table()


def test_torque_noise_zero_is_no_noise_and_noise_is_seeded(arm_run):
    base = evaluate_run(arm_run, particles=24, seed=11)
    zero = evaluate_run(arm_run, particles=24, seed=11, control_noise_std=0.0)
    assert np.array_equal(base.converged.errors, zero.converged.errors)
    noisy = evaluate_run(arm_run, particles=24, seed=11, control_noise_std=0.5)
    again = evaluate_run(arm_run, particles=24, seed=11, control_noise_std=0.5)
    other = evaluate_run(arm_run, particles=24, seed=12, control_noise_std=0.5)
    for law in ("converged", "initial"):
        assert np.array_equal(getattr(noisy, law).errors, getattr(again, law).errors)
        assert not np.array_equal(getattr(noisy, law).errors, getattr(base, law).errors)
    assert not np.array_equal(noisy.converged.errors, other.converged.errors)
    # the nominal start gets no noise; η is judged on the nominal model without noise
    assert noisy.converged.nominal_error == base.converged.nominal_error
    assert noisy.converged.eta == base.converged.eta


def test_model_mismatch_changes_the_plant_not_the_law_nor_eta(arm_run):
    base = evaluate_run(arm_run, particles=16, seed=3)
    heavy = evaluate_run(arm_run, particles=16, seed=3, param_scales={"M2": 1.2})
    assert heavy.param_scales == {"M2": 1.2}
    assert heavy.parameters["M2"] == [pytest.approx(1.0), pytest.approx(1.2)]
    assert heavy.converged.nominal_error != base.converged.nominal_error
    assert heavy.converged.eta == base.converged.eta  # the nominal model's cost
    # the same as rolling the saved law on a heavier arm by hand
    law = np.load(arm_run / "law.npz")
    plant = with_scaled_parameters(ma.TwoLinkArm(), {"M2": 1.2})
    states = ma.rollout(plant, ma.AffineLaw(law["t"], law["K"], law["v"]), X_INIT).states[0]
    hand = np.asarray(plant.end_effector(states[-1]))
    assert heavy.converged.nominal_error == pytest.approx(1e3 * np.linalg.norm(hand[:2] - GOAL[:2]), rel=1e-12)


def test_initial_spread_widens_the_fresh_cloud(arm_run):
    N, scale = 4000, 2.0
    ev1 = evaluate_run(arm_run, particles=N, seed=5)
    ev2 = evaluate_run(arm_run, particles=N, seed=5, initial_spread=scale)
    x1, x2 = ev1.converged.cloud_states[:, 0], ev2.converged.cloud_states[:, 0]
    v1, v2 = x1.var(axis=0), x2.var(axis=0)
    # the smoothed delta's draw maps the same uniforms: x2 − c = scale (x1 − c) up to rounding
    np.testing.assert_allclose(x2 - X_INIT, scale * (x1 - X_INIT), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(v2 / v1, scale**2, rtol=1e-9)
    # and against the exact covariance of rho0, within the sampling error of N draws
    exact = np.diag(np.asarray(ma.paper_arm_initial_density(X_INIT).covariance))
    np.testing.assert_array_less(np.abs(v2 / (scale**2 * exact) - 1.0), 6 * math.sqrt(2.0 / N))


@pytest.fixture(scope="module")
def bounded_runs(tmp_path_factory, write_config_module):
    """Small Experiment-1 run folders with [limits] |u| <= 1.5 N·m, one per method."""
    import dataclasses

    from minattention.experiments import LimitsConfig

    runs = {}
    for method in ("penalty", "saturation"):
        out = tmp_path_factory.mktemp("ev") / method
        out.mkdir()
        base = write_config_module(particles=16, seed=3, tolerance=3e-3, max_iterations=30)
        cfg = dataclasses.replace(base, limits=LimitsConfig(control_lower=(-1.5, -1.5), control_upper=(1.5, 1.5),
                                                            method=method, presolve="none"))
        run_experiment(cfg, out, figures=False, checkpoint_every=0)
        runs[method] = out
    return runs


@pytest.mark.parametrize("method", ["penalty", "saturation"])
def test_bound_violations_are_reported_for_a_bounded_run(bounded_runs, method):
    run = bounded_runs[method]
    ev = evaluate_run(run, particles=20)
    problem = experiments_build(ev_config(run)).problem
    assert problem.has_control_bounds and problem.control_bound_method == method
    fresh = ev.converged.cloud_states[:, 0]
    for law, saved in ((ev.converged, saved_law(run)), (ev.initial, saved_law(run, "0"))):
        assert law.bounds is not None and law.bounds["particles"] == 20
        direct = ma.bound_violations(problem, saved, fresh)  # the report is bound_violations' own
        np.testing.assert_array_equal(law.bounds["control_max"], direct["control_max"])
        if method == "saturation":  # the plant clips: nothing applied leaves the box, on any particle
            assert law.bounds["control_max"].tolist() == [0.0, 0.0] and law.bounds["saturated_fraction"] > 0
    if method == "penalty":  # the TV-LQR start of Experiment 1 breaks |u| <= 1.5 N·m on fresh particles
        assert ev.initial.bounds["control_fraction"] > 0 and ev.initial.eta["bounds"] > 0
    assert "control violation max" in ev.table()


def experiments_build(cfg):
    from minattention.experiments import build_experiment

    return build_experiment(cfg)


def ev_config(run):
    from minattention.experiments import config_from_dict

    data = json.loads((run / "config.json").read_text())
    return config_from_dict({k: v for k, v in data.items() if k not in ("hash", "source")})


def saved_law(run, which=""):
    law = np.load(run / "law.npz")
    return ma.AffineLaw(law["t"], law["K" + which], law["v" + which])


def test_a_library_system_other_than_the_arm(pendulum_run):
    result = json.loads((pendulum_run / "result.json").read_text())
    ev = evaluate_run(pendulum_run, particles=16, seed=0)
    assert ev.report.name == "output" and ev.error_unit == "output units"
    assert ev.converged.nominal_error == pytest.approx(result["terminal_error_output"]["nominal"], rel=1e-12)
    assert ev.converged.mean == pytest.approx(result["terminal_error_output"]["particle_mean"], rel=1e-12)
    heavy = evaluate_run(pendulum_run, particles=64, param_scales={"mass": 1.5}, control_noise_std=0.2,
                            initial_spread=1.5)
    assert heavy.perturbation_text() == "mass ×1.5, control noise σ = 0.2 control units per 50 ms step, ρ0 spread ×1.5"
    assert heavy.converged.errors.shape == (64,) and np.all(np.isfinite(heavy.converged.errors))
    with pytest.raises(ma.InputValueError, match=r"Pendulum has no parameter 'M2'; accepted: damping, gravity, length, mass"):
        evaluate_run(pendulum_run, particles=4, param_scales={"M2": 1.2})


@pytest.mark.parametrize("kwargs, message", [
    (dict(particles=0), "particles must be >= 1, got 0"),
    (dict(seed=-1), r"seed = -1 is out of range"),
    (dict(control_noise_std=-0.1), r"control_noise_std \(torque noise\) must be >= 0.0, got -0.1"),
    (dict(control_noise_std=float("nan")), r"control_noise_std \(torque noise\) must be finite, got nan"),
    (dict(initial_spread=0.0), "initial_spread must be > 0, got 0.0"),
    (dict(param_scales={"M2": float("nan")}), r"the scale of parameter 'M2' must be a finite number > 0, got nan"),
])
def test_evaluate_run_refuses_bad_options(arm_run, kwargs, message):
    with pytest.raises(ma.InputValueError, match=message):
        evaluate_run(arm_run, **kwargs)


def test_missing_or_damaged_run_folders_are_one_line(tmp_path, arm_run):
    from minattention.app.files import FolderError

    with pytest.raises(FolderError, match=r"run folder '.*nowhere' is not a folder"):
        evaluate_run(tmp_path / "nowhere")
    with pytest.raises(FolderError, match=r"'.*result.json' is missing"):
        evaluate_run(tmp_path)
    bad = tmp_path / "bad"
    bad.mkdir()
    for name in ("result.json", "config.json"):
        (bad / name).write_bytes((arm_run / name).read_bytes())
    (bad / "law.npz").write_bytes((arm_run / "law.npz").read_bytes()[:200])
    with pytest.raises(FolderError, match=r"'.*law.npz' is unreadable or truncated"):
        evaluate_run(bad)


# ------------------------------------------------------------------------------------- files
def test_write_evaluation_writes_json_and_figure(tmp_path, arm_run):
    ev = evaluate_run(arm_run, particles=40, param_scales={"L2": 1.05}, control_noise_std=0.3)
    paths = write_evaluation(ev, tmp_path)
    assert [p.name for p in paths] == ["evaluate.json", "evaluate.png"]
    data = json.loads((tmp_path / "evaluate.json").read_text())
    conv, init = data["laws"]["converged"], data["laws"]["initial_law"]
    assert conv["terminal_error"]["mean"] == pytest.approx(ev.converged.mean)
    assert init["terminal_error"]["p95"] == pytest.approx(ev.initial.p95)
    assert data["evaluation"]["param_scales"] == {"L2": 1.05}
    assert data["evaluation"]["perturbation"].startswith("L2 ×1.05, control noise σ = 0.3 N·m per 12.5 ms step")
    assert set(conv["eta"]) == {"total", "terminal", "state_attention", "time_attention", "bounds", "effort"}
    assert conv["bound_violations"] is None  # Experiment 1 has no bounds
    assert not [p for p in tmp_path.iterdir() if p.name.endswith((".tmp", ".part"))]


def test_overwrite_of_the_run_removes_its_old_evaluation(tmp_path, arm_run):
    from minattention.app.files import previous_run_files

    folder = tmp_path / "copy"
    folder.mkdir()
    for name in ("result.json", "config.json", "law.npz"):
        (folder / name).write_bytes((arm_run / name).read_bytes())
    (folder / "evaluate.json").write_text("{}")
    (folder / "notes.txt").write_text("mine")
    old = previous_run_files(folder)
    assert "evaluate.json" in old and "notes.txt" not in old


# --------------------------------------------------------------------------------------- CLI
def test_cli_prints_both_laws_and_exits_0(arm_run, tmp_path, capsys):
    out = tmp_path / "ev"
    code = main(["evaluate", str(arm_run), "--particles", "50", "--param", "M2=1.2", "--torque-noise", "0.5",
                 "--initial-spread", "2", "--out", str(out)])
    stdout = capsys.readouterr().out
    assert code == 0
    assert "perturbation: M2 ×1.2, control noise σ = 0.5 N·m per 12.5 ms step, ρ0 spread ×2" in stdout
    assert re.search(r"terminal error mean \(mm\)\s+[\d.]+\s+[\d.]+", stdout)
    assert re.search(r"eta \(nominal model\)\s+\S+\s+\S+", stdout)
    assert (out / "evaluate.json").is_file() and (out / "evaluate.png").is_file()
    assert not (arm_run / "evaluate.json").exists()  # --out: nothing written into the run folder


@pytest.mark.parametrize("argv, message", [
    (["--param", "M9=1.2"], r"input: TwoLinkArm has no parameter 'M9'; accepted: I1, I2, L1, L2, M1, M2"),
    (["--param", "M2=0"], r"--param 'M2=0': SCALE must be a finite number > 0, got 0"),
    (["--param", "M2=nan"], r"--param 'M2=nan': SCALE must be a finite number > 0, got nan"),
    (["--param", "M2=-1"], r"--param 'M2=-1': SCALE must be a finite number > 0, got -1"),
    (["--param", "M2"], r"--param 'M2' must be NAME=SCALE, e.g. --param M2=1.2"),
    (["--param", "M2=x"], r"--param 'M2=x': SCALE must be a number, got 'x'"),
    (["--param", "M2=1.1", "--param", "M2=1.2"], r"--param 'M2' is given twice"),
    (["--torque-noise", "-0.5"], r"--torque-noise must be a finite number >= 0 \(the noise std; 0: none\), got -0.5"),
    (["--torque-noise", "nan"], r"--torque-noise must be a finite number >= 0"),
    (["--initial-spread", "0"], r"--initial-spread must be a finite number > 0 \(1: rho0 as solved\), got 0.0"),
    (["--particles", "0"], r"--particles must be >= 1, got 0"),
    (["--seed", "-3"], r"--seed = -3 is out of range"),
])
def test_cli_bad_input_is_one_line_and_exit_2(arm_run, capsys, argv, message):
    code = main(["evaluate", str(arm_run), *argv])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert re.search(message, err[-1]), err
    assert err[-1].startswith("minattention: error: ")
    assert not (arm_run / "evaluate.json").exists()


def test_cli_missing_or_corrupt_dir_exit_2(tmp_path, arm_run, capsys):
    assert main(["evaluate", str(tmp_path / "nowhere")]) == 2
    assert "is not a folder" in capsys.readouterr().err
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "result.json").write_text("{not json")
    (bad / "law.npz").write_bytes((arm_run / "law.npz").read_bytes())
    assert main(["evaluate", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert re.search(r"'.*result.json' is not valid JSON", err[-1])


class _UnhashableOutput:
    """An output map that cannot be a static argument (no __hash__): evaluated eagerly."""

    __hash__ = None

    def __init__(self, system):
        self.system = system

    def __call__(self, x):
        return self.system.end_effector(x)


def test_terminal_errors_are_the_same_for_a_hashable_and_an_unhashable_output_map():
    from minattention.experiments import build_experiment, experiment_config, with_overrides
    from minattention.app.run import terminal_output_errors

    cfg = with_overrides(experiment_config(1), particles=8)
    problem = build_experiment(cfg).problem
    rng = np.random.default_rng(5)
    nominal, cloud = 0.3 * rng.standard_normal(4), 0.3 * rng.standard_normal((8, 4))
    jitted = terminal_output_errors(problem, cfg, nominal, cloud)
    eager = terminal_output_errors(problem, cfg, nominal, cloud, output=_UnhashableOutput(problem.system))
    assert set(jitted) == set(eager)
    for key in jitted:
        np.testing.assert_allclose(np.asarray(eager[key]), np.asarray(jitted[key]), rtol=1e-13, atol=1e-15)
    # and against the definition, one state at a time in NumPy terms
    hand = np.asarray(problem.system.end_effector(nominal))
    assert jitted["position"] == pytest.approx(float(np.linalg.norm(hand[:2] - np.asarray(problem.goal)[:2])), rel=1e-13)

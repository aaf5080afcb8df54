"""The solver: exact gradient vs finite differences, descent, optimality, determinism, safety."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import minattention as ma
from minattention import AttentionProblem, Descent, GaussNewton, LBFGS, PaperAlgorithm1, Status, attention_terms
from minattention import exact_gradient, grid_oscillation, paper_direction, solve
from minattention import spline_basis_matrix
from minattention.linearization import causal_segments, normal_equations, residual_jacobian

from conftest import Gaussian as _Gaussian, coefficients, law_of_coefficients, reference_jacobian


def _linear_problem(**kw):
    system = ma.LinearSystem([[0.0, 1.0], [-1.0, -0.2]], [[0.0], [1.0]])
    ts = jnp.linspace(0.0, 1.0, 9)
    base = dict(
        goal=[0.5, 0.0], output=lambda x: x, terminal_weight=50.0, terminal_matrix=np.eye(2),
        state_lower=[-10.0, -10.0], state_upper=[10.0, 10.0], num_particles=16, seed=1,
    )
    base.update(kw)
    system = base.pop("system", system)
    problem = AttentionProblem(system, ts, _Gaussian([0.0, 0.0], [0.05, 0.05]), **base)
    law = ma.AffineLaw.constant(ts, jnp.array([[-1.0, -0.5]]), jnp.array([0.5]))
    return problem, law


@pytest.mark.parametrize("domain, deriv", [("density", "total"), ("density", "partial"), ("box", "partial")])
def test_exact_gradient_matches_central_differences(domain, deriv):
    problem, law = _linear_problem(attention_domain=domain, time_derivative=deriv)
    rng = np.random.default_rng(0)
    law = law.replace(K=law.K + 0.1 * rng.normal(size=law.K.shape), v=law.v + 0.1 * rng.normal(size=law.v.shape))
    _, gK, gv = exact_gradient(problem, law)
    eval_total = jax.jit(lambda K, v: attention_terms(problem, ma.AffineLaw.tree_unflatten(None, (law.ts, K, v))).total)
    h = 1e-6
    for _ in range(6):
        k, i, j = rng.integers(law.K.shape[0]), 0, rng.integers(2)
        e = jnp.zeros_like(law.K).at[k, i, j].set(h)
        fd = (eval_total(law.K + e, law.v) - eval_total(law.K - e, law.v)) / (2 * h)
        assert float(gK[k, i, j]) == pytest.approx(float(fd), rel=1e-6, abs=1e-9 * float(jnp.max(jnp.abs(gK))))
        e = jnp.zeros_like(law.v).at[k, 0].set(h)
        fd = (eval_total(law.K, law.v + e) - eval_total(law.K, law.v - e)) / (2 * h)
        assert float(gv[k, 0]) == pytest.approx(float(fd), rel=1e-6, abs=1e-9 * float(jnp.max(jnp.abs(gv))))


def test_lbfgs_reaches_first_order_conditions_and_agrees_with_descent():
    problem, law = _linear_problem()
    _, gK0, gv0 = exact_gradient(problem, law)
    g0 = float(jnp.sqrt(jnp.sum(gK0**2) + jnp.sum(gv0**2)))
    lbfgs = solve(problem, law, LBFGS(rescale=False), tolerance=1e-13, max_iterations=400)
    assert isinstance(lbfgs.solver, LBFGS) and all(isinstance(r, ma.LineSearchRecord) for r in lbfgs.records)
    _, gK, gv = exact_gradient(problem, lbfgs.law)
    g = float(jnp.sqrt(jnp.sum(gK**2) + jnp.sum(gv**2)))
    assert g < 1e-5 * g0
    descent = solve(problem, lbfgs.law.replace(K=lbfgs.law.K + 1e-3, v=lbfgs.law.v - 1e-3),
                    Descent(step_size=1e-2), tolerance=1e-14, max_iterations=3000)
    assert descent.eta == pytest.approx(lbfgs.eta, rel=1e-6)
    np.testing.assert_allclose(descent.law.v, lbfgs.law.v, atol=2e-3)


def test_eta_decreases_monotonically_and_history_is_consistent():
    problem, law = _linear_problem()
    sol = solve(problem, law, max_iterations=30, tolerance=1e-12)
    assert np.all(np.diff(sol.eta_history) < 0)
    assert len(sol.eta_history) == sol.iterations + 1
    assert sol.eta_history[0] == pytest.approx(float(attention_terms(problem, law).total))
    assert sol.eta == pytest.approx(float(attention_terms(problem, sol.law).total), rel=1e-12)
    np.testing.assert_allclose(
        sol.terms_history["total"],
        sol.terms_history["terminal"] + sol.terms_history["state_attention"] + sol.terms_history["time_attention"],
        rtol=1e-12,
    )
    assert sol.wall_time > 0 and sol.evaluations >= sol.iterations + 1


def test_same_seed_gives_bitwise_identical_result():
    problem, law = _linear_problem()
    a = solve(problem, law, max_iterations=15)
    problem2, law2 = _linear_problem()
    b = solve(problem2, law2, max_iterations=15)
    assert np.array_equal(np.asarray(a.law.K), np.asarray(b.law.K))
    assert np.array_equal(np.asarray(a.law.v), np.asarray(b.law.v))
    assert np.array_equal(a.eta_history, b.eta_history)


def test_zero_attention_drives_terminal_cost_to_floor():
    # With no attention penalty, the terminal cost alone is minimised: the spread of a stable
    # linear system can be collapsed and the mean steered to the goal.
    problem, law = _linear_problem(attention_weight=0.0)
    sol = solve(problem, law, max_iterations=300, tolerance=1e-12)
    assert sol.final_terms["terminal"] < 1e-3 * sol.initial_terms["terminal"]


def test_solution_has_no_grid_to_grid_oscillation():
    problem, law = _linear_problem()
    sol = solve(problem, law, max_iterations=200, tolerance=1e-10)
    states = ma.rollout(problem.system, sol.law, problem.particles).states
    u = np.einsum("kmn,ikn->ikm", np.asarray(sol.law.K), np.asarray(states)) + np.asarray(sol.law.v)[None]
    assert float(grid_oscillation(jnp.asarray(u.mean(axis=0)))) < 0.1


@pytest.mark.parametrize("solver, split", [(LBFGS(), 8), (GaussNewton(), 3), (Descent(), 8)])
def test_checkpoint_resume_equals_uninterrupted(tmp_path, solver, split):
    problem, law = _linear_problem()
    full = solve(problem, law, solver, max_iterations=20, tolerance=1e-14)
    assert full.iterations > split
    ckpt = tmp_path / "ckpt.npz"
    part = solve(problem, law, solver, max_iterations=split, tolerance=1e-14, checkpoint=ckpt,
                 checkpoint_every=2)
    assert part.iterations == split and ckpt.exists() and part.result is Status.MAX_ITERATIONS
    resumed = solve(problem, law, solver, max_iterations=20, tolerance=1e-14, resume=ckpt)
    assert resumed.iterations == full.iterations
    assert np.array_equal(np.asarray(resumed.law.K), np.asarray(full.law.K))
    assert np.array_equal(resumed.eta_history, full.eta_history)
    assert resumed.result is full.result and resumed.detail == full.detail
    assert resumed.records == full.records


def test_resume_with_other_optimizer_is_rejected(tmp_path):
    problem, law = _linear_problem()
    ckpt = tmp_path / "ckpt.npz"
    solve(problem, law, LBFGS(), max_iterations=2, checkpoint=ckpt)
    with pytest.raises(ma.InputValueError, match=r"ckpt.npz' was written with solver = 'lbfgs', this solve uses 'gauss_newton'"):
        solve(problem, law, GaussNewton(), resume=ckpt)
    with pytest.raises(ma.InputValueError, match=r"was written with history = 10, this solve uses 3"):
        solve(problem, law, LBFGS(history=3), resume=ckpt)


def test_truncated_checkpoint_is_a_clear_error(tmp_path):
    problem, law = _linear_problem()
    ckpt = tmp_path / "ckpt.npz"
    solve(problem, law, max_iterations=2, checkpoint=ckpt)
    ckpt.write_bytes(ckpt.read_bytes()[:100])
    with pytest.raises(ma.InputValueError, match=r"checkpoint '.*ckpt.npz' is unreadable or truncated .*BadZipFile"):
        solve(problem, law, resume=ckpt)


class _NaNBeyond:
    """ẋ = Ax + Bu, but NaN wherever x1 > 1.5: a dynamics function that fails in part of the space."""

    state_dim, control_dim = 2, 1

    def __init__(self):
        self.A = jnp.array([[0.0, 1.0], [-1.0, -0.2]])
        self.B = jnp.array([[0.0], [1.0]])

    def dynamics(self, x, u, t):
        return jnp.where(x[0] > 1.5, jnp.nan, self.A @ x + self.B @ u)


@pytest.mark.parametrize("solver", [Descent(step_size=1e3), PaperAlgorithm1(update="corrected", step_size=1e3)])
def test_nan_dynamics_give_rejected_steps_not_a_crash(solver):
    problem, law = _linear_problem()
    problem = problem.replace(system=_NaNBeyond())
    sol = solve(problem, law, solver, max_iterations=4)
    assert np.all(np.isfinite(sol.eta_history))
    assert sol.nonfinite_trials > 0
    assert np.all(np.diff(sol.eta_history) < 0)
    assert sol.iterations >= 1


def test_unstable_gains_stop_with_a_reason():
    # Strongly destabilising gains with no room to halve: the solve stops, converged=False, a reason.
    problem, law = _linear_problem(system=_NaNBeyond())
    sol = solve(problem, law, Descent(step_size=1e6, max_halvings=2), max_iterations=3)
    assert not sol.converged
    assert sol.result is Status.NONFINITE  # every one of the 3 trials was NaN
    assert sol.detail == "no decrease of eta after 2 halvings (step 2.500e+05) (3 non-finite trial(s))"
    assert sol.nonfinite_trials == 3 and sol.iterations == 0


def test_nonfinite_initial_law_is_reported():
    problem, law = _linear_problem(system=_NaNBeyond())
    law = law.replace(v=law.v + 100.0)  # drives every particle into the NaN region
    with pytest.raises(ma.InputValueError, match="initial law gives a non-finite cost"):
        solve(problem, law)


def test_throw_raises_solve_error_when_not_converged():
    problem, law = _linear_problem()
    with pytest.raises(ma.SolveError, match=r"did not converge: stopped at max_iterations .* \(reached max_iterations = 2\)"):
        solve(problem, law, max_iterations=2, throw=True)


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: PaperAlgorithm1(update="flipped"), "update must be one of 'printed', 'corrected'; got 'flipped'"),
        (lambda: PaperAlgorithm1(density="grid"), "density must be one of 'characteristic', 'monte_carlo'; got 'grid'"),
        (lambda: Descent(step_size=0.0), "step_size must be > 0, got 0.0"),
        (lambda: LBFGS(history=0), "history must be >= 1, got 0"),
        (lambda: GaussNewton(jacobian="numeric"), "jacobian must be one of 'sensitivity', 'autodiff'; got 'numeric'"),
        (lambda: GaussNewton(spline_basis=3), r"spline_basis must be 'auto', None \(or 'none': the grid values\) or an integer >= 4"),
        (lambda: GaussNewton(max_halvings=-1), "max_halvings must be >= 0, got -1"),
    ],
)
def test_solver_options_are_validated_when_made(make, match):
    with pytest.raises(ValueError, match=match):
        make()


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(max_iterations=-1), "max_iterations must be >= 0"),
        (dict(tolerance=float("nan")), "tolerance must be finite"),
        (dict(solver="lbfgs"), "solver must be GaussNewton\\(\\), LBFGS\\(\\), Descent\\(\\) or PaperAlgorithm1\\(\\), got 'lbfgs'"),
        (dict(progress=3), "progress must be True, False, None or a callable, got int"),
        (dict(warm_start="previous"), "warm_start must be a Solution, a GaussNewtonModel or None, got str"),
    ],
)
def test_solve_argument_validation(kwargs, match):
    problem, law = _linear_problem()
    with pytest.raises((ValueError, TypeError), match=match):
        solve(problem, law, **kwargs)


def test_law_on_other_grid_is_rejected():
    problem, law = _linear_problem()
    other = ma.AffineLaw.constant(jnp.linspace(0, 2, 9), law.K[0], law.v[0])
    with pytest.raises(ma.ShapeError, match="differs from the problem's"):
        solve(problem, other)


def test_paper_direction_matches_its_formula_on_a_linear_system():
    # For ẋ = Ax + Bu and constant K, v: K̇ = K̈ = v̇ = v̈ = 0, so Δv = −ρBᵀλ_x + K(A + BK)f, ΔK = 0.
    problem, law = _linear_problem()
    dK, dv, q = paper_direction(problem, law)
    np.testing.assert_allclose(  # ρ: the characteristic density at the nominal states
        q["rho"], jnp.exp(problem.initial_density.log_pdf(problem.initial_density.mean) + q["log_density_change"]), rtol=1e-12)
    assert float(jnp.max(jnp.abs(dK))) == 0.0
    A, B = problem.system.A, problem.system.B
    K = law.K[0]
    f = q["f"]
    expected = -q["rho"][:, None] * (q["costates"] @ B) + jnp.einsum("mn,kn->km", K, f @ (A + B @ K).T)
    np.testing.assert_allclose(dv, expected, rtol=1e-12, atol=1e-12)
    # Costate at t = T is ∇ of γ‖x_T − goal‖²; at earlier times the flow's sensitivity carries it.
    np.testing.assert_allclose(q["costates"][-1], 2 * 50.0 * (q["states"][-1] - problem.goal), rtol=1e-12)
    # ρ along the nominal path from the centre: ρ0(centre)·|det Φ|⁻¹, the closed-loop flow is linear.
    rho0 = float(jnp.exp(problem.initial_density.log_pdf(problem.initial_density.mean)))
    assert float(q["rho"][0]) == pytest.approx(rho0)


@pytest.mark.parametrize(
    "domain, deriv, stencil",
    [("density", "total", "difference"), ("density", "total", "centred"), ("density", "partial", "difference"),
     ("density", "partial", "centred"), ("box", "partial", "difference")],
)
def test_sensitivity_jacobian_equals_forward_mode_autodiff(domain, deriv, stencil):
    problem, law = _linear_problem(attention_domain=domain, time_derivative=deriv, time_stencil=stencil, substeps=2)
    basis = np.eye(problem.ts.shape[0])  # the grid values
    rng = np.random.default_rng(4)
    z = coefficients(basis, law.K + 0.1 * rng.normal(size=law.K.shape), law.v)
    K, v = law_of_coefficients(basis, z, 1, 2)
    r_fast, J_fast = residual_jacobian(problem, K, v, jnp.asarray(basis))
    r_ref, J_ref = reference_jacobian(problem, basis, z)
    np.testing.assert_allclose(r_fast, r_ref, rtol=1e-13, atol=0)
    np.testing.assert_allclose(J_fast, J_ref, rtol=1e-10, atol=1e-12 * float(jnp.max(jnp.abs(J_ref))))
    # ‖r‖² is η and 2Jᵀr its gradient (with respect to the grid values of K and v).
    terms, gK, gv = exact_gradient(problem, ma.AffineLaw(problem.ts, K, v))
    grad = jnp.concatenate([gK.ravel(), gv.ravel()])
    assert float(jnp.sum(r_fast**2)) == pytest.approx(float(terms.total), rel=1e-12)
    np.testing.assert_allclose(2 * J_fast.T @ r_fast, grad, rtol=1e-9, atol=1e-12 * float(jnp.max(jnp.abs(grad))))
    eta, jtr, jtj = normal_equations(problem, K, v, jnp.asarray(basis), causal_segments(basis))
    assert float(eta) == pytest.approx(float(terms.total), rel=1e-12)
    np.testing.assert_allclose(jtr, J_fast.T @ r_fast, rtol=1e-10, atol=1e-12 * float(np.max(np.abs(jtr))))
    np.testing.assert_allclose(jtj, J_fast.T @ J_fast, rtol=1e-10, atol=1e-12 * float(np.max(np.abs(jtj))))


def test_gauss_newton_and_lbfgs_reach_the_same_minimum():
    problem, law = _linear_problem()
    gn = solve(problem, law, GaussNewton(), tolerance=1e-14, max_iterations=100)
    lb = solve(problem, law, LBFGS(rescale=False), tolerance=1e-14, max_iterations=400)
    assert gn.eta == pytest.approx(lb.eta, rel=1e-7)
    assert gn.iterations < lb.iterations
    np.testing.assert_allclose(gn.law.v, lb.law.v, atol=1e-3)


def test_spline_basis_is_a_partition_of_unity_and_reproduces_cubics():
    ts = np.linspace(0.0, 0.5, 41)
    basis = spline_basis_matrix(ts, 9)
    assert basis.shape == (41, 9)
    np.testing.assert_allclose(basis.sum(axis=1), 1.0, atol=1e-14)
    cubic = 1 - 3 * ts + 8 * ts**2 - 20 * ts**3
    coef, *_ = np.linalg.lstsq(basis, cubic, rcond=None)
    np.testing.assert_allclose(basis @ coef, cubic, atol=1e-12)
    with pytest.raises(ma.InputValueError, match="spline_basis must be None or an integer >= 4"):
        spline_basis_matrix(ts, 3)
    with pytest.raises(ma.InputValueError, match="spline_basis = 42 exceeds the 41 grid points; use at most 41"):
        spline_basis_matrix(ts, 42)


def test_spline_jacobian_equals_forward_mode_autodiff():
    problem, law = _linear_problem()
    basis = spline_basis_matrix(problem.ts, 5)
    z = coefficients(basis, law.K, law.v) + 0.05
    r_fast, J_fast = residual_jacobian(problem, *law_of_coefficients(basis, z, 1, 2), jnp.asarray(basis))
    r_ref, J_ref = reference_jacobian(problem, basis, z)
    assert J_fast.shape == (r_fast.shape[0], 5 * 3)
    np.testing.assert_allclose(J_fast, J_ref, rtol=1e-10, atol=1e-12 * float(np.max(np.abs(J_ref))))


def test_spline_solve_gives_a_smooth_law_that_lowers_eta():
    problem, law = _linear_problem()
    sol = solve(problem, law, GaussNewton(spline_basis=5), tolerance=1e-12, max_iterations=100)
    assert np.all(np.diff(sol.eta_history) < 0)
    assert sol.solver.options() == {"solver": "gauss_newton", "spline_basis": 5, "jacobian": "sensitivity",
                                    "initial_damping": 1e-3, "max_halvings": 30}
    assert float(grid_oscillation(sol.law.v)) < 0.05
    # The spline space is a subspace: the grid optimum is at least as good.
    grid = solve(problem, law, GaussNewton(spline_basis=None), tolerance=1e-12, max_iterations=100)
    assert grid.eta <= sol.eta * (1 + 1e-9)
    with pytest.raises(TypeError, match="unexpected keyword argument 'spline_basis'"):
        PaperAlgorithm1(spline_basis=5)  # Algorithm 1 updates grid values: no such option


def test_resuming_a_converged_checkpoint_does_no_more_work(tmp_path):
    problem, law = _linear_problem()
    ckpt = tmp_path / "ckpt.npz"
    done = solve(problem, law, checkpoint=ckpt, max_iterations=100)
    assert done.converged
    again = solve(problem, law, resume=ckpt, max_iterations=100)
    assert again.iterations == done.iterations and again.result is done.result is Status.CONVERGED
    assert again.evaluations == done.evaluations  # nothing was evaluated again
    assert np.array_equal(np.asarray(again.law.K), np.asarray(done.law.K))


def test_sigint_is_deferred_to_the_end_of_the_iteration(tmp_path):
    import os
    import signal

    problem, law = _linear_problem()
    ckpt = tmp_path / "ckpt.npz"
    seen = []

    def interrupt_on_third(record):
        seen.append(record.iteration)
        if record.iteration == 3:
            os.kill(os.getpid(), signal.SIGINT)

    with pytest.raises(ma.SolveInterrupted, match="interrupted by SIGINT; checkpoint .*ckpt.npz written") as info:
        solve(problem, law, LBFGS(), checkpoint=ckpt, checkpoint_every=100, progress=interrupt_on_third,
              tolerance=1e-14, max_iterations=50)
    assert info.value.signal == "SIGINT" and info.value.exit_code == 130 and info.value.status is Status.INTERRUPTED
    assert seen[-1] == 3  # the iteration in progress finished, no further one started
    resumed = solve(problem, law, LBFGS(), resume=ckpt, tolerance=1e-14, max_iterations=50)
    full = solve(problem, law, LBFGS(), tolerance=1e-14, max_iterations=50)
    assert np.array_equal(resumed.eta_history, full.eta_history)


def test_single_threaded_blas_limits_and_restores_every_time():
    """The solvers' BLAS limit (one remembered controller) holds inside each use and is undone after."""
    threadpoolctl = pytest.importorskip("threadpoolctl")
    from minattention._threads import single_threaded_blas

    def blas_threads():
        return [d["num_threads"] for d in threadpoolctl.threadpool_info() if d["user_api"] == "blas"]

    before = blas_threads()
    for _ in range(2):
        with single_threaded_blas():
            assert blas_threads() == [1] * len(before)
        assert blas_threads() == before

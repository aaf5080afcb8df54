"""A solver written as a user writes one: a ``Solver`` subclass (its options) whose ``runner_type``
is a ``Runner`` subclass (its algorithm), run through ``solve`` with no change to the library:
η falls, its Status is honoured, progress lines, checkpoints and resume, SIGINT, capability
refusals, and the errors for objects that are not solvers."""

from __future__ import annotations

import json
import os
import signal
from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np
import pytest

import minattention as ma
from minattention.density import GaussianDensity
from minattention.errors import InputValueError

from conftest import Gaussian

# the public base classes (minattention re-exports the names of minattention._solve)
Solver = ma.Solver
Runner = ma.Runner


# ------------------------------------------------------------------------ the user's solver
class FixedStepRunner(Runner):
    """Gradient descent with a fixed step on the exact gradient of η in the solver's variables
    (here the grid values of K and v): z ← z − h ∇η(z); a step that does not lower η stops."""

    record_type = ma.LineSearchRecord

    def initial_evaluation(self):
        eta, terms, self.grad = self.obj.value_and_grad(self.z)
        return eta, terms

    def iterate(self):
        norm = float(jnp.linalg.norm(self.grad))
        if norm <= self.solver.gradient_tolerance:
            return ma.Status.GRADIENT_ZERO, f"|grad eta| = {norm:.3e} <= {self.solver.gradient_tolerance:g}"
        self.begin_trials()
        self.trial_point()  # a pending SIGINT/SIGTERM stops here (Abandoned)
        z_new = self.z - self.solver.step_size * self.grad
        eta_new, terms_new, grad_new = self.obj.value_and_grad(z_new)
        if not (np.isfinite(eta_new) and eta_new < self.eta):
            return self.fail(0, int(not np.isfinite(eta_new)), f"fixed steps (step {self.solver.step_size:g})",
                             step_size=self.solver.step_size)
        self.grad = grad_new
        reason = self.accept(z_new, eta_new, terms_new)
        self.record(eta_new, self.terms_hist[-1], True, 0, step_size=self.solver.step_size)
        return reason

    def dump(self):
        out = super().dump()
        out["grad"] = np.asarray(self.grad)
        return out

    def load(self, data, source):
        super().load(data, source)
        self.grad = jnp.asarray(data["grad"])


@dataclass(frozen=True)
class FixedStep(Solver):
    step_size: float = 1e-2
    gradient_tolerance: float = 0.0
    runner_type = FixedStepRunner

    def __post_init__(self):
        if not self.step_size > 0:
            raise InputValueError(f"step_size must be > 0, got {self.step_size}")


@dataclass(frozen=True)
class SameNameOtherClass(FixedStep):
    name = "FixedStep"  # the same name, another class


# ----------------------------------------------------------------------------- the problem
def _linear_problem(**kw):
    system = ma.LinearSystem([[0.0, 1.0], [-1.0, -0.2]], [[0.0], [1.0]])
    ts = jnp.linspace(0.0, 1.0, 9)
    base = dict(goal=[0.5, 0.0], output=lambda x: x, terminal_weight=50.0, terminal_matrix=np.eye(2),
                state_lower=[-10.0, -10.0], state_upper=[10.0, 10.0], num_particles=16, seed=1)
    base.update(kw)
    problem = ma.AttentionProblem(system, ts, Gaussian([0.0, 0.0], [0.05, 0.05]), **base)
    law = ma.AffineLaw.constant(ts, jnp.array([[-1.0, -0.5]]), jnp.array([0.5]))
    return problem, law


def _density_target_problem():
    ts = jnp.linspace(0.0, 1.0, 11)
    problem = ma.AttentionProblem(
        ma.LinearSystem([[0.0, 1.0], [-1.0, -0.3]], [[0.0], [1.0]]), ts,
        GaussianDensity([0.0, 0.0], [[0.04, 0.01], [0.01, 0.09]]),
        target_density=GaussianDensity([0.45, 0.25], [[0.01, -0.005], [-0.005, 0.015]]), terminal_weight=1.0,
        num_particles=32, seed=0, state_lower=[-1.5, -2.5], state_upper=[2.5, 2.5])
    return problem, ma.AffineLaw.constant(ts, jnp.array([[-1.0, -1.0]]), jnp.array([1.0]))


# ------------------------------------------------------------------------------------- tests
def test_user_solver_lowers_eta_monotonically_and_converges_by_the_stopping_rule():
    problem, law = _linear_problem()
    sol = ma.solve(problem, law, FixedStep(), tolerance=1e-3, max_iterations=500)
    assert sol.result is ma.Status.CONVERGED and sol.converged
    assert sol.detail.startswith("|d eta|/eta = ") and sol.detail.endswith("<= tolerance 0.001")
    assert sol.iterations == len(sol.records) == len(sol.eta_history) - 1 > 5
    assert all(isinstance(r, ma.LineSearchRecord) and r.accepted and r.step_size == 1e-2 for r in sol.records)
    etas = np.array([sol.initial_terms["total"]] + [r.eta for r in sol.records])
    assert np.all(np.diff(etas) < 0)
    np.testing.assert_array_equal(etas, sol.eta_history)
    rel = np.abs(np.diff(sol.eta_history)) / sol.eta_history[:-1]
    assert np.all(rel[:-1] > 1e-3) and rel[-1] <= 1e-3  # it stopped at the first step that met the rule
    # the law it returns is the last iterate, and its η is the problem's
    assert sol.eta == pytest.approx(float(ma.attention_terms(problem, sol.law).total), rel=1e-12)
    assert isinstance(sol.solver, FixedStep) and sol.model is None and sol.spline_basis is None
    assert sol.solver.options() == {"solver": "FixedStep", "step_size": 1e-2, "gradient_tolerance": 0.0}


def test_max_iterations_and_the_solvers_own_status_are_honoured():
    problem, law = _linear_problem()
    capped = ma.solve(problem, law, FixedStep(), tolerance=1e-12, max_iterations=7)
    assert capped.result is ma.Status.MAX_ITERATIONS and capped.detail == "reached max_iterations = 7"
    assert capped.iterations == 7 and len(capped.records) == 7 and len(capped.eta_history) == 8
    assert [r.iteration for r in capped.records] == list(range(1, 8))
    # a Status the runner returns itself, with its detail
    done = ma.solve(problem, law, FixedStep(gradient_tolerance=1e9), max_iterations=50)
    assert done.result is ma.Status.GRADIENT_ZERO and done.converged and done.iterations == 0
    assert done.detail.startswith("|grad eta| = ") and done.detail.endswith("<= 1e+09")
    # a step that does not lower η: the search failure the runner reports (one rejected record)
    failed = ma.solve(problem, law, FixedStep(step_size=0.3), max_iterations=50)
    assert failed.result is ma.Status.LINE_SEARCH_FAILED and failed.iterations == 0
    assert failed.detail == "no decrease of eta after 0 fixed steps (step 0.3) (0 non-finite trial(s))"
    assert len(failed.records) == 1 and not failed.records[0].accepted
    with pytest.raises(ma.SolveError, match=r"did not converge: no trial step decreased eta"):
        ma.solve(problem, law, FixedStep(step_size=0.3), throw=True)


def test_progress_lines_are_emitted(capsys):
    problem, law = _linear_problem()
    seen = []
    sol = ma.solve(problem, law, FixedStep(), tolerance=1e-12, max_iterations=4, progress=seen.append)
    assert isinstance(seen[0], ma.StartRecord) and seen[0].iteration == 0
    assert seen[1:] == list(sol.records) and [r.iteration for r in seen[1:]] == [1, 2, 3, 4]
    assert "step 1.000e-02" in seen[1].line() and "halvings 0" in seen[1].line()
    ma.solve(problem, law, FixedStep(), tolerance=1e-12, max_iterations=3, progress=True)
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 4 and all("eta" in line for line in lines)
    assert lines[-1].startswith("iter    3")


def test_checkpoint_and_resume_equal_an_uninterrupted_run(tmp_path):
    problem, law = _linear_problem()
    full = ma.solve(problem, law, FixedStep(), tolerance=1e-12, max_iterations=12)
    ckpt = tmp_path / "ckpt.npz"
    part = ma.solve(problem, law, FixedStep(), tolerance=1e-12, max_iterations=5, checkpoint=ckpt, checkpoint_every=2)
    assert part.result is ma.Status.MAX_ITERATIONS and part.iterations == 5 and ckpt.exists()
    with np.load(ckpt) as data:
        meta = json.loads(bytes(data["meta"]).decode())
        assert "grad" in data.files  # the runner's own state
    assert meta["solver"] == {"solver": "FixedStep", "step_size": 1e-2, "gradient_tolerance": 0.0}
    assert meta["solver_class"] == f"{FixedStep.__module__}.FixedStep" and meta["iteration"] == 5
    resumed = ma.solve(problem, law, FixedStep(), tolerance=1e-12, max_iterations=12, resume=ckpt)
    assert resumed.iterations == full.iterations == 12 and resumed.result is full.result
    assert np.array_equal(np.asarray(resumed.law.K), np.asarray(full.law.K))
    assert np.array_equal(np.asarray(resumed.law.v), np.asarray(full.law.v))
    assert np.array_equal(resumed.eta_history, full.eta_history)
    assert resumed.records == full.records


def test_resume_with_another_solver_or_class_or_options_is_refused(tmp_path):
    problem, law = _linear_problem()
    ckpt = tmp_path / "ckpt.npz"
    ma.solve(problem, law, FixedStep(), max_iterations=2, checkpoint=ckpt)
    with pytest.raises(InputValueError, match=r"ckpt.npz' was written with solver = 'FixedStep', this solve uses 'descent'$"):
        ma.solve(problem, law, ma.Descent(spline_basis=None), resume=ckpt)
    with pytest.raises(InputValueError) as info:
        ma.solve(problem, law, SameNameOtherClass(), resume=ckpt)
    message = str(info.value)
    assert "\n" not in message
    assert f"written by solver class {FixedStep.__module__}.FixedStep, this solve uses " \
           f"{FixedStep.__module__}.SameNameOtherClass" in message
    with pytest.raises(InputValueError, match=r"was written with step_size = 0.01, this solve uses 0.005"):
        ma.solve(problem, law, FixedStep(step_size=5e-3), resume=ckpt)
    # a built-in solver's checkpoint is refused to the user solver the same way
    other = tmp_path / "gn.npz"
    ma.solve(problem, law, ma.GaussNewton(), max_iterations=1, checkpoint=other)
    with pytest.raises(InputValueError, match=r"was written with solver = 'gauss_newton', this solve uses 'FixedStep'"):
        ma.solve(problem, law, FixedStep(), resume=other)


def test_sigint_writes_the_checkpoint_and_resume_finishes_the_same(tmp_path):
    problem, law = _linear_problem()
    ckpt = tmp_path / "ckpt.npz"
    seen = []

    def interrupt_on_third(record):
        seen.append(record.iteration)
        if record.iteration == 3:
            os.kill(os.getpid(), signal.SIGINT)

    with pytest.raises(ma.SolveInterrupted, match="interrupted by SIGINT; checkpoint .*ckpt.npz written") as info:
        ma.solve(problem, law, FixedStep(), checkpoint=ckpt, checkpoint_every=100, progress=interrupt_on_third,
                 tolerance=1e-12, max_iterations=10)
    assert info.value.status is ma.Status.INTERRUPTED and seen[-1] == 3
    resumed = ma.solve(problem, law, FixedStep(), resume=ckpt, tolerance=1e-12, max_iterations=10)
    full = ma.solve(problem, law, FixedStep(), tolerance=1e-12, max_iterations=10)
    assert np.array_equal(resumed.eta_history, full.eta_history)
    assert np.array_equal(np.asarray(resumed.law.K), np.asarray(full.law.K))


def test_a_pending_signal_abandons_the_iteration_at_its_trial_point(tmp_path):
    """should_stop() true at trial_point(): the iteration in progress is dropped (Abandoned), the
    checkpoint holds the last accepted state, and resuming it equals an uninterrupted run."""

    fired = []

    class Interrupting(FixedStepRunner):
        def iterate(self):
            if self.iteration == 2 and not fired:
                fired.append(True)
                os.kill(os.getpid(), signal.SIGINT)  # arrives inside the iteration, before its trial
            return super().iterate()

    @dataclass(frozen=True)
    class InterruptingFixedStep(FixedStep):
        name = "FixedStep"
        runner_type = Interrupting

    problem, law = _linear_problem()
    ckpt = tmp_path / "ckpt.npz"
    with pytest.raises(ma.SolveInterrupted):
        ma.solve(problem, law, InterruptingFixedStep(), checkpoint=ckpt, tolerance=1e-12, max_iterations=6)
    with np.load(ckpt) as data:
        meta = json.loads(bytes(data["meta"]).decode())
    assert meta["iteration"] == 2 and len(meta["records"]) == 2  # iteration 3 was abandoned
    assert meta["evaluations"] == 3  # the start and two accepted steps: the abandoned one is not counted
    with pytest.raises(InputValueError, match="solver class"):  # the checkpoint knows its class
        ma.solve(problem, law, FixedStep(), resume=ckpt, tolerance=1e-12, max_iterations=6)
    resumed = ma.solve(problem, law, InterruptingFixedStep(), resume=ckpt, tolerance=1e-12, max_iterations=6)
    full = ma.solve(problem, law, FixedStep(), tolerance=1e-12, max_iterations=6)
    assert resumed.iterations == 6 and np.array_equal(resumed.eta_history, full.eta_history)
    assert np.array_equal(np.asarray(resumed.law.v), np.asarray(full.law.v)) and resumed.records == full.records


def test_capabilities_the_user_solver_declares_are_honoured():
    problem, law = _density_target_problem()
    with pytest.raises(InputValueError, match=r"cannot solve a density target.*use solver=LBFGS\(\)"):
        ma.solve(problem, law, FixedStep())
    with pytest.raises(InputValueError, match=r"^solver=FixedStep\(\) cannot solve a density target: FixedStep declares "
                                              r"supports_density_target = False; use solver=LBFGS\(\) \(the default"):
        ma.solve(problem, law, FixedStep())

    @dataclass(frozen=True)
    class DensityFixedStep(FixedStep):
        supports_density_target = True

    sol = ma.solve(problem, law, DensityFixedStep(step_size=1e-3), tolerance=1e-12, max_iterations=3)
    assert sol.iterations == 3 and np.all(np.diff(sol.eta_history) < 0)

    @dataclass(frozen=True)
    class Unbounded(FixedStep):
        supports_bounds = False
        supports_effort = False

        def limitation(self, feature):
            return "its update has no such term"

    bounded, law = _linear_problem(control_lower=[-5.0], control_upper=[5.0])
    with pytest.raises(InputValueError, match=r"^solver=Unbounded\(\) cannot honour control or state bounds: its update "
                                              r"has no such term; use solver=GaussNewton\(\) \(the default\)"):
        ma.solve(bounded, law, Unbounded())
    costly, law = _linear_problem(control_weight=1.0)
    with pytest.raises(InputValueError, match=r"^solver=Unbounded\(\) cannot minimise the effort term \(control_weight\)"):
        ma.solve(costly, law, Unbounded())
    ma.solve(bounded, law, FixedStep(), max_iterations=1)  # the default: bounds and effort are terms of η
    # a user solver is not a Gauss-Newton solver: no warm start, no batch
    gn = ma.solve(*_linear_problem(), ma.GaussNewton(), max_iterations=1)
    with pytest.raises(InputValueError, match="warm_start applies to solver=GaussNewton\\(\\) only, got FixedStep"):
        ma.solve(*_linear_problem(), FixedStep(), warm_start=gn)
    with pytest.raises(InputValueError, match="solve_batch runs solver=GaussNewton\\(\\) only, got FixedStep"):
        ma.solve_batch([bounded], [law], FixedStep())


def test_objects_that_are_not_solvers_get_todays_error():
    problem, law = _linear_problem()
    for bad in ("lbfgs", object(), FixedStepRunner):
        with pytest.raises(TypeError, match=r"^solver must be GaussNewton\(\), LBFGS\(\), Descent\(\) or "
                                            r"PaperAlgorithm1\(\), got "):
            ma.solve(problem, law, bad)

    @dataclass(frozen=True)
    class NoRunner(Solver):
        step_size: float = 1e-2

    with pytest.raises(TypeError, match=r"NoRunner.runner_type must be a minattention.Runner subclass .*got None"):
        ma.solve(problem, law, NoRunner())


def test_the_built_in_solvers_use_the_same_mechanism():
    from minattention._solve import _driver

    assert not hasattr(_driver, "_RUNNERS")
    for cls in (ma.GaussNewton, ma.LBFGS, ma.Descent, ma.PaperAlgorithm1):
        assert issubclass(cls, Solver) and issubclass(cls.runner_type, Runner)
    assert [c.name for c in (ma.GaussNewton, ma.LBFGS, ma.Descent, ma.PaperAlgorithm1)] == \
        ["gauss_newton", "lbfgs", "descent", "paper"]
    assert [c.supports_density_target for c in (ma.GaussNewton, ma.LBFGS, ma.Descent, ma.PaperAlgorithm1)] == \
        [False, True, True, False]
    assert (ma.PaperAlgorithm1.supports_bounds, ma.PaperAlgorithm1.supports_effort) == (False, False)
    assert ma.GaussNewton.supports_warm_start and not ma.LBFGS.supports_warm_start

"""``solve``: one entry point for every solver (the loop, stopping rule, checkpoints, signals).

Problem contract: an :class:`~minattention.AttentionProblem` and a starting
:class:`~minattention.AffineLaw` on its grid (usually :func:`~minattention.initial_law`). Shapes:
T intervals, n states, m controls, N particles. A non-finite trial cost is a failed trial (never
accepted, never a crash); the stopping rule is |Δη|/η ≤ tolerance on an accepted step (the
paper's ε_tol = 5e-5); ``Solution.result`` says why it stopped.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Callable

import jax
import numpy as np

from .. import _signals
from .._checks import check_positive
from .._threads import single_threaded_blas
from ..cost import bound_violations, density_target_estimate, gaussian_closed_form
from ..errors import InputValueError, SolveError
from ..law import AffineLaw
from ..problem import AttentionProblem
from ._checkpoint import read_checkpoint, write_checkpoint
from ._objective import Objective, auto_basis_sizes, check_law, choose_start, gain_scale, spline_basis_matrix
from ._runner import Abandoned, Runner
from ._solution import GaussNewtonModel, IterationRecord, Solution, StartRecord
from ._solvers import LBFGS, GaussNewton, Solver
from ._status import SolveInterrupted, Status

__all__ = ["solve"]

logger = logging.getLogger("minattention.solve")


def _runner_type(solver) -> type[Runner]:
    """The runner class ``solver`` names (``Solver.runner_type``), or today's TypeError for an
    object that is not a solver and a clear one for a Solver subclass that names none."""
    if not isinstance(solver, Solver):
        raise TypeError(
            f"solver must be GaussNewton(), LBFGS(), Descent() or PaperAlgorithm1(), got {solver!r}"
        )
    runner = type(solver).runner_type
    if not (isinstance(runner, type) and issubclass(runner, Runner)):
        raise TypeError(
            f"{type(solver).__name__}.runner_type must be a minattention.Runner subclass (the class that "
            f"iterates the solver), got {runner!r}"
        )
    return runner


def _check_warm_start(warm_start, problem: AttentionProblem, solver: Solver) -> GaussNewtonModel:
    """The Gauss–Newton model of ``warm_start`` if it fits this solve, else a clear error."""
    if isinstance(warm_start, Solution):
        model = warm_start.model
        if model is None:
            raise InputValueError(
                f"warm_start is a Solution of {type(warm_start.solver).__name__}, which carries no "
                "Gauss-Newton model; warm starts need a solution of GaussNewton()"
            )
    elif isinstance(warm_start, GaussNewtonModel):
        model = warm_start
    else:
        raise TypeError(f"warm_start must be a Solution, a GaussNewtonModel or None, got {type(warm_start).__name__}")
    if not solver.supports_warm_start:
        raise InputValueError(f"warm_start applies to solver=GaussNewton() only, got {type(solver).__name__}")
    shape = (int(problem.ts.shape[0]), problem.control_dim, problem.state_dim)
    basis = solver.spline_basis
    if basis == "auto" and (model.spline_basis is None or model.spline_basis in auto_basis_sizes(shape[0])):
        basis = model.spline_basis  # "auto" resolved by the solve warm-started from
    if tuple(model.shape) != shape or model.spline_basis != basis:
        raise InputValueError(
            f"warm_start belongs to a law of shape (T+1, m, n) = {tuple(model.shape)} with spline_basis = "
            f"{model.spline_basis!r}; this solve has {shape} and spline_basis = {basis!r}; "
            "warm-start only from a solve on the same grid and parametrisation"
        )
    return model


def _has_field(solver, name: str) -> bool:
    return dataclasses.is_dataclass(solver) and name in {f.name for f in dataclasses.fields(solver)}


def _make_emitter(progress):
    if not (progress is None or isinstance(progress, bool) or callable(progress)):
        raise TypeError(f"progress must be True, False, None or a callable, got {type(progress).__name__}")

    def emit(record: IterationRecord) -> None:
        logger.info(record.line())
        if callable(progress):
            progress(record)
        elif progress:
            print(record.line(), file=sys.stderr, flush=True)

    return emit


def solve(
    problem: AttentionProblem,
    law: AffineLaw,
    solver: Solver | None = None,
    *,
    tolerance: float = 5e-5,
    max_iterations: int = 500,
    warm_start: "Solution | GaussNewtonModel | None" = None,
    progress: bool | Callable[[IterationRecord], None] | None = None,
    checkpoint: str | os.PathLike | None = None,
    checkpoint_every: int = 10,
    resume: str | os.PathLike | None = None,
    throw: bool = False,
) -> Solution:
    """Improve ``law`` on ``problem`` with ``solver`` until η stops falling.

    Args:
        problem: the :class:`~minattention.AttentionProblem`.
        law: the starting :class:`~minattention.AffineLaw` on ``problem.ts``.
        solver: :class:`~minattention.GaussNewton` (default), :class:`~minattention.LBFGS`,
            :class:`~minattention.Descent` or :class:`~minattention.PaperAlgorithm1`, with its
            own options, or an instance of any other :class:`~minattention.Solver` subclass
            (a user solver: see :class:`~minattention.Solver`). For a problem with a density
            target (``target_density``) the default is ``LBFGS()``, and only solvers with
            ``supports_density_target`` apply (LBFGS, Descent): its η is not a sum of squares.
        tolerance: ε_tol of the stopping rule |Δη|/η ≤ ε_tol on an accepted step (the paper's
            5e-5).
        max_iterations: cap on outer iterations (0: evaluate the start only).
        warm_start: a previous :class:`Solution` (or its ``model``) of a problem with the same
            grid, sizes and parametrisation, e.g. before the goal moved; pass its ``law`` as
            ``law``. Gauss–Newton then takes its first step with that solve's JᵀJ at its final
            law (exact for a moved goal: the goal does not enter J) instead of a linearisation.
        progress: True prints one line per iteration to stderr; a callable receives each
            record; None/False (default) is silent. Lines also go to the ``minattention.solve``
            logger at INFO.
        checkpoint: path of a checkpoint written atomically every ``checkpoint_every``
            accepted iterations, at the end, and on SIGINT/SIGTERM.
        resume: path of a checkpoint to continue from (same problem and solver options); the
            resumed solve ends with the same law as an uninterrupted one.
        throw: raise :class:`~minattention.SolveError` when the solve does not converge.

    Returns:
        a :class:`~minattention.Solution`; ``result`` is a :class:`~minattention.Status`.

    Raises:
        SolveInterrupted: on SIGINT/SIGTERM (a ``KeyboardInterrupt``) after the checkpoint was
            written; ``exc.signal`` names the signal.
    """
    if not isinstance(problem, AttentionProblem):
        raise TypeError(f"problem must be an AttentionProblem, got {type(problem).__name__}")
    check_law(problem, law)
    if solver is None:
        solver = LBFGS() if problem.has_target_density else GaussNewton()
    runner_type = _runner_type(solver)
    solver.check_problem(problem)  # its supports_* (density target, bounds, effort)
    tolerance = check_positive(tolerance, "tolerance")
    max_iterations = check_positive(max_iterations, "max_iterations", integer=True, minimum=0)
    checkpoint_every = check_positive(checkpoint_every, "checkpoint_every", integer=True)
    warm_model = None if warm_start is None else _check_warm_start(warm_start, problem, solver)
    if not (np.all(np.isfinite(np.asarray(law.K))) and np.all(np.isfinite(np.asarray(law.v)))):
        raise InputValueError("law contains NaN/inf in K or v; start from a finite law")
    emit = _make_emitter(progress)
    # the parametrisation: "auto" takes the fewest coefficients whose projection keeps the law's
    # closed-loop behaviour (a warm start keeps the basis of the solve it comes from)
    basis_option = solver.spline_basis if warm_model is None or solver.spline_basis != "auto" else warm_model.spline_basis
    saved = None if resume is None else read_checkpoint(Path(resume))  # a bad file fails before any work
    if saved is not None and basis_option == "auto" and "num_basis" in saved["meta"]:
        basis_option = saved["meta"]["num_basis"]  # a resumed solve keeps the basis it was started on
        if saved["meta"]["solver"].get("spline_basis") == basis_option and _has_field(solver, "spline_basis"):
            solver = dataclasses.replace(solver, spline_basis=basis_option)  # a run that fixed it (two stages)
    start_choice = choose_start(problem, law, basis_option)
    num_basis = start_choice.num_basis
    basis = None if num_basis is None else spline_basis_matrix(problem.ts, num_basis)

    start = time.perf_counter()
    use_scale = getattr(solver, "rescale", False)  # Levenberg–Marquardt is scale-invariant
    scale = gain_scale(problem, law) if use_scale else np.ones(problem.state_dim)
    obj = Objective(problem, scale, basis)
    state = runner_type(problem, law, obj, solver, tolerance, emit, warm_model)
    emit(StartRecord(iteration=0, eta=state.initial_terms["total"], terminal=state.initial_terms["terminal"],
                     state_attention=state.initial_terms["state_attention"],
                     time_attention=state.initial_terms["time_attention"], accepted=False, nonfinite_trials=0,
                     evaluations=obj.evaluations, given_eta=start_choice.given_terms["total"],
                     spline_basis=num_basis, tried=start_choice.tried))
    if resume is not None:
        state.load(saved, str(resume))

    def save() -> bool:
        if checkpoint is None:
            return False
        write_checkpoint(Path(checkpoint), state.dump())
        return True

    # SIGINT/SIGTERM stop the solve at the next trial point (before a trial evaluation of η, or
    # after an accepted step): the iteration in progress is dropped and the checkpoint is written
    # from the last accepted state, which is consistent. A second signal stops at once (the
    # checkpoint on disk, written atomically, stays as it was). Under the CLI a watchdog
    # (minattention._signals) also ends the process GRACE_S after a SIGTERM, writing the last
    # consistent state, when one evaluation takes longer than that.
    previous = {}
    pending: list[str] = []

    def on_signal(signum, frame):
        name = signal.Signals(signum).name
        if pending:
            raise SolveInterrupted(name, None, second=True)
        pending.append(name)

    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, on_signal)
    state.should_stop = lambda: bool(pending)
    consistent = [state.dump()] if checkpoint is not None else None
    if consistent is not None:
        state.consistent_point = lambda: consistent.__setitem__(0, state.dump())

    def write_consistent() -> str | None:  # the watchdog's emergency action (another thread)
        if consistent is None:
            return None
        write_checkpoint(Path(checkpoint), consistent[0])
        return (f"checkpoint {checkpoint} written (iteration {consistent[0]['meta']['iteration']}; the "
                "iteration in progress was abandoned), continue with --resume")

    # a converged checkpoint has nothing left to do; any other goes on (more iterations allowed now)
    reason = (state.result, state.detail) if state.result is not None and state.result.converged else None
    try:
        with single_threaded_blas(), _signals.emergency(write_consistent):  # BLAS: see minattention._threads
            held_out = _HeldOut(problem) if problem.has_target_density else None
            if held_out is not None:
                held_out.record(state)
            while reason is None:
                if pending:
                    written = save()
                    raise SolveInterrupted(pending[0], str(checkpoint) if written else None)
                if state.iteration >= max_iterations:
                    reason = (Status.MAX_ITERATIONS, f"reached max_iterations = {max_iterations}")
                    break
                try:
                    reason = state.iterate()
                except Abandoned:
                    continue  # pending is set: the top of the loop writes the checkpoint and raises
                if held_out is not None:
                    held_out.record(state)
                if consistent is not None:
                    consistent[0] = state.dump()
                if state.iteration % checkpoint_every == 0 and reason is None:
                    save()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    state.result, state.detail = reason
    written = save()
    if pending:  # a signal after the last iteration: the checkpoint holds the finished solve
        raise SolveInterrupted(pending[0], str(checkpoint) if written else None)
    given = state.initial_terms if basis is None else start_choice.given_terms
    solution = state.solution(time.perf_counter() - start, law, given)
    solution = dataclasses.replace(solution, spline_basis=num_basis, start_tried=start_choice.tried)
    solution = _judge_bounds(problem, solution)
    if held_out is not None:
        solution = held_out.judge(solution)
    if throw and not solution.converged:
        raise SolveError(f"solve did not converge: {solution.result.message} ({solution.detail})")
    return solution


#: In-sample and held-out ∫(ρ_T − ψ)² disagree when they differ by more than this many combined
#: standard errors (Solution.density_check["disagree"]).
DISAGREEMENT_SIGMAS = 3.0
#: A converged density-target solve whose held-out overlap ∫ρ_T ψ / ∫ψ² is below this is
#: TARGET_MISSED.
MIN_TARGET_OVERLAP = 0.1


class _HeldOut:
    """A density-target solve's honest value: ∫(ρ_T − ψ)² of each accepted iterate on held-out
    particles (:func:`held_out_particles`), and the final law's in-sample value beside it."""

    def __init__(self, problem: AttentionProblem) -> None:
        self.problem, self.particles = problem, held_out_particles(problem)
        self.history: list[dict] = []

    def record(self, state) -> None:
        if self.history and self.history[-1]["iteration"] == state.iteration:
            return  # no new accepted iterate
        K, v = state.obj.unpack(state.z)
        estimate = density_target_estimate(self.problem, AffineLaw(self.problem.ts, K, v), self.particles)
        self.history.append({"iteration": int(state.iteration), **estimate})

    def judge(self, solution):
        """``solution`` with ``density_check``: the final law's in-sample and held-out values, the
        history, and whether they disagree (> DISAGREEMENT_SIGMAS standard errors; the detail then
        says so: the law is fitted to its own particles)."""
        inside = density_target_estimate(self.problem, solution.law)
        outside = self.history[-1] if self.history and self.history[-1]["iteration"] == solution.iterations else \
            {"iteration": solution.iterations, **density_target_estimate(self.problem, solution.law, self.particles)}
        spread = float(np.hypot(inside["standard_error"], outside["standard_error"]))
        sigmas = abs(inside["value"] - outside["value"]) / spread if spread > 0 else float("inf")
        disagree = bool(sigmas > DISAGREEMENT_SIGMAS)
        check = {"in_sample": inside, "held_out": {k: outside[k] for k in ("value", "standard_error", "particles", "overlap")},
                 "disagreement_sigmas": sigmas, "disagree": disagree, "held_out_history": list(self.history),
                 "closed_form": gaussian_closed_form(self.problem, solution.law)}
        detail = solution.detail
        if disagree:
            detail += (f"; but ∫(ρ_T − ψ)² is {inside['value']:.4g} ± {inside['standard_error']:.2g} on the solve's "
                       f"particles and {outside['value']:.4g} ± {outside['standard_error']:.2g} on "
                       f"{outside['particles']} held-out ones ({sigmas:.1f} standard errors apart): the law is fitted "
                       "to its particles; raise num_particles")
        result = solution.result
        if result.converged and outside["overlap"] < MIN_TARGET_OVERLAP:
            result = Status.TARGET_MISSED
            detail += (f"; but on {outside['particles']} held-out particles the overlap ∫ρ_T ψ / ∫ψ² is "
                       f"{outside['overlap']:.3g} < {MIN_TARGET_OVERLAP:g}")
        return dataclasses.replace(solution, result=result, detail=detail, density_check=check)


def bound_scale(lower, upper) -> np.ndarray:
    """Per component: the bound's magnitude max(|lower|, |upper|) over its finite sides, floored
    at 1 unit where both are 0, and 1 where the component has no bound (the scale of
    ``bound_tolerance``: the accepted violation is ``bound_tolerance · bound_scale``, in the
    bound's units)."""
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    magnitude = np.maximum(np.where(np.isfinite(lower), np.abs(lower), 0.0), np.where(np.isfinite(upper), np.abs(upper), 0.0))
    return np.where(magnitude > 0, magnitude, 1.0)


#: The seed offset of the held-out particles that judge a bounded solve (the problem's seed + this).
HELD_OUT_SEED_OFFSET = 1


def held_out_particles(problem: AttentionProblem) -> np.ndarray:
    """N fresh initial states [N, n] from ρ0 with the seed after the problem's (the same N: the
    compiled rollout is reused)."""

    seed = (int(problem.seed) + HELD_OUT_SEED_OFFSET) % (2**63)
    return np.asarray(problem.initial_density.sample(jax.random.PRNGKey(seed), problem.num_particles))


def _judge_bounds(problem: AttentionProblem, solution):
    """CONVERGED becomes BOUNDS_NOT_MET when the law breaks a bound on held-out particles (N
    fresh draws of ρ0, :func:`held_out_particles`) by more than ``bound_tolerance · bound_scale``
    (in the bound's units, :func:`bound_scale`); the detail gives the measured maximum, the
    tolerance and the fraction of particle-times that violate, on the held-out and the solve's
    own particles."""

    if not solution.result.converged or not (problem.has_control_penalty or problem.has_state_bounds):
        return solution
    fresh = bound_violations(problem, solution.law, held_out_particles(problem))
    worst = []
    for kind, lower, upper in (("control", problem.control_lower, problem.control_upper),
                               ("state", problem.state_limit_lower, problem.state_limit_upper)):
        allowed = float(problem.bound_tolerance) * bound_scale(lower, upper)
        excess = np.asarray(fresh[f"{kind}_max"]) / allowed
        i = int(np.argmax(excess))
        worst.append((float(excess[i]), kind, i, float(fresh[f"{kind}_max"][i]), float(allowed[i]),
                      fresh[f"{kind}_fraction"]))
    ratio, kind, i, amount, allowed, fraction = max(worst)
    if ratio <= 1.0:
        return solution
    own_fraction = bound_violations(problem, solution.law)[f"{kind}_fraction"]  # for the message only
    detail = (f"{solution.detail}; but on {problem.num_particles} held-out particles {kind} {i} exceeds its bound "
              f"by {amount:.4g} (tolerance {allowed:.4g} in the bound's units, {ratio:.3g} x the tolerance); "
              f"{100 * fraction:.3g} % of held-out particle-times violate ({100 * own_fraction:.3g} % of the "
              "solve's own)")
    return dataclasses.replace(solution, result=Status.BOUNDS_NOT_MET, detail=detail)

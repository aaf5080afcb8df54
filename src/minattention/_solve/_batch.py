"""``solve_batch``: many problems of one shape solved by one compiled program, each exactly as
:func:`~minattention.solve` would solve it alone.

Problems that share their static parts (system, output map, attention variant, sizes, grid)
differ only in their arrays (goal, γ, weights, particles), so their Gauss–Newton pieces —
the fused normal equations, η, the damped step — are ``jax.vmap``-ed over a stack of
problems. The Levenberg–Marquardt logic runs on the host per problem with masks, as in
:mod:`._gauss_newton`: accept a trial if η falls (μ ÷3), else μ ×4 up to ``max_halvings``
times; stop on |Δη|/η ≤ tolerance, a zero gradient, ``max_iterations`` or a failed search.
A problem that stops no longer changes; one that fails (a non-finite start, every trial
non-finite) stops alone and the others go on. Every problem takes the iterations, trials and
decisions of its own sequential solve (η equal to rounding; tested).

Slots: at most ``batch_size`` problems are solved at once (the compiled batch size); when one
stops, the next waiting problem takes its slot, so a long solve does not keep the others'
slots idle. Shapes: B slots, Z variables per problem.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from functools import partial
from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from .._checks import check_positive
from .._program_store import stored_jit
from .._threads import single_threaded_blas
from ..cost import attention_terms
from ..errors import InputValueError
from ..law import AffineLaw
from ..problem import AttentionProblem
from ._driver import _judge_bounds
from ._gauss_newton import (
    _damped_step,
    damping_diagonal,
    damping_failure_text,
    decreased_damping,
    increased_damping,
    cut_short_text,
)
from ._objective import Objective, _normal_equations_jit, _value, auto_basis_sizes, check_law, choose_start, spline_basis_matrix
from ._runner import search_failure, stopping_rule
from ._solution import GaussNewtonModel, GaussNewtonRecord, Solution
from ._solvers import GaussNewton
from ._status import Status

__all__ = ["solve_batch", "stack_problems"]

_TERM_KEYS = ("total", "terminal", "state_attention", "time_attention", "effort")


def stack_problems(problems: Sequence[AttentionProblem]) -> AttentionProblem:
    """One :class:`~minattention.AttentionProblem` whose leaves carry a leading batch axis [B, ...].

    All problems must share their static parts (system, output map, attention variant,
    substeps, grid cells) and their leaves' shapes (same N, T, p); a clear error names the
    first one that differs from problem 0.
    """
    problems = list(problems)
    if not problems:
        raise InputValueError("problems is empty; pass at least one AttentionProblem")
    for i, p in enumerate(problems):
        if not isinstance(p, AttentionProblem):
            raise TypeError(f"problems[{i}] must be an AttentionProblem, got {type(p).__name__}")
    leaves0, tree0 = jax.tree_util.tree_flatten(problems[0])
    shapes0 = [jnp.shape(x) for x in leaves0]
    for i, p in enumerate(problems[1:], 1):
        leaves, tree = jax.tree_util.tree_flatten(p)
        if tree != tree0:
            diff = [k for k in ("system", "output", "attention_domain", "time_derivative", "time_stencil",
                                "substeps", "grid_cells") if getattr(p, k) != getattr(problems[0], k)]
            raise InputValueError(
                f"problems[{i}] differs from problems[0] in its static parts ({', '.join(diff) or 'pytree structure'}); "
                "a batch needs one system, output map, attention variant, substeps and grid_cells"
            )
        shapes = [jnp.shape(x) for x in leaves]
        if shapes != shapes0:
            raise InputValueError(
                f"problems[{i}] has leaves of shapes {shapes} but problems[0] has {shapes0} "
                "(particles N, grid T+1, outputs p); a batch needs equal sizes"
            )
    return jax.tree_util.tree_map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *problems)


def _ne_single(problem, z, scale, basis, segments):
    return _normal_equations_jit(problem, z, scale, basis, False, segments)


# traced once per configuration and batch size on a machine, not once per process (_program_store)
_ne_batch = stored_jit(jax.vmap(_ne_single, in_axes=(0, 0, None, None, None)), static_argnames=("segments",),
                       name=f"{__name__}._ne_batch")
_value_batch = stored_jit(jax.vmap(_value, in_axes=(0, 0, None, None)), name=f"{__name__}._value_batch")


@partial(stored_jit, name=f"{__name__}._cholesky_step_batch")
@jax.vmap
def _cholesky_step_batch(gn, grad_half, damping_diag, mu):
    """The Cholesky branch of ``_damped_step`` per slot (a non-finite slot is redone alone with
    ``_damped_step``, whose least-squares fallback vmap would otherwise run for every slot)."""
    chol = jnp.linalg.cholesky(gn + mu * jnp.diag(damping_diag))
    return -jax.scipy.linalg.cho_solve((chol, True), grad_half)


class _Case:
    """The host-side state of one problem (the fields of ``GaussNewtonRunner``)."""

    def __init__(self, index: int, problem: AttentionProblem, law: AffineLaw, obj: Objective, mu: float) -> None:
        self.index, self.problem, self.law, self.obj = index, problem, law, obj
        self.z = np.asarray(obj.pack(law.K, law.v))
        self.mu = mu
        self.iteration = self.nonfinite = self.evaluations = 0
        self.records: list[GaussNewtonRecord] = []
        self.terms_hist: list[dict[str, float]] = []
        self.result: Status | None = None
        self.detail = ""
        self.gn = self.grad_half = self.damping_diag = None
        self.linearized_at_z = False
        self.eta = np.nan
        self.increases = self.trial_nonfinite = 0
        self.stalls = 0
        self.started = time.perf_counter()
        self.wall_time = 0.0

    def set_matrix(self, gn, grad_half) -> None:
        self.damping_diag = damping_diagonal(gn)
        self.gn, self.grad_half = gn, grad_half
        self.linearized_at_z = True

    def stop(self, status: Status, detail: str) -> None:
        self.result, self.detail = status, detail
        self.wall_time = time.perf_counter() - self.started

    def record(self, eta, terms, accepted, nonfinite, emit, **extra) -> None:
        rec = GaussNewtonRecord(
            iteration=self.iteration, eta=eta, terminal=terms["terminal"],
            state_attention=terms["state_attention"], time_attention=terms["time_attention"],
            effort=terms.get("effort", 0.0), bounds=terms.get("bounds", 0.0),
            accepted=accepted, nonfinite_trials=nonfinite, evaluations=self.evaluations, **extra,
        )
        self.records.append(rec)
        emit(self.index, rec)


def _terms_dict(terms, b: int) -> dict[str, float]:
    return {k: float(v[b]) for k, v in terms._asdict().items()}


def _make_emitter(progress):
    if not (progress is None or isinstance(progress, bool) or callable(progress)):
        raise TypeError(f"progress must be True, False, None or a callable, got {type(progress).__name__}")

    def emit(index: int, record) -> None:
        if callable(progress):
            progress(index, record)
        elif progress:

            print(f"[problem {index}] {record.line()}", file=sys.stderr, flush=True)

    return emit


def _auto_bases(problems, laws) -> list[int]:
    """The basis ``"auto"`` picks for each problem (:func:`choose_start`, as its sequential solve
    does); a problem whose law blows up gets the first size (it stops NONFINITE in any basis)."""
    first = auto_basis_sizes(int(problems[0].ts.shape[0]))[0]
    bases = []
    for p, law in zip(problems, laws):
        try:
            bases.append(choose_start(p, law, "auto").num_basis)
        except InputValueError:
            bases.append(first)
    return bases


def solve_batch(
    problems: Sequence[AttentionProblem],
    laws: Sequence[AffineLaw],
    solver: GaussNewton | None = None,
    *,
    tolerance: float = 5e-5,
    max_iterations: int = 500,
    batch_size: int | None = None,
    progress: bool | Callable[[int, GaussNewtonRecord], None] | None = None,
) -> list[Solution]:
    """Solve ``problems[i]`` from ``laws[i]`` for every i, in one compiled batched program.

    Each result equals ``solve(problems[i], laws[i], solver, tolerance=..., max_iterations=...)``:
    the same iterations, decisions and status, η to rounding (module docstring). With
    ``spline_basis="auto"`` the problems are batched by the basis it picks for each (one
    compiled program per basis), as each sequential solve would pick it.

    Args:
        problems: :class:`~minattention.AttentionProblem` s with equal static parts and sizes
            (:func:`stack_problems`) and equal time grids.
        laws: one starting :class:`~minattention.AffineLaw` per problem, on its grid.
        solver: a :class:`~minattention.GaussNewton` (default ``GaussNewton()``); the other
            solvers are not batched (use :func:`~minattention.solve`).
        tolerance, max_iterations: as for :func:`~minattention.solve`.
        batch_size: slots solved at once (default: all problems, at most 64); a stopped
            problem's slot goes to the next waiting one.
        progress: True prints each iteration's line prefixed by the problem's index; a callable
            receives ``(index, record)``.

    Returns:
        a list of :class:`~minattention.Solution`, in the order of ``problems``. A problem whose
        start is non-finite gets ``Status.NONFINITE`` (``solve`` raises there) and the others go
        on; ``wall_time`` is the time from its slot's start to its stop.
    """
    problems, laws = list(problems), list(laws)
    if len(problems) != len(laws):
        raise InputValueError(f"got {len(problems)} problems and {len(laws)} laws; pass one law per problem")
    solver = GaussNewton() if solver is None else solver
    # the built-in GaussNewton only: the batched Levenberg–Marquardt below is its runner's
    # algorithm, which a subclass (its own runner_type) may change; any other solver is solved
    # one problem at a time with solve() (as the sweep's batch backend does)
    if type(solver) is not GaussNewton:
        raise InputValueError(
            f"solve_batch runs solver=GaussNewton() only, got {type(solver).__name__}; solve the others with solve()"
        )
    if solver.jacobian != "sensitivity":
        raise InputValueError("solve_batch needs GaussNewton(jacobian='sensitivity') (the fused normal equations)")
    tolerance = check_positive(tolerance, "tolerance")
    max_iterations = check_positive(max_iterations, "max_iterations", integer=True, minimum=0)
    stack_problems(problems)  # checks equal static parts and sizes
    ts0 = np.asarray(problems[0].ts)
    for i, (p, law) in enumerate(zip(problems, laws)):
        if not np.array_equal(np.asarray(p.ts), ts0):
            raise InputValueError(f"problems[{i}] has another time grid than problems[0]; a batch needs one grid")
        check_law(p, law)
        if not (np.all(np.isfinite(np.asarray(law.K))) and np.all(np.isfinite(np.asarray(law.v)))):
            raise InputValueError(f"laws[{i}] contains NaN/inf in K or v; start from a finite law")
    emit = _make_emitter(progress)
    if solver.spline_basis == "auto":
        # one compiled program has one basis: the problems are batched by the basis "auto" picks
        # for each, so that each still equals its sequential solve
        bases = _auto_bases(problems, laws)
        solutions: list[Solution | None] = [None] * len(problems)
        for b in dict.fromkeys(bases):
            idx = [i for i, bi in enumerate(bases) if bi == b]
            part = solve_batch([problems[i] for i in idx], [laws[i] for i in idx],
                               dataclasses.replace(solver, spline_basis=b), tolerance=tolerance,
                               max_iterations=max_iterations, batch_size=batch_size,
                               progress=lambda j, rec, idx=idx: emit(idx[j], rec))
            for i, sol in zip(idx, part):
                solutions[i] = dataclasses.replace(sol, solver=solver)
        return solutions
    B = len(problems) if batch_size is None else check_positive(batch_size, "batch_size", integer=True)
    B = min(B, len(problems), 64 if batch_size is None else B)

    num_basis = solver.spline_basis
    basis_np = None if num_basis is None else spline_basis_matrix(ts0, num_basis)
    scale = np.ones(problems[0].state_dim)
    template = Objective(problems[0], scale, basis_np)
    basis, segments, scale_j = template.basis, template.segments, template.scale

    waiting = list(range(len(problems)))[::-1]
    cases: list[_Case | None] = [None] * len(problems)
    slots: list[int | None] = [None] * B  # problem index per slot (None: empty)
    slot_leaves = [list(jax.tree_util.tree_leaves(problems[0])) for _ in range(B)]
    treedef = jax.tree_util.tree_structure(problems[0])
    z_dim = template.pack(laws[0].K, laws[0].v).shape[0]
    Zs = np.zeros((B, z_dim))

    def stacked():
        leaves = [jnp.stack([jnp.asarray(slot_leaves[s][j]) for s in range(B)]) for j in range(len(slot_leaves[0]))]
        return jax.tree_util.tree_unflatten(treedef, leaves)

    def fill() -> bool:
        changed = False
        for s in range(B):
            if (slots[s] is None or cases[slots[s]].result is not None) and waiting:
                i = waiting.pop()
                c = _Case(i, problems[i], laws[i], Objective(problems[i], scale, basis_np), solver.initial_damping)
                cases[i] = c
                slots[s] = i
                slot_leaves[s] = list(jax.tree_util.tree_leaves(problems[i]))
                Zs[s] = c.z
                c.fresh = True
                changed = True
        return changed

    def active(s):
        return slots[s] is not None and cases[slots[s]].result is None

    with single_threaded_blas():
        fill()
        P = stacked()
        need_linearize = {s for s in range(B) if active(s)}
        while True:
            # 1. linearise where a problem starts or accepted a step (batched normal equations)
            if need_linearize:
                _, jtr, jtj = jax.device_get(_ne_batch(P, jnp.asarray(Zs), scale_j, basis, segments))
                for s in need_linearize:
                    c = cases[slots[s]]
                    c.evaluations += 1
                    c.set_matrix(np.asarray(jtj[s]), np.asarray(jtr[s]))
            # 2. the start's η of newly placed problems
            fresh = [s for s in range(B) if active(s) and getattr(cases[slots[s]], "fresh", False)]
            if fresh:
                totals, terms = jax.device_get(_value_batch(P, jnp.asarray(Zs), scale_j, basis))
                for s in fresh:
                    c = cases[slots[s]]
                    c.fresh = False
                    c.evaluations += 1
                    c.eta = float(totals[s])
                    c.terms_hist.append(_terms_dict(terms, s))
                    if not np.isfinite(c.eta):
                        c.stop(Status.NONFINITE, f"the initial law gives a non-finite cost (eta = {c.eta}); "
                                                 "particles blow up under it")
            # 3. stopping checks before an iteration (as the driver and the runner do)
            trialing = []
            for s in range(B):
                if not active(s):
                    continue
                c = cases[slots[s]]
                if c.iteration >= max_iterations:
                    c.stop(Status.MAX_ITERATIONS, f"reached max_iterations = {max_iterations}")
                elif not np.any(c.grad_half != 0):
                    c.stop(Status.GRADIENT_ZERO, "the gradient is zero")
                else:
                    c.increases = c.trial_nonfinite = 0
                    trialing.append(s)
            # 4. damped trials until every slot accepted or failed
            accepted = set()
            Znew = Zs.copy()
            while trialing:
                gn = np.stack([cases[slots[s]].gn if active(s) else np.eye(z_dim) for s in range(B)])
                gh = np.stack([cases[slots[s]].grad_half if active(s) else np.zeros(z_dim) for s in range(B)])
                dd = np.stack([cases[slots[s]].damping_diag if active(s) else np.ones(z_dim) for s in range(B)])
                mu = np.array([cases[slots[s]].mu if active(s) else 1.0 for s in range(B)])
                delta = np.asarray(_cholesky_step_batch(gn, gh, dd, mu))
                for s in trialing:
                    if not np.all(np.isfinite(delta[s])):
                        delta[s] = np.asarray(_damped_step(gn[s], gh[s], dd[s], mu[s]))
                    Znew[s] = Zs[s] + delta[s]
                totals, terms = jax.device_get(_value_batch(P, jnp.asarray(Znew), scale_j, basis))
                still = []
                for s in trialing:
                    c = cases[slots[s]]
                    c.evaluations += 1
                    eta_new = float(totals[s])
                    finite = bool(np.isfinite(eta_new))
                    c.trial_nonfinite += 0 if finite else 1
                    if finite and eta_new < c.eta:
                        accepted.add(s)
                        _accept(c, s, Znew[s], eta_new, _terms_dict(terms, s), tolerance, emit, solver.initial_damping)
                        continue
                    if c.increases >= solver.max_halvings:
                        c.nonfinite += c.trial_nonfinite
                        c.record(c.eta, c.terms_hist[-1], False, c.trial_nonfinite, emit, damping=c.mu,
                                 damping_increases=c.increases)
                        c.stop(*search_failure(c.increases, c.trial_nonfinite, damping_failure_text(c.mu)))
                        continue
                    c.mu = increased_damping(c.mu)
                    c.increases += 1
                    still.append(s)
                trialing = still
            for s in accepted:
                Zs[s] = cases[slots[s]].z
            need_linearize = {s for s in accepted if active(s)}
            if fill():
                P = stacked()
                need_linearize |= {s for s in range(B) if active(s) and cases[slots[s]].fresh}
            if not any(active(s) for s in range(B)) and not waiting:
                break

    return [_solution(c, solver, basis_np) for c in cases]


def _accept(c: _Case, s: int, z_new, eta_new: float, terms_new: dict, tolerance: float, emit,
            initial_damping: float) -> None:
    c.nonfinite += c.trial_nonfinite
    mu_used = c.mu
    c.mu = decreased_damping(c.mu)
    rel = abs(c.eta - eta_new) / max(abs(c.eta), 1e-300)
    cut = (cut_short_text(mu_used, c.gn, c.grad_half, c.damping_diag, initial_damping, c.eta, tolerance)
           if rel <= tolerance else None)  # the runner's rule (_runner.stopping_rule), on this case
    c.z, c.eta = np.array(z_new), eta_new
    c.terms_hist.append(terms_new)
    c.iteration += 1
    c.record(eta_new, terms_new, True, c.trial_nonfinite, emit, damping=mu_used, damping_increases=c.increases)
    c.linearized_at_z = False
    reason = stopping_rule(c, rel, tolerance, cut)
    if reason is not None:
        c.stop(*reason)


def _solution(c: _Case, solver: GaussNewton, basis_np) -> Solution:
    z = jnp.asarray(c.z)
    K, v = c.obj.unpack(z)
    given = c.terms_hist[0] if basis_np is None else attention_terms(c.problem, c.law).as_dict()
    shape = (int(c.problem.ts.shape[0]), c.problem.control_dim, c.problem.state_dim)
    obj = c.obj
    model = GaussNewtonModel(
        (lambda z=z: obj.normal_equations(z)[2]), spline_basis=obj.spline_basis, shape=shape,
        matrix=c.gn if c.linearized_at_z else None,
        warm_up=lambda z=z: jax.block_until_ready(obj.value_and_grad(z)[2]),
    )

    return _judge_bounds(c.problem, Solution(
        law=AffineLaw(c.problem.ts, K, v), initial_law=c.law, solver=solver, result=c.result, detail=c.detail,
        iterations=c.iteration, eta_history=np.array([t["total"] for t in c.terms_hist]),
        terms_history={k: np.array([t[k] for t in c.terms_hist]) for k in _TERM_KEYS},
        records=tuple(c.records), initial_terms=dict(c.terms_hist[0]), final_terms=dict(c.terms_hist[-1]),
        given_law_terms=dict(given), evaluations=c.evaluations, nonfinite_trials=c.nonfinite,
        wall_time=float(c.wall_time), num_particles=c.problem.num_particles, model=model,
    ))

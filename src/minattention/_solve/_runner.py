"""The state of an iterative solve shared by every solver: the iterate, histories, the stopping
rule, and what a checkpoint holds. Each solver's runner adds its own ``iterate``.

:class:`Runner` is public: a user solver is a :class:`~minattention.Solver` subclass whose
``runner_type`` names a :class:`Runner` subclass (the contract is in :class:`Runner`'s docstring
and in the docs' "Writing your own solver")."""

from __future__ import annotations

import dataclasses
from typing import Any

import jax.numpy as jnp
import numpy as np

from ..cost import AttentionTerms
from ..errors import InputValueError, ShapeError
from ..law import AffineLaw
from ._objective import Objective
from ._solution import GaussNewtonModel, IterationRecord, Solution
from ._status import Status

__all__ = ["Runner", "Abandoned", "stopping_rule", "search_failure", "solver_class_name", "STALL_STRIKES",
           "CHECKPOINT_VERSION"]

CHECKPOINT_VERSION = 2
_TERM_KEYS = ("total", "terminal", "state_attention", "time_attention", "bounds", "effort")


#: Consecutive cut-short steps whose relative change met the tolerance before a solve is STALLED
#: (one such step may be an accident of the damping; five are a stall).
STALL_STRIKES = 5


class Abandoned(Exception):
    """Raised by :meth:`Runner.trial_point` when :attr:`Runner.should_stop` says so (a SIGINT or
    SIGTERM is pending): the iteration in progress is dropped and the state is the last accepted
    one (consistent). ``solve`` catches it, writes the checkpoint and raises
    :class:`~minattention.SolveInterrupted`; a runner lets it propagate."""


def solver_class_name(solver) -> str:
    """``module.QualName`` of ``solver``'s class: what a checkpoint records, so that a resume with
    another class (even one with the same ``name``) is refused."""
    cls = type(solver)
    return f"{cls.__module__}.{cls.__qualname__}"


def search_failure(trials: int, nonfinite: int, what: str) -> tuple[Status, str]:
    """Why a search of ``trials`` + 1 rejected trials stopped: NONFINITE when every trial was
    non-finite, else LINE_SEARCH_FAILED; ``what`` names the trials (e.g. "halvings (step …)")."""
    status = Status.NONFINITE if nonfinite == trials + 1 else Status.LINE_SEARCH_FAILED
    return status, f"no decrease of eta after {trials} {what} ({nonfinite} non-finite trial(s))"


def stopping_rule(state, rel: float, tolerance: float, cut: str | None) -> tuple[Status, str] | None:
    """The stop reason after an accepted step with relative change ``rel``, or None to go on:
    CONVERGED when ``rel`` <= ``tolerance`` on a step that was not cut short, STALLED after
    :data:`STALL_STRIKES` cut-short small changes in a row. ``state.stalls`` counts them
    (``cut``: why the step was cut short, or None). :meth:`Runner.accept` applies it."""
    if rel > tolerance:
        state.stalls = 0
        return None
    if cut is None:
        state.stalls = 0
        return Status.CONVERGED, f"|d eta|/eta = {rel:.3e} <= tolerance {tolerance:g}"
    state.stalls += 1
    if state.stalls >= STALL_STRIKES:
        return Status.STALLED, f"|d eta|/eta = {rel:.3e} <= tolerance {tolerance:g} on {state.stalls} steps in a row, each cut short: {cut}"
    return None


class Runner:
    """The state of one solve and its iteration: what a :class:`~minattention.Solver` subclass
    names as its ``runner_type``. ``solve`` makes one with
    ``runner_type(problem, law, objective, solver, tolerance, emit, warm_model)``, then calls
    :meth:`iterate` until it returns a stop reason (or ``max_iterations`` is reached, or a signal
    arrives); progress lines, checkpoints (:meth:`dump`, :meth:`load`), SIGINT/SIGTERM and the
    final :class:`~minattention.Solution` are handled here and in ``solve``.

    The contract for a subclass:

    * :meth:`iterate` (required): one outer iteration from ``self.z``. Call :meth:`begin_trials`
      once, then :meth:`trial_point` before each trial evaluation of η (it raises
      :class:`Abandoned` when a signal is pending: let it propagate). On an accepted trial call
      :meth:`accept` (it moves ``z``, ``eta``, ``iteration`` and applies the stopping rule), then
      :meth:`record` (the progress line and ``Solution.records``), and return what
      :meth:`accept` returned. When no trial is acceptable return :meth:`fail`'s reason. Return
      None to go on, or a ``(Status, detail)`` pair to stop with that
      :class:`~minattention.Status` (e.g. ``Status.GRADIENT_ZERO``).
    * :meth:`initial_evaluation` (optional): η and its terms at the start (e.g. also keep the
      gradient for the first step).
    * :meth:`cut_short` (optional): why an accepted small step is no sign of a minimum.
    * :meth:`dump` / :meth:`load` (optional): extend with the solver's own state (arrays as
      entries of the dict, JSON-able values in ``["meta"]``) so a resumed solve equals an
      uninterrupted one; state that can be recomputed may be rebuilt in :meth:`load`.
    * ``record_type``: the record class of the progress lines
      (:class:`~minattention.IterationRecord`, :class:`~minattention.LineSearchRecord` with
      ``step_size``/``halvings``, :class:`~minattention.GaussNewtonRecord`).
    * ``trial_attributes``: names of attributes the trials of an iteration change (e.g. a
      damping), restored when an iteration is abandoned.

    What a runner works with: ``self.obj`` (the objective in the solver's variables z:
    ``value(z) -> (eta, terms)``, ``value_and_grad(z) -> (eta, terms, grad)``,
    ``normal_equations(z)``, ``pack(K, v)``, ``unpack(z)``), ``self.z``, ``self.eta``,
    ``self.iteration``, ``self.solver`` (the options), ``self.tolerance``, ``self.problem``,
    ``self.eps`` (the solver's ``step_size``, if it has one; saved in checkpoints),
    ``self.records`` and ``self.terms_hist``. A non-finite trial η is a rejected trial.

    ``should_stop()`` is polled at every trial point; when it is true the runner restores what
    the iteration changed and raises :class:`Abandoned` (a SIGTERM then waits for one
    evaluation, not for a whole iteration)."""

    record_type: type = IterationRecord
    #: attributes an iteration's trials change, restored when the iteration is abandoned
    trial_attributes: tuple[str, ...] = ()
    should_stop = staticmethod(lambda: False)
    #: called where the state is consistent inside an iteration (after an accepted step, before
    #: more work), so an emergency checkpoint can hold that step
    consistent_point = staticmethod(lambda: None)

    def __init__(self, problem, law: AffineLaw, obj: Objective, solver, tolerance: float, emit, warm_model=None) -> None:
        self.problem, self.obj, self.solver, self.tolerance, self.emit = problem, obj, solver, tolerance, emit
        self.warm_model = warm_model  # a GaussNewtonModel (Gauss–Newton only; checked by solve)
        self.z = obj.pack(law.K, law.v)
        self.iteration = 0
        self.eps = getattr(solver, "step_size", None)
        self.result: Status | None = None
        self.detail = ""
        self.nonfinite = 0
        self.stalls = 0  # consecutive small-change steps that were cut short (STALL_STRIKES)
        self.records: list[IterationRecord] = []
        eta, terms = self.initial_evaluation()
        if not np.isfinite(eta):
            raise InputValueError(
                f"the initial law gives a non-finite cost (eta = {eta}); particles blow up under it"
            )
        self.eta = eta
        self.terms_hist = [self._terms_dict(terms)]
        self.initial_terms = self.terms_hist[0]

    @staticmethod
    def _terms_dict(terms: AttentionTerms) -> dict[str, float]:
        return {k: float(v) for k, v in terms._asdict().items()}

    def initial_evaluation(self):
        """η and its terms at the start ``self.z`` (override to keep more, e.g. the gradient)."""
        return self.obj.value(self.z)

    def iterate(self) -> tuple[Status, str] | None:
        """One outer iteration: None to go on, or ``(Status, detail)`` to stop (class docstring)."""
        raise NotImplementedError(f"{type(self).__name__} must define iterate()")

    def record(self, eta, terms, accepted, nonfinite, **extra) -> None:
        """Append a ``record_type`` record of this iteration (η ``eta``, ``terms`` a dict as in
        ``self.terms_hist``) and emit its progress line; ``extra``: the record type's own fields."""
        rec = self.record_type(
            iteration=self.iteration, eta=eta, terminal=terms["terminal"],
            state_attention=terms["state_attention"], time_attention=terms["time_attention"],
            effort=terms.get("effort", 0.0), bounds=terms.get("bounds", 0.0),
            accepted=accepted, nonfinite_trials=nonfinite, evaluations=self.obj.evaluations, **extra,
        )
        self.records.append(rec)
        self.emit(rec)

    def begin_trials(self) -> None:
        """Remember what the trials change (evaluations, ``trial_attributes``), for
        :meth:`trial_point`."""
        self._saved = (self.obj.evaluations, {k: getattr(self, k) for k in self.trial_attributes})

    def trial_point(self) -> None:
        """Raise :class:`Abandoned` (state restored to the iteration's start) if asked to stop."""
        if self.should_stop():
            self.obj.evaluations, attributes = self._saved
            for key, value in attributes.items():
                setattr(self, key, value)
            raise Abandoned()

    def fail(self, trials: int, nonfinite: int, what: str, **extra) -> tuple[Status, str]:
        """Record a search of ``trials`` + 1 rejected trials (``nonfinite`` of them non-finite)
        that found no acceptable step; return the stop reason (NONFINITE or LINE_SEARCH_FAILED)."""
        self.nonfinite += nonfinite
        self.record(self.eta, self.terms_hist[-1], False, nonfinite, **extra)
        return search_failure(trials, nonfinite, what)

    def cut_short(self) -> str | None:
        """Why the step just accepted was cut short while the local model still predicts a
        decrease (then a small change of η is no sign of a minimum), or None. Per solver."""
        return None

    def accept(self, z_new, eta_new, terms_new) -> tuple[Status, str] | None:
        """Accept a step (``terms_new``: an ``AttentionTerms`` or a dict); return the stop reason
        if the stopping rule holds: |Δη|/η ≤ tol on a step that was not cut short
        (:meth:`cut_short`; :data:`STALL_STRIKES` cut-short ones in a row are a stall)."""
        rel = abs(self.eta - eta_new) / max(abs(self.eta), 1e-300)
        cut = self.cut_short() if rel <= self.tolerance else None
        self.z, self.eta = z_new, eta_new
        self.terms_hist.append(terms_new if isinstance(terms_new, dict) else self._terms_dict(terms_new))
        self.iteration += 1
        return stopping_rule(self, rel, self.tolerance, cut)

    # -- checkpoints
    def dump(self) -> dict[str, Any]:
        """The checkpoint payload: ``"meta"`` (JSON-able) and arrays; a subclass adds its own."""
        meta = {
            "version": CHECKPOINT_VERSION,
            "solver": self.solver.options(), "solver_class": solver_class_name(self.solver), "tolerance": self.tolerance, "iteration": self.iteration,
            "eps": self.eps, "eta": self.eta, "nonfinite": self.nonfinite, "stalls": self.stalls,
            "num_basis": self.obj.spline_basis,
            "result": None if self.result is None else self.result.name, "detail": self.detail,
            "evaluations": self.obj.evaluations, "terms_hist": self.terms_hist,
            "records": [dataclasses.asdict(r) for r in self.records],
            "initial_terms": self.initial_terms, "particles": self.problem.num_particles,
            "seed": int(self.problem.seed),
        }
        return {"meta": meta, "z": np.asarray(self.z), "scale": np.asarray(self.obj.scale)}

    def load(self, data: dict[str, Any], source: str) -> None:
        """Continue from a checkpoint payload (``source``: its path, for messages); refuses one
        written by another solver, other options, particles or sizes."""
        meta = data["meta"]
        if meta.get("version") != CHECKPOINT_VERSION:
            raise InputValueError(
                f"checkpoint {source!r} has version {meta.get('version')}, this library writes "
                f"{CHECKPOINT_VERSION}; solve without resume"
            )
        theirs, ours = meta["solver"], self.solver.options()
        if theirs.get("solver") != ours.get("solver"):  # the solver's name first, then its class
            raise InputValueError(
                f"checkpoint {source!r} was written with solver = {theirs.get('solver')!r}, "
                f"this solve uses {ours.get('solver')!r}"
            )
        their_class, our_class = meta.get("solver_class"), solver_class_name(self.solver)
        if their_class is not None and their_class != our_class:  # (absent: written before classes were kept)
            raise InputValueError(
                f"checkpoint {source!r} was written by solver class {their_class}, this solve uses "
                f"{our_class}; resume with the solver that wrote it"
            )
        for key in sorted((set(theirs) | set(ours)) - {"solver"}):
            if theirs.get(key) != ours.get(key):
                raise InputValueError(
                    f"checkpoint {source!r} was written with {key} = {theirs.get(key)!r}, "
                    f"this solve uses {ours.get(key)!r}"
                )
        if meta["particles"] != self.problem.num_particles or meta["seed"] != int(self.problem.seed):
            raise InputValueError(
                f"checkpoint {source!r} was written for N = {meta['particles']}, seed = {meta['seed']}; "
                f"this problem has N = {self.problem.num_particles}, seed = {self.problem.seed}"
            )
        if data["z"].shape != np.asarray(self.z).shape:
            raise ShapeError(f"checkpoint {source!r} holds {data['z'].shape[0]} variables, this problem has {self.z.shape[0]}")
        self.z = jnp.asarray(data["z"])
        self.obj.scale = jnp.asarray(data["scale"])
        self.iteration, self.eps, self.eta = meta["iteration"], meta["eps"], meta["eta"]
        self.nonfinite = meta["nonfinite"]
        self.stalls = meta.get("stalls", 0)
        self.result = None if meta["result"] is None else Status[meta["result"]]
        self.detail = meta["detail"]
        self.obj.evaluations = meta["evaluations"]
        self.terms_hist, self.initial_terms = meta["terms_hist"], meta["initial_terms"]
        self.records = [self.record_type(**r) for r in meta["records"]]

    # -- result
    def model(self) -> GaussNewtonModel | None:
        """The ``Solution.model`` (a Gauss–Newton model for warm starts), or None."""
        return None

    def solution(self, wall_time: float, initial_law: AffineLaw, given_law_terms: dict) -> Solution:
        K, v = self.obj.unpack(self.z)
        return Solution(
            law=AffineLaw(self.problem.ts, K, v), initial_law=initial_law, solver=self.solver,
            result=self.result, detail=self.detail, iterations=self.iteration,
            eta_history=np.array([t["total"] for t in self.terms_hist]),
            terms_history={k: np.array([t.get(k, 0.0) for t in self.terms_hist]) for k in _TERM_KEYS},
            records=tuple(self.records), initial_terms=dict(self.initial_terms),
            final_terms=dict(self.terms_hist[-1]), given_law_terms=dict(given_law_terms),
            evaluations=self.obj.evaluations, nonfinite_trials=self.nonfinite,
            wall_time=float(wall_time), num_particles=self.problem.num_particles, model=self.model(),
        )

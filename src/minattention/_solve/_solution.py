"""What a solve returns: :class:`Solution`, its iteration records, and the Gauss–Newton model
kept for warm re-solves."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from .._terms import format_terms
from .._threads import single_threaded_blas
from ..law import AffineLaw
from ._status import Status

__all__ = ["IterationRecord", "StartRecord", "GaussNewtonRecord", "LineSearchRecord", "Solution", "GaussNewtonModel"]


@dataclass(frozen=True)
class IterationRecord:
    """One outer iteration: the accepted (or, if ``accepted`` is False, the current) η and its
    terms, how many trials were non-finite, and the evaluations so far (``effort``: 0 without a
    ``control_weight``, then left out of :meth:`line`)."""

    iteration: int
    eta: float
    terminal: float
    state_attention: float
    time_attention: float
    accepted: bool
    nonfinite_trials: int
    evaluations: int
    effort: float = 0.0
    bounds: float = 0.0

    #: the record's terms of η (AttentionTerms keys), as :meth:`terms` and :meth:`line` list them
    TERM_FIELDS = ("terminal", "state_attention", "time_attention", "bounds", "effort")

    def terms(self) -> dict[str, float]:
        """Every term of η this record holds (the paper's three, ``bounds``, ``effort``)."""
        return {k: float(getattr(self, k)) for k in self.TERM_FIELDS if hasattr(self, k)}

    def _extra(self) -> str:
        return ""

    def line(self) -> str:
        """One progress line: η and every non-zero term beyond the paper's three (bounds,
        effort), so the printed terms add up to η."""

        flag = "" if self.accepted else "  (rejected)"
        return (
            f"iter {self.iteration:4d}  eta {self.eta:.6e}  {format_terms(self.terms(), sep='  ')}  "
            f"{self._extra()}{flag}"
        )


@dataclass(frozen=True)
class StartRecord(IterationRecord):
    """The start of a solve, emitted to ``progress`` before the first iteration (``iteration``
    0, ``accepted`` False): η of the start (``eta``, the given law projected on the solver's
    parametrisation), ``given_eta`` of the given law itself, and ``spline_basis`` (coefficients
    per entry; None: grid values) with every size ``"auto"`` tried (``tried``: ((b, η), ...))."""

    given_eta: float = float("nan")
    spline_basis: int | None = None
    tried: tuple = ()

    def line(self) -> str:
        basis = "grid values" if self.spline_basis is None else f"spline_basis {self.spline_basis}"
        ratio = self.eta / self.given_eta if self.given_eta else float("nan")
        others = [f"{b}: {eta:.4e}" for b, eta in self.tried[:-1]]
        tried = f"; rejected {', '.join(others)}" if others else ""
        return (f"start  eta {self.eta:.6e} = {ratio:.3g} x the given law's {self.given_eta:.6e} "
                f"({basis}{tried})")


@dataclass(frozen=True)
class GaussNewtonRecord(IterationRecord):
    """A Gauss–Newton iteration: ``damping`` μ of the accepted step, ``damping_increases``
    (rejected trials, each ×4 on μ)."""

    damping: float = 0.0
    damping_increases: int = 0

    def _extra(self) -> str:
        return f"damping {self.damping:.3e}  increases {self.damping_increases}"


@dataclass(frozen=True)
class LineSearchRecord(IterationRecord):
    """A line-search iteration (L-BFGS, descent, Algorithm 1): the accepted ``step_size`` and
    the number of ``halvings``."""

    step_size: float = 0.0
    halvings: int = 0

    def _extra(self) -> str:
        return f"step {self.step_size:.3e}  halvings {self.halvings}"


@dataclass(frozen=True)
class Solution:
    """Result of :func:`~minattention.solve`.

    Attributes:
        law: the final :class:`~minattention.AffineLaw` (the best accepted one).
        initial_law: the law the solve was given.
        solver: the solver object that ran (its options).
        result: a :class:`~minattention.Status`; ``detail`` says it with numbers.
        iterations: accepted outer iterations.
        eta_history: η per accepted iterate [iterations + 1] (index 0: the start).
        terms_history: each term of η per accepted iterate (``total``, ``terminal``,
            ``state_attention``, ``time_attention``), arrays [iterations + 1].
        records: every outer iteration, records of the solver's type.
        initial_terms, final_terms: the terms of η at the start (for a spline solver: the
            projection of ``initial_law`` on the basis) and at the end.
        given_law_terms: the terms of ``initial_law`` itself (equal to ``initial_terms`` on the
            grid parametrisation).
        evaluations: cost (and gradient) evaluations; nonfinite_trials: trials rejected because
            η was NaN/inf.
        wall_time: seconds of the solve, compilation included.
        num_particles: N.
        model: the :class:`GaussNewtonModel` of a Gauss–Newton solve (for ``warm_start=``).
        spline_basis: the coefficients per entry the solve used (``"auto"`` resolved; None:
            grid values); start_tried: ((b, η of the projected start), ...) for every size
            ``"auto"`` tried, the last one used.
        density_check: a density-target solve's honest value (None otherwise): ``in_sample`` and
            ``held_out`` ∫(ρ_T − ψ)² of the final law (``value``, ``standard_error``,
            ``particles``; held out: N fresh draws of ρ0 with the seed after the problem's),
            ``held_out_history`` (each accepted iterate's held-out value), ``disagreement_sigmas``
            and ``disagree`` (more than 3 standard errors apart: the law is fitted to its own
            particles, and ``detail`` says so), ``closed_form`` (the exact value where it has one,
            :func:`~minattention.cost.gaussian_closed_form`; else None).
    """

    law: AffineLaw
    initial_law: AffineLaw
    solver: Any
    result: Status
    detail: str
    iterations: int
    eta_history: np.ndarray
    terms_history: dict[str, np.ndarray]
    records: tuple[IterationRecord, ...]
    initial_terms: dict[str, float]
    final_terms: dict[str, float]
    given_law_terms: dict[str, float]
    evaluations: int
    nonfinite_trials: int
    wall_time: float
    num_particles: int
    model: "GaussNewtonModel | None" = None
    spline_basis: int | None = None
    start_tried: tuple = ()
    density_check: dict | None = None

    @property
    def converged(self) -> bool:
        """True when the stopping rule held (``result.converged``)."""
        return self.result.converged

    @property
    def eta(self) -> float:
        """The final η."""
        return float(self.eta_history[-1])


class GaussNewtonModel:
    """The Gauss–Newton model at a solve's final law, for warm re-solves (``solve(..., warm_start=)``).

    Attributes:
        matrix: JᵀJ [Z, Z] of the residuals of η with respect to the solver's Z variables (spline
            or grid coefficients of K and v) at the final law. Computed on first access (one
            linearisation, ~60 ms at N = 256 on 2 cores), so a solve that is never warm-started
            from does not pay for it; :meth:`prepare` computes it ahead of time (e.g. while the
            arm moves, before the goal changes) and also compiles the reverse-mode gradient a warm
            start uses (~2 s, once per configuration), so that the re-solve compiles nothing.
        spline_basis: the parametrisation it belongs to (b coefficients per entry, or None: grid).
        shape: (T+1, m, n) of the law.

    For a new goal the Jacobian J of the residuals does not change (the goal only shifts the
    terminal residuals), so this matrix is the exact Gauss–Newton matrix at the old law for the
    new problem; after other changes (weights, particles) it is an approximation that the line
    search guards.
    """

    def __init__(self, compute_matrix: Callable[[], Any], *, spline_basis: int | None,
                 shape: tuple[int, int, int], matrix: np.ndarray | None = None,
                 warm_up: Callable[[], Any] | None = None) -> None:
        self._compute = compute_matrix
        self._warm_up = warm_up
        self._matrix = None if matrix is None else np.asarray(matrix)
        self.spline_basis = spline_basis
        self.shape = tuple(shape)

    @property
    def matrix(self) -> np.ndarray:
        if self._matrix is None:
            with single_threaded_blas():
                self._matrix = np.asarray(self._compute())
            self._compute = None  # drop the closure (it holds the problem's arrays)
        return self._matrix

    def prepare(self) -> "GaussNewtonModel":
        """Compute :attr:`matrix` now (if not yet) and compile the warm start's gradient; returns
        ``self``."""
        self.matrix
        if self._warm_up is not None:
            self._warm_up()
            self._warm_up = None
        return self

    def __repr__(self) -> str:
        state = "computed" if self._matrix is not None else "not computed yet"
        return f"GaussNewtonModel(shape={self.shape}, spline_basis={self.spline_basis}, matrix {state})"

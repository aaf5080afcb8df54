"""The solvers: frozen option objects passed to :func:`~minattention.solve`.

Each holds only its own options, validated when it is made, so an invalid combination cannot
be written. The solve loop, stopping rule, checkpoints and signals are shared (``_driver``).

* :class:`GaussNewton` (default): Levenberg–Marquardt on η = ‖r(z)‖² with the exact Jacobian.
* :class:`LBFGS`: limited-memory BFGS on the exact (reverse-mode) gradient, Armijo backtracking.
* :class:`Descent`: steepest descent on the exact gradient with the paper's line search.
* :class:`PaperAlgorithm1`: Algorithm 1 as printed (or with the corrected sign).

``spline_basis``: an integer b optimises b clamped cubic B-spline coefficients per entry of K(t)
and v(t) (C² laws, as in the paper's existence result; on Experiment 1 it reaches η ≈ 600 where
the grid values stall near 1.2·10⁴); ``"auto"`` (the default) takes the fewest of b = 16, 24, 36,
… , T+1 whose projection of the given law has an η within ``AUTO_START_RATIO`` = 1.5 of the law's
own (T+1 coefficients reproduce the law exactly), so the start keeps the given law's closed-loop
behaviour; ``None`` (or ``"none"``) optimises every grid value. The start is the least-squares
projection of the given law on the spline space; ``Solution.spline_basis`` is the size used.

A solver owns its algorithm: its class names the :class:`~minattention.Runner` subclass that
iterates it (``runner_type``) and declares what it can solve (``supports_*``). The built-in
solvers use that mechanism as a user solver does (:class:`Solver`'s docstring; the docs'
"Writing your own solver").
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import numpy as np

from .._checks import check_choice, check_positive
from ..errors import InputValueError
from ._gauss_newton import GaussNewtonRunner
from ._line_search import DescentRunner, LBFGSRunner
from . import _paper
from ._objective import check_law
from ._paper import PaperRunner
from ._runner import Runner

__all__ = ["Solver", "GaussNewton", "LBFGS", "Descent", "PaperAlgorithm1", "paper_direction"]


def _check_spline_basis(value, allow_spline: bool = True):
    """``value`` checked and normalised: ``"none"`` (the configuration files' spelling) is None,
    the grid values, as in Python; ``"auto"``; an integer >= 4."""
    if isinstance(value, str) and value == "none":
        value = None
    if value is None or value == "auto" and allow_spline:
        return value
    if not allow_spline:
        raise InputValueError(f"spline_basis = {value!r}: this solver updates grid values; use None (or 'none')")
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 4:
        raise InputValueError(
            f"spline_basis must be 'auto', None (or 'none': the grid values) or an integer >= 4 "
            f"(B-spline coefficients), got {value!r}"
        )
    return int(value)


def _check_gradient_options(solver) -> None:
    """The options L-BFGS and descent share: basis, ε0, max halvings, rescale."""
    object.__setattr__(solver, "spline_basis", _check_spline_basis(solver.spline_basis))
    object.__setattr__(solver, "step_size", check_positive(solver.step_size, "step_size"))
    object.__setattr__(solver, "max_halvings", check_positive(solver.max_halvings, "max_halvings", integer=True, minimum=0))
    if not isinstance(solver.rescale, bool):
        raise InputValueError(f"rescale must be True or False, got {solver.rescale!r}")


#: the refusal of a problem feature a solver does not support: (what it cannot do, what to use)
_REFUSALS = {
    "density_target": ("cannot solve a density target",
                       "use solver=LBFGS() (the default for a density target) or Descent()"),
    "bounds": ("cannot honour control or state bounds", "use solver=GaussNewton() (the default), LBFGS() or Descent()"),
    "effort": ("cannot minimise the effort term (control_weight)",
               "use solver=GaussNewton() (the default), LBFGS() or Descent(), or control_weight = 0"),
}
_DENSITY_TARGET_WHY = ("its terminal term gamma * integral (rho_T - psi)^2 is not a sum of squares (Gauss-Newton) "
                       "nor a goal (Algorithm 1)")


class Solver:
    """Base class of the solvers: an object that holds its options and owns its algorithm.

    :func:`~minattention.solve` accepts any instance of a subclass. The extension contract (the
    built-in solvers follow it too):

    * Write the solver as a frozen dataclass deriving from ``Solver``; its fields are its
      options (JSON-able values: they go into checkpoints and ``result.json`` through
      :meth:`options`), validated in ``__post_init__``.
    * ``runner_type`` (class attribute, required): the :class:`~minattention.Runner` subclass
      that holds the iteration state and defines ``iterate()`` (see :class:`Runner`). ``solve``
      makes it as ``runner_type(problem, law, objective, solver, tolerance, emit, warm_model)``.
    * ``name`` (class attribute): the solver's name in checkpoints, ``result.json`` and messages
      (default: the class name). A checkpoint also records the class (``module.QualName``): a
      resume with another solver class, or other options, is refused.
    * Capabilities (class attributes, not dataclass fields): ``supports_density_target`` (η has
      a density-matching terminal term, not a sum of squares; default False),
      ``supports_bounds`` (control/state bound penalties; default True: they are terms of η),
      ``supports_effort`` (the effort term; default True), ``supports_warm_start``
      (``warm_start=``, a Gauss–Newton model; default False). ``solve`` refuses a problem a
      solver does not support (:meth:`check_problem`), saying why (:meth:`limitation`).
    * Optional options read by ``solve``: ``spline_basis`` (default None: the runner works on
      the grid values of K and v; an integer or ``"auto"``: B-spline coefficients),
      ``rescale`` (True: the gain columns are scaled by the states' RMS), ``step_size`` (kept as
      the runner's ``eps`` and saved in checkpoints), ``max_halvings``.
    """

    name: ClassVar[str] = "solver"
    #: the Runner subclass that iterates this solver (required of a subclass)
    runner_type: ClassVar[type[Runner] | None] = None
    supports_density_target: ClassVar[bool] = False
    supports_bounds: ClassVar[bool] = True
    supports_effort: ClassVar[bool] = True
    supports_warm_start: ClassVar[bool] = False
    #: max trial steps per iteration (halvings of the step or increases of the damping)
    max_halvings: int = 30
    spline_basis: int | str | None = None

    def __init_subclass__(cls, **kwargs) -> None:
        super().__init_subclass__(**kwargs)
        if "name" not in cls.__dict__:  # each class its own name, unless it sets one
            cls.name = cls.__name__

    def resolved_basis(self, num_grid_points: int) -> int | None:
        """The most spline coefficients per entry this solver may use on a grid of
        ``num_grid_points`` (``"auto"``: T+1, its last candidate; for memory estimates: the solve
        itself picks the size, ``Solution.spline_basis``)."""
        if self.spline_basis == "auto":
            return int(num_grid_points)
        return self.spline_basis

    def options(self) -> dict:
        """The options as a plain dict (for checkpoints and ``result.json``): ``{"solver":
        name, **fields}`` (the dataclass fields; none for a solver that is not a dataclass)."""
        fields = dataclasses.asdict(self) if dataclasses.is_dataclass(self) else {}
        return {"solver": self.name, **fields}

    def limitation(self, feature: str) -> str:
        """Why this solver cannot handle ``feature`` (``"density_target"``, ``"bounds"``,
        ``"effort"``): the clause of :meth:`check_problem`'s message (override to explain)."""
        return f"{type(self).__name__} declares supports_{feature} = False"

    def check_problem(self, problem) -> None:
        """Raise :class:`~minattention.InputValueError` when ``problem`` has a feature this
        solver does not support (the ``supports_*`` attributes)."""
        for feature, present, supported in (
            ("density_target", problem.has_target_density, self.supports_density_target),
            ("bounds", problem.has_bounds, self.supports_bounds),
            ("effort", problem.has_effort, self.supports_effort),
        ):
            if present and not supported:
                cannot, instead = _REFUSALS[feature]
                raise InputValueError(f"solver={type(self).__name__}() {cannot}: {self.limitation(feature)}; {instead}")


@dataclass(frozen=True)
class GaussNewton(Solver):
    """Levenberg–Marquardt with the exact Gauss–Newton matrix JᵀJ of η's residuals.

    Args:
        spline_basis: parametrisation (module docstring); default ``"auto"`` (the fewest B-splines that keep the given law's η within 1.5×).
        jacobian: ``"sensitivity"`` (default: forward state sensitivities, fused into JᵀJ for
            the default η) or ``"autodiff"`` (plain ``jax.jacfwd`` through the rollout: the
            same matrix to rounding, slower; the reference the fast path is tested against).
        initial_damping: μ of the first step (Marquardt scaling μ·diag(JᵀJ)); ×4 after a
            rejected trial, ÷3 after an accepted one.
        max_halvings: max damping increases per iteration.
    """

    spline_basis: int | str | None = "auto"
    jacobian: Literal["sensitivity", "autodiff"] = "sensitivity"
    initial_damping: float = 1e-3
    max_halvings: int = 30
    name = "gauss_newton"
    runner_type = GaussNewtonRunner
    supports_warm_start = True  # a Solution's (or GaussNewtonModel's) JᵀJ for the first step

    def limitation(self, feature: str) -> str:
        return _DENSITY_TARGET_WHY if feature == "density_target" else super().limitation(feature)

    def __post_init__(self) -> None:
        object.__setattr__(self, "spline_basis", _check_spline_basis(self.spline_basis))
        check_choice(self.jacobian, "jacobian", ("sensitivity", "autodiff"))
        object.__setattr__(self, "initial_damping", check_positive(self.initial_damping, "initial_damping"))
        object.__setattr__(self, "max_halvings", check_positive(self.max_halvings, "max_halvings", integer=True, minimum=0))


@dataclass(frozen=True)
class LBFGS(Solver):
    """Limited-memory BFGS on the exact gradient (the discrete adjoint of the Liouville
    equation) with a backtracking Armijo line search.

    Args:
        history: number of (s, y) pairs kept.
        rescale: scale the gain columns by the RMS of each state along the initial trajectories,
            so that every variable acts on u in the same units (N·m).
        step_size: ε0; the first step is normalised so that the largest change of a variable is
            ε0·10³, later steps start at 1.
        spline_basis: parametrisation (module docstring).
        max_halvings: max step halvings per iteration.
    """

    history: int = 10
    rescale: bool = True
    step_size: float = 2e-3
    spline_basis: int | str | None = "auto"
    max_halvings: int = 30
    name = "lbfgs"
    runner_type = LBFGSRunner
    supports_density_target = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "history", check_positive(self.history, "history", integer=True))
        _check_gradient_options(self)


@dataclass(frozen=True)
class Descent(Solver):
    """Steepest descent on the exact gradient with the paper's line search: ε ← ε/2 until η
    decreases, then the next iteration starts from 1.5ε.

    Args:
        step_size: ε0 (the paper's 2e-3).
        rescale: as for :class:`LBFGS`.
        spline_basis: parametrisation (module docstring).
        max_halvings: max halvings per iteration.
    """

    step_size: float = 2e-3
    rescale: bool = True
    spline_basis: int | str | None = "auto"
    max_halvings: int = 30
    name = "descent"
    runner_type = DescentRunner
    supports_density_target = True

    def __post_init__(self) -> None:
        _check_gradient_options(self)


@dataclass(frozen=True)
class PaperAlgorithm1(Solver):
    """Algorithm 1 as printed: along the nominal trajectory from the centre of ρ0,

        Δv = −ρ Bᵀ ∂λ/∂x + v̈ + 2K̇f + K(Af + BKf + Bv̇),     ΔK = K̈ + K B K̇,

    with λ the terminal cost carried along the flow and ρ from the chosen density solver.

    Args:
        update: ``"printed"`` (v ← v − εΔv, K ← K − εΔK) or ``"corrected"`` (+: the printed
            Δv, ΔK are a descent direction, so subtracting them ascends; derivation in
            ``docs/paper-errata-and-choices.md``).
        line_search_exit: ``"accepted"`` accepts a trial only if η falls below the last
            accepted η; ``"printed"`` stops halving once a trial is ≤ the previous trial
            (it can accept increases).
        density: ρ along the nominal path: ``"characteristic"`` (exact for the discretised flow)
            or ``"monte_carlo"`` (Algorithm 2: particle counts on the problem's grid,
            :attr:`~minattention.AttentionProblem.grid`).
        step_size: ε0 (the paper's 2e-3).
        max_halvings: max halvings per iteration.
    """

    update: Literal["printed", "corrected"] = "printed"
    line_search_exit: Literal["accepted", "printed"] = "accepted"
    density: Literal["characteristic", "monte_carlo"] = "characteristic"
    step_size: float = 2e-3
    max_halvings: int = 30
    name = "paper"
    runner_type = PaperRunner
    supports_bounds = False  # the paper's update has no bound term
    supports_effort = False  # nor an effort term

    def limitation(self, feature: str) -> str:
        return {"density_target": _DENSITY_TARGET_WHY, "bounds": "the paper's update has no bound term",
                "effort": "the paper's update has none"}[feature]

    def __post_init__(self) -> None:
        check_choice(self.update, "update", ("printed", "corrected"))
        check_choice(self.line_search_exit, "line_search_exit", ("accepted", "printed"))
        check_choice(self.density, "density", ("characteristic", "monte_carlo"))
        object.__setattr__(self, "step_size", check_positive(self.step_size, "step_size"))
        object.__setattr__(self, "max_halvings", check_positive(self.max_halvings, "max_halvings", integer=True, minimum=0))

    @property
    def spline_basis(self) -> None:  # Algorithm 1 updates grid values
        return None


def paper_direction(
    problem: Any, law: Any, solver: PaperAlgorithm1 | None = None
) -> tuple[Any, Any, dict[str, Any]]:
    """Algorithm 1's (ΔK [T+1, m, n], Δv [T+1, m]) at ``law`` and the quantities behind them
    (nominal ``states``, ``costates`` ∂λ/∂x, ``rho`` along the nominal path, ``f``, ``A``,
    ``B``, the stencil derivatives), with ρ from ``solver.density`` (default characteristic)."""
    check_law(problem, law)
    solver = PaperAlgorithm1() if solver is None else solver
    if not isinstance(solver, PaperAlgorithm1):
        raise TypeError(f"solver must be a PaperAlgorithm1, got {type(solver).__name__}")
    return _paper._paper_step(problem, law.K, law.v, solver.density)

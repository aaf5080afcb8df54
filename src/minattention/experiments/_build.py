"""From a validated configuration to the objects of a run: system, ρ0, problem, solver."""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import Any

import numpy as np

from .._initial_law import DEFAULT_TERMINAL_WEIGHT, default_ilqr_iterations
from .._solve import LBFGS, Descent, GaussNewton, PaperAlgorithm1
from ..cost import attention_terms
from ..density import EmpiricalDensity, GaussianDensity, GaussianMixture, SmoothedDelta
from ..problem import AttentionProblem
from ..systems import ArmParams, full_state, scaled_terminal_matrix
from ._report import OUTPUT_REPORT, Report, report_of
from ._schema import ExperimentConfig, SolverConfig
from ._system import load_system

__all__ = ["BuiltExperiment", "build_experiment", "build_solver", "build_target", "arm_params"]


@dataclass(frozen=True)
class BuiltExperiment:
    """What :func:`build_experiment` makes from a config.

    Attributes:
        config: the :class:`ExperimentConfig`.
        system: the system (:class:`~minattention.TwoLinkArm` for the arm).
        ts: time grid [T+1] (s).
        density: ρ0, a :class:`~minattention.density.SmoothedDelta` at x_init.
        problem: the :class:`~minattention.AttentionProblem`.
        initial_law_kwargs: keyword arguments of :func:`~minattention.initial_law`
            (``initial_law(**initial_law_kwargs)``).
        solve_kwargs: keyword arguments of :func:`~minattention.solve` (``solver``, the solver
            object of ``[solver]``; ``tolerance``; ``max_iterations``).
        report: the :class:`~minattention.experiments.Report` the application measures and
            draws the run with (:func:`~minattention.experiments.report_of`).
    """

    config: ExperimentConfig
    system: Any
    ts: np.ndarray
    density: Any
    problem: Any
    initial_law_kwargs: dict
    solve_kwargs: dict
    report: Report = OUTPUT_REPORT


def arm_params(cfg: ExperimentConfig):

    a = cfg.arm
    return ArmParams(
        M1=a.M1, M2=a.M2, L1=a.L1, L2=a.L2, S1=a.S1, S2=a.S2, I1=a.I1, I2=a.I2,
        viscosity=a.viscosity, gravity=a.gravity,
    )


def _eta_of(problem, law) -> float:
    """η of ``law`` on ``problem`` (the score that picks a density target's P_f)."""
    return float(attention_terms(problem, law).total)


def system_of(cfg: ExperimentConfig):
    """The system object of a configuration (the arm from ``[arm]``; others from ``[system]``)."""
    return load_system(cfg.system, cfg.source, arm_params(cfg) if cfg.system.is_arm else None)


def build_solver(s: SolverConfig):
    """The solver object of a ``[solver]`` table (:class:`~minattention.GaussNewton`, ...)."""

    basis = None if s.spline_basis == "none" else s.spline_basis
    if s.method == "paper":
        return PaperAlgorithm1(update=s.paper_update, line_search_exit=s.line_search_exit,
                               density=s.density_solver, step_size=s.epsilon0, max_halvings=s.max_halvings)
    if s.optimizer == "gauss_newton":
        return GaussNewton(spline_basis=basis, max_halvings=s.max_halvings)
    if s.optimizer == "lbfgs":
        return LBFGS(history=s.history_size, rescale=s.rescale, step_size=s.epsilon0, spline_basis=basis,
                     max_halvings=s.max_halvings)
    return Descent(step_size=s.epsilon0, rescale=s.rescale, spline_basis=basis, max_halvings=s.max_halvings)


def build_target(cfg: ExperimentConfig):
    """ψ of ``[target]`` (a :class:`~minattention.density.GaussianDensity`,
    :class:`~minattention.density.SmoothedDelta`, :class:`~minattention.density.GaussianMixture`
    or :class:`~minattention.density.EmpiricalDensity`), or None for ``density = "none"``."""

    t = cfg.target
    if t.density == "none":
        return None
    if t.density == "gaussian":
        return GaussianDensity(np.array(t.mean), np.array(t.covariance))
    if t.density == "mixture":
        return GaussianMixture(np.array(t.weights), np.array(t.means), np.array(t.covariances))
    if t.density == "empirical":  # bandwidth: the kernel's std in state units; None: Scott's rule
        kernel_std = None if t.bandwidth is None else np.array(t.bandwidth, dtype=float)
        return EmpiricalDensity(np.array(t.samples), kernel_std=kernel_std)
    lo, hi = np.array(cfg.grid.state_lower), np.array(cfg.grid.state_upper)
    spacing = (hi - lo) / np.array(cfg.grid.cells, dtype=float) if t.spacing is None else np.array(t.spacing)
    return SmoothedDelta(np.array(t.mean), spacing, kernel=t.kernel)


def build_experiment(cfg: ExperimentConfig) -> BuiltExperiment:
    """Build (system, ρ0, AttentionProblem, initial-law and solve arguments) from a config.

    The system is ``[system]``'s (the arm from ``[arm]`` by default). ρ0 is the smoothed delta at
    ``x_init`` whose support reaches ``[density] spread`` (resolved on load) from it, the kernel's
    spacing being ``spread / half_width`` (for the paper's box and grid: exactly
    :func:`~minattention.paper_arm_initial_density`).
    The iLQR terminal weight of the initial law is η's, ``gamma · W`` on the output (W = the
    problem's terminal matrix, diag(1/s²) from the output's scale; the arm's is I). With a
    ``[target]`` density ψ the initial law heads for ψ's mean instead (the full state, weight
    10⁶ diag(1/s²) on the state box's scales, P_f = "output"), whatever the system; for a system
    other than the arm, ``[initial_law] R`` is the control weight of both iLQR and TV-LQR, and
    ``P_f = "output"`` is checked against the problem's cloud (docs/systems.md#defaults).
    """

    system = system_of(cfg)
    arm = cfg.system.is_arm
    ts = cfg.ts
    lo, hi = np.array(cfg.grid.state_lower), np.array(cfg.grid.state_upper)
    d = cfg.density  # spread and half_width are resolved on load (spacing = spread / half-width)
    spacing = np.array(d.spread, dtype=float) / d.half_width
    density = SmoothedDelta(np.array(cfg.task.x_init), spacing, kernel=d.kernel, half_width=d.half_width)
    c = cfg.cost
    target = build_target(cfg)  # with a [target] density, η matches ψ instead of the goal
    problem = AttentionProblem(
        system, ts, density, None if target is not None else np.array(cfg.task.goal),
        target_density=target,
        terminal_weight=c.gamma, state_lower=lo, state_upper=hi, grid_cells=tuple(cfg.grid.cells),
        attention_weight=c.attention_weight, state_attention_weight=c.state_attention_weight,
        time_attention_weight=c.time_attention_weight, attention_domain=c.attention_domain,
        time_derivative=c.time_derivative, time_stencil=c.time_stencil,
        num_particles=cfg.density.particles, seed=cfg.density.seed, substeps=c.substeps,
        control_lower=cfg.limits.control_lower, control_upper=cfg.limits.control_upper,
        state_limit_lower=cfg.limits.state_lower, state_limit_upper=cfg.limits.state_upper,
        bound_weight=cfg.limits.weight, control_bound_method=cfg.limits.method,
        bound_tolerance=cfg.limits.tolerance, control_weight=np.array(c.control_weight),
    )
    il = cfg.initial_law
    P_f = il.P_f if isinstance(il.P_f, str) else np.array(il.P_f)
    iterations = default_ilqr_iterations(cfg.task.intervals) if il.max_iterations == "auto" else il.max_iterations
    if target is None:
        # iLQR's terminal weight is η's, γ W (W = diag(1/s²) from the output's scale; the arm's
        # is I). φ is the problem's: the system's output method, else the full state
        # (resolve_output's rule; the problem wraps the method so that equal systems share code)
        output, goal = problem.output, np.array(cfg.task.goal)
        terminal_weight = c.gamma * np.asarray(problem.terminal_matrix)
    else:
        # A density target: the start heads for ψ's mean (a state), with the paper's γ = 10⁶ on
        # the state's own scales: η's γ of a density term is on another scale (∫ψ² of a narrow
        # ψ is large), and a small one would give a reference that misses ψ's mean.
        output, goal = full_state, np.asarray(target.mean, dtype=float)
        terminal_weight = DEFAULT_TERMINAL_WEIGHT * scaled_terminal_matrix(system, output, lo, hi)
        P_f = "output" if isinstance(P_f, str) else P_f
        score = partial(_eta_of, problem)  # P_f's factor: the one whose TV-LQR law starts with the least η
    initial_law_kwargs = dict(
        system=system, x_init=np.array(cfg.task.x_init), goal=goal, ts=ts,
        P_f=P_f, R=np.array(il.R), terminal_weight=terminal_weight,
        lqr_method=il.lqr_method, substeps=c.substeps, max_iterations=iterations,
        tolerance=il.tolerance,
    )
    if problem.has_control_bounds:  # a start that respects the box on its nominal path
        initial_law_kwargs.update(control_lower=np.asarray(problem.control_lower), control_upper=np.asarray(problem.control_upper))
    if arm and target is None:
        initial_law_kwargs["elbow"] = cfg.task.elbow
    else:
        # P_f = "output" is checked against the problem's cloud (lowered while particles escape)
        initial_law_kwargs.update(output=output, control_weight=np.array(il.R), cloud=np.asarray(problem.particles),
                                  state_box=(lo, hi))
        if target is not None:
            initial_law_kwargs["score"] = score
    solve_kwargs = dict(solver=build_solver(cfg.solver), tolerance=cfg.solver.epsilon_tol,
                        max_iterations=cfg.solver.max_iterations)
    return BuiltExperiment(cfg, system, ts, density, problem, initial_law_kwargs, solve_kwargs, report_of(cfg))

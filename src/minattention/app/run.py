"""The application layer: one experiment end to end, as the CLI, the sweep, the examples and the
benchmarks run it.

:func:`run_experiment` takes an :class:`~minattention.experiments.ExperimentConfig` and does, in
order: build the problem, the initial law (iLQR + TV-LQR), the solve (with checkpoints and
resume when an output folder is given), one rollout of the nominal start and the particle cloud
under each of the two laws, and (optionally) the files and figures. It returns a
:class:`RunResult`, which carries those trajectories once: the summary (``to_json``), the
arrays of ``law.npz`` (``arrays``) and the figures are all computed from it, never from new
rollouts.

Shapes: T intervals (T+1 grid points), n states, m controls, N particles.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._initial_law import initial_law, resolve_output
from .._progress import log_reporter
from .._solve import solve
from ..cost import violation_report
from ..errors import InputValueError
from ..experiments import (build_experiment, config_from_saved, config_hash, config_to_dict, report_of,
                           system_of)
from ..simulate import rollout
from ..systems import variable_names
from .figures.helper import draw_steps, start_helper
from .figures.plots import figure_steps, pose_data
from .metrics import (CHECKPOINT_FILE, CONFIG_FILE, LAW_FILE, RESULT_FILE, _jsonable, about_goal,
                      feedforward_feedback, measure_claims, read_json, versions, write_json, write_npz)

__all__ = ["Trajectories", "RunResult", "run_experiment", "write_run", "terminal_output_errors", "figure_inputs"]


@dataclass(frozen=True)
class Trajectories:
    """One law's motion: the nominal path from x_init and the particle cloud.

    Attributes:
        nominal_states: x [T+1, n] from x_init; nominal_controls: u [T, m] (held per interval).
        cloud_states: [N, T+1, n] from the problem's particles.
    """

    nominal_states: Float[Array, "T+1 n"]
    nominal_controls: Float[Array, "T m"]
    cloud_states: Float[Array, "N T+1 n"]

    @classmethod
    def of(cls, problem, law, x_init) -> "Trajectories":
        """One rollout of [x_init; particles] under ``law`` (one compiled shape for every law)."""

        starts = np.concatenate([np.asarray(x_init, float)[None], np.asarray(problem.particles)], axis=0)
        res = rollout(problem.system, law, starts, substeps=problem.substeps, control_limits=problem.control_limits)
        states, controls = np.asarray(res.states), np.asarray(res.controls)
        return cls(states[0], controls[0], states[1:])


@dataclass(frozen=True)
class RunResult:
    """Everything one run produced.

    Attributes:
        config: the resolved :class:`~minattention.experiments.ExperimentConfig`.
        built: the :class:`~minattention.experiments.BuiltExperiment` (system, problem, ...).
        initial: the :class:`~minattention.InitialLawResult` (the TV-LQR law and its reference).
        solution: the :class:`~minattention.Solution`.
        final: :class:`Trajectories` under the converged law; start: under the TV-LQR law.
        runtime_s: seconds by phase (``initial_law``, ``solve``, ``rollouts``, ``figures``).
        resumed: the solve continued from a checkpoint.
        files: names of the files written (empty when no folder was given).
        presolve: for a saturated plant (``[limits] method = "saturation"``), the
            :class:`~minattention.Solution` of the first stage that the saturated solve started
            from (``[limits] presolve``: the bounds as a penalty, or no control bounds); None
            otherwise, with ``presolve = "none"`` and on a resumed run.
    """

    config: Any
    built: Any
    initial: Any
    solution: Any
    final: Trajectories
    start: Trajectories
    runtime_s: dict[str, float]
    resumed: bool = False
    files: tuple[str, ...] = field(default=())
    presolve: Any = None

    @property
    def name(self) -> str:
        return self.config.name

    @property
    def converged(self) -> bool:
        return self.solution.converged

    @property
    def report(self):
        """The :class:`~minattention.experiments.Report` the run is measured and drawn with."""
        return self.built.report

    def terminal_errors(self, which: str = "final") -> dict[str, Any]:
        """Output errors at T for the ``"final"`` or ``"start"`` law, of the nominal path (floats)
        and of the cloud ([N] arrays).

        Per part of the report's error (:attr:`report`): ``NAME`` the norm of that part of
        φ(x_T) − φ_f (output units, e.g. the arm's ``position`` in m and ``velocity`` in m/s, any
        other system's ``output``), ``cloud_NAME`` [N]; and ``nominal_vector`` = φ(x_T) − φ_f [p]."""
        traj = self.final if which == "final" else self.start
        return terminal_output_errors(self.built.problem, self.config, traj.nominal_states[-1], traj.cloud_states[:, -1],
                                      report=self.report)

    def arrays(self) -> dict[str, np.ndarray]:
        """The arrays of ``law.npz`` (see :mod:`minattention.app.metrics`)."""
        law, law0 = self.solution.law.to_numpy(), self.initial.law.to_numpy()
        return {
            "t": law["t"], "K": law["K"], "v": law["v"],
            "x": self.final.nominal_states, "u": self.final.nominal_controls,
            "K0": law0["K"], "v0": law0["v"], "x0": self.start.nominal_states, "u0": self.start.nominal_controls,
            "x_star": np.asarray(self.initial.states), "u_star": np.asarray(self.initial.controls),
            "goal_state": np.asarray(self.initial.goal_state), "goal": np.asarray(self.config.task.goal),
            "x_init": np.asarray(self.config.task.x_init), "eta": np.asarray(self.solution.eta_history),
            "particles": self.final.cloud_states, "particles0": self.start.cloud_states,
            **({self.report.goal_key: np.asarray(self.initial.goal_state)} if self.report.goal_key != "goal_state" else {}),
        }

    def to_json(self) -> dict[str, Any]:
        """The content of ``result.json`` (see :mod:`minattention.app.metrics`), JSON-ready."""

        sol, init, problem, cfg, report = self.solution, self.initial, self.built.problem, self.config, self.report
        law, law0 = sol.law.to_numpy(), init.law.to_numpy()
        x, x0 = self.final.nominal_states, self.start.nominal_states
        err, err0 = self.terminal_errors("final"), self.terminal_errors("start")
        xg = np.asarray(init.goal_state)
        result: dict[str, Any] = {
            "experiment": cfg.name,
            "description": cfg.description,
            "config_source": cfg.source,
            "system": {"name": cfg.system.label, "class": type(self.built.system).__name__,
                       "state_dim": int(problem.state_dim), "control_dim": int(problem.control_dim),
                       "output_dim": len(cfg.task.goal),  # the goal is on the output (a density target too)
                       **(_plot_info(self.built.system, np.asarray(init.goal_state) - np.asarray(cfg.task.x_init), problem.state_dim)
                          if report.plot_info else {})},
            "solver": sol.solver.options(),
            "converged": bool(sol.converged),
            "result": sol.result.name.lower(),
            "status": f"{sol.result.message} ({sol.detail})",
            "iterations": int(sol.iterations),
            "cost_history": np.asarray(sol.eta_history),
            "cost_terms": {"initial_law": dict(sol.given_law_terms), "start": dict(sol.initial_terms),
                           "final": dict(sol.final_terms)},
            "cost_terms_history": {k: np.asarray(v) for k, v in sol.terms_history.items()},
            # the start of the solve against the law it came from
            "start": {"spline_basis": sol.spline_basis,
                      "eta_ratio_to_initial_law": float(sol.initial_terms["total"] / sol.given_law_terms["total"]),
                      "tried": [[int(b), float(e)] for b, e in sol.start_tried]},
        }
        for part in report.parts:
            name = part.name
            result[part.result_key] = {
                "nominal": err[name], "particle_mean": float(err[f"cloud_{name}"].mean()),
                "particle_max": float(err[f"cloud_{name}"].max()),
                "initial_law_nominal": err0[name], "initial_law_particle_mean": float(err0[f"cloud_{name}"].mean()),
            }
        if report.nominal_vector:
            result[report.headline.result_key]["nominal_vector"] = err["nominal_vector"]
        result.update({
            "feedforward_feedback": {**feedforward_feedback(law["t"], law["K"], law["v"], x),
                                     "initial_law": feedforward_feedback(law0["t"], law0["K"], law0["v"], x0)},
            "feedforward_feedback_about_goal": {**about_goal(law["t"], law["K"], law["v"], x, xg),
                                                "initial_law": about_goal(law0["t"], law0["K"], law0["v"], x0, xg)},
        })
        initial = {"ilqr_iterations": int(init.ilqr.iterations), "ilqr_converged": bool(init.ilqr.converged),
                   "ilqr_status": str(init.ilqr.status)}
        if problem.has_target_density:  # the initial law headed for ψ's mean, a state
            initial["reference_error_to_target_mean"] = float(init.position_error)
        else:  # a part the initial law did not measure is null
            initial.update({part.reference_key: None if getattr(init, part.reference_attribute) is None
                            else float(getattr(init, part.reference_attribute)) for part in report.parts})
        if report.joint_checks:  # a specialisation that knows joints checked its reference
            initial.update({"joint_excursion_rad": None if init.joint_excursion is None else np.asarray(init.joint_excursion),
                            "extra_turn": bool(init.extra_turn)})
        initial["P_f"] = np.asarray(init.P_f)
        if not report.joint_checks:
            initial["P_f_scale"] = float(init.P_f_scale)
        result["initial_law"] = initial
        result[report.goal_key] = xg
        if problem.has_target_density:
            psi, cloud = problem.target_density, self.final.cloud_states[:, -1]
            result["density_target"] = {
                **sol.density_check,
                "target": {"class": type(psi).__name__, "mean": np.asarray(psi.mean), "covariance": np.asarray(psi.covariance)},
                "final_cloud": {"mean": cloud.mean(axis=0), "covariance": np.atleast_2d(np.cov(cloud.T))},
            }
        if problem.has_bounds:
            violations = violation_report(problem, sol.law, self.final.cloud_states)  # the kept rollouts
            violations0 = violation_report(problem, init.law, self.start.cloud_states)
            result["bounds"] = {
                "method": problem.control_bound_method, "weight": float(problem.bound_weight),
                "control_lower": np.asarray(problem.control_lower), "control_upper": np.asarray(problem.control_upper),
                "state_lower": np.asarray(problem.state_limit_lower), "state_upper": np.asarray(problem.state_limit_upper),
                "violations": violations, "initial_law_violations": violations0,
                "presolve": None if self.presolve is None else {
                    "iterations": int(self.presolve.iterations), "result": self.presolve.result.name.lower(),
                    "eta": float(self.presolve.eta_history[-1])},
            }
        result.update({
            "evaluations": int(sol.evaluations),
            "nonfinite_trials": int(sol.nonfinite_trials),
            "runtime_s": dict(self.runtime_s),
            "particles": int(problem.num_particles),
            "seed": int(problem.seed),
            "resumed": bool(self.resumed),
            "versions": versions(),
            "config": config_to_dict(cfg),
        })
        if self.files:
            result["files"] = sorted(self.files)
        result = _jsonable(result)
        result["claims"] = measure_claims(result, self.report)
        return result


def density_check_text(check: dict) -> str:
    """One line of a density-target solve's honest value (``Solution.density_check``)."""
    i, o = check["in_sample"], check["held_out"]
    verdict = ("DISAGREE: the law is fitted to its particles" if check["disagree"] else "agree")
    return (f"integral (rho_T - psi)^2: held-out {o['value']:.4g} +- {o['standard_error']:.2g} ({o['particles']} fresh "
            f"particles), in-sample {i['value']:.4g} +- {i['standard_error']:.2g}: {check['disagreement_sigmas']:.1f} "
            f"standard errors apart, {verdict}")


def figure_inputs(law: dict, config, report=None, system=None) -> dict[str, Any]:
    """What :func:`minattention.app.figures.plots.figure_steps` needs beyond the saved files, from
    the run's configuration (an :class:`~minattention.experiments.ExperimentConfig` or a saved
    ``config.json`` dict): its report's ``figure_set`` and ``labels``, and for the ``"poses"`` set
    the poses of ``law``'s paths from the system's ``link_positions`` hook (``data``)."""

    if isinstance(config, dict):
        config = config_from_saved(config)
    report = report_of(config) if report is None else report
    data = None
    if report.figure_set == "poses":
        system = system_of(config) if system is None else system
        data = pose_data(system.link_positions, law)
    return {"figure_set": report.figure_set, "data": data, "labels": report.figure_labels(config)}


def _hashable(obj) -> bool:
    try:
        hash(obj)
    except TypeError:
        return False
    return True


@partial(jax.jit, static_argnums=0)
def _outputs_of(output, states):
    """φ(x) of states [M, n] (``output`` static: compiled once per output map)."""
    return jax.vmap(output)(states)


def terminal_output_errors(problem, config, nominal_final, cloud_final, *, output=None, report=None) -> dict[str, Any]:
    """Output errors at T of one nominal final state [n] and a cloud's final states [N, n]: the
    one computation behind :meth:`RunResult.terminal_errors` (same keys) and
    :func:`minattention.app.evaluate.evaluate_run`.

    The goal is ``problem.goal`` (a density target: ``config.task.goal``); φ is ``output`` if
    given (e.g. the output map of a perturbed plant), else ``problem.output``; the parts are the
    ``report``'s (default :func:`~minattention.experiments.report_of` the configuration)."""

    report = report_of(config) if report is None else report
    if output is None:  # a density target's problem has no output map: the system's (resolve_output's rule)
        output = problem.output if problem.output is not None else resolve_output(problem.system)[0]
    goal = problem.goal
    goal = np.asarray(config.task.goal if goal is None else goal)  # a density target: [task] goal
    if _hashable(output):  # one compiled program for both (eager, the map is a dozen programs)
        both = jnp.concatenate([jnp.asarray(nominal_final)[None], jnp.asarray(cloud_final)])
        values = np.asarray(_outputs_of(output, both))
        e_nom, e_cloud = values[0] - goal, values[1:] - goal
    else:  # not a static argument: evaluated eagerly
        e_nom = np.asarray(output(nominal_final)) - goal
        e_cloud = np.asarray(jax.vmap(output)(jnp.asarray(cloud_final))) - goal
    errors: dict[str, Any] = {}
    for part in report.parts:
        errors[part.name] = float(np.linalg.norm(e_nom[part.start:part.stop]))
        errors[f"cloud_{part.name}"] = np.linalg.norm(e_cloud[:, part.start:part.stop], axis=1)
    errors["nominal_vector"] = e_nom
    return errors


def _plot_info(system, travel, n: int) -> dict[str, Any]:
    """Names and units of the states and controls and the two coordinates of the cloud figure:
    the system's ``state_names``, ``state_units``, ``control_names``, ``control_units`` /
    ``plot_coordinates`` if it has them, else x1..xn, u1..um, no units and the two states that
    travel furthest (:func:`~minattention.systems.variable_names`)."""

    coords = getattr(system, "plot_coordinates", None)
    if coords is None:
        order = np.argsort(-np.abs(travel), kind="stable")
        coords = tuple(int(c) for c in sorted(order[:2])) if n > 1 else (0, 0)
    return {**variable_names(system), "plot_coordinates": [int(c) for c in coords]}


def _check_resume(cfg, out: Path) -> None:
    """A clear error unless ``out`` holds a checkpoint written for this configuration."""

    ckpt = out / CHECKPOINT_FILE
    if not ckpt.exists():
        raise InputValueError(f"--resume: no checkpoint {str(ckpt)!r} (run without --resume first)")
    saved_path = out / CONFIG_FILE
    if not saved_path.exists():
        return
    saved = read_json(saved_path)
    if saved.get("hash") == config_hash(cfg):
        return
    try:
        old = config_from_saved(saved)
        diff = _config_diff(old, cfg)
    except Exception:
        diff = "unreadable config.json"
    raise InputValueError(
        f"--resume: {str(ckpt)!r} was written for another configuration ({diff}); "
        "use the same configuration and options, or run without --resume"
    )


def _config_diff(old, new) -> str:

    a, b = config_to_dict(old), config_to_dict(new)
    diffs = []
    for table in a:
        if isinstance(a[table], dict):
            for key in a[table]:
                if a[table][key] != b.get(table, {}).get(key):
                    diffs.append(f"[{table}] {key}: {a[table][key]!r} then, {b[table][key]!r} now")
        elif a[table] != b.get(table):
            diffs.append(f"{table}: {a[table]!r} then, {b.get(table)!r} now")
    return "; ".join(diffs[:3]) or "same values, other file"


def run_experiment(
    config,
    out: str | Path | None = None,
    *,
    progress: Callable | None = None,
    log: Callable[[str], None] | None = None,
    checkpoint_every: int = 10,
    resume: bool = False,
    figures: bool = True,
    gif: bool = True,
    reporter=None,
    figure_helper: bool | None = None,
) -> RunResult:
    """Run one experiment end to end (module docstring) and return its :class:`RunResult`.

    Args:
        config: an :class:`~minattention.experiments.ExperimentConfig`.
        out: output folder (it must exist); None writes nothing (no checkpoint, no figures).
        progress: per-iteration callback of :func:`~minattention.solve` (None: silent).
        log: receives one line per phase (None: silent).
        checkpoint_every: write ``out/checkpoint.npz`` every K accepted iterations (0: never).
        resume: continue from ``out/checkpoint.npz`` (same configuration).
        figures: draw the figures into ``out``.
        gif: draw the animation ``arm.gif`` too.
        reporter: a ``minattention._progress.Reporter`` for the figure step (a bar on a
            terminal); None: one line per figure through ``log``.
        figure_helper: draw about half of the figures in a second process, started now so that
            its imports overlap the solve (``minattention.app.figures.helper``). None: where there
            are two cores or more and ``MINATTENTION_FIGURE_HELPER`` is not ``0``.

    Raises:
        SolveInterrupted: on SIGINT/SIGTERM, after the checkpoint was written.
    """

    say = log or (lambda line: None)
    out = None if out is None else Path(out)
    ckpt = None if out is None else out / CHECKPOINT_FILE
    if resume:
        if out is None:
            raise InputValueError("resume needs an output folder holding checkpoint.npz")
        _check_resume(config, out)
    elif out is not None:
        for stale in (ckpt, out / RESULT_FILE, out / LAW_FILE):
            if stale.exists():
                stale.unlink()
    if out is not None:
        write_json(out / CONFIG_FILE, {"hash": config_hash(config), "source": config.source, **config_to_dict(config)})
    helper = None
    if out is not None and figures:

        helper = start_helper(figure_helper, lambda line: say(f"[{config.name}] {line}"))
    try:
        return _run_experiment(config, out, built=build_experiment(config), say=say, progress=progress,
                               ckpt=ckpt, checkpoint_every=checkpoint_every, resume=resume, figures=figures,
                               gif=gif, reporter=reporter, helper=helper)
    finally:
        if helper is not None:
            helper.close()


def _run_experiment(config, out, *, built, say, progress, ckpt, checkpoint_every, resume, figures, gif,
                    reporter, helper) -> RunResult:

    name = config.name
    say(f"[{name}] initial law for {config.system.label}: iLQR reference to phi_f = {list(config.task.goal)}"
        f"{built.report.start_note(config)}, TV-LQR with P_f = {config.initial_law.P_f!r}")
    t0 = time.perf_counter()
    init = initial_law(**built.initial_law_kwargs)
    runtime = {"initial_law": time.perf_counter() - t0}
    error = (f"error to psi's mean {init.position_error:.3g}" if built.problem.has_target_density
             else built.report.reference_error_text(init.position_error))
    say(f"[{name}] initial law ready in {runtime['initial_law']:.1f} s: iLQR {int(init.ilqr.iterations)} "
        f"iterations ({init.ilqr.status}), reference {error}; TV-LQR law "
        f"(the 'initial law' of every figure and summary)")
    if not init.ilqr.converged:
        say(f"[{name}] warning: iLQR stopped short of its convergence test at {int(init.ilqr.iterations)} "
            "iterations; the reference may miss the goal: raise [initial_law] max_iterations (or use \"auto\")")
    if init.P_f_scale != 1.0:
        why = ("of 1, 0.1, ..., 1e-10 x, the TV-LQR law that starts the density target with the least eta"
               if built.problem.has_target_density else
               "with the full weight particles of the cloud left the state box under the TV-LQR law")
        say(f"[{name}] P_f = 'output' lowered to {init.P_f_scale:g} x J^T W J: {why}")

    ckpt_arg = ckpt if (ckpt is not None and checkpoint_every > 0) else None
    solver = built.solve_kwargs["solver"]
    say(f"[{name}] solving: {type(solver).__name__}, {config.density.particles} particles, seed "
        f"{config.density.seed}" + (f", checkpoint every {checkpoint_every} -> {ckpt}" if ckpt_arg else "")
        + (" (resumed)" if resume else ""))
    start_law, presolve = init.law, None
    stage = config.limits.presolve
    if built.problem.saturates and not resume and stage != "none":
        # Continuation (docs/limits.md): from the TV-LQR law the saturated cloud is clipped so hard
        # that Gauss-Newton can end in a poor minimum (Experiment 1 at 60 % of the peak torque:
        # hand error 66 mm); from a first stage without saturation it converges (1.5-1.7 mm). A
        # resumed run continues the bounded stage from its checkpoint.
        what = "without control bounds" if stage == "unbounded" else "with the bounds as a penalty"
        say(f"[{name}] saturated plant: a first solve {what} (the saturated solve starts there)")
        t1 = time.perf_counter()
        if stage == "unbounded":
            first = built.problem.replace(control_lower=None, control_upper=None, control_bound_method="penalty")
        else:  # its status (BOUNDS_NOT_MET included) is reported in result.json; its law is the start
            first = built.problem.replace(control_bound_method="penalty")
        presolve = solve(first, init.law, progress=progress, **built.solve_kwargs)
        runtime["presolve"] = time.perf_counter() - t1
        start_law = presolve.law
        say(f"[{name}] first stage: {presolve.iterations} iterations, eta {presolve.eta_history[-1]:.6g} "
            f"({presolve.result.name.lower()}) in {runtime['presolve']:.1f} s")
    solve_kwargs = built.solve_kwargs
    if presolve is not None and presolve.spline_basis is not None and getattr(solver, "spline_basis", None) == "auto":
        # the first stage's law lies in its own basis: the second keeps that basis (an exact start)

        solve_kwargs = dict(solve_kwargs, solver=dataclasses.replace(solver, spline_basis=presolve.spline_basis))
    t1 = time.perf_counter()
    solution = solve(built.problem, start_law, progress=progress, checkpoint=ckpt_arg,
                     checkpoint_every=max(checkpoint_every, 1), resume=ckpt if resume else None,
                     **solve_kwargs)
    runtime["solve"] = time.perf_counter() - t1
    if solution.density_check is not None:
        say(f"[{name}] {density_check_text(solution.density_check)}")
    t2 = time.perf_counter()
    x_init = np.asarray(config.task.x_init)
    final = Trajectories.of(built.problem, solution.law, x_init)
    start = Trajectories.of(built.problem, init.law, x_init)
    runtime["rollouts"] = time.perf_counter() - t2
    run = RunResult(config, built, init, solution, final, start, runtime, resumed=bool(resume), presolve=presolve)
    if out is not None:
        run = write_run(run, out, figures=figures, gif=gif, log=say, reporter=reporter, helper=helper)
    return run


def write_run(run: RunResult, out: str | Path, *, figures: bool = True, gif: bool = True,
              log: Callable[[str], None] | None = None, reporter=None, helper=None) -> RunResult:
    """Write ``law.npz``, (optionally) the figures, and last ``result.json`` of ``run`` into
    ``out``; returns the run with ``files`` and ``runtime_s["figures"]`` filled in. ``helper``:
    a started ``minattention.app.figures.helper.FigureHelper`` that draws some of the figures."""


    out = Path(out)
    arrays = run.arrays()
    write_npz(out / LAW_FILE, arrays)
    # result.json is written last, after every figure: its presence marks a finished run (an
    # interrupt while drawing leaves law.npz and the checkpoint, never a result that looks complete)
    files = [LAW_FILE, RESULT_FILE]
    if figures:
        rep = reporter if reporter is not None else log_reporter(log)
        t = time.perf_counter()
        result = run.to_json()
        figure_kwargs = {"result": result, "law": arrays, "cfg": result["config"], "out_dir": out, "gif": gif,
                         **figure_inputs(arrays, run.config, run.report, run.built.system)}
        steps = figure_steps(**figure_kwargs)
        rep.line(f"[{run.name}] drawing {len(steps)} figures into {out}"
                 + (" (two processes)" if helper is not None and helper.alive and len(steps) > 1 else ""))
        with rep.steps(f"[{run.name}] figures", len(steps)) as done:
            paths = draw_steps(steps, done, helper, figure_kwargs, say=rep.line)
        runtime = {**run.runtime_s, "figures": time.perf_counter() - t}
        files += [p.name for p in paths]
        run = dataclasses.replace(run, runtime_s=runtime)
    run = dataclasses.replace(run, files=tuple(sorted(set(files))))
    write_json(out / RESULT_FILE, run.to_json())
    return run

"""Robustness of a saved law, out of sample: :func:`evaluate_run` on a run folder.

A run folder (what ``minattention solve`` / ``reproduce`` writes) holds the configuration, the
converged law (K, v) and the TV-LQR initial law (K0, v0) in ``law.npz``. :func:`evaluate_run`
judges both laws, never re-solving, under the same perturbations:

* **fresh particles**: N new draws from ρ0 (the run's initial density) with a new seed
  (default: the solve's seed + 1), optionally from ρ0 widened about its mean
  (``initial_spread``: covariance × scale², :meth:`~minattention.InitialDensity.widened`);
* **model mismatch**: the plant's named physical parameters scaled
  (``param_scales``, :func:`~minattention.systems.with_scaled_parameters`); the law is the one
  designed for the nominal model;
* **control noise**: i.i.d. Gaussian N(0, σ²) added to each component of each held control
  u_k, per particle and interval (sampled data: the disturbance is held with u_k over
  [t_k, t_{k+1}); ``control_noise_std`` σ in control units, N·m for the arm), one seeded draw
  shared by both laws.

Measured for each law (:class:`LawEvaluation`): the terminal error of every fresh particle
(the arm: hand position distance to the goal in mm; other systems: ‖φ(x_T) − φ_f‖ in the
output's units), its mean, 95th percentile and maximum; the nominal start's error (x_init on
the perturbed plant, without noise); η on the fresh cloud with the *nominal* model and no
noise (:func:`~minattention.attention_terms`: the cost the law was optimised for, out of
sample); the bound violations on the fresh cloud (:func:`~minattention.bound_violations`,
nominal model) when the problem has bounds.

:func:`write_evaluation` writes ``evaluate.json`` and the figure ``evaluate.png`` (terminal-error
histograms of both laws on the same bins; the cloud's hand paths for the arm, two state
coordinates otherwise), atomically. Shapes: N fresh particles, T intervals, n states, m controls.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

__all__ = ["LawEvaluation", "EvaluationResult", "evaluate_run", "write_evaluation", "EVALUATE_FILE",
           "EVALUATE_FIGURE"]

from .files import CONFIG_FILE, EVALUATION_FILES, FolderError, FolderLock, load_run
from ..problem import _SystemOutput
from ..systems._base import _parameter_owners
import jax
import jax.numpy as jnp
from .._checks import check_positive, check_seed
from ..cost import attention_terms, bound_violations
from ..errors import InputValueError
from ..experiments import build_experiment, config_from_saved, report_of
from ..law import AffineLaw
from .run import terminal_output_errors
from ..simulate import rollout
from ..systems import variable_names, with_scaled_parameters
from .metrics import _jsonable, variable_labels, variable_labels as _labels, versions, write_json
from .figures.base import BLUE, RED, _new_figure, _save, _title
from .._terms import PAPER_TERMS

EVALUATE_FILE, EVALUATE_FIGURE = EVALUATION_FILES
#: The draw of the control noise: key ``fold_in(PRNGKey(seed), NOISE_STREAM)`` (the particles use
#: ``PRNGKey(seed)`` itself, as the solve's draw does).
NOISE_STREAM = 1


@dataclass(frozen=True)
class LawEvaluation:
    """One law under the evaluation's perturbations.

    Attributes:
        label: ``"converged"`` or ``"initial_law"`` (the TV-LQR law).
        errors: [N] terminal error of each fresh particle (mm for the arm's hand position;
            ‖φ(x_T) − φ_f‖ in the output's units otherwise), on the perturbed plant with noise.
        nominal_error: the same error of the path from x_init (perturbed plant, no noise).
        velocity_errors: [N] the error of the report's second part (the arm's hand velocity, m/s);
            None for a report of one part.
        nominal_velocity_error: the nominal path's error of that part.
        eta: the terms of η on the fresh cloud, nominal model, no noise
            (:meth:`~minattention.AttentionTerms.as_dict`).
        bounds: :func:`~minattention.bound_violations` on the fresh cloud (nominal model), or None
            for a problem without bounds.
        nominal_states: [T+1, n] the path from x_init; cloud_states: [N, T+1, n] the fresh cloud.
        nominal_outputs, cloud_outputs: φ of those paths [T+1, p], [N, T+1, p] (the perturbed
            plant's output map) where the report draws output paths; else None.
    """

    label: str
    errors: np.ndarray
    nominal_error: float
    velocity_errors: np.ndarray | None
    nominal_velocity_error: float | None
    eta: dict[str, float]
    bounds: dict[str, Any] | None
    nominal_states: np.ndarray = field(repr=False)
    cloud_states: np.ndarray = field(repr=False)
    nominal_outputs: np.ndarray | None = field(default=None, repr=False)
    cloud_outputs: np.ndarray | None = field(default=None, repr=False)

    @property
    def mean(self) -> float:
        return float(np.mean(self.errors))

    @property
    def p95(self) -> float:
        return float(np.percentile(self.errors, 95))

    @property
    def max(self) -> float:
        return float(np.max(self.errors))

    def within(self, threshold: float) -> float:
        """Fraction of the fresh particles whose error is <= ``threshold``."""
        return float(np.mean(self.errors <= threshold))

    def summary(self, threshold: float) -> dict[str, Any]:
        """The JSON-ready numbers of this law (no arrays)."""
        e = self.errors
        out: dict[str, Any] = {
            "terminal_error": {"nominal": self.nominal_error, "mean": self.mean, "median": float(np.median(e)),
                               "p95": self.p95, "max": self.max, "threshold": threshold,
                               "within_threshold_fraction": self.within(threshold)},
            "eta": dict(self.eta),
            "bound_violations": self.bounds,
        }
        if self.velocity_errors is not None:
            v = self.velocity_errors
            out["terminal_velocity_error_mps"] = {
                "nominal": self.nominal_velocity_error, "mean": float(np.mean(v)),
                "p95": float(np.percentile(v, 95)), "max": float(np.max(v))}
        return out


@dataclass(frozen=True)
class EvaluationResult:
    """What :func:`evaluate_run` measured (module docstring).

    Attributes:
        run_dir: the run folder evaluated. experiment: the run's name. system: its system label.
        report: the run's :class:`~minattention.experiments.Report` (units, threshold, figure).
        error_unit: ``"mm"`` or ``"output units"``; control_unit: ``"N·m"`` or ``"control units"``
            (the report's).
        threshold: the error below which a particle counts as reaching the goal (the report's:
            5 mm for the arm, 0.01 output units otherwise; error units).
        particles, seed: N and the seed of the fresh draw; solve_particles, solve_seed: the solve's.
        param_scales: {name: scale} of the plant; parameters: {name: [nominal, perturbed]} values.
        control_noise_std: σ of the per-step control noise (control units); initial_spread: the
            scale of ρ0's spread about its mean.
        converged, initial: the :class:`LawEvaluation` of the converged and the TV-LQR law.
        ts: the time grid [T+1] (s); x_init [n]; goal: φ_f [p].
        plot: what the figure needs: the output axes' labels ``output_labels`` (a report drawing output paths), or the
            state names and the two plotted coordinates of another system.
        runtime_s: seconds (``load``, ``rollouts``, ``eta``).
    """

    run_dir: Path
    experiment: str
    system: str
    report: Any
    error_unit: str
    control_unit: str
    threshold: float
    particles: int
    seed: int
    solve_particles: int
    solve_seed: int
    param_scales: dict[str, float]
    parameters: dict[str, list]
    control_noise_std: float
    initial_spread: float
    converged: LawEvaluation
    initial: LawEvaluation
    ts: np.ndarray = field(repr=False)
    x_init: np.ndarray = field(repr=False)
    goal: np.ndarray = field(repr=False)
    plot: dict[str, Any] = field(repr=False, default_factory=dict)
    runtime_s: dict[str, float] = field(default_factory=dict)

    @property
    def laws(self) -> tuple[LawEvaluation, LawEvaluation]:
        return self.converged, self.initial

    @property
    def perturbed(self) -> bool:
        return bool(self.param_scales) or self.control_noise_std > 0 or self.initial_spread != 1.0

    def perturbation_text(self) -> str:
        """One line naming every perturbation (``"none"`` when there is none)."""
        parts = [f"{k} ×{v:g}" for k, v in self.param_scales.items()]
        if self.control_noise_std > 0:
            dt = float(np.mean(np.diff(self.ts)))
            parts.append(f"control noise σ = {self.control_noise_std:g} {self.control_unit} per {1e3 * dt:.3g} ms step")
        if self.initial_spread != 1.0:
            parts.append(f"ρ0 spread ×{self.initial_spread:g}")
        return ", ".join(parts) if parts else "none"

    def to_json(self) -> dict[str, Any]:
        """The content of ``evaluate.json``, JSON-ready."""

        return _jsonable({
            "run": str(self.run_dir),
            "experiment": self.experiment,
            "system": self.system,
            "evaluation": {
                "particles": self.particles, "seed": self.seed,
                "solve_particles": self.solve_particles, "solve_seed": self.solve_seed,
                "fresh_particles": self.seed != self.solve_seed,
                "param_scales": dict(self.param_scales), "parameters": dict(self.parameters),
                "control_noise_std": self.control_noise_std, "control_unit": self.control_unit,
                "initial_spread": self.initial_spread, "perturbation": self.perturbation_text(),
            },
            "terminal_error_unit": self.error_unit,
            "laws": {law.label: law.summary(self.threshold) for law in self.laws},
            "notes": {
                "particles": "drawn from rho0 (widened about its mean by initial_spread) with jax.random.PRNGKey(seed), "
                             "as the solve draws its own",
                "control_noise": f"i.i.d. N(0, std^2) per control component, particle and interval, held with u_k; "
                                 f"key fold_in(PRNGKey(seed), {NOISE_STREAM}); the same draw for both laws",
                "terminal_error": "perturbed plant (its own output map) with the noise; 'nominal': the path from "
                                  "x_init on the perturbed plant without noise",
                "eta": "attention_terms on the fresh particles with the nominal model and no noise",
                "bound_violations": "bound_violations on the fresh particles with the nominal model (null: no bounds)",
            },
            "runtime_s": dict(self.runtime_s),
            "versions": versions(),
        })

    def table(self) -> str:
        """Both laws side by side (the CLI's summary)."""
        u = self.error_unit
        fresh = "fresh" if self.seed != self.solve_seed else "the solve's"
        lines = [
            f"{self.experiment}: {self.particles} {fresh} particles from ρ0 (seed {self.seed}; the solve drew "
            f"{self.solve_particles} with seed {self.solve_seed})",
            f"  perturbation: {self.perturbation_text()}",
        ]
        rows: list[tuple[str, str, str]] = []
        fmt = self.report.error_format.format
        c, i = self.converged, self.initial
        rows += [
            (f"terminal error mean ({u})", fmt(c.mean), fmt(i.mean)),
            (f"terminal error p95 ({u})", fmt(c.p95), fmt(i.p95)),
            (f"terminal error max ({u})", fmt(c.max), fmt(i.max)),
            (f"nominal start error ({u})", fmt(c.nominal_error), fmt(i.nominal_error)),
            (f"within {self.threshold:g} {u}", f"{100 * c.within(self.threshold):.1f} %",
             f"{100 * i.within(self.threshold):.1f} %"),
            ("eta (nominal model)", f"{c.eta['total']:.5g}", f"{i.eta['total']:.5g}"),
        ]

        for key in c.eta:  # every term of η (a zero term beyond the paper's three left out)
            if key == "total" or (key not in PAPER_TERMS and not (c.eta[key] or i.eta.get(key, 0.0))):
                continue
            rows.append((f"  {_EVAL_TERMS.get(key, key)}", f"{c.eta[key]:.5g}", f"{i.eta.get(key, float('nan')):.5g}"))
        if c.bounds is not None:
            rows += [(_named("control violation max", self.plot.get("control_labels")),
                      _vec(c.bounds["control_max"]), _vec(i.bounds["control_max"])),
                     (_named("state violation max", self.plot.get("state_labels")),
                      _vec(c.bounds["state_max"]), _vec(i.bounds["state_max"])),
                     ("violating (particle, time) pairs",
                      f"{100 * max(c.bounds['control_fraction'], c.bounds['state_fraction']):.2f} %",
                      f"{100 * max(i.bounds['control_fraction'], i.bounds['state_fraction']):.2f} %")]
        w0 = max(len(r[0]) for r in rows)
        w1 = max(max(len(r[1]) for r in rows), len("converged"))
        lines.append(f"  {'':<{w0}}  {'converged':>{w1}}  {'TV-LQR (initial)':>16}")
        lines += [f"  {a:<{w0}}  {b:>{w1}}  {c_:>16}" for a, b, c_ in rows]
        return "\n".join(lines)


#: AttentionTerms key -> its row in :meth:`EvaluationResult.table`.
_EVAL_TERMS = {"terminal": "terminal", "state_attention": "state attention", "time_attention": "time attention",
               "bounds": "bound penalty", "effort": "effort"}


def _named(row: str, labels) -> str:
    """A table row's label with the components it lists: ``"row (θ (rad), θ̇ (rad/s))"``."""
    return f"{row} ({', '.join(labels)})" if labels else row


def _vec(values) -> str:
    return "[" + ", ".join(f"{float(x):.3g}" for x in np.atleast_1d(values)) + "]"


def _output_for(output, nominal, plant):
    """The output map of ``plant`` matching the problem's ``output`` of the ``nominal`` system:
    a system's own method is re-bound to the plant (a longer link moves the real hand)."""

    if plant is nominal:
        return output
    if isinstance(output, _SystemOutput):
        return _SystemOutput(plant, output.name)
    if getattr(output, "__self__", None) is nominal:
        return getattr(plant, output.__name__)
    return output


def _parameter_values(system, plant, names) -> dict[str, list]:
    """{name: [nominal value, perturbed value]} of the scaled parameters."""

    before, after = _parameter_owners(system), _parameter_owners(plant)
    return {k: [np.asarray(getattr(before[k][1], k)).tolist(), np.asarray(getattr(after[k][1], k)).tolist()]
            for k in names}


def evaluate_run(
    run_dir: str | Path,
    *,
    particles: int = 10000,
    seed: int | None = None,
    param_scales: Mapping[str, float] | None = None,
    control_noise_std: float = 0.0,
    initial_spread: float = 1.0,
) -> EvaluationResult:
    """Evaluate the converged and the TV-LQR law of a saved run out of sample (module docstring).

    Args:
        run_dir: a finished run folder (``result.json``, ``law.npz``, ``config.json``).
        particles: N >= 1 fresh particles.
        seed: seed of the fresh draw (and of the noise), 0 <= seed < 2⁶³; default the solve's
            seed + 1 (the solve's seed − 1 if that is 2⁶³ − 1), stated in the result.
        param_scales: {parameter: scale} of the plant (names of
            :func:`~minattention.systems.scalable_parameters`, scales finite and > 0).
        control_noise_std: σ >= 0 of the per-step control noise (control units; 0: none).
        initial_spread: scale > 0 of ρ0's spread about its mean (1: ρ0 as solved).

    Raises:
        FolderError: a missing, unreadable or inconsistent run folder (one line naming the file).
        InputValueError: a bad option (an unknown parameter lists the accepted names).
        ConfigError: a ``config.json`` that is no longer a valid configuration.
    """


    t0 = time.perf_counter()
    particles = check_positive(particles, "particles", integer=True)
    if seed is not None:
        seed = check_seed(seed, "seed")
    control_noise_std = check_positive(control_noise_std, "control_noise_std (torque noise)", minimum=0.0)
    initial_spread = check_positive(initial_spread, "initial_spread")
    scales = dict(param_scales or {})

    folder = Path(run_dir)
    if not folder.is_dir():
        raise FolderError(f"run folder {str(folder)!r} is not a folder (give the folder a solve or reproduce wrote)")
    result, arrays, cfg_dict = load_run(folder)
    cfg = config_from_saved(cfg_dict, str(folder / CONFIG_FILE))
    built = build_experiment(cfg)
    problem, system = built.problem, built.system
    t = np.asarray(arrays["t"], float)
    if t.shape != np.shape(built.ts) or not np.allclose(t, built.ts, rtol=0, atol=1e-12):
        raise FolderError(f"{str(folder / 'law.npz')!r} has a time grid of {t.shape[0]} points that does not match "
                          f"the configuration's [task] ({np.shape(built.ts)[0]} points); the files are of different runs")
    laws = {}
    for label, (kk, vk) in (("converged", ("K", "v")), ("initial_law", ("K0", "v0"))):
        K, v = np.asarray(arrays[kk], float), np.asarray(arrays[vk], float)
        want = (t.shape[0], problem.control_dim, problem.state_dim)
        if K.shape != want or v.shape != want[:2]:
            raise FolderError(f"{str(folder / 'law.npz')!r}: {kk} has shape {K.shape} and {vk} {v.shape}, expected "
                              f"{want} and {want[:2]} for this configuration's system")
        laws[label] = AffineLaw(t, K, v)
    plant = with_scaled_parameters(system, scales) if scales else system
    solve_seed = int(problem.seed)
    if seed is None:
        seed = solve_seed + 1 if solve_seed + 1 < 2**63 else solve_seed - 1
    density = problem.initial_density
    if initial_spread != 1.0:
        widen = getattr(density, "widened", None)
        if widen is None:
            raise InputValueError(f"initial_spread: the run's initial density {type(density).__name__} cannot be widened "
                                  "(it has no widened(scale) method)")
        density = widen(initial_spread)
    t1 = time.perf_counter()

    # the fresh cloud: drawn as the solve draws its own (AttentionProblem), with this seed
    key = jax.random.PRNGKey(seed)
    fresh = jnp.asarray(density.sample(key, particles), jnp.float64)
    x_init = np.asarray(cfg.task.x_init, float)
    starts = jnp.concatenate([jnp.asarray(x_init)[None], fresh], axis=0)
    T, m = t.shape[0] - 1, problem.control_dim
    noise = None
    if control_noise_std > 0:
        w = control_noise_std * jax.random.normal(jax.random.fold_in(key, NOISE_STREAM), (particles, T, m), jnp.float64)
        noise = jnp.concatenate([jnp.zeros((1, T, m)), w], axis=0)  # the nominal start: no noise
    output = _output_for(problem.output, system, plant)
    report = report_of(cfg)
    scale = report.error_scale
    parts = report.parts
    outputs_of = jax.jit(jax.vmap(jax.vmap(output))) if report.equal_aspect else None
    evaluated, times = {}, {"rollouts": 0.0, "eta": 0.0}
    bounded = problem.has_bounds
    for label, law in laws.items():
        ta = time.perf_counter()
        res = rollout(plant, law, starts, substeps=problem.substeps, control_noise=noise,
                      control_limits=problem.control_limits)
        states = np.asarray(res.states)
        err = terminal_output_errors(problem, cfg, states[0, -1], states[1:, -1], output=output)
        tb = time.perf_counter()
        eta = attention_terms(problem, law, fresh).as_dict()
        bounds = bound_violations(problem, law, fresh) if bounded else None
        times["rollouts"] += tb - ta
        times["eta"] += time.perf_counter() - tb
        second = parts[1].name if len(parts) > 1 else None
        outputs = None if outputs_of is None else np.asarray(outputs_of(jnp.asarray(states)))
        evaluated[label] = LawEvaluation(
            label=label,
            errors=scale * err[f"cloud_{parts[0].name}"],
            nominal_error=scale * err[parts[0].name],
            velocity_errors=None if second is None else err[f"cloud_{second}"],
            nominal_velocity_error=None if second is None else err[second],
            eta=eta, bounds=bounds, nominal_states=states[0], cloud_states=states[1:],
            nominal_outputs=None if outputs is None else outputs[0],
            cloud_outputs=None if outputs is None else outputs[1:],
        )
    if report.equal_aspect:
        plot = {"output_labels": list(report.output_labels)}
    else:

        info = result.get("system") or {}
        n = problem.state_dim
        names = variable_labels(result, "state", n)  # "name (unit)", else x1..xn
        plot = {"state_names": list(names), "plot_coordinates": list(info.get("plot_coordinates") or (0, min(1, n - 1)))}

    named = {"system": variable_names(system)}  # the table's per-component rows: "name (unit)"
    plot.update(control_labels=_labels(named, "control", problem.control_dim),
                state_labels=_labels(named, "state", problem.state_dim))
    return EvaluationResult(
        run_dir=folder, experiment=cfg.name, system=cfg.system.label, report=report,
        error_unit=report.error_unit, control_unit=report.control_unit, threshold=report.threshold,
        particles=particles, seed=seed, solve_particles=int(problem.num_particles), solve_seed=solve_seed,
        param_scales=scales, parameters=_parameter_values(system, plant, list(scales)) if scales else {},
        control_noise_std=control_noise_std, initial_spread=initial_spread,
        converged=evaluated["converged"], initial=evaluated["initial_law"],
        ts=t, x_init=x_init, goal=np.asarray(cfg.task.goal, float), plot=plot,
        runtime_s={"load": t1 - t0, **times},
    )


# ------------------------------------------------------------------------------------- figure
def _bins(values: np.ndarray, count: int = 40) -> tuple[np.ndarray, bool]:
    """Common bin edges for every law's errors; logarithmic when they span > 2 decades."""
    lo, hi = float(np.min(values)), float(np.max(values))
    if lo > 0 and hi / lo > 100:
        return np.geomspace(lo, hi, count + 1), True
    if hi <= 0:
        hi = 1.0
    return np.linspace(0.0, hi * 1.0001, count + 1), False


def draw_evaluation(ev: EvaluationResult, out_dir: str | Path) -> Path:
    """``evaluate.png``: (a) the terminal-error histograms of both laws on common bins, (b, c) the
    fresh cloud's paths under each law (the arm: hand paths in the plane; others: the two plotted
    state coordinates), at most 200 particles drawn. Returns the path."""

    fig = _new_figure(15.0, 4.9)
    ax, bx, cx = fig.subplots(1, 3)
    allerr = np.concatenate([ev.converged.errors, ev.initial.errors])
    edges, log = _bins(allerr)
    u = ev.error_unit
    for law, colour, name in ((ev.initial, RED, "TV-LQR (initial)"), (ev.converged, BLUE, "converged")):
        ax.hist(law.errors, bins=edges, histtype="stepfilled", color=colour, alpha=0.18)
        ax.hist(law.errors, bins=edges, histtype="step", color=colour, lw=1.6,
                label=f"{name}: mean {law.mean:.3g}, p95 {law.p95:.3g}, max {law.max:.3g} {u}")
        ax.axvline(law.mean, color=colour, ls="--", lw=1.2)
    ax.axvline(ev.threshold, color="k", ls=":", lw=1.0, label=f"threshold {ev.threshold:g} {u}")
    if log:
        ax.set_xscale("log")
    what = ev.report.error_label
    ax.set_xlabel(f"{what} ({u}){'; log scale, log-spaced bins' if log else ''}")
    ax.set_ylabel(f"particles (of {ev.particles}) per bin")
    ax.set_title("(a) terminal error, same bins for both laws (dashed: means)", fontsize=10)
    ax.legend(fontsize=7, loc="best")
    ax.grid(alpha=0.3)

    show = min(ev.particles, 200)
    extent = []  # every drawn point: both path panels get the same limits
    for axis, law, colour, name, tag in ((bx, ev.initial, RED, "TV-LQR (initial) law", "b"),
                                         (cx, ev.converged, BLUE, "converged law", "c")):
        cloud, nominal = law.cloud_states[:show], law.nominal_states
        if ev.report.equal_aspect:  # the first two output components, to scale (the arm's hand)
            what_path = ev.report.path_name
            hand, hand_nom = law.cloud_outputs[:show, :, :2], law.nominal_outputs[:, :2]
            for k in range(show):
                axis.plot(hand[k, :, 0], hand[k, :, 1], "-", color=colour, lw=0.5, alpha=0.25)
            axis.plot(hand_nom[:, 0], hand_nom[:, 1], "-", color="k", lw=1.6, label="path from x_init (no noise)")
            axis.plot(hand_nom[0, 0], hand_nom[0, 1], "o", mfc="none", mec="k", ms=10, mew=1.6, label=f"initial {what_path} position")
            axis.plot(ev.goal[0], ev.goal[1], "s", mfc="none", mec="k", ms=10, mew=1.6, label=f"goal {what_path} position")
            extent += [hand.reshape(-1, 2), hand_nom, ev.goal[None, :2]]
            axis.set_xlabel(ev.plot["output_labels"][0])
            axis.set_ylabel(ev.plot["output_labels"][1])
            axis.set_aspect("equal", adjustable="box")
            title = f"({tag}) {what_path} paths, {name}"
        else:
            i, j = ev.plot["plot_coordinates"]
            names = ev.plot["state_names"]
            for k in range(show):
                axis.plot(cloud[k, :, i], cloud[k, :, j], "-", color=colour, lw=0.5, alpha=0.25)
            axis.plot(nominal[:, i], nominal[:, j], "-", color="k", lw=1.6, label="path from x_init (no noise)")
            axis.plot(ev.x_init[i], ev.x_init[j], "o", mfc="none", mec="k", ms=10, mew=1.6, label="x_init")
            if ev.goal.shape[0] == nominal.shape[1]:
                axis.plot(ev.goal[i], ev.goal[j], "s", mfc="none", mec="k", ms=10, mew=1.6, label="goal")
            extent += [cloud[..., [i, j]].reshape(-1, 2), nominal[:, [i, j]]]
            axis.set_xlabel(names[i])
            axis.set_ylabel(names[j])
            title = f"({tag}) paths in ({names[i]}, {names[j]}), {name}"
        axis.set_title(f"{title}\n{show} of {ev.particles} fresh particles", fontsize=10)
        axis.grid(alpha=0.3)
        axis.legend(fontsize=7, loc="best")
    pts = np.concatenate(extent)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    pad = 0.05 * np.maximum(hi - lo, 1e-9)
    if ev.report.equal_aspect:  # one square box around both panels' points
        centre, half = (lo + hi) / 2, float(np.max(hi - lo)) / 2 + float(np.max(pad))
        lo, hi, pad = centre - half, centre + half, np.zeros(2)
    for axis in (bx, cx):
        axis.set_xlim(lo[0] - pad[0], hi[0] + pad[0])
        axis.set_ylim(lo[1] - pad[1], hi[1] + pad[1])
    fresh = "fresh " if ev.seed != ev.solve_seed else "the solve's "
    fig.suptitle(f"{_title({'experiment': ev.experiment})}: {ev.particles} {fresh}particles (seed {ev.seed}); "
                 f"perturbation: {ev.perturbation_text()}", fontsize=11)
    return _save(fig, Path(out_dir), Path(EVALUATE_FIGURE).stem, formats=("png",))[0]


def write_evaluation(ev: EvaluationResult, out: str | Path | None = None, *, figure: bool = True) -> list[Path]:
    """Write ``evaluate.json`` (and ``evaluate.png``) into ``out`` (default the run folder), each
    atomically, holding the folder's lock (:class:`~minattention.app.files.FolderLock`) while
    writing. Returns the paths written."""

    out = Path(ev.run_dir if out is None else out)
    paths = []
    with FolderLock(out, command="evaluate"):
        if figure:
            paths.append(draw_evaluation(ev, out))
        write_json(out / EVALUATE_FILE, ev.to_json())
        paths.insert(0, out / EVALUATE_FILE)
    return paths

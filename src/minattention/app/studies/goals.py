"""Sweeps: many random goals (:func:`run_sweep`), one physical parameter over a range
(:func:`run_parameter_sweep`), and the attention–accuracy trade-off of one configured problem
over the attention weight (:func:`run_attention_sweep`, implemented in
:mod:`minattention.app.studies.attention`; its docstring defines the weight s and the warm-start order).

**Goal sweep** (robustness): many random goals of any configuration, how many converge.
``run_sweep(..., config=CFG)`` draws its cases with
:func:`~minattention.experiments.goal_cases` (its x_init, goals uniform in its ``[study]``
region or from its system's ``sample_goals`` hook; the paper's arm without ``[study]``: start and
goal pairs in its reachable annulus); without a configuration, Experiment 1's.

**Parameter sweep**: ``run_parameter_sweep(name, values, ..., config=CFG)`` solves the
configuration once per value, with its system's physical parameter ``name`` set to the value
(:func:`~minattention.experiments.parameter_cases`).

Every other setting is the configuration's, with fewer particles and an iteration cap so the
sweep runs in minutes. What a row holds and how the table and figure show it come from the
configuration's :class:`~minattention.experiments.GoalStudy` (its
:class:`~minattention.experiments.Report`: units, scale, threshold). Writes ``sweep.json``
(every case and a summary), ``sweep.md`` (a markdown table) and ``sweep.png``/``sweep.pdf``
(the cases in the output plane coloured by the terminal error, and the errors per case; a
parameter sweep: the errors and η against the parameter).
"""

from __future__ import annotations

import math
import sys
import time
import warnings
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..._progress import eta_text
from ...errors import InputValueError
from ...experiments._studies import draw_cases  # noqa: F401  (moved; the name stays importable here)
from .attention import (
    ATTENTION_SWEEP_CSV,
    ATTENTION_SWEEP_FILE,
    ATTENTION_SWEEP_LAWS,
    ATTENTION_SWEEP_TABLE,
    ATTENTION_WEIGHTS_FORM,
    WARM_STARTS,
    AttentionPoint,
    AttentionSweep,
    parse_attention_weights,
    run_attention_sweep,
    scaled_attention_problem,
)
from ..files import write_json
from ..metrics import versions
from ...experiments import (experiment_config, goal_cases as cases_of, goal_study, parameter_cases,
                            with_overrides, with_parameter_values)
import dataclasses
from ..run import run_experiment
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import LogNorm
from matplotlib.figure import Figure
from ..figures.base import _save
from .backends import BACKENDS, resolve_backend, run_cases_batch, run_cases_sequential
from ..._checks import check_choice
from .ray_backend import run_cases_ray

__all__ = ["goal_cases", "run_case", "case_config", "case_result", "run_sweep", "run_parameter_sweep",
           "parse_parameter_range", "PARAMETER_RANGE_FORM", "SWEEP_FILE", "SWEEP_TABLE",
           "run_attention_sweep", "parse_attention_weights", "scaled_attention_problem", "AttentionSweep",
           "AttentionPoint", "ATTENTION_WEIGHTS_FORM", "WARM_STARTS", "ATTENTION_SWEEP_FILE", "ATTENTION_SWEEP_CSV",
           "ATTENTION_SWEEP_TABLE", "ATTENTION_SWEEP_LAWS"]

SWEEP_FILE = "sweep.json"
SWEEP_TABLE = "sweep.md"
#: The accepted form of a parameter range, as every error message states it.
PARAMETER_RANGE_FORM = ("NAME=LO:HI:N (N values evenly spaced from LO to HI, both included, absolute values in the "
                        "system's units; LO <= HI, N an integer >= 1; e.g. mass=0.8:1.2:3)")


def goal_cases(cfg, num: int, seed: int) -> list[dict[str, Any]]:
    """The cases of a goal sweep of ``cfg``: :func:`minattention.experiments.goal_cases`."""

    return cases_of(cfg, num, seed)


def _study(cfg):

    return goal_study(cfg)


# ------------------------------------------------------------------------------------ one case
def case_config(case: dict, base, particles: int, max_iterations: int, method: str):
    """``base`` with the case's overrides (start, goal, ...), parameters, particles, cap and method."""


    overrides = {k: v for k, v in case.items() if k not in ("case", "parameters")}
    cfg = with_parameter_values(base, case.get("parameters") or {})
    cfg = with_overrides(cfg, f"sweep case {case['case']}", **overrides, particles=particles,
                         max_iterations=max_iterations, method=method)
    return dataclasses.replace(cfg, name=f"sweep{case['case']:03d}")


def run_case(case: dict, base_config, particles: int, max_iterations: int, method: str) -> dict[str, Any]:
    """Solve one case of any configuration end to end (``run_experiment``, nothing written) and
    return its row (:func:`case_result`): the case function every backend receives."""

    cfg = case_config(case, base_config, particles, max_iterations, method)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        run = run_experiment(cfg, None, figures=False)
    return case_result(case, run, [str(w.message) for w in caught])


def case_result(case: dict, run, caught: list[str]) -> dict[str, Any]:
    """The sweep's row of one case from its :class:`~minattention.app.run.RunResult`: status,
    iterations, η, and the nominal terminal errors of the configuration's
    :class:`~minattention.experiments.GoalStudy` (of the solved law and of the initial law; the
    headline error also over the particles, and against the report's threshold)."""
    study = _study(run.config)
    report = study.report
    out = dict(case)
    out["initial_law_s"] = run.runtime_s["initial_law"]
    out["solve_s"] = run.runtime_s["solve"]
    if report.joint_checks:
        out["extra_turn"] = bool(run.initial.extra_turn)
    out["warnings"] = caught
    sol = run.solution
    err, err0 = run.terminal_errors("final"), run.terminal_errors("start")
    eta = np.asarray(sol.eta_history)
    out.update(
        converged=bool(sol.converged), result=sol.result.name.lower(), status=f"{sol.result.message} ({sol.detail})",
        iterations=int(sol.iterations), eta_initial=float(eta[0]), eta_final=float(eta[-1]),
        cost_fell_every_iteration=bool(np.all(np.diff(eta) < 0)) if eta.size > 1 else None,
    )
    head = study.headline
    for e in study.errors:
        out[e.key] = e.scale * err[e.part]
    out[f"particle_mean_{head.key}"] = head.scale * float(err[f"cloud_{head.part}"].mean())
    for e in study.errors:
        out[f"initial_law_{e.key}"] = e.scale * err0[e.part]
    out["within_threshold"] = bool(out[head.key] <= report.threshold)
    return out


# ------------------------------------------------------------------------------------- summary
def _claim(cases: list[dict]) -> dict[str, Any]:
    """The all_converged claim, from every case's status (a case that raised did not converge)."""
    return {"holds": all(c.get("converged", False) for c in cases), "solves": len(cases),
            "not_converged": [{"case": c["case"], "result": "error" if "error" in c else c["result"]}
                              for c in cases if not c.get("converged", False)]}


def _default_config():

    return experiment_config(1)


def _summary(cases: list[dict], settings: dict, study=None) -> dict[str, Any]:
    """Counts, the headline error's median and max (all cases, converged ones) and the claim;
    ``study``: the configuration's :class:`~minattention.experiments.GoalStudy` (None: Experiment 1's,
    the default configuration of a sweep)."""
    study = _study(_default_config()) if study is None else study
    key = study.headline.key
    ok = [c for c in cases if "error" not in c]
    conv = [c for c in ok if c["converged"]]
    err = np.array([c[key] for c in ok])
    err_conv = np.array([c[key] for c in conv])
    stat = lambda a, f: float(f(a)) if a.size else None
    out = {
        "cases": len(cases), "failed_with_error": len(cases) - len(ok),
        "converged": len(conv), "not_converged": len(ok) - len(conv),
        "within_threshold": int(sum(c["within_threshold"] for c in ok)), study.threshold_key: study.report.threshold,
        f"{key}_median": stat(err, np.median), f"{key}_max": stat(err, np.max),
        f"{key}_median_converged": stat(err_conv, np.median), f"{key}_max_converged": stat(err_conv, np.max),
    }
    if study.report.joint_checks:
        out["extra_turns"] = int(sum(c.get("extra_turn", False) for c in ok))
    out["all_converged"] = _claim(cases)
    if study.group is not None:
        g = study.group
        out[f"by_{g}"] = {
            v: {"cases": sum(c.get(g) == v for c in cases),
                "converged": sum(c.get(g) == v and c.get("converged", False) for c in cases)}
            for v in study.group_values
        }
    return {**out, **settings}


def not_converged_line(summary: dict[str, Any]) -> str | None:
    """One line naming the cases of a goal sweep that did not converge (None if all did):
    ``2 of 20 cases did not converge: case 3 (max_iterations), case 7 (error)``."""
    claim = summary["all_converged"]
    if claim["holds"]:
        return None
    names = ", ".join(f"case {d['case']} ({d['result']})" for d in claim["not_converged"])
    return f"{len(claim['not_converged'])} of {claim['solves']} cases did not converge: {names}"


# ------------------------------------------------------------------------------------ markdown
def _fmt(fmt: str, x) -> str:
    return "n/a" if x is None else fmt.format(x)


def _unit(study) -> str:
    return study.report.error_unit


def _goal_text(case: dict, study) -> str:
    goal = case["goal"] if study.goal_shown is None else case["goal"][:study.goal_shown]
    return ", ".join(f"{v:+.3f}" for v in goal)


def _what(s: dict, study) -> str:
    """What the sweep's cases are, for its title."""
    if "parameter" in s:
        p = s["parameter"]
        return f"values of {p['name']} from {p['lower']:g} to {p['upper']:g} of {s.get('config', study.config.name)}"
    region = s.get("goal_region")
    if region is None:
        return study.title
    where = (f"in [{', '.join(f'{v:g}' for v in region['lower'])}] .. [{', '.join(f'{v:g}' for v in region['upper'])}]"
             if "lower" in region else f"from {region['sampler']}")
    return f"goals of {s.get('config', study.config.name)} {where}"


def _markdown(cases: list[dict], summary: dict, study=None) -> str:
    """The table of a sweep (one implementation; units and formats from the study's report)."""
    study = _study(_default_config()) if study is None else study
    s, head = summary, study.headline
    unit = _unit(study)
    seed = f"seed {s['seed']}, " if "seed" in s else ""
    groups = ""
    if study.group is not None and f"by_{study.group}" in s:
        by = s[f"by_{study.group}"]
        groups = " (" + ", ".join(f"{v} {study.group} {by[v]['converged']}/{by[v]['cases']}" for v in study.group_values) + ")"
    lines = [
        f"# Sweep: {s['cases']} {_what(s, study)} ({seed}{s['particles']} particles, "
        f"max {s['max_iterations']} iterations, method {s['method']}, backend {s.get('backend', 'sequential')})",
        "",
        f"Converged: **{s['converged']} / {s['cases']}**{groups}; "
        f"nominal {study.error_name} within {s[study.threshold_key]:g} {unit}: {s['within_threshold']} / {s['cases']}; "
        f"median error {_fmt(head.format, s[head.key + '_median'])} {unit}, max {_fmt(head.format, s[head.key + '_max'])} "
        f"{unit}; errors raised: {s['failed_with_error']}; wall time {s['wall_time_s']:.0f} s.",
        "",
    ]
    names = [s["parameter"]["name"]] if "parameter" in s else []
    headers = (["case"] + names + [c.header for c in study.columns] + [study.goal_header, "converged", "iterations",
               "η start → final", f"{head.header} (initial law)"] + [e.header for e in study.errors[1:]]
               + [study.particle_header, "time s"])
    aligns = (["---:"] + ["---:"] * len(names) + [c.align for c in study.columns] + [":---:", ":---:", "---:", ":---:"]
              + ["---:"] * len(study.errors) + ["---:", "---:"])
    lines += ["| " + " | ".join(headers) + " |", "|" + "|".join(aligns) + "|"]
    after = len(headers) - 2 - len(names) - len(study.columns)  # the cells after the goal's
    for c in cases:
        cells = [str(c["case"])] + [f"{c['parameters'][n]:.6g}" for n in names] + [col.cell(c) for col in study.columns]
        cells.append(f"({_goal_text(c, study)})")
        head_cells = "| " + " | ".join(cells) + " |"
        if "error" in c:
            lines.append(head_cells + f" error: {c['error']} |" + " |" * (after - 1))
            continue
        row = [("yes" if c["converged"] else "no"), str(c["iterations"]), f"{c['eta_initial']:.4g} → {c['eta_final']:.4g}",
               f"{head.format.format(c[head.key])} ({head.format.format(c['initial_law_' + head.key])})"]
        row += [e.format.format(c[e.key]) for e in study.errors[1:]]
        row += [head.format.format(c["particle_mean_" + head.key]), f"{c['initial_law_s'] + c['solve_s']:.1f}"]
        lines.append(head_cells + " " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


# -------------------------------------------------------------------------------------- figure
def _figure(cases: list[dict], out_dir: Path, study, summary: dict) -> list[Path]:
    """Goal sweep: (a) each case's start φ(x_init) (circle) → goal φ_f (box) in the output plane
    (its first two coordinates; one: against the case), coloured by the terminal headline error,
    with the study's workspace; (b) the errors per case, initial law and after the solve.
    Parameter sweep: (a) those errors and (b) η against the parameter's value."""

    r, head = study.report, study.headline
    unit, name = _unit(study), study.error_name
    floor = 1e-12 * head.scale
    fig = Figure(figsize=(11.0, 4.6), layout="constrained")
    FigureCanvasAgg(fig)
    ax, bx = fig.subplots(1, 2)
    ok = [c for c in cases if "error" not in c]
    bad = [c for c in cases if "error" in c]
    edges = lambda rows: ["k" if c["converged"] else "r" for c in rows]
    if "parameter" in summary:
        pname = summary["parameter"]["name"]
        xs = [c["parameters"][pname] for c in ok]
        ax.semilogy(xs, [max(c["initial_law_" + head.key], floor) for c in ok], "o-", color="#d62728", mfc="none",
                    lw=0.8, label="initial law")
        ax.semilogy(xs, [max(c[head.key], floor) for c in ok], "-", color="#1f77b4", lw=0.8)
        ax.scatter(xs, [max(c[head.key], floor) for c in ok], marker="s", color="#1f77b4", edgecolors=edges(ok),
                   zorder=3, label="after solve (black edge: converged, red: not)")
        ax.axhline(r.threshold, color="0.5", ls="--", lw=0.8, label=f"{r.threshold:g} {unit}")
        for c in bad:
            ax.axvline(c["parameters"][pname], color="r", ls=":", lw=0.8)
        ax.set_xlabel(pname)
        ax.set_ylabel(f"nominal {name} at T ({unit})")
        ax.set_title(f"(a) terminal {name} against {pname}", fontsize=9)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
        if ok:
            bx.semilogy(xs, [c["eta_initial"] for c in ok], "o-", color="#d62728", mfc="none", lw=0.8, label="η initial law")
            bx.semilogy(xs, [c["eta_final"] for c in ok], "s-", color="#1f77b4", lw=0.8, label="η after solve")
            bx.legend(fontsize=8)
        bx.set_xlabel(pname)
        bx.set_ylabel("η")
        bx.set_title(f"(b) η against {pname}", fontsize=9)
        bx.grid(alpha=0.3, which="both")
    else:
        if study.workspace is not None:
            study.workspace(ax)
        two = bool(cases) and len(cases[0]["goal"]) >= 2
        point = lambda c, y: (y[0], y[1]) if two else (c["case"], y[0])
        for c in cases:
            start, goal = point(c, study.start_output(c)), point(c, c["goal"])
            ax.plot([start[0], goal[0]], [start[1], goal[1]], "-", color="0.8", lw=0.7, zorder=1)
            ax.plot(*start, "o", mfc="none", mec="0.4", ms=5, zorder=2)
        if ok:
            errs = np.array([max(c[head.key], floor) for c in ok])
            norm = LogNorm(vmin=errs.min(), vmax=max(errs.max(), errs.min() * 10))
            sc = ax.scatter([point(c, c["goal"])[0] for c in ok], [point(c, c["goal"])[1] for c in ok], c=errs,
                            norm=norm, cmap="viridis", marker="s", s=[60 if c["converged"] else 25 for c in ok],
                            edgecolors=edges(ok), zorder=3)
            fig.colorbar(sc, ax=ax, label=f"{name} ({unit})", pad=0.01)
        if bad:
            ax.plot([point(c, c["goal"])[0] for c in bad], [point(c, c["goal"])[1] for c in bad], "rx",
                    label="error raised")
            ax.legend(fontsize=8)
        if r.equal_aspect and two:
            ax.set_aspect("equal")
        plane = study.plane or (("output φ[0]", "output φ[1]") if two else ("case", "output φ[0]"))
        ax.set_xlabel(plane[0])
        ax.set_ylabel(plane[1])
        ax.set_title(f"(a) {study.start_label} (circle) → goal (box; black edge: converged, red: not)", fontsize=9)
        ax.grid(alpha=0.3)
        idx = np.arange(len(ok))
        g = study.group
        if ok:
            bx.semilogy(idx, [max(c["initial_law_" + head.key], floor) for c in ok], "o", color="#d62728",
                        mfc="none", label="initial law")
            bx.semilogy(idx, [max(c[head.key], floor) for c in ok], "s", color="#1f77b4", label="after solve")
            bx.axhline(r.threshold, color="0.5", ls="--", lw=0.8, label=f"{r.threshold:g} {unit}")
            bx.set_xticks(idx, [f"{c['case']}{str(c[g])[0] if g in c else ''}" if g else str(c["case"]) for c in ok],
                          fontsize=6, rotation=90)
            bx.legend(fontsize=8)
        bx.set_xlabel("case" + (" (" + ", ".join(f"{v[0]}: {v} {g}" for v in study.group_values) + ")" if g else ""))
        bx.set_ylabel(f"nominal {name} at T ({unit})")
        bx.set_title(f"(b) terminal {name} per case", fontsize=9)
        bx.grid(alpha=0.3, which="both")

    return _save(fig, out_dir, "sweep", dpi=130)  # atomic, like every figure


# ---------------------------------------------------------------------------------------- runs
def parse_parameter_range(spec: str, option: str = "--param") -> tuple[str, tuple[float, ...]]:
    """``"NAME=LO:HI:N"`` → ``(NAME, N values evenly spaced from LO to HI)``, both ends exact
    (each value rounded to 15 significant digits, so 0.8:1.2:5 gives 0.9, not 0.9000000000000001).

    Raises:
        InputValueError: one line naming the bad value and the accepted form (:data:`PARAMETER_RANGE_FORM`).
    """
    def bad(why: str):
        return InputValueError(f"{option} {spec!r}: {why}; accepted: {PARAMETER_RANGE_FORM}")

    name, sep, rng = str(spec).partition("=")
    name = name.strip()
    if not sep or not name:
        raise bad("expected NAME=LO:HI:N")
    parts = rng.split(":")
    if len(parts) != 3:
        raise bad(f"the range has three fields LO:HI:N, got {len(parts)}")

    def number(text: str, what: str) -> float:
        try:
            value = float(text.strip())
        except ValueError:
            raise bad(f"{what} = {text.strip()!r} is not a number") from None
        if not math.isfinite(value):
            raise bad(f"{what} = {text.strip()!r} is not a finite number")
        return value

    lo, hi = number(parts[0], "LO"), number(parts[1], "HI")
    try:
        count = int(parts[2].strip())
    except ValueError:
        raise bad(f"N = {parts[2].strip()!r} is not an integer") from None
    if count < 1:
        raise bad(f"N = {count} must be >= 1")
    if lo > hi:
        raise bad(f"LO = {lo:g} must be <= HI = {hi:g}")
    values = np.linspace(lo, hi, count)
    return name, tuple(float(f"{v:.15g}") for v in values)


def _progress_line(res: dict, study) -> str:
    head = study.headline
    g = study.group
    label = f"case {res['case']:3d}" + (f" ({res[g]:4s})" if g and g in res else "")
    if res.get("parameters"):
        label += " " + ", ".join(f"{k} = {v:.6g}" for k, v in res["parameters"].items())
    if "error" in res:
        return f"{label}: ERROR {res['error']}"
    return (f"{label} goal ({_goal_text(res, study)}): {'converged' if res['converged'] else 'NOT converged'} in "
            f"{res['iterations']} it, {study.error_name} {head.format.format(res[head.key])} {_unit(study)} "
            f"(initial law {head.format.format(res['initial_law_' + head.key])}), "
            f"{res['initial_law_s'] + res['solve_s']:.1f} s")


def _run_cases(base, cases: list[dict], settings: dict, out_dir: Path, *, backend: str, address, workers,
               batch_size, ray_progress) -> dict[str, Any]:
    """Solve ``cases`` of ``base`` on ``backend`` and write the sweep's files (one implementation
    for goal and parameter sweeps)."""

    study = _study(base)
    particles, max_iterations, method = settings["particles"], settings["max_iterations"], settings["method"]
    results: list[dict] = []
    start = time.perf_counter()

    def record(res: dict) -> None:
        results.append(res)
        done = sorted(results, key=lambda c: c["case"])
        print(f"[{len(done)}/{len(cases)}, {eta_text(len(done), len(cases), time.perf_counter() - start)}] "
              f"{_progress_line(res, study)}", file=sys.stderr, flush=True)
        summary = _summary(done, {**settings, "wall_time_s": time.perf_counter() - start}, study)
        write_json(out_dir / SWEEP_FILE, {"summary": summary, "cases": done, "versions": versions(),
                                          "complete": len(results) == len(cases)})

    args = (cases, base, particles, max_iterations, method, record)
    if backend == "sequential":
        rows = run_cases_sequential(*args, run_case=run_case)
    elif backend == "batch":
        rows = run_cases_batch(*args, case_config=case_config, case_result=case_result, batch_size=batch_size)
    else:

        rows = run_cases_ray(*args, run_case=run_case, address=address, workers=workers, progress=ray_progress)
    results = sorted(rows, key=lambda c: c["case"])
    summary = _summary(results, {**settings, "wall_time_s": time.perf_counter() - start}, study)
    markdown = _markdown(results, summary, study)
    (out_dir / SWEEP_TABLE).write_text(markdown)
    figure = _figure(results, out_dir, study, summary)
    files = [out_dir / SWEEP_FILE, out_dir / SWEEP_TABLE] + figure
    write_json(out_dir / SWEEP_FILE, {"summary": summary, "cases": results, "versions": versions(), "complete": True})
    return {"summary": summary, "cases": results, "markdown": markdown, "files": files}


def run_sweep(num_goals: int, out_dir: str | Path, *, seed: int = 0, particles: int = 64,
              max_iterations: int = 150, method: str = "gradient", quiet: bool = False,
              backend: str = "auto", address: str | None = None, workers: int | None = None,
              batch_size: int | None = None, ray_progress=None, config=None) -> dict[str, Any]:
    """Run the goal sweep into ``out_dir``; return ``{"summary", "cases", "markdown", "files"}``.

    ``config``: the :class:`~minattention.experiments.ExperimentConfig` whose goals are swept
    (:func:`~minattention.experiments.goal_cases`; None: Experiment 1). ``backend``:
    ``"auto"`` (default: ``"batch"`` on an accelerator, ``"sequential"`` on a
    CPU, where the batch measured slower), ``"batch"`` (every Gauss–Newton solve in one batched program,
    :func:`~minattention.solve_batch`, ``batch_size`` slots at once), ``"sequential"`` (one
    case after another: the baseline) or ``"ray"`` (long-lived Ray actors, ``workers`` of
    them, on the cluster at ``address`` or a local Ray started here; ``ray_progress`` receives
    its events). Every backend gives the same rows (iterations, status, law; η to rounding);
    each receives the case function (:func:`run_case`, or :func:`case_config` and
    :func:`case_result` for the batch).
    """

    backend = resolve_backend(check_choice(backend, "backend", BACKENDS))
    out_dir = Path(out_dir)
    base = _default_config() if config is None else config
    cases = goal_cases(base, num_goals, seed)
    settings: dict[str, Any] = dict(seed=seed, particles=particles, max_iterations=max_iterations, method=method,
                                    backend=backend)
    if config is not None:
        settings["config"] = base.name
    region = _study(base).region()
    if region is not None:
        settings["goal_region"] = region
    return _run_cases(base, cases, settings, out_dir, backend=backend, address=address, workers=workers,
                      batch_size=batch_size, ray_progress=ray_progress)


def run_parameter_sweep(name: str, values: Sequence[float], out_dir: str | Path, *, particles: int = 64,
                        max_iterations: int = 150, method: str = "gradient", quiet: bool = False,
                        backend: str = "auto", address: str | None = None, workers: int | None = None,
                        batch_size: int | None = None, ray_progress=None, config=None) -> dict[str, Any]:
    """Solve ``config`` (None: Experiment 1) once per value, with its system's physical parameter
    ``name`` set to the value (absolute, the system's units;
    :func:`~minattention.experiments.parameter_cases`); write and return it as :func:`run_sweep`
    does. The summary's ``parameter`` holds the name, range and values; the table a column of them.

    Raises:
        InputValueError: an unknown parameter (the message lists the accepted ones), or a value
            the system refuses (one line naming it), before anything is solved.
    """

    backend = resolve_backend(check_choice(backend, "backend", BACKENDS))
    values = tuple(float(v) for v in values)
    if not values:
        raise InputValueError(f"parameter sweep of {name!r}: no values given")
    base = _default_config() if config is None else config
    cases = parameter_cases(base, name, values)
    settings: dict[str, Any] = dict(particles=particles, max_iterations=max_iterations, method=method, backend=backend)
    if config is not None:
        settings["config"] = base.name
    settings["parameter"] = {"name": name, "lower": min(values), "upper": max(values),
                             "count": len(values), "values": list(values)}
    return _run_cases(base, cases, settings, Path(out_dir), backend=backend, address=address, workers=workers,
                      batch_size=batch_size, ray_progress=ray_progress)

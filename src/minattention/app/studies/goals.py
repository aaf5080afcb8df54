"""Sweeps: many random reachable goals (:func:`run_sweep`), and the attention–accuracy trade-off
of one configured problem over the attention weight (:func:`run_attention_sweep`, implemented in
:mod:`minattention._sweep_attention`; its docstring defines the weight s and the warm-start order).

**Goal sweep** (robustness): many random goals, how many converge. ``run_sweep(..., config=CFG)``
sweeps any configuration (:func:`goal_cases`: its x_init, goals uniform in its ``[study]``
region or from its system's ``sample_goals`` hook); without one, Experiment 1 as below.

Cases are drawn with ``numpy.random.default_rng(seed)``; case ``i`` uses the ``"down"`` elbow
for even ``i`` and ``"up"`` for odd ``i``:

* start hand position at distance r ~ U(0.15, 0.58) m from the shoulder (inside the reachable
  annulus 0.03 < r < 0.63 m of the default arm, away from its edges) and angle ~ U(−π, π); the
  initial state ``x_init = (q1, q2, 0, 0)`` is its inverse kinematics on the case's elbow;
* goal ``φ_f = (X, Y, 0, 0)`` drawn the same way, redrawn until it is at least 0.1 m from the
  start hand position.

Every other setting is Experiment 1's (``experiment1.toml``), with fewer particles and an
iteration cap so the sweep runs in minutes. Writes ``sweep.json`` (every case and a summary),
``sweep.md`` (a markdown table) and ``sweep.png``/``sweep.pdf`` (goals on the workspace coloured
by the terminal error, and the errors per case).
"""

from __future__ import annotations

import sys
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from ._progress import eta_text
from ._sweep_attention import (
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
from .results import POSITION_THRESHOLD_MM, versions, write_json

__all__ = ["draw_cases", "goal_cases", "run_case", "case_config", "case_result", "run_sweep", "SWEEP_FILE", "SWEEP_TABLE",
           "run_attention_sweep", "parse_attention_weights", "scaled_attention_problem", "AttentionSweep",
           "AttentionPoint", "ATTENTION_WEIGHTS_FORM", "WARM_STARTS", "ATTENTION_SWEEP_FILE", "ATTENTION_SWEEP_CSV",
           "ATTENTION_SWEEP_TABLE", "ATTENTION_SWEEP_LAWS"]

SWEEP_FILE = "sweep.json"
SWEEP_TABLE = "sweep.md"
R_RANGE = (0.15, 0.58)
MIN_HAND_TRAVEL = 0.1


def _hand_in_annulus(rng: np.random.Generator) -> np.ndarray:
    r, a = rng.uniform(*R_RANGE), rng.uniform(-np.pi, np.pi)
    return np.array([r * np.cos(a), r * np.sin(a)])


def _inverse_kinematics(hand: np.ndarray, elbow: str, L1: float, L2: float) -> np.ndarray:
    c2 = (hand @ hand - L1**2 - L2**2) / (2 * L1 * L2)
    q2 = np.arccos(np.clip(c2, -1.0, 1.0)) * (1.0 if elbow == "down" else -1.0)
    q1 = np.arctan2(hand[1], hand[0]) - np.arctan2(L2 * np.sin(q2), L1 + L2 * np.cos(q2))
    return np.array([q1, q2])


def draw_cases(num: int, seed: int, L1: float = 0.30, L2: float = 0.33) -> list[dict[str, Any]]:
    """``num`` seeded random cases ``{"case", "x_init", "goal", "elbow"}`` (module docstring)."""
    rng = np.random.default_rng(seed)
    cases = []
    for i in range(num):
        elbow = "down" if i % 2 == 0 else "up"
        start = _hand_in_annulus(rng)
        q = _inverse_kinematics(start, elbow, L1, L2)
        while True:
            goal = _hand_in_annulus(rng)
            if np.linalg.norm(goal - start) >= MIN_HAND_TRAVEL:
                break
        cases.append({
            "case": i,
            "x_init": [float(q[0]), float(q[1]), 0.0, 0.0],
            "goal": [float(goal[0]), float(goal[1]), 0.0, 0.0],
            "elbow": elbow,
        })
    return cases


def goal_cases(cfg, num: int, seed: int) -> list[dict[str, Any]]:
    """``num`` seeded cases ``{"case", "x_init", "goal"}`` of the configuration ``cfg``: its own
    ``x_init``, the goal drawn with ``numpy.random.default_rng(seed)`` uniformly in its
    ``[study]`` region, else from its system's ``sample_goals(rng, num) -> [num, p]`` hook. The
    arm without ``[study]``: today's start/goal pairs (:func:`draw_cases`, the case's elbow too).

    Raises:
        InputValueError: no region (one line naming both ways to give one), or a hook whose
            goals are not [num, p] finite numbers.
    """
    from .errors import InputValueError
    from .experiments._config import system_of

    study = cfg.study
    if study.goal_lower is None and cfg.system.is_arm:
        return draw_cases(num, seed, cfg.arm.L1, cfg.arm.L2)
    p = len(cfg.task.goal)
    rng = np.random.default_rng(seed)
    if study.goal_lower is not None:
        goals = rng.uniform(np.asarray(study.goal_lower), np.asarray(study.goal_upper), size=(num, p))
    else:
        system = system_of(cfg)
        hook = getattr(system, "sample_goals", None)
        if hook is None:
            raise InputValueError(
                f"{cfg.source}: sweep --goals needs a goal region: add a [study] table with goal_lower and goal_upper "
                f"([{p}] bounds in output space) or give {type(system).__name__} a sample_goals(rng, num) -> [num, {p}] method")
        goals = np.asarray(hook(rng, num), dtype=float)
        if goals.shape != (num, p) or not np.all(np.isfinite(goals)):
            raise InputValueError(f"{type(system).__name__}.sample_goals(rng, {num}) returned an array of shape "
                                  f"{goals.shape}; expected [{num}, {p}] finite numbers")
    x_init = [float(v) for v in cfg.task.x_init]
    return [{"case": i, "x_init": list(x_init), "goal": [float(v) for v in g]} for i, g in enumerate(goals)]


def case_config(case: dict, base, particles: int, max_iterations: int, method: str):
    """``base`` with the case's start, goal (and elbow, the arm's pairs), particles, cap and method."""
    import dataclasses

    from .experiments import with_overrides

    cfg = with_overrides(base, f"sweep case {case['case']}", x_init=case["x_init"], goal=case["goal"],
                         elbow=case.get("elbow"), particles=particles, max_iterations=max_iterations, method=method)
    return dataclasses.replace(cfg, name=f"sweep{case['case']:03d}")


def run_case(case: dict, base_config, particles: int, max_iterations: int, method: str) -> dict[str, Any]:
    """Solve one case of any configuration end to end (``run_experiment``, nothing written) and
    return its row (:func:`case_result`): the case function every backend receives."""
    from .run import run_experiment

    cfg = case_config(case, base_config, particles, max_iterations, method)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        run = run_experiment(cfg, None, figures=False)
    return case_result(case, run, [str(w.message) for w in caught])


def case_result(case: dict, run, caught: list[str]) -> dict[str, Any]:
    """The sweep's row of one case from its :class:`~minattention.run.RunResult`: status,
    iterations, η, the nominal terminal output error (the arm: hand position and velocity errors)."""
    out = dict(case)
    out["initial_law_s"] = run.runtime_s["initial_law"]
    out["solve_s"] = run.runtime_s["solve"]
    arm = run.config.system.is_arm
    if arm:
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
    if arm:
        out.update(
            position_error_mm=1e3 * err["position"], velocity_error_mps=err["velocity"],
            particle_mean_position_error_mm=1e3 * float(err["cloud_position"].mean()),
            initial_law_position_error_mm=1e3 * err0["position"], initial_law_velocity_error_mps=err0["velocity"],
            within_threshold=bool(1e3 * err["position"] <= POSITION_THRESHOLD_MM),
        )
    else:
        out.update(output_error=err["output"], particle_mean_output_error=float(err["cloud_output"].mean()),
                   initial_law_output_error=err0["output"])
    return out


def _claim(cases: list[dict]) -> dict[str, Any]:
    """The all_converged claim, from every case's status (a case that raised did not converge)."""
    return {"holds": all(c.get("converged", False) for c in cases), "solves": len(cases),
            "not_converged": [{"case": c["case"], "result": "error" if "error" in c else c["result"]}
                              for c in cases if not c.get("converged", False)]}


def _general_summary(cases: list[dict], settings: dict) -> dict[str, Any]:
    """The summary of a goal sweep of a system other than the arm (output errors, no elbows)."""
    ok = [c for c in cases if "error" not in c]
    conv = [c for c in ok if c["converged"]]
    err = np.array([c["output_error"] for c in ok])
    err_conv = np.array([c["output_error"] for c in conv])
    stat = lambda a, f: float(f(a)) if a.size else None
    return {
        "cases": len(cases), "failed_with_error": len(cases) - len(ok),
        "converged": len(conv), "not_converged": len(ok) - len(conv),
        "output_error_median": stat(err, np.median), "output_error_max": stat(err, np.max),
        "output_error_median_converged": stat(err_conv, np.median), "output_error_max_converged": stat(err_conv, np.max),
        "all_converged": _claim(cases),
        **settings,
    }


def _summary(cases: list[dict], settings: dict, arm: bool = True) -> dict[str, Any]:
    if not arm:
        return _general_summary(cases, settings)
    ok = [c for c in cases if "error" not in c]
    conv = [c for c in ok if c["converged"]]
    err = np.array([c["position_error_mm"] for c in ok]) if ok else np.array([])
    err_conv = np.array([c["position_error_mm"] for c in conv]) if conv else np.array([])
    stat = lambda a, f: float(f(a)) if a.size else None
    return {
        "cases": len(cases), "failed_with_error": len(cases) - len(ok),
        "converged": len(conv), "not_converged": len(ok) - len(conv),
        "within_threshold": int(sum(c["within_threshold"] for c in ok)), "threshold_mm": POSITION_THRESHOLD_MM,
        "position_error_mm_median": stat(err, np.median), "position_error_mm_max": stat(err, np.max),
        "position_error_mm_median_converged": stat(err_conv, np.median),
        "position_error_mm_max_converged": stat(err_conv, np.max),
        "extra_turns": int(sum(c.get("extra_turn", False) for c in ok)),
        "all_converged": _claim(cases),
        "by_elbow": {
            e: {"cases": sum(c["elbow"] == e for c in cases),
                "converged": sum(c["elbow"] == e and c.get("converged", False) for c in cases)}
            for e in ("down", "up")
        },
        **settings,
    }


def not_converged_line(summary: dict[str, Any]) -> str | None:
    """One line naming the cases of a goal sweep that did not converge (None if all did):
    ``2 of 20 cases did not converge: case 3 (max_iterations), case 7 (error)``."""
    claim = summary["all_converged"]
    if claim["holds"]:
        return None
    names = ", ".join(f"case {d['case']} ({d['result']})" for d in claim["not_converged"])
    return f"{len(claim['not_converged'])} of {claim['solves']} cases did not converge: {names}"


def _general_markdown(cases: list[dict], summary: dict) -> str:
    s = summary
    region = s["goal_region"]
    where = (f"in [{', '.join(f'{v:g}' for v in region['lower'])}] .. [{', '.join(f'{v:g}' for v in region['upper'])}]"
             if "lower" in region else f"from {region['sampler']}")
    lines = [
        f"# Sweep: {s['cases']} goals of {s['config']} {where} (seed {s['seed']}, {s['particles']} particles, "
        f"max {s['max_iterations']} iterations, method {s['method']}, backend {s['backend']})",
        "",
        f"Converged: **{s['converged']} / {s['cases']}**; nominal terminal output error ‖φ(x_T) − φ_f‖ median "
        f"{_g(s['output_error_median'])}, max {_g(s['output_error_max'])}; errors raised: {s['failed_with_error']}; "
        f"wall time {s['wall_time_s']:.0f} s.",
        "",
        "| case | goal φ_f | converged | iterations | η start → final | output error (initial law) | "
        "particle mean output error | time s |",
        "|---:|:---:|:---:|---:|:---:|---:|---:|---:|",
    ]
    for c in cases:
        head = f"| {c['case']} | ({', '.join(f'{v:+.3f}' for v in c['goal'])}) |"
        if "error" in c:
            lines.append(head + f" error: {c['error']} | | | | | |")
            continue
        lines.append(
            head + f" {'yes' if c['converged'] else 'no'} | {c['iterations']} | {c['eta_initial']:.4g} → "
            f"{c['eta_final']:.4g} | {c['output_error']:.4g} ({c['initial_law_output_error']:.4g}) | "
            f"{c['particle_mean_output_error']:.4g} | {c['initial_law_s'] + c['solve_s']:.1f} |"
        )
    return "\n".join(lines) + "\n"


def _g(x) -> str:
    return "n/a" if x is None else f"{x:.4g}"


def _markdown(cases: list[dict], summary: dict, arm: bool = True) -> str:
    if not arm:
        return _general_markdown(cases, summary)
    s = summary
    lines = [
        f"# Sweep: {s['cases']} random reachable goals (seed {s['seed']}, {s['particles']} particles, "
        f"max {s['max_iterations']} iterations, method {s['method']}, backend {s.get('backend', 'sequential')})",
        "",
        f"Converged: **{s['converged']} / {s['cases']}** (down elbow {s['by_elbow']['down']['converged']}/"
        f"{s['by_elbow']['down']['cases']}, up elbow {s['by_elbow']['up']['converged']}/{s['by_elbow']['up']['cases']}); "
        f"nominal hand error within {s['threshold_mm']:g} mm: {s['within_threshold']} / {s['cases']}; "
        f"median error {_f(s['position_error_mm_median'])} mm, max {_f(s['position_error_mm_max'])} mm; "
        f"errors raised: {s['failed_with_error']}; wall time {s['wall_time_s']:.0f} s.",
        "",
        "| case | elbow | x_init (q1, q2) rad | goal (X, Y) m | converged | iterations | η start → final | "
        "hand error mm (initial law) | velocity error m/s | particle mean error mm | time s |",
        "|---:|:---:|:---:|:---:|:---:|---:|:---:|---:|---:|---:|---:|",
    ]
    for c in cases:
        q, g = c["x_init"], c["goal"]
        head = f"| {c['case']} | {c['elbow']} | ({q[0]:+.2f}, {q[1]:+.2f}) | ({g[0]:+.3f}, {g[1]:+.3f}) |"
        if "error" in c:
            lines.append(head + f" error: {c['error']} | | | | | | |")
            continue
        lines.append(
            head + f" {'yes' if c['converged'] else 'no'} | {c['iterations']} | {c['eta_initial']:.4g} → "
            f"{c['eta_final']:.4g} | {c['position_error_mm']:.3f} ({c['initial_law_position_error_mm']:.3f}) | "
            f"{c['velocity_error_mps']:.4f} | {c['particle_mean_position_error_mm']:.3f} | "
            f"{c['initial_law_s'] + c['solve_s']:.1f} |"
        )
    return "\n".join(lines) + "\n"


def _f(x) -> str:
    return "n/a" if x is None else f"{x:.3f}"


def _figure(cases: list[dict], out_dir: Path, L1: float, L2: float) -> list[Path]:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.colors import LogNorm
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11.0, 4.6), layout="constrained")
    FigureCanvasAgg(fig)
    ax, bx = fig.subplots(1, 2)
    th = np.linspace(0, 2 * np.pi, 200)
    for r in (abs(L1 - L2), L1 + L2):
        ax.plot(r * np.cos(th), r * np.sin(th), "-", color="0.6", lw=0.8)
    ok = [c for c in cases if "error" not in c]
    errs = np.array([max(c["position_error_mm"], 1e-3) for c in ok])
    norm = LogNorm(vmin=max(errs.min(), 1e-3), vmax=max(errs.max(), errs.min() * 10)) if ok else None
    for c in cases:
        q = c["x_init"]
        start = (L1 * np.cos(q[0]) + L2 * np.cos(q[0] + q[1]), L1 * np.sin(q[0]) + L2 * np.sin(q[0] + q[1]))
        ax.plot([start[0], c["goal"][0]], [start[1], c["goal"][1]], "-", color="0.8", lw=0.7, zorder=1)
        ax.plot(*start, "o", mfc="none", mec="0.4", ms=5, zorder=2)
    if ok:
        sc = ax.scatter([c["goal"][0] for c in ok], [c["goal"][1] for c in ok], c=errs, norm=norm, cmap="viridis",
                        marker="s", s=[60 if c["converged"] else 25 for c in ok],
                        edgecolors=["k" if c["converged"] else "r" for c in ok], zorder=3)
        fig.colorbar(sc, ax=ax, label="hand error (mm)", pad=0.01)
    ax.set_aspect("equal")
    ax.set_xlabel("X (m)")
    ax.set_ylabel("Y (m)")
    ax.set_title("(a) start hand (circle) → goal (box; black edge: converged, red: not)", fontsize=9)
    ax.grid(alpha=0.3)
    idx = np.arange(len(ok))
    if ok:
        bx.semilogy(idx, [max(c["initial_law_position_error_mm"], 1e-4) for c in ok], "o", color="#d62728",
                    mfc="none", label="initial law")
        bx.semilogy(idx, [max(c["position_error_mm"], 1e-4) for c in ok], "s", color="#1f77b4", label="after solve")
        bx.axhline(POSITION_THRESHOLD_MM, color="0.5", ls="--", lw=0.8, label=f"{POSITION_THRESHOLD_MM:g} mm")
        bx.set_xticks(idx, [f"{c['case']}{c['elbow'][0]}" for c in ok], fontsize=6, rotation=90)
    bx.set_xlabel("case (d: down elbow, u: up elbow)")
    bx.set_ylabel("nominal hand error at T (mm)")
    bx.set_title("(b) terminal hand error per case", fontsize=9)
    bx.grid(alpha=0.3, which="both")
    bx.legend(fontsize=8)
    from .plots import _save

    return _save(fig, out_dir, "sweep", dpi=130)  # atomic, like every figure


def _general_figure(cases: list[dict], out_dir: Path) -> list[Path]:
    """Goals (first two output coordinates; one: against the case) coloured by the terminal
    output error, and the errors per case (initial law, after the solve)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.colors import LogNorm
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11.0, 4.6), layout="constrained")
    FigureCanvasAgg(fig)
    ax, bx = fig.subplots(1, 2)
    ok = [c for c in cases if "error" not in c]
    bad = [c for c in cases if "error" in c]
    two = bool(cases) and len(cases[0]["goal"]) >= 2
    xy = lambda c: (c["goal"][0], c["goal"][1]) if two else (c["case"], c["goal"][0])
    if ok:
        errs = np.array([max(c["output_error"], 1e-12) for c in ok])
        norm = LogNorm(vmin=errs.min(), vmax=max(errs.max(), errs.min() * 10))
        sc = ax.scatter([xy(c)[0] for c in ok], [xy(c)[1] for c in ok], c=errs, norm=norm, cmap="viridis",
                        marker="s", s=[60 if c["converged"] else 25 for c in ok],
                        edgecolors=["k" if c["converged"] else "r" for c in ok], zorder=3)
        fig.colorbar(sc, ax=ax, label="terminal output error", pad=0.01)
    if bad:
        ax.plot([xy(c)[0] for c in bad], [xy(c)[1] for c in bad], "rx", label="error raised")
        ax.legend(fontsize=8)
    ax.set_xlabel("goal φ_f[0]" if two else "case")
    ax.set_ylabel("goal φ_f[1]" if two else "goal φ_f[0]")
    ax.set_title("(a) goals (box; black edge: converged, red: not)", fontsize=9)
    ax.grid(alpha=0.3)
    idx = np.arange(len(ok))
    if ok:
        bx.semilogy(idx, [max(c["initial_law_output_error"], 1e-12) for c in ok], "o", color="#d62728",
                    mfc="none", label="initial law")
        bx.semilogy(idx, [max(c["output_error"], 1e-12) for c in ok], "s", color="#1f77b4", label="after solve")
        bx.set_xticks(idx, [str(c["case"]) for c in ok], fontsize=6, rotation=90)
        bx.legend(fontsize=8)
    bx.set_xlabel("case")
    bx.set_ylabel("nominal output error ‖φ(x_T) − φ_f‖")
    bx.set_title("(b) terminal output error per case", fontsize=9)
    bx.grid(alpha=0.3, which="both")
    from .plots import _save

    return _save(fig, out_dir, "sweep", dpi=130)  # atomic, like every figure


def run_sweep(num_goals: int, out_dir: str | Path, *, seed: int = 0, particles: int = 64,
              max_iterations: int = 150, method: str = "gradient", quiet: bool = False,
              backend: str = "auto", address: str | None = None, workers: int | None = None,
              batch_size: int | None = None, ray_progress=None, config=None) -> dict[str, Any]:
    """Run the sweep into ``out_dir``; return ``{"summary", "cases", "markdown", "files"}``.

    ``config``: the :class:`~minattention.experiments.ExperimentConfig` whose goals are swept
    (:func:`goal_cases`; None: Experiment 1, today's arm start/goal pairs). ``backend``:
    ``"auto"`` (default: ``"batch"`` on an accelerator, ``"sequential"`` on a
    CPU, where the batch measured slower), ``"batch"`` (every Gauss–Newton solve in one batched program,
    :func:`~minattention.solve_batch`, ``batch_size`` slots at once), ``"sequential"`` (one
    case after another: the baseline) or ``"ray"`` (long-lived Ray actors, ``workers`` of
    them, on the cluster at ``address`` or a local Ray started here; ``ray_progress`` receives
    its events). Every backend gives the same rows (iterations, status, law; η to rounding);
    each receives the case function (:func:`run_case`, or :func:`case_config` and
    :func:`case_result` for the batch).
    """
    from ._checks import check_choice
    from ._sweep_backends import BACKENDS, resolve_backend, run_cases_batch, run_cases_sequential
    from .experiments import experiment_config

    backend = resolve_backend(check_choice(backend, "backend", BACKENDS))
    out_dir = Path(out_dir)
    base = experiment_config(1) if config is None else config
    arm = base.system.is_arm
    cases = goal_cases(base, num_goals, seed)
    settings = dict(seed=seed, particles=particles, max_iterations=max_iterations, method=method, backend=backend)
    if config is not None:
        settings["config"] = base.name
    if not arm:
        settings["goal_region"] = ({"lower": list(base.study.goal_lower), "upper": list(base.study.goal_upper)}
                                   if base.study.active else {"sampler": f"{type(_system(base)).__name__}.sample_goals"})
    results: list[dict] = []
    start = time.perf_counter()

    def report(res: dict) -> None:
        results.append(res)
        case = res
        label = f"case {case['case']:3d}" + (f" ({case['elbow']:4s})" if "elbow" in case else "")
        goal = ", ".join(f"{v:+.3f}" for v in (case["goal"][:2] if arm else case["goal"]))
        if "error" in res:
            line = f"{label}: ERROR {res['error']}"
        elif arm:
            line = (f"{label} goal ({goal}): "
                    f"{'converged' if res['converged'] else 'NOT converged'} in {res['iterations']} it, hand error "
                    f"{res['position_error_mm']:.3f} mm (initial law {res['initial_law_position_error_mm']:.3f}), "
                    f"{res['initial_law_s'] + res['solve_s']:.1f} s")
        else:
            line = (f"{label} goal ({goal}): {'converged' if res['converged'] else 'NOT converged'} in "
                    f"{res['iterations']} it, output error {res['output_error']:.4g} (initial law "
                    f"{res['initial_law_output_error']:.4g}), {res['initial_law_s'] + res['solve_s']:.1f} s")
        done = sorted(results, key=lambda c: c["case"])
        print(f"[{len(done)}/{len(cases)}, {eta_text(len(done), len(cases), time.perf_counter() - start)}] {line}",
              file=sys.stderr, flush=True)
        summary = _summary(done, {**settings, "wall_time_s": time.perf_counter() - start}, arm)
        write_json(out_dir / SWEEP_FILE, {"summary": summary, "cases": done, "versions": versions(),
                                          "complete": len(results) == len(cases)})

    args = (cases, base, particles, max_iterations, method, report)
    if backend == "sequential":
        rows = run_cases_sequential(*args, run_case=run_case)
    elif backend == "batch":
        rows = run_cases_batch(*args, case_config=case_config, case_result=case_result, batch_size=batch_size)
    else:
        from ._sweep_ray import run_cases_ray

        rows = run_cases_ray(*args, run_case=run_case, address=address, workers=workers, progress=ray_progress)
    results = sorted(rows, key=lambda c: c["case"])
    summary = _summary(results, {**settings, "wall_time_s": time.perf_counter() - start}, arm)
    markdown = _markdown(results, summary, arm)
    (out_dir / SWEEP_TABLE).write_text(markdown)
    figure = _figure(results, out_dir, base.arm.L1, base.arm.L2) if arm else _general_figure(results, out_dir)
    files = [out_dir / SWEEP_FILE, out_dir / SWEEP_TABLE] + figure
    write_json(out_dir / SWEEP_FILE, {"summary": summary, "cases": results, "versions": versions(), "complete": True})
    return {"summary": summary, "cases": results, "markdown": markdown, "files": files}


def _system(cfg):
    from .experiments._config import system_of

    return system_of(cfg)

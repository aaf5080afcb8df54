"""The attention–accuracy trade-off study: one configured problem solved at many attention weights
(``minattention sweep CONFIG --attention-weights LO:HI:COUNT``; public names in
:mod:`minattention.app.studies.goals`).

**The attention weight s.** For a configured problem with terminal term ``terminal(K, v)`` (γ E‖
W^{1/2}(φ(x_T) − φ_f)‖², or the density-matching term) and attention terms ``state(K, v)``,
``time(K, v)`` (with the configured ``attention_weight`` a and ``state_attention_weight`` /
``time_attention_weight`` already applied), the problem at weight s minimises

    η_s(K, v) = terminal(K, v) + s · (state(K, v) + time(K, v)) (+ the bound penalty, unscaled).

In :class:`~minattention.AttentionProblem` terms s multiplies ``attention_weight`` (a → s·a), so
both scales a_x = ``state_attention_scale`` and a_t = ``time_attention_scale`` are multiplied by
s and their ratio is kept; γ, W and the bound penalty are not touched. s = 1 is the configured
problem. ``attention_weight`` is a leaf of the problem pytree, so every s reuses the programs
compiled for the first (:func:`scaled_attention_problem`).

**Equivalently, a sweep over γ.** η_s / s = terminal / s + A, so the problem at weight s has the
minimisers of the configured problem with γ/s in place of γ; Levenberg–Marquardt's damped step and
the relative stopping rule do not change when η is multiplied by a constant, so the solves agree
too, to rounding (measured on Experiment 1 with 8 and 16 particles: the same iterations at
s = 0.1 and 4, η/s and η equal to 6·10⁻⁸ relative). s ∈ [10⁻³, 10] is γ ∈ [10⁵, 10⁹] for the paper's γ = 10⁶.

**Attention achieved** A(K, v) = state(K, v) + time(K, v) of the configured problem (s = 1):
the solved attention terms divided by s, so that laws solved at different s are compared in one
unit. The study's front is the terminal error against A.

**Order and warm starts.** First the configured problem (s = 1) is solved from the TV-LQR law,
exactly as ``minattention solve CONFIG`` does (:attr:`AttentionSweep.configured`, a row of its
own). Then the chain: the weights (the requested ones and s = 1) from the largest to the
smallest, the largest from TV-LQR and each other from the converged law of its neighbour above it
(``warm_start="law"``). Why from large to small: lowering s gives the terminal term more weight,
and its directions are the well-conditioned ones that Gauss–Newton follows in a few steps;
raising s asks for progress along the poorly conditioned attention directions, where the relative
stopping rule fires before the minimum. Measured on Experiment 1 (256 particles,
s = 10^(−3 … 1) in 12 steps, and s = 1; η at each s):

* walking outward from the s = 1 solve (up, then down): each step up stopped after 6–7
  iterations with η 1.8–2.2 % above a cold start from TV-LQR (s = 1.87, 4.33, 10), points
  dominated by the cold ones;
* cold starts from TV-LQR at every s: 669 iterations in all, and at s = 0.0053 a stop at
  η = 3.65 where the chains reach 3.41, which breaks the monotone trade-off;
* from large to small (this order): 132 iterations for the 13 weights, η at or below both of the
  others at every s (to 10⁻⁴ relative), monotone. It also passes s = 1 at η = 583.39, below the
  593.23 where the solve from TV-LQR stops: the chain's s = 1 row and the configured row differ.

``warm_start="model"`` also hands the neighbour's Gauss–Newton model to
:func:`~minattention.solve` (``warm_start=`` of the solve): its JᵀJ belongs to the neighbour's
weight, so it is only an approximation here, and it compiles the reverse-mode gradient once more;
measured on the same study: 133 chain iterations against 132, η equal to 10⁻⁵ relative, 9.7 s
more solve time (2 CPU cores). Not the default. ``warm_start="none"`` starts every weight from TV-LQR
(the comparison; its s = 1 point is the configured solve itself).

**Stopping.** Each solve uses the configuration's solver and stopping rule |Δη|/η ≤ ε_tol. The
rule is relative, so at large s (large η) a solve stops at a larger absolute gap to the minimum
than at small s. For exact minimisers A never increases and the terminal term never decreases as
s grows ((s₂ − s₁)(A₂ − A₁) ≤ 0 from the two optimality inequalities); the summary's
``monotone`` checks it on the converged solves, the configured one included, and lists every pair
that breaks it, as a sign of an early stop or another local minimum (``chain_holds``: the chain
alone). ``all_converged`` is computed from every solve's status; the command line exits 1 when
it is false.

Files (``out_dir``): ``attention_sweep.json`` (summary, the TV-LQR reference, the configured
solve, every point; rewritten after each solve), ``attention_sweep.csv`` and
``attention_sweep.md`` (the table), ``attention_sweep.png``/``.pdf`` (the front) and
``attention_sweep_laws.npz`` (every law).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.cm import ScalarMappable
from matplotlib.colors import LogNorm
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from ..._checks import check_choice
from ..._initial_law import initial_law
from ..._progress import eta_text
from ..._solve import GaussNewton, solve
from ...cost import attention_terms
from ...errors import InputValueError
from ...experiments import build_experiment, load_config, with_overrides
from ..figures.base import _save
from ..metrics import versions, write_json, write_npz
from ..run import RunResult, Trajectories

__all__ = [
    "AttentionPoint", "AttentionSweep", "ATTENTION_WEIGHTS_FORM", "WARM_STARTS", "ATTENTION_SWEEP_FILE",
    "ATTENTION_SWEEP_CSV", "ATTENTION_SWEEP_TABLE", "ATTENTION_SWEEP_LAWS", "ATTENTION_SWEEP_FIGURE",
    "parse_attention_weights", "scaled_attention_problem", "run_attention_sweep",
]

ATTENTION_SWEEP_FILE = "attention_sweep.json"
ATTENTION_SWEEP_CSV = "attention_sweep.csv"
ATTENTION_SWEEP_TABLE = "attention_sweep.md"
ATTENTION_SWEEP_LAWS = "attention_sweep_laws.npz"
ATTENTION_SWEEP_FIGURE = "attention_sweep"  # .png and .pdf
#: Every file the study writes (the CLI's folder policy removes them on --overwrite).
ATTENTION_SWEEP_FILES = (ATTENTION_SWEEP_FILE, ATTENTION_SWEEP_CSV, ATTENTION_SWEEP_TABLE, ATTENTION_SWEEP_LAWS,
                         ATTENTION_SWEEP_FIGURE + ".png", ATTENTION_SWEEP_FIGURE + ".pdf")
#: How each weight's solve starts (module docstring).
WARM_STARTS = ("law", "model", "none")
#: The accepted forms of the weights, as every error message states them.
ATTENTION_WEIGHTS_FORM = ("LO:HI:COUNT (COUNT log-spaced weights from LO to HI, both included; 0 < LO < HI, "
                          "COUNT an integer >= 2; e.g. 1e-3:1e1:12) or a comma list of weights > 0 (e.g. 0.1,1,10)")


# ------------------------------------------------------------------------------------ the weights
def parse_attention_weights(spec: str | Sequence[float], name: str = "attention_weights") -> tuple[float, ...]:
    """The attention weights s of ``spec``, ascending (floats > 0).

    ``spec``: ``"LO:HI:COUNT"`` gives ``s_k = 10^(log10 LO + k (log10 HI − log10 LO)/(COUNT−1))`` =
    ``LO · (HI/LO)^(k/(COUNT−1))``, k = 0 … COUNT−1, with ``s_0 = LO`` and ``s_{COUNT−1} = HI``
    exactly (and whole decades exact); ``"a,b,c"`` (or a sequence of numbers) gives those
    weights, sorted. A weight within 1e-12 of 1 is taken as exactly 1 (the configured problem). ``name`` is how the errors call the value (``--attention-weights`` on
    the command line).

    Raises:
        InputValueError: one line naming the bad value and the accepted forms
            (:data:`ATTENTION_WEIGHTS_FORM`).
    """
    shown = spec if isinstance(spec, str) else list(spec) if isinstance(spec, (list, tuple, np.ndarray)) else spec

    def bad(why: str):
        return InputValueError(f"{name} = {shown!r}: {why}; accepted: {ATTENTION_WEIGHTS_FORM}")

    def weight(text: Any, what: str) -> float:
        try:
            value = float(text.strip() if isinstance(text, str) else text)
        except (TypeError, ValueError):
            raise bad(f"{what} = {text!r} is not a number") from None
        if isinstance(text, bool) or not math.isfinite(value) or value <= 0:
            raise bad(f"{what} = {text!r} is not a finite number > 0")
        return value

    if isinstance(spec, str):
        text = spec.strip()
        if not text:
            raise bad("no weights given")
        if ":" in text:
            parts = text.split(":")
            if len(parts) != 3:
                raise bad(f"a range has three fields LO:HI:COUNT, got {len(parts)}")
            lo, hi = weight(parts[0], "LO"), weight(parts[1], "HI")
            try:
                count = int(parts[2].strip())
            except ValueError:
                raise bad(f"COUNT = {parts[2].strip()!r} is not an integer") from None
            if count < 2:
                raise bad(f"COUNT = {count} must be >= 2 (the range includes LO and HI)")
            if not lo < hi:
                raise bad(f"LO = {lo:g} must be < HI = {hi:g}")
            values = 10.0 ** np.linspace(math.log10(lo), math.log10(hi), count)  # exact at whole decades
            values[0], values[-1] = lo, hi
            return tuple(_snap(float(v)) for v in values)
        items: list[Any] = text.split(",")
    else:
        try:
            items = list(spec)
        except TypeError:
            raise bad("expected a string or a sequence of numbers") from None
        if not items:
            raise bad("no weights given")
    values = [weight(item, f"weight {i + 1}") for i, item in enumerate(items)]
    repeated = sorted({v for v in values if values.count(v) > 1})
    if repeated:
        raise bad(f"weight {repeated[0]:g} is given more than once")
    return tuple(sorted(_snap(v) for v in values))


def _snap(weight: float) -> float:
    """1.0 for a weight within 1e-12 of 1 (a log-spaced grid's rounding): the configured problem."""
    return 1.0 if abs(weight - 1.0) <= 1e-12 else weight


def scaled_attention_problem(problem, scale: float):
    """``problem`` at attention weight s = ``scale``: ``attention_weight`` → s · ``attention_weight``
    (both attention terms × s, the terminal term and the bound penalty unchanged; module
    docstring). The particles are kept and the compiled programs shared (the weight is a leaf)."""
    return problem.replace(attention_weight=float(scale) * float(problem.attention_weight))


# ------------------------------------------------------------------------------------------ rows
@dataclass(frozen=True)
class AttentionPoint:
    """One weight of the study (a row of the table). Terms in units of η; errors in
    ``AttentionSweep.summary["error_unit"]``: the headline error of the configuration's
    :class:`~minattention.experiments.Report`, in its units; NaN where the solve raised (``error``).

    Attributes:
        weight: s. configured: s == 1 (the configured problem). order: position in the solve
            order (0: the configured solve from TV-LQR; 1, 2, ...: the chain from the largest s).
            start: where the solve started (``"tv-lqr"`` or ``"s=<weight>"``, its neighbour).
        result, status, converged, iterations: of the :class:`~minattention.Solution`.
        eta, terminal, state_attention, time_attention, bounds: η_s and its terms at the final law
            (the attention terms as solved, i.e. × s).
        attention, state_attention_achieved, time_attention_achieved: A and its parts at s = 1
            (the solved terms / s).
        error_nominal: terminal error of the nominal path from x_init; error_cloud_mean,
            error_cloud_p95: mean and 95th percentile over the problem's particles.
        solve_s: seconds of the solve (compilation included); rollouts_s: of the two rollouts.
        warnings: messages of the warnings the solve raised. error: the exception, if it raised.
    """

    weight: float
    configured: bool
    order: int
    start: str
    result: str = "error"
    status: str = ""
    converged: bool = False
    iterations: int = 0
    eta: float = math.nan
    terminal: float = math.nan
    state_attention: float = math.nan
    time_attention: float = math.nan
    bounds: float = math.nan
    attention: float = math.nan
    state_attention_achieved: float = math.nan
    time_attention_achieved: float = math.nan
    error_nominal: float = math.nan
    error_cloud_mean: float = math.nan
    error_cloud_p95: float = math.nan
    solve_s: float = math.nan
    rollouts_s: float = math.nan
    warnings: tuple[str, ...] = ()
    error: str | None = None

    def as_dict(self) -> dict[str, Any]:
        return {**dataclasses.asdict(self), "warnings": list(self.warnings)}


@dataclass(frozen=True)
class AttentionSweep:
    """What :func:`run_attention_sweep` returns.

    Attributes:
        summary: counts and statuses of the chain's points, ``configured`` (η, iterations and
            status of the configured solve), settings, times (``wall_time_s``: the whole study,
            ``initial_law_s``), ``monotone`` (the trade-off check, :func:`_monotone`),
            ``all_converged`` (``holds``, ``solves``, ``not_converged``: from the statuses of the
            chain and the configured solve), ``error_unit``.
        reference: the TV-LQR law on the configured problem: ``terminal``, ``state_attention``,
            ``time_attention``, ``attention`` and its errors.
        configured: the configured problem (s = 1) solved from TV-LQR, as ``minattention solve
            CONFIG`` solves it; configured_solution: its :class:`~minattention.Solution`.
        points: one :class:`AttentionPoint` per weight of the chain (the requested weights and
            s = 1), ascending in s.
        solutions: the :class:`~minattention.Solution` of each point (None where it raised).
        markdown: the table as markdown. files: the files written (empty without ``out_dir``).
    """

    summary: dict[str, Any]
    reference: dict[str, float]
    configured: AttentionPoint
    configured_solution: Any
    points: tuple[AttentionPoint, ...]
    solutions: tuple[Any, ...]
    markdown: str
    files: tuple[Path, ...]

    def point(self, weight: float) -> AttentionPoint:
        """The point of weight s = ``weight`` (exact match)."""
        for p in self.points:
            if p.weight == weight:
                return p
        raise KeyError(f"no point with weight {weight!r}; weights: {[p.weight for p in self.points]}")


def _errors(run) -> dict[str, float]:
    """Nominal and cloud terminal errors of a RunResult's final law: the headline error of its
    report, in the report's units (``error_scale``)."""
    err = run.terminal_errors("final" if run.final is not None else "start")
    report = run.report
    part, scale = report.headline.name, report.error_scale
    nominal, cloud = scale * err[part], scale * np.asarray(err[f"cloud_{part}"])
    return {"error_nominal": float(nominal), "error_cloud_mean": float(cloud.mean()),
            "error_cloud_p95": float(np.percentile(cloud, 95))}


def _point(weight: float, order: int, start: str, sol, run, rollouts_s: float, solve_s: float,
           caught: list[str]) -> AttentionPoint:
    t = sol.final_terms
    state, time_ = float(t["state_attention"]), float(t["time_attention"])
    return AttentionPoint(
        weight=weight, configured=weight == 1.0, order=order, start=start, result=sol.result.name.lower(),
        status=f"{sol.result.message} ({sol.detail})", converged=bool(sol.converged), iterations=int(sol.iterations),
        eta=float(t["total"]), terminal=float(t["terminal"]), state_attention=state, time_attention=time_,
        bounds=float(t.get("bounds", 0.0)), attention=(state + time_) / weight,
        state_attention_achieved=state / weight, time_attention_achieved=time_ / weight,
        **_errors(run), solve_s=solve_s, rollouts_s=rollouts_s, warnings=tuple(caught),
    )


def _monotone(points: Sequence[AttentionPoint], configured: AttentionPoint | None = None) -> dict[str, Any]:
    """The trade-off of exact minimisers, computed on the converged solves: the attention achieved A
    does not increase and the terminal term does not decrease as s grows.

    ``points``: the chain, ascending in s; ``configured``: the configured solve (s = 1 from TV-LQR;
    None when it is not a separate solve). Checked between neighbours in s along the chain, and
    between the configured solve and its nearest converged chain points below and above s = 1
    (the chain's own s = 1 point has the same s, so no order holds between the two). Every
    offending pair is listed (``violations``, each with its two weights, rows and values);
    ``chain_holds`` is the same check on the chain alone. With fewer than two converged solves
    there is nothing to compare: ``holds`` (and ``chain_holds``) is None, "not checked"."""
    conv = [("chain", p) for p in points if p.converged]
    pairs = list(zip(conv, conv[1:]))
    chain_pairs = len(pairs)
    with_configured = configured is not None and configured.converged
    if with_configured:
        below = [q for q in conv if q[1].weight < configured.weight]
        above = [q for q in conv if q[1].weight > configured.weight]
        if below:
            pairs.append((below[-1], ("configured", configured)))
        if above:
            pairs.append((("configured", configured), above[0]))
    violations, chain_violations = [], 0
    for k, ((row_a, a), (row_b, b)) in enumerate(pairs):
        where = {"from": a.weight, "from_row": row_a, "to": b.weight, "to_row": row_b}
        found = []
        if b.attention > a.attention:
            found.append({**where, "quantity": "attention", "from_value": a.attention, "to_value": b.attention,
                          "increase": b.attention - a.attention})
        if b.terminal < a.terminal:
            found.append({**where, "quantity": "terminal", "from_value": a.terminal, "to_value": b.terminal,
                          "decrease": a.terminal - b.terminal})
        violations += found
        chain_violations += len(found) if k < chain_pairs else 0
    checked = len(conv) + int(with_configured)
    return {"holds": not violations if checked >= 2 else None, "points_checked": checked,
            "configured_checked": with_configured, "chain_holds": chain_violations == 0 if len(conv) >= 2 else None,
            "violations": violations}


def _all_converged(rows: Sequence[tuple[str, AttentionPoint]]) -> dict[str, Any]:
    """The claim "every solve converged", from the statuses of ``rows`` ((row, point) pairs: the
    chain's points and the configured solve); a solve that raised did not converge."""
    failed = [{"row": row, "weight": p.weight, "result": p.result} for row, p in rows if not p.converged]
    return {"holds": not failed, "solves": len(rows), "not_converged": failed}


def not_converged_line(summary: dict[str, Any]) -> str | None:
    """One line naming the solves of an attention sweep that did not converge (None if all did):
    ``2 of 14 solves did not converge: s = 10 (max_iterations), s = 1 configured from TV-LQR (stalled)``."""
    claim = summary["all_converged"]
    if claim["holds"]:
        return None
    names = ", ".join(f"s = {d['weight']:.4g}{' configured from TV-LQR' if d['row'] == 'configured' else ''} "
                      f"({d['result']})" for d in claim["not_converged"])
    return f"{len(claim['not_converged'])} of {claim['solves']} solves did not converge: {names}"


def _violation_text(v: dict[str, Any]) -> str:
    name = lambda w, row: f"s = {w:.4g}" + (" (configured from TV-LQR)" if row == "configured" else "")
    verb = "rises" if v["quantity"] == "attention" else "falls"
    return (f"{name(v['from'], v['from_row'])} → {name(v['to'], v['to_row'])}: {v['quantity']} "
            f"{v['from_value']:.5g} → {v['to_value']:.5g} {verb}")


# ----------------------------------------------------------------------------------------- study
def run_attention_sweep(config, weights: str | Sequence[float], out_dir: str | Path | None = None, *,
                        particles: int | None = None, max_iterations: int | None = None,
                        method: str | None = None, warm_start: str = "law", backend: str = "auto",
                        quiet: bool = False) -> AttentionSweep:
    """Solve the configured problem from TV-LQR, then at every attention weight s of ``weights``
    and s = 1, from the largest s down; see the module docstring for s, the order and the warm
    starts.

    Args:
        config: an :class:`~minattention.experiments.ExperimentConfig` or the path of its TOML file.
        weights: the weights s > 0 (:func:`parse_attention_weights`: ``"LO:HI:COUNT"``, ``"a,b"``,
            or numbers).
        out_dir: folder for the files (it must exist); None writes nothing.
        particles: override of ``[density] particles`` (None: the configuration's).
        max_iterations: override of ``[solver] max_iterations`` (None: the configuration's).
        method: override of ``[solver] method`` (None: the configuration's).
        warm_start: ``"law"`` (default: each weight starts from the law of its neighbour above),
            ``"model"`` (also the neighbour's Gauss–Newton model) or ``"none"`` (every weight
            from TV-LQR).
        backend: ``"auto"`` or ``"sequential"``: the warm-start chain is one solve after the other
            (the goal sweep's ``batch``/``ray`` backends solve independent cases).
        quiet: no progress lines on stderr (otherwise one per solved weight).

    Returns:
        an :class:`AttentionSweep`.
    """

    weights = parse_attention_weights(weights)
    check_choice(warm_start, "warm_start", WARM_STARTS)
    if backend not in ("auto", "sequential"):
        raise InputValueError(
            f"backend = {backend!r}: the attention sweep is a warm-start chain, one solve after the other; "
            "accepted: 'auto' or 'sequential' (batch and ray apply to the goal sweep)"
        )
    cfg = config if not isinstance(config, (str, Path)) else load_config(config)
    cfg = with_overrides(cfg, "attention sweep", particles=particles, max_iterations=max_iterations, method=method)
    out = None if out_dir is None else Path(out_dir)
    start_clock = time.perf_counter()
    built = build_experiment(cfg)
    problem = built.problem
    if problem.state_attention_scale == 0 and problem.time_attention_scale == 0:
        raise InputValueError(
            f"{cfg.source}: the configured problem has no attention to scale (attention_weight * "
            f"state_attention_weight = {problem.state_attention_scale:g} and attention_weight * "
            f"time_attention_weight = {problem.time_attention_scale:g} in [cost]); the attention sweep needs one > 0"
        )
    kw = built.solve_kwargs
    if warm_start == "model" and not isinstance(kw["solver"], GaussNewton):
        raise InputValueError(f"warm_start = 'model' needs the Gauss-Newton solver; {cfg.source} solves with "
                              f"{type(kw['solver']).__name__} (use warm_start = 'law')")
    t0 = time.perf_counter()
    init = initial_law(**built.initial_law_kwargs)
    initial_law_s = time.perf_counter() - t0
    x_init = np.asarray(cfg.task.x_init)
    start = Trajectories.of(problem, init.law, x_init)
    ref_terms = attention_terms(problem, init.law).as_dict()
    ref_run = RunResult(cfg, built, init, None, None, start, {})
    reference = {
        "terminal": ref_terms["terminal"], "state_attention": ref_terms["state_attention"],
        "time_attention": ref_terms["time_attention"],
        "attention": ref_terms["state_attention"] + ref_terms["time_attention"], **_errors(ref_run),
    }
    unit = built.report.error_unit
    chain = tuple(sorted(set(weights) | {1.0}, reverse=True))  # from large to small (module docstring)
    settings = {
        "config": cfg.name, "config_source": cfg.source, "system": cfg.system.label,
        "weights_requested": list(weights), "order": "descending", "warm_start": warm_start, "backend": "sequential",
        "solver": kw["solver"].options(), "particles": int(problem.num_particles),
        "max_iterations": int(kw["max_iterations"]), "tolerance": float(kw["tolerance"]),
        "terminal_weight": float(problem.terminal_weight), "attention_weight": float(problem.attention_weight),
        "state_attention_weight": float(problem.state_attention_weight),
        "time_attention_weight": float(problem.time_attention_weight),
        "error_unit": unit, "initial_law_s": initial_law_s,
    }
    points: dict[float, AttentionPoint] = {}
    solutions: dict[float, Any] = {}
    anchor: list = [None, None]  # the configured problem from TV-LQR: (AttentionPoint, Solution)
    total = len(chain) + 1

    def summary(done: bool) -> dict[str, Any]:
        pts = [points[w] for w in sorted(points)]
        ok = [p for p in pts if p.error is None]
        conf = anchor[0]
        # the configured solve is a solve of its own unless the chain reused it (warm_start "none")
        separate = conf is not None and not (anchor[1] is not None and solutions.get(1.0) is anchor[1])
        return {
            "points": len(pts), "planned": len(chain), "converged": sum(p.converged for p in pts),
            "not_converged": [{"weight": p.weight, "result": p.result, "status": p.status} for p in ok if not p.converged],
            "failed_with_error": [{"weight": p.weight, "error": p.error} for p in pts if p.error is not None],
            "configured": None if conf is None else {
                "eta": conf.eta, "iterations": conf.iterations, "result": conf.result, "converged": conf.converged,
                "error": conf.error},
            "total_iterations": int(sum(p.iterations for p in pts) + (0 if conf is None else conf.iterations)),
            "solve_s": float(sum(p.solve_s for p in ok) + (0.0 if conf is None or conf.error else conf.solve_s)),
            "all_converged": _all_converged([("chain", p) for p in pts] + ([("configured", conf)] if separate else [])),
            "monotone": _monotone(pts, conf if separate else None), **settings,
            "wall_time_s": time.perf_counter() - start_clock, "complete": done,
        }

    def save(done: bool, summary_now: dict | None = None) -> None:
        if out is not None:
            write_json(out / ATTENTION_SWEEP_FILE, {
                "summary": summary(done) if summary_now is None else summary_now, "reference": reference,
                "configured": None if anchor[0] is None else anchor[0].as_dict(),
                "points": [points[w].as_dict() for w in sorted(points)], "versions": versions(), "complete": done})

    def run_one(w: float, order: int, prev_sol, origin: str):
        law0 = init.law if prev_sol is None else prev_sol.law
        scaled = scaled_attention_problem(problem, w)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                t1 = time.perf_counter()
                sol = solve(scaled, law0, warm_start=prev_sol if warm_start == "model" else None, **kw)
                solve_s = time.perf_counter() - t1
                t2 = time.perf_counter()
                final = Trajectories.of(problem, sol.law, x_init)
                run = RunResult(cfg, dataclasses.replace(built, problem=scaled), init, sol, final, start, {})
                return _point(w, order, origin, sol, run, time.perf_counter() - t2, solve_s,
                              [str(m.message) for m in caught]), sol
            except KeyboardInterrupt:
                raise
            except Exception as exc:  # one failed weight must not end the study: record it, go on
                text = f"{type(exc).__name__}: {exc}"
                return AttentionPoint(weight=w, configured=w == 1.0, order=order, start=origin, status=text,
                                      error=text), None

    def progress(order: int, point: AttentionPoint, label: str = "") -> None:
        save(False)
        if not quiet:
            elapsed = time.perf_counter() - start_clock
            print(f"[{order + 1}/{total}, {eta_text(order + 1, total, elapsed)}] {label}{_line(point, unit)}",
                  file=sys.stderr, flush=True)

    anchor[:] = run_one(1.0, 0, None, "tv-lqr")  # the configured problem, as `minattention solve CONFIG` solves it
    progress(0, anchor[0], "configured problem: ")
    last = None  # the chain's last law (a weight whose solve raised hands on its neighbour's)
    for k, w in enumerate(chain):
        prev_sol = None if warm_start == "none" else last
        origin = "tv-lqr" if prev_sol is None else f"s={chain[k - 1]:.4g}"
        if prev_sol is None and w == 1.0 and anchor[1] is not None:  # the same solve as the configured one
            point, sol = dataclasses.replace(anchor[0], order=k + 1), anchor[1]
        else:
            point, sol = run_one(w, k + 1, prev_sol, origin)
        points[w], solutions[w] = point, sol
        last = sol if sol is not None else last
        progress(k + 1, point)
    ordered = tuple(points[w] for w in sorted(points))
    sols = tuple(solutions[w] for w in sorted(points))
    files: list[Path] = []
    if out is not None:  # the figure first: its time is part of the study's wall time
        files = _figure(ordered, anchor[0], reference, summary(True), out, built.report.error_label)
        write_npz(out / ATTENTION_SWEEP_LAWS, _law_arrays(ordered, sols, init.law, anchor[1]))
    final_summary = summary(True)
    markdown = _markdown(ordered, anchor[0], reference, final_summary)
    if out is not None:
        (out / ATTENTION_SWEEP_CSV).write_text(_csv(ordered, anchor[0]))
        (out / ATTENTION_SWEEP_TABLE).write_text(markdown)
        save(True, final_summary)
        files = [out / ATTENTION_SWEEP_FILE, out / ATTENTION_SWEEP_CSV, out / ATTENTION_SWEEP_TABLE,
                 out / ATTENTION_SWEEP_LAWS, *files]
    return AttentionSweep(final_summary, reference, anchor[0], anchor[1], ordered, sols, markdown, tuple(files))


def _line(p: AttentionPoint, unit: str) -> str:
    if p.error is not None:
        return f"s = {p.weight:.4g} (from {p.start}): ERROR {p.error}"
    return (f"s = {p.weight:.4g} (from {p.start}): {'converged' if p.converged else 'NOT converged (' + p.result + ')'} "
            f"in {p.iterations} it, eta {p.eta:.5g}, attention {p.attention:.5g}, terminal {p.terminal:.4g}, "
            f"error nominal {p.error_nominal:.4g} {unit}, cloud p95 {p.error_cloud_p95:.4g} {unit}, {p.solve_s:.1f} s")


# ----------------------------------------------------------------------------------------- files
def _csv(points: Sequence[AttentionPoint], configured: AttentionPoint) -> str:
    """One row per point of the chain (``row`` = ``chain``), then the configured solve (``configured``)."""
    buf = io.StringIO()
    names = [f.name for f in dataclasses.fields(AttentionPoint)]
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(["row", *names])
    for kind, p in [("chain", p) for p in points] + [("configured", configured)]:
        row = p.as_dict()
        writer.writerow([kind] + ["; ".join(row[k]) if k == "warnings" else ("" if row[k] is None else row[k])
                                  for k in names])
    return buf.getvalue()


def _law_arrays(points, solutions, law0, configured_solution) -> dict[str, np.ndarray]:
    base = law0.to_numpy()
    K = np.full((len(points),) + base["K"].shape, np.nan)
    v = np.full((len(points),) + base["v"].shape, np.nan)
    for i, sol in enumerate(solutions):
        if sol is not None:
            law = sol.law.to_numpy()
            K[i], v[i] = law["K"], law["v"]
    conf = None if configured_solution is None else configured_solution.law.to_numpy()
    return {"t": base["t"], "weights": np.array([p.weight for p in points]), "K": K, "v": v,
            "K0": base["K"], "v0": base["v"],
            "K_configured": np.full(base["K"].shape, np.nan) if conf is None else conf["K"],
            "v_configured": np.full(base["v"].shape, np.nan) if conf is None else conf["v"]}


def _g(x: float, fmt: str = ".4g") -> str:
    return "n/a" if x is None or not math.isfinite(x) else format(x, fmt)


def _markdown(points: Sequence[AttentionPoint], conf: AttentionPoint, ref: dict, s: dict) -> str:
    u = s["error_unit"]
    mono, every = s["monotone"], s["all_converged"]
    shown = "; ".join(_violation_text(v) for v in mono["violations"][:3])
    more = f"; and {len(mono['violations']) - 3} more" if len(mono["violations"]) > 3 else ""
    monotone = ("not checked (fewer than two converged solves)" if mono["holds"] is None else "yes" if mono["holds"]
                else f"NO ({len(mono['violations'])} violations: {shown}{more})")
    not_converged = ", ".join(f"{d['weight']:g} ({d['result']})" for d in s["not_converged"])
    conf_status = "error" if conf.error else "converged" if conf.converged else f"NOT converged ({conf.result})"
    lines = [
        f"# Attention sweep: {s['config']} ({s['system']}), {len(s['weights_requested'])} weights "
        f"{_g(min(s['weights_requested']))}…{_g(max(s['weights_requested']))} and s = 1, {s['particles']} particles, "
        f"warm start {s['warm_start']}",
        "",
        f"s multiplies both attention terms (s = 1: the configured problem); attention achieved = state + time "
        f"attention at s = 1; the chain runs from the largest s down, each solve from its neighbour's law "
        f"(start). Converged: **{s['converged']} / {s['points']}**; not converged: "
        f"{not_converged or 'none'}; errors raised: "
        f"{len(s['failed_with_error'])}; configured problem from TV-LQR: {conf_status}; every solve converged: "
        f"{'yes' if every['holds'] else 'NO (' + str(len(every['not_converged'])) + ' of ' + str(every['solves']) + ')'}; "
        f"iterations in all: {s['total_iterations']}; trade-off monotone over the {mono['points_checked']} converged "
        f"solves{' (the configured one included)' if mono['configured_checked'] else ''}: {monotone}; "
        f"initial law {s['initial_law_s']:.1f} s, solves {s['solve_s']:.1f} s, total wall time {s['wall_time_s']:.1f} s.",
        "",
        f"| s | start | status | iterations | η_s | terminal | state attention | time attention | attention achieved | "
        f"nominal error {u} | cloud mean {u} | cloud p95 {u} | solve s |",
        "|---:|:---:|:---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]

    def row(name: str, p: AttentionPoint) -> str:
        if p.error is not None:
            return f"| {name} | {p.start} | error: {p.error} | | | | | | | | | | |"
        return (f"| {name} | {p.start} | {'converged' if p.converged else p.result} | {p.iterations} | {p.eta:.5g} | "
                f"{p.terminal:.4g} | {p.state_attention_achieved:.4g} | {p.time_attention_achieved:.4g} | "
                f"{p.attention:.5g} | {p.error_nominal:.4g} | {p.error_cloud_mean:.4g} | {p.error_cloud_p95:.4g} | "
                f"{p.solve_s:.1f} |")

    lines += [row(f"**{p.weight:.4g}**" if p.configured else f"{p.weight:.4g}", p) for p in points]
    lines.append(row("1, configured problem from TV-LQR (= solve CONFIG)", conf))
    lines.append(
        f"| TV-LQR (start) | | | | | {ref['terminal']:.4g} | {ref['state_attention']:.4g} | {ref['time_attention']:.4g} | "
        f"{ref['attention']:.5g} | {ref['error_nominal']:.4g} | {ref['error_cloud_mean']:.4g} | {ref['error_cloud_p95']:.4g} | |")
    return "\n".join(lines) + "\n"


def _figure(points: Sequence[AttentionPoint], conf: AttentionPoint, ref: dict, s: dict, out: Path,
            error_label: str = "terminal error") -> list[Path]:
    """Three panels: (a) the front with the TV-LQR start (log–log; the start's attention is
    usually far from the front's), (b) the front alone, each point labelled with s, and the
    configured problem solved from TV-LQR, (c) the attention achieved and the terminal term
    against s. Colour: s; hollow: not converged."""

    u = s["error_unit"]
    ok = [p for p in points if p.error is None]
    fig = Figure(figsize=(16.0, 5.2), layout="constrained")
    FigureCanvasAgg(fig)
    ax, zx, bx = fig.subplots(1, 3, width_ratios=(1.0, 1.25, 1.0))
    weights = np.array([p.weight for p in ok]) if ok else np.array([1.0])
    norm = LogNorm(vmin=weights.min(), vmax=max(weights.max(), weights.min() * 10))
    colours = ScalarMappable(norm=norm, cmap="viridis")
    pos = lambda x: max(x, 1e-12)  # a log axis: an exactly zero error is drawn at the floor
    ylabel = f"{error_label} at T ({u})"

    def front(axis, size: float) -> None:
        for key, marker, ls in (("error_nominal", "o", "-"), ("error_cloud_p95", "s", "--")):
            xs, ys = [p.attention for p in ok], [pos(getattr(p, key)) for p in ok]
            axis.plot(xs, ys, ls, color="0.6", lw=0.8, zorder=1)
            for p, x, y in zip(ok, xs, ys):
                c = colours.to_rgba(p.weight)
                axis.plot(x, y, marker, ms=size * (1.25 if p.configured else 1.0), zorder=3,
                          mfc=c if p.converged else "none", mec="k" if p.converged else c,
                          mew=0.6 if p.converged else 1.8)
        axis.set_yscale("log")
        axis.set_ylabel(ylabel)
        axis.grid(alpha=0.3, which="both")

    front(ax, 5.5)
    for key, marker in (("error_nominal", "*"), ("error_cloud_p95", "P")):
        ax.plot(ref["attention"], pos(ref[key]), marker, ms=13 if marker == "*" else 10, color="#d62728", mec="k",
                mew=0.6, zorder=5 if marker == "*" else 4)
    ax.annotate("TV-LQR start", (ref["attention"], pos(ref["error_nominal"])), textcoords="offset points",
                xytext=(-8, 8), ha="right", fontsize=8, color="#d62728")
    ax.set_xscale("log")
    ax.set_xlabel("attention achieved (state + time attention at s = 1)")
    ax.set_title("(a) the sweep's laws and the TV-LQR start", fontsize=9)
    ax.legend(handles=[
        Line2D([], [], ls="-", marker="o", color="0.4", mfc="0.6", label="nominal path"),
        Line2D([], [], ls="--", marker="s", color="0.4", mfc="0.6", label="cloud p95"),
        Line2D([], [], ls="", marker="o", color="0.4", mfc="none", mew=1.8, label="not converged (hollow)"),
        Line2D([], [], ls="", marker="*", ms=11, color="#d62728", mec="k", label="TV-LQR, nominal"),
        Line2D([], [], ls="", marker="P", ms=10, color="#d62728", mec="k", label="TV-LQR, cloud p95"),
    ], fontsize=7.5, loc="best")

    front(zx, 7.0)
    for p in ok:  # labels above the cloud p95 points: that series is ordered in s along the front
        zx.annotate(f"s={p.weight:.2g}", (p.attention, pos(p.error_cloud_p95)),
                    textcoords="offset points", xytext=(2, 7), rotation=45, rotation_mode="anchor",
                    fontsize=7, color="0.1", fontweight="bold" if p.configured else "normal")
    xs = [p.attention for p in ok]
    shown = [pos(getattr(p, k)) for p in ok for k in ("error_nominal", "error_cloud_p95")]
    shown += [pos(ref["error_nominal"]), pos(ref["error_cloud_p95"])]  # the TV-LQR levels stay on the axis
    has_conf = conf.error is None
    if has_conf:  # the configured problem from TV-LQR: where `minattention solve CONFIG` ends
        for key in ("error_nominal", "error_cloud_p95"):
            zx.plot(conf.attention, pos(getattr(conf, key)), "D", ms=9, zorder=4, mec="#d62728",
                    mfc="none", mew=1.6 if conf.converged else 0.8, ls="")
        xs = xs + [conf.attention]
        shown += [pos(conf.error_nominal), pos(conf.error_cloud_p95)]
    if xs and max(xs) > 3 * min(xs):
        zx.set_xscale("log")
    zx.set_ylim(min(shown) / 2, max(shown) * 5)  # room for the labels above the highest points
    zx.axhline(pos(ref["error_nominal"]), color="#d62728", ls=":", lw=1)
    zx.axhline(pos(ref["error_cloud_p95"]), color="#d62728", ls="-.", lw=1)
    zx.legend(handles=[
        Line2D([], [], ls="-", marker="o", color="0.4", mfc="0.6", label="nominal path"),
        Line2D([], [], ls="--", marker="s", color="0.4", mfc="0.6", label="cloud p95"),
        Line2D([], [], ls=":", color="#d62728", label=f"TV-LQR nominal error (attention {ref['attention']:.3g}, panel a)"),
        Line2D([], [], ls="-.", color="#d62728", label="TV-LQR cloud p95"),
        *([Line2D([], [], ls="", marker="D", ms=8, mec="#d62728", mfc="none", mew=1.6,
                  label="s = 1 solved from TV-LQR (solve CONFIG)")] if has_conf else []),
    ], fontsize=7.5, loc="best")
    zx.set_xlabel("attention achieved (state + time attention at s = 1, units of η)")
    zx.set_title("(b) the front: accuracy against attention, one point per weight s", fontsize=9)
    fig.colorbar(colours, ax=zx, label="attention weight s", pad=0.01)

    if ok:
        w = [p.weight for p in ok]
        bx.plot(w, [p.attention for p in ok], "-", color="#1f77b4", lw=1, label="attention achieved (at s = 1)")
        bx.plot(w, [pos(p.terminal) for p in ok], "-", color="#ff7f0e", lw=1, label="terminal term of η")
        for p in ok:
            for y, c, m in ((p.attention, "#1f77b4", "o"), (pos(p.terminal), "#ff7f0e", "s")):
                bx.plot(p.weight, y, m, color=c, mfc=c if p.converged else "none", mew=1.5, ms=5.5)
    bx.axhline(ref["attention"], color="#1f77b4", ls=":", lw=1, label="TV-LQR attention")
    bx.axhline(pos(ref["terminal"]), color="#ff7f0e", ls=":", lw=1, label="TV-LQR terminal term")
    bx.axvline(1.0, color="0.5", lw=0.8)
    bx.set_xscale("log")
    bx.set_yscale("log")
    bx.set_xlabel("attention weight s (1: the configured problem)")
    bx.set_ylabel("units of η")
    mono = s["monotone"]
    bx.set_title(f"(c) the two terms against s (monotone: "
                 f"{'not checked' if mono['holds'] is None else 'yes' if mono['holds'] else 'NO'}; "
                 f"{s['converged']}/{s['points']} converged)", fontsize=9)
    bx.grid(alpha=0.3, which="both")
    bx.legend(fontsize=7.5, loc="best")
    fig.suptitle(f"Attention sweep of {s['config']} ({s['system']}, {s['particles']} particles, warm start "
                 f"{s['warm_start']}): s multiplies both attention terms, s = 1 is the configuration", fontsize=10)

    return _save(fig, out, ATTENTION_SWEEP_FIGURE, dpi=130)  # atomic, like every figure

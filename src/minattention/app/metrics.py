"""What a run measures and writes: ``result.json``, ``law.npz``, ``config.json``.

Shapes: T intervals (T+1 grid points), n states, m controls, p outputs, N particles (the arm:
n = p = 4, m = 2). A system other than the arm has ``terminal_error_output`` (‖φ(x_T) − φ_f‖)
in place of the hand's ``terminal_error_position_m`` / ``terminal_error_velocity_mps``,
``goal_state`` in place of ``joint_goal``, and a ``system`` entry says which system ran.

``law.npz`` (all float64)
    ``t`` [T+1]; ``K`` [T+1, m, n], ``v`` [T+1, m] the converged law; ``x`` [T+1, n], ``u`` [T, m]
    its nominal path from x_init (held controls); ``K0``, ``v0`` the initial law, ``x0``, ``u0``
    the initial law's nominal path; ``x_star`` [T+1, n], ``u_star`` [T, m] the iLQR reference
    (x*, u*); ``goal_state`` [n] the state the initial law's start heads for (the arm: also
    ``joint_goal``, the inverse-kinematics goal state of the elbow used); ``goal`` φ_f [p]; ``x_init`` [n]; ``eta`` [iterations + 1] the cost history; ``particles`` [N, T+1, n]
    and ``particles0`` the particle cloud under the converged and the initial law.

``result.json``
    ``experiment``, ``solver`` (its options), ``converged``, ``result`` (the
    :class:`~minattention.Status` member, lower case), ``status`` (its message and the numbers),
    ``iterations``, ``cost_history`` (η of the start law, then after each accepted iteration),
    ``cost_terms`` (by term: ``initial_law`` the TV-LQR law; ``start`` the law the solver starts
    from, the TV-LQR law projected on the solver's basis; ``final``), ``terminal_error_position_m`` and ``terminal_error_velocity_mps`` (``nominal``: the
    path from x_init; ``particle_mean``: the mean over the particle cloud; both for the
    converged law and, under ``initial_law_*``, for the initial one), ``feedforward_feedback``
    (‖v(t)‖ and ‖K(t)x(t)‖ on the nominal path at the T applied samples, and where they cross),
    ``runtime_s``, ``particles``, ``seed``, ``resumed``, ``versions``, ``claims`` (see
    :func:`measure_claims`), ``config`` (the resolved configuration), ``files``.

Both are made by :class:`minattention.app.run.RunResult` (``to_json``, ``arrays``) from the run's
trajectories; this module holds the file I/O and the measurements.

All files are written atomically (temporary file in the same folder, then rename), so an
interrupted run never leaves a half-written file.
"""

from __future__ import annotations

import platform
from typing import Any

import numpy as np

from .._terms import format_terms
from .files import (CHECKPOINT_FILE, CONFIG_FILE, LAW_FILE, LAW_KEYS, RESULT_FILE, _jsonable, read_json,
                    read_law, write_json, write_npz)

__all__ = [
    "RESULT_FILE",
    "LAW_FILE",
    "CONFIG_FILE",
    "CHECKPOINT_FILE",
    "versions",
    "feedforward_feedback",
    "crossings",
    "about_goal",
    "measure_claims",
    "write_json",
    "write_npz",
    "read_json",
    "read_law",
    "format_claims",
    "variable_labels",
]

def variable_labels(result: dict, kind: str, count: int) -> list[str]:
    """Labels ``"name (unit)"`` of the ``count`` states (``kind="state"``) or controls
    (``"control"``) of a run, from ``result["system"]``'s ``state_names`` / ``state_units`` (or
    ``control_...``): x1..xn / u1..um where the names are missing, the name alone where a unit is
    missing or empty."""
    info = result.get("system") or {}
    names = info.get(f"{kind}_names")
    if not names or len(names) != count:
        names = [f"{'x' if kind == 'state' else 'u'}{i + 1}" for i in range(count)]
    units = info.get(f"{kind}_units")
    if not units or len(units) != count:
        units = [""] * count
    return [f"{name} ({unit})" if unit else str(name) for name, unit in zip(names, units)]


def versions() -> dict[str, str]:
    """Versions of minattention, jax, jaxlib, numpy, scipy, matplotlib and Python."""
    import jax  # here: the figure helper imports this module and never jax
    import jaxlib  # here: as jax
    import matplotlib  # here: as jax
    import scipy  # here: as jax

    from .. import __version__  # here: the package's __init__ imports jax

    return {
        "minattention": __version__, "jax": jax.__version__, "jaxlib": jaxlib.__version__,
        "numpy": np.__version__, "scipy": scipy.__version__, "matplotlib": matplotlib.__version__,
        "python": platform.python_version(),
    }



# ----------------------------------------------------------------------------------- measuring
def crossings(t: np.ndarray, a: np.ndarray, b: np.ndarray) -> list[dict[str, Any]]:
    """Times where ``a − b`` changes sign (linear interpolation between grid points).

    Returns a list of ``{"t": time, "to": "b"}`` (b overtakes a) or ``{"t": ..., "to": "a"}``.
    """
    d = np.asarray(a, float) - np.asarray(b, float)
    out = []
    for k in range(len(d) - 1):
        if d[k] == 0.0 and k > 0:
            continue
        if d[k] * d[k + 1] < 0 or (d[k + 1] == 0.0 and d[k] != 0.0):
            frac = d[k] / (d[k] - d[k + 1])
            out.append({"t": float(t[k] + frac * (t[k + 1] - t[k])), "to": "b" if d[k] > 0 else "a"})
    return out


def feedforward_feedback(t: np.ndarray, K: np.ndarray, v: np.ndarray, x: np.ndarray) -> dict[str, Any]:
    """‖v(t_k)‖ and ‖K(t_k) x(t_k)‖ (N·m) on a path at the T applied samples, and their crossings.

    Args:
        t: the time grid [T+1] (s). K [T+1, m, n], v [T+1, m], x [T+1, n] (or their first T
            samples): the law and the path. u_k = K_k x_k + v_k is held over [t_k, t_{k+1}),
            so only k < T is ever applied; the grid point t_T is left out of every number.

    Returns:
        ``t_s``, ``v_norm``, ``Kx_norm`` [T] at the applied samples; ``crossings``: every sign
        change of ‖v‖ − ‖Kx‖ (linear interpolation between samples) with its direction
        (``"feedback"``: ‖Kx‖ overtakes; ``"feedforward"``); ``crossing_time_s``: the first
        where feedback overtakes (None if it never does); ``first_quarter`` / ``last_quarter``:
        means over the applied samples with t_k ≤ T/4 and t_k ≥ 3T/4.
    """
    t = np.asarray(t, float)
    T = t.shape[0] - 1
    ts = t[:T]
    v_norm = np.linalg.norm(np.asarray(v)[:T], axis=1)
    kx_norm = np.linalg.norm(np.einsum("kmn,kn->km", np.asarray(K)[:T], np.asarray(x)[:T]), axis=1)
    cr = [{"t_s": c["t"], "overtakes": "feedback" if c["to"] == "b" else "feedforward"}
          for c in crossings(ts, v_norm, kx_norm)]
    first = next((c["t_s"] for c in cr if c["overtakes"] == "feedback"), None)
    T0, T1 = t[0], t[-1]
    q1 = ts <= T0 + 0.25 * (T1 - T0) + 1e-12
    q4 = ts >= T0 + 0.75 * (T1 - T0) - 1e-12
    return {
        "t_s": ts, "v_norm": v_norm, "Kx_norm": kx_norm,
        "crossing_time_s": first, "crossings": cr,
        "first_quarter": {"mean_v_norm": float(v_norm[q1].mean()), "mean_Kx_norm": float(kx_norm[q1].mean())},
        "last_quarter": {"mean_v_norm": float(v_norm[q4].mean()), "mean_Kx_norm": float(kx_norm[q4].mean())},
    }


def about_goal(t: np.ndarray, K: np.ndarray, v: np.ndarray, x: np.ndarray, x_goal: np.ndarray) -> dict[str, Any]:
    """The same comparison for the law written about the goal state x_f (a second reading).

    ``u = K x + v = K (x − x_f) + (v + K x_f)``: feedback ‖K(t)(x(t) − x_f)‖ against the
    open-loop part ‖v(t) + K(t) x_f‖. With ``x`` absolute, ‖Kx‖ and ‖v‖ both grow with the
    gains wherever x is far from 0 and largely cancel; about x_f they do not. Reported next to
    :func:`feedforward_feedback`, not in the claims.
    """
    K, v, x, xg = (np.asarray(a, float) for a in (K, v, x, x_goal))
    v_goal = v + np.einsum("kmn,n->km", K, xg)
    out = feedforward_feedback(t, K, v_goal, x - xg)
    out["note"] = "u = K (x - x_f) + (v + K x_f): v_norm = |v + K x_f|, Kx_norm = |K (x - x_f)|"
    return out


def measure_claims(result: dict[str, Any], report) -> dict[str, Any]:
    """The paper's claims, measured from a result dict (reported, never asserted).

    * ``reaches_goal``: the ``report``'s headline terminal error of the converged path (the
      arm's hand position in mm, else ‖φ(x_T) − φ_f‖ in output units), the initial law's, and
      whether the converged one is below the report's threshold
      (:class:`~minattention.experiments.Report`).
    * ``cost_decreases``: whether η fell on every accepted iteration, with counts.
    * ``feedforward_to_feedback``: ‖v‖ against ‖Kx‖ on the nominal path in the first and last
      quarter (applied samples only, k < T), the first crossing, every crossing, and four
      booleans reading them.
    """
    eta = np.asarray(result["cost_history"], float)
    steps = np.diff(eta)
    ff = result["feedforward_feedback"]
    a, b = ff["first_quarter"], ff["last_quarter"]
    h = report.headline
    err, sfx, scale = result[h.result_key], report.claims_suffix, report.error_scale
    nominal = scale * err["nominal"]
    reaches = {
        f"nominal_{h.name}_error{sfx}": nominal,
        f"particle_mean_{h.name}_error{sfx}": scale * err["particle_mean"],
        f"initial_law_nominal_{h.name}_error{sfx}": scale * err["initial_law_nominal"],
        f"threshold{sfx}": report.threshold,
        "within_threshold": bool(nominal <= report.threshold),
    }
    return {
        "reaches_goal": reaches,
        "cost_decreases": {
            "every_accepted_iteration": bool(np.all(steps < 0)) if steps.size else None,
            "accepted_iterations": int(steps.size),
            "decreasing_iterations": int(np.sum(steps < 0)),
            "non_decreasing_iterations": int(np.sum(steps >= 0)),
            "start_eta": float(eta[0]),
            "initial_law_eta": _total(result, "initial_law"),
            "final_eta": float(eta[-1]),
        },
        "feedforward_to_feedback": {
            "first_quarter_mean_v_norm": a["mean_v_norm"],
            "first_quarter_mean_Kx_norm": a["mean_Kx_norm"],
            "last_quarter_mean_v_norm": b["mean_v_norm"],
            "last_quarter_mean_Kx_norm": b["mean_Kx_norm"],
            "feedforward_dominates_first_quarter": bool(a["mean_v_norm"] > a["mean_Kx_norm"]),
            "feedback_dominates_last_quarter": bool(b["mean_Kx_norm"] > b["mean_v_norm"]),
            "feedforward_fades": bool(b["mean_v_norm"] < a["mean_v_norm"]),
            "feedback_grows": bool(b["mean_Kx_norm"] > a["mean_Kx_norm"]),
            "crossing_time_s": ff["crossing_time_s"],
            "crossings_s": [c["t_s"] for c in ff.get("crossings", [])],
        },
    }


def _total(result: dict[str, Any], which: str) -> float | None:
    value = (result.get("cost_terms", {}).get(which) or {}).get("total")
    return None if value is None else float(value)


def _crossing_text(info: dict[str, Any]) -> str:
    cr = info.get("crossings")
    if cr is None:  # an older result.json: the first crossing only
        cross = info.get("crossing_time_s")
        return "none" if cross is None else f"t = {cross:.4f} s"
    if not cr:
        return "none"
    return ", ".join(f"{c['t_s']:.3f} s ({c['overtakes']} overtakes)" for c in cr)


def _goal_line(result: dict[str, Any], unit: str) -> str:
    g = result.get("feedforward_feedback_about_goal")
    if not g:
        return "  (no about-goal reading)"
    a, b = g["first_quarter"], g["last_quarter"]
    return (
        f"  second reading, about the goal state (u = K(x - x_f) + (v + K x_f)): first quarter "
        f"|v + K x_f| {a['mean_v_norm']:.3f} vs |K(x - x_f)| {a['mean_Kx_norm']:.3f}{unit}; last quarter "
        f"{b['mean_v_norm']:.3f} vs {b['mean_Kx_norm']:.3f}{unit}; crossings: " + _crossing_text(g)
    )


def eta_line(label: str, terms: dict[str, Any]) -> str:
    """``"  eta  LABEL  total (terminal ..., attn_x ..., attn_t ..., bounds ...)"``: η and every
    term of it (an ``AttentionTerms`` dict; a zero term beyond the paper's three left out), so
    the printed terms add up to the total."""

    total = float("nan") if terms.get("total") is None else float(terms["total"])
    return f"  eta  {label:<24} {total:.5e} ({format_terms(terms)})"


def format_claims(result: dict[str, Any], report) -> str:
    """A few lines summarising a result's measured numbers and claims (for the terminal), in the
    terms of its :class:`~minattention.experiments.Report`."""
    c = result["claims"]
    g, d, f = c["reaches_goal"], c["cost_decreases"], c["feedforward_to_feedback"]
    terms = result["cost_terms"]
    rt = result["runtime_s"]
    unit = report.control_suffix
    h, sfx, fmt = report.headline, report.claims_suffix, report.claims_format.format
    eu = f" {report.error_unit}" if sfx else ""
    others = "".join(f", {p.name} error {result[p.result_key]['nominal']:.4f} {p.unit}" for p in report.parts[1:])
    reach = (f"  claim: path reaches the goal: nominal {report.claims_label} {fmt(g[f'nominal_{h.name}_error{sfx}'])}{eu} "
             f"(initial law {fmt(g[f'initial_law_nominal_{h.name}_error{sfx}'])}{eu}; particle mean "
             f"{fmt(g[f'particle_mean_{h.name}_error{sfx}'])}{eu}){others} -> within {g[f'threshold{sfx}']:g}{eu}: "
             f"{g['within_threshold']}")

    lines = [
        f"{result['experiment']}: solver {result['solver']['solver']}, {result['status']} after "
        f"{result['iterations']} iterations",
        eta_line("initial law (TV-LQR)", terms["initial_law"]),
        eta_line("start (TV-LQR projected)", terms["start"]),
        eta_line("final", terms["final"]),
        reach,
        "  claim: cost falls every accepted iteration: "
        + (f"{d['every_accepted_iteration']} ({d['decreasing_iterations']} of {d['accepted_iterations']})"
           if d["accepted_iterations"] else "n/a (no iteration was accepted)"),
        f"  claim: feedforward dominates early / feedback late: first quarter |v| {f['first_quarter_mean_v_norm']:.3f} "
        f"vs |Kx| {f['first_quarter_mean_Kx_norm']:.3f}{unit}; last quarter |v| {f['last_quarter_mean_v_norm']:.3f} "
        f"vs |Kx| {f['last_quarter_mean_Kx_norm']:.3f}{unit} (applied samples k < T); crossings: "
        + _crossing_text(result["feedforward_feedback"]),
        f"         feedforward dominates first quarter: {f['feedforward_dominates_first_quarter']}, "
        f"feedback dominates last quarter: {f['feedback_dominates_last_quarter']}, "
        f"|v| fades: {f['feedforward_fades']}, |Kx| grows: {f['feedback_grows']}",
        _goal_line(result, unit),
        "  runtime: " + ", ".join(f"{k} {v:.1f} s" for k, v in rt.items()),
    ]
    return "\n".join(lines)

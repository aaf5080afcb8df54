"""Figures of a run for a system other than the arm, from its saved files.

Colours as in :mod:`minattention.app.figures.plots`: initial (TV-LQR) law **red**, converged law **blue**;
x_init a circle, the goal state a box.

* ``states`` — every state coordinate against t: the nominal paths under both laws, the
  converged law's particle cloud (5–95 % band) and the goal state.
* ``controls`` — u_i(t) on the nominal paths (the applied sat(Kx + v) of a saturated plant,
  else the commanded u = Kx + v, which is applied as it is; the control bounds dashed),
  ‖K(t)‖_F and ‖v(t)‖.
* ``feedforward_feedback`` — ‖v‖ against ‖Kx‖ on the nominal path, and about the goal state.
* ``cost`` — η against the iteration and its terms (:func:`minattention.app.figures.plots.fig3`).
* ``cloud`` — the particle cloud in two state coordinates (``result["system"]
  ["plot_coordinates"]``) at several times, under both laws.

States and controls are labelled with the system's ``state_names`` / ``state_units`` and
``control_names`` / ``control_units`` (saved in ``result["system"]``), else x1..xn, u1..um.

The arm keeps its own figures (:mod:`minattention.app.figures.plots`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np
from matplotlib import colormaps

from .base import (BLUE, RED, _FORMATS, _draw_control_bounds, _held, _new_figure, _save, _title, control_bounds,
                    control_kind, feedforward_feedback_terms, fig3, variable_labels)

__all__ = ["draw_general", "general_steps", "fig_states", "fig_controls", "fig_feedforward_feedback_general", "fig_cloud",
           "states_figure", "controls_figure", "cloud_figure", "GENERAL_FIGURES"]

GENERAL_FIGURES = ("states", "controls", "feedforward_feedback", "cost", "cloud")


def _names(result: dict, n: int) -> list[str]:
    """"name (unit)" of each state (the system's ``state_names`` / ``state_units``; x1..xn)."""
    return variable_labels(result, "state", n)


def _grid(k: int) -> tuple[int, int]:
    cols = min(k, 3)
    return (k + cols - 1) // cols, cols


def fig_states(law: dict, result: dict, out_dir: Path, stem: str = "states", formats=_FORMATS) -> list[Path]:
    return _save(states_figure(law, result), out_dir, stem, formats)


def states_figure(law: dict, result: dict):
    """The figure of :func:`fig_states` (a matplotlib ``Figure``, not saved): one panel per state,
    titled and y-labelled with the state's name and unit."""
    t, x, x0, cloud = law["t"], law["x"], law["x0"], law["particles"]
    n = x.shape[1]
    names = _names(result, n)
    rows, cols = _grid(n)
    fig = _new_figure(3.4 * cols, 2.6 * rows + 0.6)
    axes = np.atleast_1d(fig.subplots(rows, cols, sharex=True)).ravel()
    lo, hi = np.percentile(cloud, [5, 95], axis=0)
    for i in range(n):
        ax = axes[i]
        ax.fill_between(t, lo[:, i], hi[:, i], color=BLUE, alpha=0.18, lw=0, label="cloud 5–95 %, converged")
        ax.plot(t, x0[:, i], "-", color=RED, lw=1.5, label="initial law")
        ax.plot(t, x[:, i], "-", color=BLUE, lw=1.8, label="converged law")
        ax.plot(t[0], law["x_init"][i], "o", mfc="none", mec="k", ms=8)
        if "goal_state" in law:
            ax.plot(t[-1], law["goal_state"][i], "s", mfc="none", mec="k", ms=8)
        ax.set_title(names[i], fontsize=10)
        ax.set_ylabel(names[i])
        ax.grid(alpha=0.3)
    for ax in axes[n:]:
        ax.set_visible(False)
    for ax in axes[max(0, n - cols):n]:
        ax.set_xlabel("t (s)")
    axes[0].legend(fontsize=7, loc="best")
    fig.suptitle(f"{_title(result)}: states on the nominal path (circle x_init, box goal state)")
    return fig


def fig_controls(law: dict, result: dict, out_dir: Path, stem: str = "controls", formats=_FORMATS) -> list[Path]:
    return _save(controls_figure(law, result), out_dir, stem, formats)


def controls_figure(law: dict, result: dict):
    """The figure of :func:`fig_controls` (not saved): each control against t, labelled with its
    name and unit and with what is drawn — the applied sat(Kx + v) of a saturated plant, else the
    commanded u = Kx + v (= applied) — and its bounds as dashed lines; then ‖K‖ and ‖v‖."""
    t = law["t"]
    m = law["u"].shape[1]
    labels = variable_labels(result, "control", m)
    lower, upper, saturated = control_bounds(result, m)
    kind = control_kind(result, m)
    panels = m + 2
    rows, cols = _grid(panels)
    fig = _new_figure(3.6 * cols, 2.7 * rows + 0.6)
    axes = np.atleast_1d(fig.subplots(rows, cols, sharex=True)).ravel()
    for i in range(m):
        ax = axes[i]
        ax.step(t[:-1], law["u0"][:, i], where="post", color=RED, lw=1.5, label="initial")
        ax.step(t[:-1], law["u"][:, i], where="post", color=BLUE, lw=1.7, label="converged")
        _draw_control_bounds(ax, lower[i], upper[i])
        ax.set_title(f"{labels[i]} on the nominal path", fontsize=10)
        ax.set_ylabel(f"{labels[i]}, {kind}")
    ax = axes[m]
    ax.set_yscale("log")
    _held(ax, t, np.linalg.norm(law["K0"], axis=(1, 2)), color=RED, lw=1.5, label="initial", log=True)
    _held(ax, t, np.linalg.norm(law["K"], axis=(1, 2)), color=BLUE, lw=1.7, label="converged", log=True)
    ax.set_title("$\\|K(t)\\|_F$", fontsize=10)
    ax = axes[m + 1]
    _held(ax, t, np.linalg.norm(law["v0"], axis=1), color=RED, lw=1.5, label="initial")
    _held(ax, t, np.linalg.norm(law["v"], axis=1), color=BLUE, lw=1.7, label="converged")
    ax.set_title("$\\|v(t)\\|$", fontsize=10)
    for ax in axes[:panels]:
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    for ax in axes[panels:]:
        ax.set_visible(False)
    for ax in axes[max(0, panels - cols):panels]:
        ax.set_xlabel("t (s)")
    shown = "applied u = sat(Kx + v)" if saturated else "u = Kx + v, commanded (= applied)"
    fig.suptitle(f"{_title(result)}: controls ({shown}), feedback gain and feedforward")
    return fig


def fig_feedforward_feedback_general(law: dict, result: dict, out_dir: Path, stem: str = "feedforward_feedback",
                                     formats=_FORMATS) -> list[Path]:
    t, xg = law["t"], law["goal_state"]
    units = set((result.get("system") or {}).get("control_units") or [""])
    unit = f"control units ({units.pop()})" if len(units) == 1 and "" not in units else "control units"
    fig = _new_figure(10.0, 4.2)
    axes = fig.subplots(1, 2)
    for panel, ax in enumerate(axes):
        for K, v, x, color, name in ((law["K0"], law["v0"], law["x0"], RED, "initial"),
                                     (law["K"], law["v"], law["x"], BLUE, "converged")):
            ff, fb, labels = feedforward_feedback_terms(K, v, x, xg, about_goal=panel == 1)
            ax.set_yscale("log")
            _held(ax, t, ff, "-", color=color, lw=1.8, label=f"{labels[0]} feedforward, {name}", log=True)
            _held(ax, t, fb, "--", color=color, lw=1.8, label=f"{labels[1]} feedback, {name}", log=True)
        ax.set_xlabel("t (s); held over the T applied samples (t = T is never applied)")
        ax.set_ylabel(unit)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    axes[0].set_title("(a) u = K x + v, on the nominal path", fontsize=10)
    axes[1].set_title("(b) about the goal state: u = K (x − x_f) + (v + K x_f)", fontsize=10)
    fig.suptitle(f"{_title(result)}: feedforward and feedback terms")
    return _save(fig, out_dir, stem, formats)


def fig_cloud(law: dict, result: dict, out_dir: Path, stem: str = "cloud", formats=_FORMATS,
              snapshots: int = 6) -> list[Path]:
    return _save(cloud_figure(law, result, snapshots), out_dir, stem, formats)


def cloud_figure(law: dict, result: dict, snapshots: int = 6):
    """The figure of :func:`fig_cloud` (not saved); its axes are labelled with the two states'
    names and units."""
    n = law["x"].shape[1]
    i, j = (result.get("system") or {}).get("plot_coordinates") or (0, 1 if n > 1 else 0)
    names = _names(result, n)
    t = law["t"]
    ks = np.unique(np.linspace(0, t.shape[0] - 1, snapshots).round().astype(int))
    fig = _new_figure(10.0, 4.6)
    axes = fig.subplots(1, 2, sharex=True, sharey=True)

    cmap = colormaps["viridis"]
    for ax, key, path_key, color, name in ((axes[0], "particles0", "x0", RED, "initial law"),
                                           (axes[1], "particles", "x", BLUE, "converged law")):
        cloud = law[key]
        for c, k in enumerate(ks):
            ax.scatter(cloud[:, k, i], cloud[:, k, j], s=4, color=cmap(c / max(1, ks.size - 1)), alpha=0.6,
                       label=f"t = {t[k]:.2f} s")
        ax.plot(law[path_key][:, i], law[path_key][:, j], "-", color=color, lw=1.5, label=f"nominal, {name}")
        ax.plot(law["x_init"][i], law["x_init"][j], "o", mfc="none", mec="k", ms=10, mew=1.6)
        if "goal_state" in law:
            ax.plot(law["goal_state"][i], law["goal_state"][j], "s", mfc="none", mec="k", ms=10, mew=1.6)
        ax.set_xlabel(names[i])
        ax.set_ylabel(names[j])
        ax.set_title(f"particle cloud, {name} ({cloud.shape[0]} particles)", fontsize=10)
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=7, loc="best")
    fig.suptitle(f"{_title(result)}: the particle cloud over time")
    return fig


def general_steps(out_dir: str | Path, result: dict, law: dict, *,
                  formats: tuple[str, ...] = _FORMATS) -> list[tuple[str, Callable[[], list[Path]]]]:
    """The figures of a general system's run as ``(name, draw)`` pairs (as
    :func:`minattention.app.figures.plots.figure_steps`: one step each, so two processes can share them)."""
    out_dir = Path(out_dir)
    return [
        ("states", lambda: fig_states(law, result, out_dir, formats=formats)),
        ("controls", lambda: fig_controls(law, result, out_dir, formats=formats)),
        ("feedforward_feedback", lambda: fig_feedforward_feedback_general(law, result, out_dir, formats=formats)),
        ("cost", lambda: fig3(result, out_dir, stem="cost", formats=formats)),
        ("cloud", lambda: fig_cloud(law, result, out_dir, formats=formats)),
    ]


def draw_general(out_dir: str | Path, result: dict, law: dict, *, formats: tuple[str, ...] = _FORMATS) -> list[Path]:
    """Every figure of a general system's run into ``out_dir``; returns the paths written."""
    return [p for _, draw in general_steps(out_dir, result, law, formats=formats) for p in draw()]

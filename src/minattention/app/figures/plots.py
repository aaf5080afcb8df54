"""The figure sets of a run, from its saved files (``result.json``, ``law.npz``, ``config.json``).

A run's report (:class:`minattention.experiments.Report`) picks the set: ``"general"``, the
figures of any system (:mod:`minattention.app.figures.general`), or ``"poses"``, the paper's
figures, for a system with a ``link_positions`` hook (the arm). Colours follow the captions:
initial law **red**, converged law **blue**; the initial state is a **circle**, the final (goal)
state a **box**. The ``"poses"`` set:

* ``fig1`` — (a) paths of the first two states (the arm: q1–q2) of the nominal motion from
  x_init under the initial and the converged law, with the start (circle) and the goal state the
  initial law headed for (box); (b) pose snapshots (``link_positions``) along the converged
  motion, start and goal end-point positions marked.
* ``fig2`` — (a) u1(t), (b) u2(t), (c) ‖K(t)‖ (Frobenius), (d) ‖v(t)‖. The control panels
  draw the control bounds of a bounded run dashed, and their axis says what is drawn: the
  **applied** sat(Kx + v) of a saturated plant, else the **commanded** u = Kx + v (= applied).
* ``fig3`` — (a) η against the iteration (iteration 0: the TV-LQR law projected on the
  solver's basis; the TV-LQR law itself is marked apart), (b) the three terms of η.
* ``fig4`` — the paper's Figure 4, Experiment 2's ``fig1``: the report names the first figure
  (``labels["first"]``), so no figure is written twice; Experiment 2's ``fig2``, ``fig3`` and
  ``fig5`` are the counterparts the paper describes in words.
* ``fig5_feedforward_feedback`` — ‖v(t)‖ and ‖K(t)x(t)‖ on the nominal path (the claim of
  Section IV that feedforward dominates early and feedback late), every crossing marked.
* the animation (the report's ``animation``, the arm's ``arm.gif``) — the converged motion's
  poses with the particle cloud's end points (~T+1 frames).

The poses are computed where the system is (:func:`pose_data`, in the run's process) and passed
in; this module imports neither jax nor the library's core, so the figure helper process draws
them too.

"Initial law" is the TV-LQR law (K0, v0) everywhere. The solver starts from its projection on
the spline basis; only ``fig3`` shows that law, and names it.

u_k = K_k x_k + v_k is held over [t_k, t_{k+1}) (sampled-data law, T samples): u, K, v and the
feedforward/feedback terms are drawn as held steps over the T applied samples. K and v at the
grid point t = T are never applied and are not drawn.

Only matplotlib's object API (``Figure`` + Agg canvas) is used: no pyplot state, no display.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from .base import (BLUE, RED, TERM_COLOURS, _FORMATS, _new_figure, _save, _title, _write_gif, check_formats, control_bounds,
                   control_kind, fig2, fig2_figure, fig3, fig_feedforward_feedback, variable_labels)
from .general import general_steps


__all__ = ["draw_all", "figure_steps", "pose_data", "FIGURE_SETS", "fig1", "fig2", "fig2_figure", "fig3",
           "fig_feedforward_feedback", "animate", "variable_labels", "control_bounds", "control_kind", "FIGURES"]

FIGURES = ("fig1", "fig2", "fig3", "fig5_feedforward_feedback")


def fig1(law: dict, result: dict, data: dict, labels: dict, out_dir: Path, stem: str = "fig1",
         formats: tuple[str, ...] = _FORMATS) -> list[Path]:
    """Paths in the first two states (a) and pose snapshots (b); see the module docstring.
    ``data``: :func:`pose_data`'s arrays; ``labels``: the report's names (``body``, ``point``,
    ``goal_note``, ``state_axes``, ``paths_title``)."""
    x_init, goal, goal_state = law["x_init"], law["goal"], law["goal_state"]
    x0, x = law["x0"], law["x"]
    body, point = labels["body"], labels["point"]
    fig = _new_figure(10.0, 4.6)
    ax, bx = fig.subplots(1, 2)

    ax.plot(x0[:, 0], x0[:, 1], "-", color=RED, lw=2, label="initial law (TV-LQR)")
    ax.plot(x[:, 0], x[:, 1], "-", color=BLUE, lw=2, label="converged law")
    ax.plot(x0[:, 0], x0[:, 1], ".", color=RED, ms=4)
    ax.plot(x[:, 0], x[:, 1], ".", color=BLUE, ms=4)
    ax.plot(x_init[0], x_init[1], "o", mfc="none", mec="k", ms=11, mew=1.8, label="initial state")
    ax.plot(goal_state[0], goal_state[1], "s", mfc="none", mec="k", ms=11, mew=1.8,
            label=f"goal {labels['goal_note']}".strip())
    ax.set_xlabel(labels["state_axes"][0])
    ax.set_ylabel(labels["state_axes"][1])
    ax.set_title(labels["paths_title"])
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)

    links, end0 = data["links"], data["links0"][:, -1]
    end = links[:, -1]
    t = law["t"]
    T1 = x.shape[0]
    idx = np.unique(np.linspace(0, T1 - 1, 11).round().astype(int))
    shades = np.linspace(0.25, 1.0, idx.size)
    for j, k in enumerate(idx):
        c = (0.12 * shades[j] + (1 - shades[j]), 0.47 * shades[j] + (1 - shades[j]), 0.71 * shades[j] + (1 - shades[j]))
        label = None
        if j == idx.size - 1:
            step = f" every {t[idx[1]] - t[idx[0]]:.3g} s" if idx.size > 1 else ""
            label = f"{body} poses{step} (light: early, dark: late)"
        bx.plot(links[k, :, 0], links[k, :, 1], "-o", color=c, lw=2, ms=3, label=label)
    bx.plot(end0[:, 0], end0[:, 1], "--", color=RED, lw=1.2, label=f"{point}, initial law (TV-LQR)")
    bx.plot(end[:, 0], end[:, 1], "-", color=BLUE, lw=1.2, label=f"{point}, converged law")
    start = data["links_init"][-1]
    bx.plot(start[0], start[1], "o", mfc="none", mec="k", ms=11, mew=1.8, label=f"initial {point} position")
    bx.plot(goal[0], goal[1], "s", mfc="none", mec="k", ms=11, mew=1.8, label=f"goal {point} position")
    base = data["links_init"][0]
    bx.plot(base[0], base[1], "k^", ms=7)
    bx.set_aspect("equal", adjustable="datalim")
    bx.set_xlabel("X (m)")
    bx.set_ylabel("Y (m)")
    bx.set_title(f"(b) {body} poses along the converged motion")
    bx.grid(alpha=0.3)
    bx.legend(loc="best", fontsize=7)
    fig.suptitle(
        f"{_title(result)}: x_init = {np.round(x_init, 3).tolist()} to φ_f = {np.round(goal, 3).tolist()}, "
        f"T = {law['t'][-1]:g} s"
    )
    return _save(fig, out_dir, stem, formats)


def animate(law: dict, result: dict, data: dict, labels: dict, out_dir: Path, name: str | None = None,
            max_frames: int = 41, dpi: int = 80) -> Path:
    """GIF of the converged motion's poses with the particle cloud's end points (blitted frames,
    Pillow); ``name`` default the report's ``animation`` (the arm's ``arm.gif``).

    The header says how much slower than real time it plays (0.5 s over ~3.4 s at 12 frames/s
    for 41 frames) and what the grey dots are: the end points of the particles, whose initial
    states are the problem's draws from ρ0, under the converged law.
    """
    name = labels["animation"] if name is None else name
    x, goal = law["x"], law["goal"]
    links, cloud_end = data["links"], data["cloud_points"]  # [T+1, k, 2], [N, T+1, 2]
    end = links[:, -1]
    t = law["t"]
    frames = np.unique(np.linspace(0, x.shape[0] - 1, min(max_frames, x.shape[0])).round().astype(int))
    fig = Figure(figsize=(4.0, 4.0))
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0.16, 0.11, 0.8, 0.72))
    reach = float(data["reach"])
    ax.set_xlim(-reach * 1.05, reach * 1.05)
    ax.set_ylim(-reach * 1.05, reach * 1.05)
    ax.set_aspect("equal")
    ax.set_xlabel("X (m)", fontsize=8)
    ax.set_ylabel("Y (m)", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.grid(alpha=0.3)
    ax.plot(end[0, 0], end[0, 1], "o", mfc="none", mec="k", ms=9, mew=1.5)
    ax.plot(goal[0], goal[1], "s", mfc="none", mec="k", ms=9, mew=1.5)
    (trace,) = ax.plot([], [], "-", color=BLUE, lw=1)
    (body_line,) = ax.plot([], [], "-o", color=BLUE, lw=3, ms=4)
    dots = ax.scatter(cloud_end[:, 0, 0], cloud_end[:, 0, 1], s=4, color="0.3", alpha=0.5)
    fps = 12
    shown, played = float(t[frames[-1]] - t[frames[0]]), frames.size / fps
    fig.text(0.5, 0.985, f"{_title(result)}: {shown:.2g} s of motion played over {played:.1f} s "
             f"({played / shown:.1f}× slower)" if shown > 0 else _title(result),
             ha="center", va="top", fontsize=8)
    fig.text(0.5, 0.945, f"blue: nominal {labels['body']}; grey: {labels['point']}s of {cloud_end.shape[0]} particles "
             "started from ρ0", ha="center", va="top", fontsize=6.5)
    title = ax.set_title("", fontsize=8)
    path = Path(out_dir) / name
    tmp = path.with_name(path.name + ".part.gif")
    # Blitting: the axes, labels and fixed markers are drawn once; each frame redraws only the
    # four moving artists on a copy of that background (a full redraw per frame, as matplotlib's
    # PillowWriter does, took ~125 ms a frame, mostly text layout).
    moving = (trace, body_line, dots, title)
    for artist in moving:
        artist.set_animated(True)
    canvas = fig.canvas
    fig.set_dpi(dpi)
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)
    images = []
    for k in frames:
        body_line.set_data(links[k, :, 0], links[k, :, 1])
        trace.set_data(end[: k + 1, 0], end[: k + 1, 1])
        dots.set_offsets(cloud_end[:, k])
        title.set_text(f"t = {t[k]:.3f} s")
        canvas.restore_region(background)
        for artist in moving:
            fig.draw_artist(artist)
        images.append(np.asarray(canvas.buffer_rgba())[..., :3].copy())
    _write_gif(tmp, images, fps)
    tmp.replace(path)
    return path


def pose_data(link_positions, law: dict) -> dict[str, np.ndarray]:
    """The arrays the ``"poses"`` set draws, from the system's ``link_positions`` hook (x [..., n]
    → points [..., k, 2], m) and ``law.npz``'s arrays: ``links`` [T+1, k, 2] of the converged
    path, ``links0`` of the initial law's, ``links_init`` [k, 2] of x_init, ``cloud_points``
    [N, T+1, 2] (the particles' last points), ``reach`` (the chain's length). Computed where the
    system is (it may need jax); the figures, drawn perhaps in another process, only read them."""
    links_init = np.asarray(link_positions(law["x_init"]))
    return {
        "links": np.asarray(link_positions(law["x"])), "links0": np.asarray(link_positions(law["x0"])),
        "links_init": links_init, "cloud_points": np.asarray(link_positions(law["particles"]))[..., -1, :],
        "reach": float(np.sum(np.linalg.norm(np.diff(links_init, axis=0), axis=-1))),
    }


# -------------------------------------------------------------------------------------- driver
def draw_all(out_dir: str | Path, result: dict, law: dict, cfg: dict, *, gif: bool = True,
             formats: tuple[str, ...] = _FORMATS, figure_set: str = "general", data: dict | None = None,
             labels: dict | None = None) -> list[Path]:
    """Every figure of a run into ``out_dir``; returns the paths written (:func:`figure_steps`).
    ``formats``: file types of the static figures (default PNG and PDF).
    """
    out_dir, formats = Path(out_dir), check_formats(formats)
    paths = []
    for name, draw in figure_steps(result, law, cfg, out_dir, gif=gif, formats=formats, figure_set=figure_set,
                                   data=data, labels=labels):
        paths += draw()
    return paths


#: The figure sets a run can draw (its report's ``figure_set``).
FIGURE_SETS = ("general", "poses")


def figure_steps(result: dict, law: dict, cfg: dict, out_dir: str | Path, *, gif: bool = True,
                 formats: tuple[str, ...] = _FORMATS, figure_set: str = "general", data: dict | None = None,
                 labels: dict | None = None) -> list[tuple[str, Any]]:
    """The figures of a run as ``(name, draw)`` pairs, ``draw()`` returning the paths written:
    what :func:`draw_all` runs, one at a time (so a caller can report progress per figure).

    ``figure_set`` (the run's report's): ``"general"``, the figures of any system
    (:mod:`minattention.app.figures.general`), or ``"poses"``, the paper's set, which needs
    ``data`` (:func:`pose_data`) and ``labels`` (the report's ``figure_labels``)."""
    out_dir = Path(out_dir)
    if figure_set not in FIGURE_SETS:
        raise ValueError(f"figure_set must be one of {FIGURE_SETS}, got {figure_set!r}")
    if figure_set == "general":
        return general_steps(out_dir, result, law, formats=formats)
    if data is None or labels is None:
        raise ValueError("the 'poses' figure set needs data (pose_data) and labels (the report's figure_labels)")
    first = labels["first"]
    steps = [
        (first, lambda: fig1(law, result, data, labels, out_dir, stem=first, formats=formats)),
        ("fig2", lambda: fig2(law, result, out_dir, formats=formats)),
        ("fig3", lambda: fig3(result, out_dir, formats=formats)),
        ("fig5_feedforward_feedback", lambda: fig_feedforward_feedback(law, result, out_dir, formats=formats)),
    ]
    if gif and labels.get("animation"):
        name = labels["animation"]
        steps.append((name, lambda: [animate(law, result, data, labels, out_dir)]))
    return steps

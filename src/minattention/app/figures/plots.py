"""The paper's figures from saved run files (``result.json``, ``law.npz``, ``config.json``).

Colours follow the captions: initial law **red**, converged law **blue**; the initial state is a
**circle**, the final (goal) state a **box**.

* ``fig1`` — (a) q1–q2 paths of the nominal motion from x_init under the initial and the
  converged law, with the start (circle) and the inverse-kinematics goal of the elbow used (box);
  (b) arm pose snapshots along the converged motion, start and goal hand positions marked.
* ``fig2`` — (a) u1(t), (b) u2(t), (c) ‖K(t)‖ (Frobenius), (d) ‖v(t)‖. The control panels
  draw the control bounds of a bounded run dashed, and their axis says what is drawn: the
  **applied** sat(Kx + v) of a saturated plant, else the **commanded** u = Kx + v (= applied).
* ``fig3`` — (a) η against the iteration (iteration 0: the TV-LQR law projected on the
  solver's basis; the TV-LQR law itself is marked apart), (b) the three terms of η.
* ``fig4`` — the paper's Figure 4: Experiment 2's joint paths and arm poses (the panels of
  ``fig1``). A run named ``experiment2`` writes ``fig4`` *instead of* ``fig1``, so no figure is
  written twice; its ``fig2``, ``fig3`` and ``fig5`` are the counterparts the paper describes in
  words ("similar characteristics to those for Experiment 1").
* ``fig5_feedforward_feedback`` — ‖v(t)‖ and ‖K(t)x(t)‖ on the nominal path (the claim of
  Section IV that feedforward dominates early and feedback late), every crossing marked.
* ``arm.gif`` — the converged motion with the particle cloud's hands (~T+1 frames).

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

from .results import variable_labels


__all__ = ["draw_all", "figure_steps", "redraw", "fig1", "fig2", "fig2_figure", "fig3", "fig_feedforward_feedback", "animate",
           "variable_labels", "control_bounds", "control_kind", "FIGURES"]

RED = "#d62728"
BLUE = "#1f77b4"
#: Colours of the three terms of η in fig3(b) (terminal, state attention, time attention).
TERM_COLOURS = ("#2ca02c", "#9467bd", "#ff7f0e")
FIGURES = ("fig1", "fig2", "fig3", "fig5_feedforward_feedback")


def _new_figure(width: float, height: float) -> Figure:
    """A figure with constrained layout and an Agg canvas (no pyplot)."""
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


_FORMATS = ("png", "pdf")


def _save(fig: Figure, out_dir: Path, stem: str, formats: tuple[str, ...] = _FORMATS, dpi: int = 150) -> list[Path]:
    paths = []
    for ext in formats:
        path = Path(out_dir) / f"{stem}.{ext}"
        tmp = path.with_name(path.name + ".part")
        fig.savefig(tmp, dpi=dpi, format=ext)
        # The constrained layout is solved at the first save; later formats keep those axes
        # positions instead of solving it again (half of a figure's time, measured).
        fig.set_layout_engine("none")
        tmp.replace(path)
        paths.append(path)
    return paths


def _links(cfg: dict) -> tuple[float, float]:
    return float(cfg["arm"]["L1"]), float(cfg["arm"]["L2"])


def _joints(states: np.ndarray, L1: float, L2: float) -> tuple[np.ndarray, np.ndarray]:
    """Elbow and hand positions [..., 2] (m) of joint states [..., ≥2]."""
    q1, q2 = states[..., 0], states[..., 1]
    elbow = np.stack([L1 * np.cos(q1), L1 * np.sin(q1)], axis=-1)
    hand = elbow + np.stack([L2 * np.cos(q1 + q2), L2 * np.sin(q1 + q2)], axis=-1)
    return elbow, hand


def _held(ax, t: np.ndarray, values: np.ndarray, *args, log: bool = False, **kwargs):
    """Draw samples ``values[k]`` (k < T) held over [t_k, t_{k+1}): a step ending at t_T.

    ``values`` may hold T or T+1 samples; a (T+1)-th (the never-applied grid point t_T) is
    ignored. ``log``: non-positive values are left out (a log axis cannot show them).
    """
    T = len(t) - 1
    y = np.asarray(values, float)[:T]
    y = np.append(y, y[-1:])
    if log:
        y = np.where(y > 1e-9, y, np.nan)
    return ax.step(t, y, *args, where="post", **kwargs)


def _title(result: dict) -> str:
    name = result.get("experiment", "")
    if name.startswith("experiment") and name[len("experiment"):].isdigit():
        return f"Experiment {name[len('experiment'):]}"
    return name


def control_bounds(result: dict, m: int) -> tuple[np.ndarray, np.ndarray, bool]:
    """``(lower [m], upper [m], applied_is_saturated)`` of a run's control bounds, from
    ``result["bounds"]`` (±inf where a component has no bound, and for a run without bounds;
    ``result.json`` stores an infinite bound as null). ``applied_is_saturated``: the plant
    applies sat(Kx + v) (``method = "saturation"``), so the saved controls are the applied,
    clipped ones; otherwise the commanded u = Kx + v is what the plant applies."""
    b = result.get("bounds") or {}

    def side(key: str, fill: float) -> np.ndarray:
        vals = b.get(key)
        if vals is None or len(vals) != m:
            return np.full(m, fill)
        return np.array([fill if v is None else float(v) for v in vals])

    lower, upper = side("control_lower", -np.inf), side("control_upper", np.inf)
    saturated = b.get("method") == "saturation" and bool(np.any(np.isfinite(lower)) or np.any(np.isfinite(upper)))
    return lower, upper, saturated


def control_kind(result: dict, m: int) -> str:
    """What the control curves of a run show: ``"applied"`` (a saturated plant: sat(Kx + v)) or
    ``"commanded (= applied)"`` (u = Kx + v, which the plant applies as it is)."""
    return "applied" if control_bounds(result, m)[2] else "commanded (= applied)"


def _draw_control_bounds(ax, lower: float, upper: float) -> None:
    """Dashed horizontal lines at a control's finite bounds (one legend entry)."""
    label = "bound"
    for value in (lower, upper):
        if np.isfinite(value):
            ax.axhline(value, color="0.3", ls="--", lw=1.1, label=label)
            label = None


# ------------------------------------------------------------------------------------ figures
def fig1(law: dict, result: dict, cfg: dict, out_dir: Path, stem: str = "fig1",
         formats: tuple[str, ...] = _FORMATS) -> list[Path]:
    """q1–q2 paths (a) and arm pose snapshots (b); see the module docstring."""
    L1, L2 = _links(cfg)
    x_init, goal, joint_goal = law["x_init"], law["goal"], law["joint_goal"]
    x0, x = law["x0"], law["x"]
    fig = _new_figure(10.0, 4.6)
    ax, bx = fig.subplots(1, 2)

    ax.plot(x0[:, 0], x0[:, 1], "-", color=RED, lw=2, label="initial law (TV-LQR)")
    ax.plot(x[:, 0], x[:, 1], "-", color=BLUE, lw=2, label="converged law")
    ax.plot(x0[:, 0], x0[:, 1], ".", color=RED, ms=4)
    ax.plot(x[:, 0], x[:, 1], ".", color=BLUE, ms=4)
    ax.plot(x_init[0], x_init[1], "o", mfc="none", mec="k", ms=11, mew=1.8, label="initial state")
    ax.plot(joint_goal[0], joint_goal[1], "s", mfc="none", mec="k", ms=11, mew=1.8,
            label=f"goal ({cfg['task']['elbow']} elbow)")
    ax.set_xlabel("$q_1$ (rad)")
    ax.set_ylabel("$q_2$ (rad)")
    ax.set_title("(a) joint paths")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)

    elbow, hand = _joints(x, L1, L2)
    t = law["t"]
    T1 = x.shape[0]
    idx = np.unique(np.linspace(0, T1 - 1, 11).round().astype(int))
    shades = np.linspace(0.25, 1.0, idx.size)
    for j, k in enumerate(idx):
        c = (0.12 * shades[j] + (1 - shades[j]), 0.47 * shades[j] + (1 - shades[j]), 0.71 * shades[j] + (1 - shades[j]))
        label = None
        if j == idx.size - 1:
            step = f" every {t[idx[1]] - t[idx[0]]:.3g} s" if idx.size > 1 else ""
            label = f"arm poses{step} (light: early, dark: late)"
        bx.plot([0, elbow[k, 0], hand[k, 0]], [0, elbow[k, 1], hand[k, 1]], "-o", color=c, lw=2, ms=3, label=label)
    _, hand0 = _joints(x0, L1, L2)
    bx.plot(hand0[:, 0], hand0[:, 1], "--", color=RED, lw=1.2, label="hand, initial law (TV-LQR)")
    bx.plot(hand[:, 0], hand[:, 1], "-", color=BLUE, lw=1.2, label="hand, converged law")
    _, hand_start = _joints(x_init, L1, L2)
    bx.plot(hand_start[0], hand_start[1], "o", mfc="none", mec="k", ms=11, mew=1.8, label="initial hand position")
    bx.plot(goal[0], goal[1], "s", mfc="none", mec="k", ms=11, mew=1.8, label="goal hand position")
    bx.plot(0, 0, "k^", ms=7)
    bx.set_aspect("equal", adjustable="datalim")
    bx.set_xlabel("X (m)")
    bx.set_ylabel("Y (m)")
    bx.set_title("(b) arm poses along the converged motion")
    bx.grid(alpha=0.3)
    bx.legend(loc="best", fontsize=7)
    fig.suptitle(
        f"{_title(result)}: x_init = {np.round(x_init, 3).tolist()} to φ_f = {np.round(goal, 3).tolist()}, "
        f"T = {law['t'][-1]:g} s"
    )
    return _save(fig, out_dir, stem, formats)


def fig2(law: dict, result: dict, out_dir: Path, stem: str = "fig2", formats: tuple[str, ...] = _FORMATS) -> list[Path]:
    """u1(t), u2(t), ‖K(t)‖, ‖v(t)‖: initial red, converged blue (:func:`fig2_figure`)."""
    return _save(fig2_figure(law, result), out_dir, stem, formats)


def fig2_figure(law: dict, result: dict) -> Figure:
    """The :class:`~matplotlib.figure.Figure` of :func:`fig2`, not saved. The control panels
    draw the control bounds dashed and say whether u is the applied (saturated plant) or the
    commanded (= applied) control."""
    t = law["t"]
    fig = _new_figure(9.0, 6.4)
    axes = fig.subplots(2, 2, sharex=True).ravel()
    lower, upper, _ = control_bounds(result, 2)
    kind = control_kind(result, 2)
    for i, ax in enumerate(axes[:2]):
        _held(ax, t, law["u0"][:, i], color=RED, lw=1.6, label="initial (TV-LQR)")
        _held(ax, t, law["u"][:, i], color=BLUE, lw=1.6, label="converged")
        _draw_control_bounds(ax, lower[i], upper[i])
        ax.set_ylabel(f"$u_{i + 1}$ (N·m), {kind}")
        ax.set_title(f"({'ab'[i]}) $u_{i + 1}(t)$ on the nominal path")
    ax = axes[2]
    _held(ax, t, np.linalg.norm(law["K0"], axis=(1, 2)), color=RED, lw=1.6, log=True, label="initial (TV-LQR)")
    _held(ax, t, np.linalg.norm(law["K"], axis=(1, 2)), color=BLUE, lw=1.6, log=True, label="converged")
    ax.set_yscale("log")
    ax.set_ylabel("$\\|K(t)\\|_F$ (N·m/rad, N·m·s/rad)")
    ax.set_title("(c) $\\|K(t)\\|$")
    ax = axes[3]
    _held(ax, t, np.linalg.norm(law["v0"], axis=1), color=RED, lw=1.6, log=True, label="initial (TV-LQR)")
    _held(ax, t, np.linalg.norm(law["v"], axis=1), color=BLUE, lw=1.6, log=True, label="converged")
    ax.set_yscale("log")
    ax.set_ylabel("$\\|v(t)\\|$ (N·m)")
    ax.set_title("(d) $\\|v(t)\\|$")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    for ax in axes[2:]:
        ax.set_xlabel("t (s)")
    fig.suptitle(f"{_title(result)}: control, feedback gain and feedforward\n"
                 f"(each sample held over [t_k, t_k+1); K and v at t = T are never applied)", fontsize=11)
    return fig


def fig3(result: dict, out_dir: Path, stem: str = "fig3", formats: tuple[str, ...] = _FORMATS) -> list[Path]:
    """(a) η against the iteration number (log scale when it spans > 20×); (b) its terms (log).

    Iteration 0 is the law the solver starts from: the TV-LQR law projected on the solver's
    basis (``cost_terms.start``). The TV-LQR law itself (``cost_terms.initial_law``, the red
    law of fig1/fig2) is marked apart in red when its η differs.
    """
    eta = np.asarray(result["cost_history"], float)
    it = np.arange(eta.size)
    fig = _new_figure(10.0, 4.2)
    ax, bx = fig.subplots(1, 2)
    ax.plot(it, eta, "-o", color=BLUE, ms=3, lw=2, label="η; iteration 0: TV-LQR projected on the solver's basis")
    terms = result.get("cost_terms", {})
    given = (terms.get("initial_law") or {}).get("total")
    if given is not None and eta.size and not np.isclose(given, eta[0], rtol=1e-9):
        ax.plot([0], [given], "*", color=RED, ms=12, ls="none", label=f"initial law (TV-LQR): η {given:.5g}")
    if np.all(eta > 0) and max(eta.max(), given or 0) > 20 * eta.min():
        ax.set_yscale("log")  # η falls by orders of magnitude: show the late iterations too
    ax.set_xlabel("iteration")
    ax.set_ylabel("attention cost η")
    ax.set_title(f"(a) η: {eta[0]:.5g} → {eta[-1]:.5g}")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper right")
    hist = result.get("cost_terms_history", {})
    styles = {"terminal": ("--", "terminal γ∫‖φ−φ_f‖²ρ"), "state_attention": (":", "state attention ∫∫‖∂u/∂x‖²ρ"),
              "time_attention": ("-.", "time attention ∫∫‖∂u/∂t‖²ρ")}
    for (key, (ls, label)), colour in zip(styles.items(), TERM_COLOURS):
        vals = np.asarray(hist.get(key, []), float)
        if vals.size == eta.size and np.all(vals > 0):
            bx.semilogy(it, vals, ls, color=colour, lw=1.8, label=label)
    bx.set_xlabel("iteration")
    bx.set_ylabel("term of η")
    bx.set_title("(b) the terms of η")
    bx.grid(alpha=0.3, which="both")
    bx.legend(fontsize=8, loc="upper right")
    solver = (result.get("solver") or {}).get("solver", result.get("method", ""))
    fig.suptitle(f"{_title(result)}: attention cost against iteration (solver {solver}, "
                 f"{result.get('particles', '?')} particles)")
    return _save(fig, out_dir, stem, formats)


def feedforward_feedback_terms(K, v, x, x_goal, *, about_goal: bool = False):
    """(‖feedforward‖ [k], ‖feedback‖ [k], their labels) of u = K x + v on a path x [k, n]; with
    ``about_goal`` the law written about the goal state: u = K (x − x_f) + (v + K x_f)."""
    if about_goal:
        return (np.linalg.norm(v + np.einsum("kmn,n->km", K, x_goal), axis=1),
                np.linalg.norm(np.einsum("kmn,kn->km", K, x - x_goal), axis=1), ("‖v + K x_f‖", "‖K (x − x_f)‖"))
    return np.linalg.norm(v, axis=1), np.linalg.norm(np.einsum("kmn,kn->km", K, x), axis=1), ("‖v‖", "‖K x‖")


def fig_feedforward_feedback(law: dict, result: dict, out_dir: Path, stem: str = "fig5_feedforward_feedback",
                             formats: tuple[str, ...] = _FORMATS) -> list[Path]:
    """‖v‖ against ‖Kx‖ on the nominal path (a), and about the goal state x_f (b); initial red, converged blue.

    Both terms are drawn as held steps over the T applied samples (k < T); every crossing of
    the converged law's two terms (``crossings`` in result.json) is marked and labelled at the
    top of the panel; the legends sit below the panels, clear of the labels.
    """
    t, xg = law["t"], law["joint_goal"]
    T = len(t) - 1
    fig = _new_figure(10.0, 5.0)
    axes = fig.subplots(1, 2, sharey=False)
    for panel, ax in enumerate(axes):
        for K, v, x, color, name in ((law["K0"], law["v0"], law["x0"], RED, "initial (TV-LQR)"),
                                     (law["K"], law["v"], law["x"], BLUE, "converged")):
            ff, fb, labels = feedforward_feedback_terms(K[:T], v[:T], x[:T], xg, about_goal=panel == 1)
            # log scale: exact zeros (e.g. K x at x = 0) are left out, not clamped
            _held(ax, t, ff, "-", color=color, lw=1.8, log=True, label=f"{labels[0]} feedforward, {name}")
            _held(ax, t, fb, "--", color=color, lw=1.8, log=True, label=f"{labels[1]} feedback, {name}")
        ax.set_yscale("log")
        key = "feedforward_feedback" if panel == 0 else "feedforward_feedback_about_goal"
        info = result.get(key) or {}
        cross = [c["t_s"] for c in info.get("crossings", [])]
        if not cross and info.get("crossing_time_s") is not None:
            cross = [info["crossing_time_s"]]
        for j, tc in enumerate(cross):
            ax.axvline(tc, color=BLUE, lw=0.8, alpha=0.6)
            # near the right edge the label goes left of its line (right of it, it ran off the axes)
            left = tc > t[0] + 0.85 * (t[-1] - t[0])
            ax.text(tc, 0.98 - 0.06 * (j % 2), f"{tc:.3f} s " if left else f" {tc:.3f} s",
                    transform=ax.get_xaxis_transform(), fontsize=8, va="top", color=BLUE,
                    ha="right" if left else "left")
        ax.set_xlabel("t (s)")
        ax.set_ylabel("N·m")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2)
        n = len(cross)
        ax.set_title(("(a) u = K x + v, on the nominal path" if panel == 0 else
                      "(b) about the goal: u = K (x − x_f) + (v + K x_f)")
                     + f"\n{n} crossing{'s' if n != 1 else ''} of the converged law's terms (vertical lines)",
                     fontsize=9)
    fig.suptitle(f"{_title(result)}: feedforward and feedback terms (held samples; t = T is never applied)")
    return _save(fig, out_dir, stem, formats)


def _write_gif(path: Path, frames: list[np.ndarray], fps: int) -> None:
    """Write RGB frames [H, W, 3] (uint8) as a looping GIF with one palette for all frames: the
    256 colours the frames use most (the flat colours, exact), every other pixel mapped to its
    nearest palette colour (antialiasing shades). Quantising every frame on its own, as
    matplotlib's PillowWriter does, cost ~20 ms a frame."""
    from PIL import Image

    stack = np.stack(frames)  # [F, H, W, 3]
    keys = (stack[..., 0].astype(np.uint32) << 16) | (stack[..., 1].astype(np.uint32) << 8) | stack[..., 2]
    colours, index, counts = np.unique(keys.ravel(), return_inverse=True, return_counts=True)
    top = np.argsort(-counts, kind="stable")[:256]  # indices into colours
    rgb = np.stack([(colours >> 16) & 255, (colours >> 8) & 255, colours & 255], axis=-1).astype(np.int32)
    palette = rgb[top]  # [≤256, 3]
    # nearest palette colour of every distinct colour (exact for the palette's own colours), in
    # chunks to bound the [colours, 256] distance table; PIL's own mapping works on
    # reduced-precision buckets and turned white into 252.
    nearest = np.concatenate([
        np.argmin(((chunk[:, None, :] - palette[None, :, :]) ** 2).sum(-1), axis=1)
        for chunk in np.array_split(rgb, max(1, -(-rgb.shape[0] // 4096)))
    ])
    index = nearest[index].reshape(keys.shape).astype(np.uint8)
    flat_palette = palette.astype(np.uint8).ravel().tolist()
    height, width = keys.shape[1:]
    images = []
    for frame_index in index:
        im = Image.frombytes("P", (width, height), np.ascontiguousarray(frame_index).tobytes())
        im.putpalette(flat_palette)
        images.append(im)
    images[0].save(path, format="GIF", save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)


def animate(law: dict, result: dict, cfg: dict, out_dir: Path, name: str = "arm.gif",
            max_frames: int = 41, dpi: int = 80) -> Path:
    """GIF of the converged motion with the particle cloud's hand positions (blitted frames, Pillow).

    The header says how much slower than real time it plays (0.5 s over ~3.4 s at 12 frames/s
    for 41 frames) and what the grey dots are: the hands of the particles, whose initial states
    are the problem's draws from ρ0, under the converged law.
    """
    L1, L2 = _links(cfg)
    x, cloud, goal = law["x"], law["particles"], law["goal"]
    elbow, hand = _joints(x, L1, L2)
    _, cloud_hand = _joints(cloud, L1, L2)  # [N, T+1, 2]
    t = law["t"]
    frames = np.unique(np.linspace(0, x.shape[0] - 1, min(max_frames, x.shape[0])).round().astype(int))
    fig = Figure(figsize=(4.0, 4.0))
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0.16, 0.11, 0.8, 0.72))
    reach = L1 + L2
    ax.set_xlim(-reach * 1.05, reach * 1.05)
    ax.set_ylim(-reach * 1.05, reach * 1.05)
    ax.set_aspect("equal")
    ax.set_xlabel("X (m)", fontsize=8)
    ax.set_ylabel("Y (m)", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.grid(alpha=0.3)
    ax.plot(hand[0, 0], hand[0, 1], "o", mfc="none", mec="k", ms=9, mew=1.5)
    ax.plot(goal[0], goal[1], "s", mfc="none", mec="k", ms=9, mew=1.5)
    (trace,) = ax.plot([], [], "-", color=BLUE, lw=1)
    (arm_line,) = ax.plot([], [], "-o", color=BLUE, lw=3, ms=4)
    dots = ax.scatter(cloud_hand[:, 0, 0], cloud_hand[:, 0, 1], s=4, color="0.3", alpha=0.5)
    fps = 12
    shown, played = float(t[frames[-1]] - t[frames[0]]), frames.size / fps
    fig.text(0.5, 0.985, f"{_title(result)}: {shown:.2g} s of motion played over {played:.1f} s "
             f"({played / shown:.1f}× slower)" if shown > 0 else _title(result),
             ha="center", va="top", fontsize=8)
    fig.text(0.5, 0.945, f"blue: nominal arm; grey: hands of {cloud.shape[0]} particles started from ρ0",
             ha="center", va="top", fontsize=6.5)
    title = ax.set_title("", fontsize=8)
    path = Path(out_dir) / name
    tmp = path.with_name(path.name + ".part.gif")
    # Blitting: the axes, labels and fixed markers are drawn once; each frame redraws only the
    # four moving artists on a copy of that background (a full redraw per frame, as matplotlib's
    # PillowWriter does, took ~125 ms a frame, mostly text layout).
    moving = (trace, arm_line, dots, title)
    for artist in moving:
        artist.set_animated(True)
    canvas = fig.canvas
    fig.set_dpi(dpi)
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)
    images = []
    for k in frames:
        arm_line.set_data([0, elbow[k, 0], hand[k, 0]], [0, elbow[k, 1], hand[k, 1]])
        trace.set_data(hand[: k + 1, 0], hand[: k + 1, 1])
        dots.set_offsets(cloud_hand[:, k])
        title.set_text(f"t = {t[k]:.3f} s")
        canvas.restore_region(background)
        for artist in moving:
            fig.draw_artist(artist)
        images.append(np.asarray(canvas.buffer_rgba())[..., :3].copy())
    _write_gif(tmp, images, fps)
    tmp.replace(path)
    return path


# -------------------------------------------------------------------------------------- driver
def check_formats(formats) -> tuple[str, ...]:
    """``formats`` as a tuple, or a ValueError unless it is a non-empty subset of PNG and PDF."""
    bad = [f for f in formats if f not in _FORMATS]
    if bad or not formats:
        raise ValueError(f"formats must be a non-empty subset of {_FORMATS}, got {formats!r}")
    return tuple(formats)


def draw_all(out_dir: str | Path, result: dict, law: dict, cfg: dict, *, gif: bool = True,
             formats: tuple[str, ...] = _FORMATS) -> list[Path]:
    """Every figure of a run into ``out_dir``; returns the paths written.

    A run named ``experiment2`` gets ``fig4`` (the paper's Figure 4) in place of ``fig1``.
    A run of another system (``cfg`` has a ``system`` table) gets the figures of
    :mod:`minattention.plots_general` instead.
    ``formats``: file types of the static figures (default PNG and PDF).
    """
    out_dir, formats = Path(out_dir), check_formats(formats)
    paths = []
    for name, draw in figure_steps(result, law, cfg, out_dir, gif=gif, formats=formats):
        paths += draw()
    return paths


def figure_steps(result: dict, law: dict, cfg: dict, out_dir: str | Path, *, gif: bool = True,
                 formats: tuple[str, ...] = _FORMATS) -> list[tuple[str, Any]]:
    """The figures of a run as ``(name, draw)`` pairs, ``draw()`` returning the paths written:
    what :func:`draw_all` runs, one at a time (so a caller can report progress per figure)."""
    out_dir = Path(out_dir)
    if "system" in cfg:  # a system other than the arm: the general figures
        from .plots_general import general_steps

        return general_steps(out_dir, result, law, formats=formats)
    first = "fig4" if result.get("experiment") == "experiment2" else "fig1"
    steps = [
        (first, lambda: fig1(law, result, cfg, out_dir, stem=first, formats=formats)),
        ("fig2", lambda: fig2(law, result, out_dir, formats=formats)),
        ("fig3", lambda: fig3(result, out_dir, formats=formats)),
        ("fig5_feedforward_feedback", lambda: fig_feedforward_feedback(law, result, out_dir, formats=formats)),
    ]
    if gif:
        steps.append(("arm.gif", lambda: [animate(law, result, cfg, out_dir)]))
    return steps


def redraw(out_dir: str | Path, *, gif: bool = True, formats: tuple[str, ...] = _FORMATS) -> list[Path]:
    """Redraw every figure of a run folder from its ``result.json``, ``law.npz``, ``config.json``.

    The files are checked first (one-line errors naming the file; a law with NaN/inf is
    refused) and the figures drawn into a temporary folder: they replace the old ones only when
    all were drawn (:func:`minattention._run_folder.redraw_atomically`)."""
    from ._run_folder import redraw_atomically

    return redraw_atomically(out_dir, gif=gif, formats=formats)

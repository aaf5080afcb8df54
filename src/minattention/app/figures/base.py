"""What every run's figures share: the Agg figure and atomic save, colours, held-step drawing,
control bounds, and the figures of any system's law (controls and gains ``fig2``, the cost
history ``fig3``, feedforward against feedback ``fig5``).

Only matplotlib's object API (``Figure`` + Agg canvas) is used: no pyplot state, no display.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from PIL import Image

from ..metrics import variable_labels

__all__ = ["RED", "BLUE", "TERM_COLOURS", "check_formats", "control_bounds", "control_kind", "fig2", "fig2_figure", "fig3",
           "feedforward_feedback_terms", "fig_feedforward_feedback", "variable_labels"]


RED = "#d62728"
BLUE = "#1f77b4"
#: Colours of the three terms of η in fig3(b) (terminal, state attention, time attention).
TERM_COLOURS = ("#2ca02c", "#9467bd", "#ff7f0e")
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
    check = result.get("density_target")
    fig = _new_figure(15.0 if check else 10.0, 4.2)
    ax, bx, *cx = fig.subplots(1, 3 if check else 2)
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
    if check:
        _draw_density_check(cx[0], result, check, it)
    solver = (result.get("solver") or {}).get("solver", result.get("method", ""))
    fig.suptitle(f"{_title(result)}: attention cost against iteration (solver {solver}, "
                 f"{result.get('particles', '?')} particles)")
    return _save(fig, out_dir, stem, formats)


def _draw_density_check(ax, result: dict, check: dict, it: np.ndarray) -> None:
    """(c) of fig3 for a density target: ∫(ρ_T − ψ)² on the solve's particles (the terminal
    term / γ: what the solver fits) and on held-out ones (honest), each held-out value ±1 SE."""
    gamma = float(result["config"]["cost"]["gamma"])
    inside = np.asarray(result.get("cost_terms_history", {}).get("terminal", []), float) / gamma
    held = check.get("held_out_history") or []
    if inside.size == it.size:
        ax.plot(it, inside, "--", color=TERM_COLOURS[0], lw=1.8, label="on the solve's particles (fitted)")
    if held:
        hi = np.array([h["iteration"] for h in held])
        hv = np.array([h["value"] for h in held], float)
        hs = np.array([h["standard_error"] for h in held], float)
        ax.fill_between(hi, hv - hs, hv + hs, color=BLUE, alpha=0.2, lw=0)
        ax.plot(hi, hv, "-o", color=BLUE, ms=3, lw=1.8, label=f"on {check['held_out']['particles']} held-out particles (±1 SE)")
    ax.axhline(0.0, color="0.5", lw=0.8)
    verdict = "they disagree (> 3 SE)" if check.get("disagree") else "they agree (≤ 3 SE)"
    ax.set_title(f"(c) ∫(ρ_T − ψ)² in and out of sample: {verdict}", fontsize=10)
    ax.set_xlabel("iteration")
    ax.set_ylabel("∫(ρ_T − ψ)² dx")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper right")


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
    t, xg = law["t"], law["goal_state"]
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


def check_formats(formats) -> tuple[str, ...]:
    """``formats`` as a tuple, or a ValueError unless it is a non-empty subset of PNG and PDF."""
    bad = [f for f in formats if f not in _FORMATS]
    if bad or not formats:
        raise ValueError(f"formats must be a non-empty subset of {_FORMATS}, got {formats!r}")
    return tuple(formats)



"""Figures: every file is written, colours follow the captions, redraw from saved files matches."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from minattention.app.figures import plots
from minattention.app.figures.redraw import redraw_atomically
from minattention.app.run import figure_inputs
from minattention.experiments import config_to_dict, experiment_config
from minattention.app.metrics import read_json, read_law, write_json, write_npz
from minattention.systems import TwoLinkArm

RED = np.array([0xD6, 0x27, 0x28])
BLUE = np.array([0x1F, 0x77, 0xB4])


def synthetic_run(name: str = "experiment2", num_particles: int = 12):
    """A consistent (result, law, config) triple with the shapes a real run saves."""
    cfg = {**config_to_dict(experiment_config(2)), "name": name}  # the run's name is its configuration's
    rng = np.random.default_rng(7)
    t = np.linspace(0.0, 0.5, 41)
    x_init = np.array(cfg["task"]["x_init"])
    goal = np.array(cfg["task"]["goal"])
    joint_goal = TwoLinkArm().inverse_kinematics(goal, elbow="down")
    s = (10 * (t / 0.5) ** 3 - 15 * (t / 0.5) ** 4 + 6 * (t / 0.5) ** 5)[:, None]
    x0 = x_init + (joint_goal - x_init) * s
    x0[:, 2:] = np.gradient(x0[:, :2], t, axis=0)
    x = x0.copy()
    x[:, 1] += 0.2 * np.sin(np.pi * t / 0.5)
    K0 = np.exp(8 * t)[:, None, None] * np.ones((41, 2, 4))
    K = 0.9 * K0
    v0 = np.stack([np.cos(6 * t), np.sin(6 * t)], axis=1) * 3.0
    v = 0.8 * v0
    u0 = np.einsum("kmn,kn->km", K0, x0)[:-1] + v0[:-1]
    u = np.einsum("kmn,kn->km", K, x)[:-1] + v[:-1]
    particles = x[None] + 0.01 * rng.standard_normal((num_particles, 41, 4))
    law = dict(t=t, K=K, v=v, x=x, u=u, K0=K0, v0=v0, x0=x0, u0=u0, x_star=x0, u_star=u0,
               joint_goal=joint_goal, goal_state=joint_goal, goal=goal, x_init=x_init, eta=np.array([3.0, 2.0, 1.5]),
               particles=particles, particles0=particles)
    result = {
        "experiment": name, "method": "gradient", "particles": num_particles,
        "cost_history": [3.0, 2.0, 1.5],
        "cost_terms_history": {"total": [3.0, 2.0, 1.5], "terminal": [2.0, 1.0, 0.5],
                               "state_attention": [0.5, 0.5, 0.5], "time_attention": [0.5, 0.5, 0.5]},
        "feedforward_feedback": {"crossing_time_s": 0.2},
        "feedforward_feedback_about_goal": {"crossing_time_s": None},
    }
    return result, law, cfg


def colour_pixels(path: Path, colour: np.ndarray, tol: int = 40) -> int:
    img = np.asarray(Image.open(path).convert("RGB")).astype(int)
    return int(np.sum(np.all(np.abs(img - colour) <= tol, axis=-1)))


@pytest.fixture(scope="module")
def drawn(tmp_path_factory):
    out = tmp_path_factory.mktemp("figs")
    result, law, cfg = synthetic_run()
    paths = plots.draw_all(out, result, law, cfg, **figure_inputs(law, cfg))
    return out, paths, (result, law, cfg)


def test_every_figure_is_written_as_png_and_pdf(drawn):
    out, paths, _ = drawn
    names = {p.name for p in paths}
    for stem in ("fig4", "fig2", "fig3", "fig5_feedforward_feedback"):
        assert {f"{stem}.png", f"{stem}.pdf"} <= names
        assert (out / f"{stem}.pdf").read_bytes()[:5] == b"%PDF-"
        with Image.open(out / f"{stem}.png") as im:
            assert im.format == "PNG" and min(im.size) >= 400
    assert "arm.gif" in names
    assert not list(out.glob("*.part*")), "no temporary files are left behind"


@pytest.mark.parametrize("stem", ["fig4", "fig2", "fig5_feedforward_feedback"])
def test_initial_is_red_and_converged_is_blue(drawn, stem):
    out, _, _ = drawn
    assert colour_pixels(out / f"{stem}.png", RED) > 200
    assert colour_pixels(out / f"{stem}.png", BLUE) > 200


def test_fig3_draws_the_cost_in_blue_only(drawn):
    out, _, _ = drawn
    assert colour_pixels(out / "fig3.png", BLUE) > 200
    assert colour_pixels(out / "fig3.png", RED) == 0


def test_fig3_marks_the_tv_lqr_law_apart_and_colours_the_terms(tmp_path):
    """Iteration 0 is the projected start law (blue); the TV-LQR law, the red initial law of
    fig1/fig2, is a red marker; the three terms have three colours."""
    result, law, cfg = synthetic_run()
    result["cost_terms"] = {"initial_law": {"total": 2.5}, "start": {"total": 3.0}, "final": {"total": 1.5}}
    (path,) = plots.fig3(result, tmp_path, formats=("png",))
    assert colour_pixels(path, RED) > 20
    for colour in plots.TERM_COLOURS:
        rgb = np.array([int(colour[i:i + 2], 16) for i in (1, 3, 5)])
        assert colour_pixels(path, rgb, tol=20) > 20, colour


def test_experiment_2_writes_fig4_in_place_of_fig1_and_no_figure_twice(drawn):
    out, paths, _ = drawn
    names = {p.name for p in paths}
    assert "fig4.png" in names and "fig1.png" not in names
    pngs = [p.read_bytes() for p in paths if p.suffix == ".png"]
    assert len(set(pngs)) == len(pngs), "two figures of one run are identical"


@pytest.mark.parametrize("draw", [plots.fig2, plots.fig_feedforward_feedback])
def test_gains_and_feedforward_at_t_T_are_not_drawn(tmp_path, draw):
    """K and v at the grid point t = T are never applied (u has T samples): changing them
    leaves the figure unchanged, pixel for pixel."""
    result, law, cfg = synthetic_run()
    (a,) = draw(law, result, tmp_path, stem="a", formats=("png",))
    changed = dict(law, K=law["K"].copy(), v=law["v"].copy(), K0=law["K0"].copy(), v0=law["v0"].copy())
    for key in ("K", "K0"):
        changed[key][-1] *= 1e3
    for key in ("v", "v0"):
        changed[key][-1] = 1e6
    (b,) = draw(changed, result, tmp_path, stem="b", formats=("png",))
    assert a.read_bytes() == b.read_bytes()


def test_every_crossing_is_marked(tmp_path):
    result, law, cfg = synthetic_run()
    result["feedforward_feedback"] = {"crossing_time_s": 0.2, "crossings": [
        {"t_s": 0.2, "overtakes": "feedback"}, {"t_s": 0.4, "overtakes": "feedforward"}]}
    (one,) = plots.fig_feedforward_feedback(law, dict(result, feedforward_feedback={"crossing_time_s": 0.2}),
                                            tmp_path, stem="one", formats=("png",))
    (two,) = plots.fig_feedforward_feedback(law, result, tmp_path, stem="two", formats=("png",))
    assert colour_pixels(two, BLUE, tol=60) > colour_pixels(one, BLUE, tol=60)


def test_fig4_only_for_experiment_2(tmp_path):
    result, law, cfg = synthetic_run("experiment1")
    names = {p.name for p in plots.draw_all(tmp_path, result, law, cfg, gif=False, formats=("png",), **figure_inputs(law, cfg))}
    assert "fig1.png" in names and "fig4.png" not in names and "arm.gif" not in names
    assert not any(n.endswith(".pdf") for n in names)


def test_unknown_format_is_refused(tmp_path):
    result, law, cfg = synthetic_run()
    with pytest.raises(ValueError, match="formats must be a non-empty subset of"):
        plots.draw_all(tmp_path, result, law, cfg, formats=("svg",), **figure_inputs(law, cfg))


def test_animation_is_small_and_moves(drawn):
    out, _, _ = drawn
    gif = out / "arm.gif"
    assert gif.stat().st_size < 2 * 1024 * 1024
    with Image.open(gif) as im:
        assert 30 <= im.n_frames <= 45
        im.seek(0)
        first = np.asarray(im.convert("RGB"))
        im.seek(im.n_frames - 1)
        last = np.asarray(im.convert("RGB"))
        assert max(im.size) <= 400
    assert np.mean(np.any(first != last, axis=-1)) > 0.001


def test_redraw_from_saved_files_gives_the_same_pngs(drawn, tmp_path):
    out, _, (result, law, cfg) = drawn
    write_json(tmp_path / "result.json", result)
    write_npz(tmp_path / "law.npz", law)
    write_json(tmp_path / "config.json", cfg)
    assert set(read_law(tmp_path / "law.npz")) == set(law)
    assert read_json(tmp_path / "result.json")["experiment"] == "experiment2"
    redraw_atomically(tmp_path, gif=False, formats=("png",), inputs=lambda r, lw, c: figure_inputs(lw, c))
    for stem in ("fig2", "fig3", "fig4", "fig5_feedforward_feedback"):
        assert (tmp_path / f"{stem}.png").read_bytes() == (out / f"{stem}.png").read_bytes(), stem


def test_gif_palette_keeps_flat_colours_exact_and_maps_every_pixel_to_its_nearest_colour(tmp_path):
    """One palette for all frames: the most used colours are exact (white, a moving blue block),
    and with more colours than a GIF holds (here > 4 096, several distance chunks) every pixel
    gets the palette colour nearest to its own (brute force over the colours the GIF uses)."""
    white, blue = (255, 255, 255), (31, 119, 180)
    rng = np.random.default_rng(3)
    frames = []
    for k in range(3):
        frame = np.full((80, 80, 3), 255, np.uint8)
        frame[40:, 40:] = rng.integers(0, 256, (40, 40, 3), dtype=np.uint8)  # 1 600 new colours a frame
        frame[2 + 5 * k: 8 + 5 * k, 2:8] = blue
        frames.append(frame)
    plots._write_gif(tmp_path / "t.gif", frames, fps=10)
    with Image.open(tmp_path / "t.gif") as im:
        assert im.n_frames == 3 and im.info["duration"] == 100
        decoded = []
        for k in range(3):
            im.seek(k)
            decoded.append(np.asarray(im.convert("RGB")).astype(int))
    used = np.unique(np.concatenate([d.reshape(-1, 3) for d in decoded]), axis=0)  # ⊆ the one palette
    assert used.shape[0] <= 256
    for frame, got in zip(frames, decoded):
        flat = np.all(frame == white, axis=-1) | np.all(frame == blue, axis=-1)
        assert np.array_equal(got[flat], frame[flat].astype(int))
        # no pixel could have had a closer colour among those the GIF uses anywhere
        pixels = frame[~flat].astype(int)
        best = ((pixels[:, None, :] - used[None]) ** 2).sum(-1).min(axis=1)
        assert np.array_equal(((got[~flat] - pixels) ** 2).sum(-1), best)

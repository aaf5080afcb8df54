"""Hostile input: what a careless or malicious user can feed the CLI, the configurations, the result
files and the Python API. Every case ends in a clear refusal: one line naming the bad value or
file and what is accepted, a nonzero exit status, no traceback, nothing half-written.

Fast cases run ``main([...])`` in-process (capsys); the few that need a process of their own (an
interrupt during import, SIGTERM mid-iteration) are marked slow and synchronise with the process
through files it writes (hidden hooks), never through sleeps.
"""

from __future__ import annotations

import gc
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import minattention as ma
from minattention.app.cli import main
from minattention.experiments import config_to_dict, config_to_toml, experiment_config, with_overrides

BIG = 10**9
SEED_LIMIT = 2**63
SRC = Path(ma.__file__).resolve().parents[1]


def one_line(err: str) -> str:
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


def toml_with(tmp_path: Path, name: str = "cfg", **table_values) -> Path:
    """Experiment 1's TOML with ``key = value`` lines replaced (keys unique across tables)."""
    text = config_to_toml(experiment_config(1))
    for key, value in table_values.items():
        text, n = re.subn(rf"(?m)^{key} = .*$", f"{key} = {value}", text)
        assert n == 1, key
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return path


def run_main(argv, capsys) -> tuple[int, str]:
    code = main([str(a) for a in argv])
    return code, one_line(capsys.readouterr().err)


# ------------------------------------------------------------------ options, seeds and sizes
R1 = ["reproduce", "--experiment", "1"]


@pytest.mark.parametrize(
    "argv, message",
    [
        (R1 + ["--out", ""], "--out '' names no folder"),
        (["solve", "{cfg}", "--out", ""], "--out '' names no folder"),
        (["sweep", "--goals", "1", "--out", ""], "--out '' names no folder"),
        (["plot", ""], "DIR '' names no folder"),
        (R1 + ["--out", "{tmp}/o", "--seed", "-1"], r"--seed = -1 is out of range; accepted: integers 0 <= --seed < 2\*\*63"),
        (R1 + ["--out", "{tmp}/o", "--seed", str(SEED_LIMIT)], rf"--seed = {SEED_LIMIT} is out of range"),
        (["solve", "{cfg}", "--out", "{tmp}/o", "--seed", str(SEED_LIMIT)], rf"--seed = {SEED_LIMIT} is out of range"),
        (["solve", "{cfg}", "--out", "{tmp}/o", "--seed", "-5"], r"--seed = -5 is out of range"),
        (["sweep", "--goals", "1", "--out", "{tmp}/s", "--seed", "-1"], r"--seed = -1 is out of range"),
        (["sweep", "--goals", "1", "--out", "{tmp}/s", "--seed", str(SEED_LIMIT)], rf"--seed = {SEED_LIMIT} is out of range"),
        (R1 + ["--out", "{tmp}/o", "--particles", str(BIG)],
         r"--particles = 1000000000 is too large for this machine: the run needs about [\d.]+ TB of memory "
         r"\(with \[task\] intervals = 40\), [\d.]+ [GMT]B is available \([\d.]+ [GMT]B in all\); lower --particles"),
        (["sweep", "--goals", "1", "--out", "{tmp}/s", "--particles", str(BIG)], "--particles = 1000000000 is too large"),
        (["sweep", "--goals", "1", "--out", "{tmp}/s", "--particles", "0"], "--particles must be >= 1"),
        (["sweep", "--goals", "1", "--out", "{tmp}/s", "--max-iterations", "0"], "--max-iterations must be >= 1"),
        (R1 + ["--out", "{tmp}/o", "--resume", "--overwrite"], "--resume and --overwrite contradict each other"),
        (R1 + ["--out", "{tmp}/o", "--pause-after", "0"], "--pause-after must be >= 1"),
    ],
)
def test_bad_options_exit_2_and_create_nothing(tmp_path, capsys, argv, message):
    cfg = toml_with(tmp_path)
    before = sorted(p.name for p in tmp_path.iterdir())
    code, line = run_main([a.format(tmp=tmp_path, cfg=cfg) for a in argv], capsys)
    assert code == 2 and line.startswith("minattention: error: ")
    assert re.search(message, line), line
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # no folder was created


@pytest.mark.parametrize(
    "values, message",
    [
        (dict(particles=BIG), r"\[density\] particles = 1000000000 is too large for this machine"),
        (dict(intervals=BIG), r"\[task\] intervals = 1000000000 is too large for this machine"),
        (dict(intervals=10**6), r"\[task\] intervals = 1000000 is too large for this machine"),
        (dict(seed=SEED_LIMIT), r"\[density\] seed"),
        (dict(seed=-1), r"\[density\] seed"),
        (dict(particles=0), r"\[density\] particles"),
        (dict(intervals=0), r"\[task\] intervals"),
    ],
    ids=["particles-1e9", "intervals-1e9", "intervals-1e6", "seed-2**63", "seed-negative", "particles-0", "intervals-0"],
)
def test_bad_sizes_and_seeds_in_a_config_exit_2_before_any_work(tmp_path, capsys, values, message):
    cfg = toml_with(tmp_path, **values)
    start = time.process_time()
    code, line = run_main(["solve", cfg, "--out", tmp_path / "o"], capsys)
    assert code == 2 and re.search(message, line), line
    assert not (tmp_path / "o").exists()
    assert time.process_time() - start < 30  # refused from the sizes, not after building arrays (loose bound)


# ------------------------------------------------------------------------- the Python API
@pytest.mark.parametrize(
    "kwargs, error, message",
    [
        (dict(num_particles=BIG), ma.InputValueError, r"num_particles = 1000000000 is too large for this machine"),
        (dict(ts=np.linspace(0, 0.5, 10**6 + 1)), ma.InputValueError, r"intervals \(len\(ts\) - 1\) = 1000000 is too large"),
        (dict(seed=-1), ma.InputValueError, r"seed = -1 is out of range; accepted: integers 0 <= seed < 2\*\*63"),
        (dict(seed=SEED_LIMIT), ma.InputValueError, r"seed = 9223372036854775808 is out of range"),
        (dict(seed=1.5), ma.InputValueError, r"seed must be an integer 0 <= seed < 2\*\*63, got 1.5"),
        (dict(seed=True), ma.InputValueError, r"seed must be an integer .*got True"),
        (dict(num_particles=0), ma.InputValueError, r"num_particles must be >= 1, got 0"),
    ],
    ids=["particles-1e9", "intervals-1e6", "seed-negative", "seed-2**63", "seed-float", "seed-bool", "particles-0"],
)
def test_api_refuses_what_the_cli_refuses(kwargs, error, message):
    args = dict(system=ma.TwoLinkArm(), ts=ma.paper.time_grid(), initial_density=ma.paper_arm_initial_density(ma.paper.EXPERIMENT1_X_INIT),
                goal=ma.paper.EXPERIMENT1_GOAL)
    args.update(kwargs)
    with pytest.raises(error, match=message):
        ma.AttentionProblem(**args)


def test_api_resume_from_a_truncated_or_missing_checkpoint(tmp_path, arm_problem, arm_initial):
    problem, law = arm_problem(4, 0), arm_initial[1].law
    bad = tmp_path / "checkpoint.npz"
    bad.write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(ma.InputValueError, match=rf"checkpoint '{re.escape(str(bad))}' is unreadable or truncated"):
        ma.solve(problem, law, resume=bad)
    with pytest.raises(ma.InputValueError, match=r"checkpoint '.*missing.npz' does not exist"):
        ma.solve(problem, law, resume=tmp_path / "missing.npz")


# ----------------------------------------------------------------------------- run folders
def fake_run(folder: Path, *extra: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "config.json").write_text("{}")
    (folder / "result.json").write_text(json.dumps({"files": ["fig4.png", "fig4.pdf", "result.json"]}))
    for name in extra:
        (folder / name).write_text("old")
    return folder


@pytest.mark.parametrize(
    "files, shown",
    [
        (("config.json", "result.json", "fig4.png", "fig4.pdf"), "config.json, fig4.pdf, fig4.png, result.json"),
        (("checkpoint.npz",), "checkpoint.npz"),
        (("law.npz",), "law.npz"),
    ],
    ids=["finished-run", "interrupted-run", "law-only"],
)
def test_a_folder_holding_a_run_is_refused_without_overwrite(tmp_path, capsys, files, shown):
    out = tmp_path / "o"
    out.mkdir()
    for name in files:
        (out / name).write_text("{}")
    code, line = run_main(R1 + ["--out", out, "--particles", "4"], capsys)
    assert code == 2
    assert f"--out '{out}' holds a previous run ({shown}); pass --overwrite to replace it, --resume to continue it" in line
    assert sorted(p.name for p in out.iterdir()) == sorted(files)  # nothing touched


def test_reproduce_all_checks_both_folders_before_creating_either(tmp_path, capsys):
    fake_run(tmp_path / "root" / "experiment2")
    code, line = run_main(["reproduce", "--experiment", "all", "--out", tmp_path / "root"], capsys)
    assert code == 2 and "experiment2' holds a previous run" in line
    assert not (tmp_path / "root" / "experiment1").exists()


def test_a_sweep_folder_is_refused_without_overwrite(tmp_path, capsys):
    (tmp_path / "s").mkdir()
    (tmp_path / "s" / "sweep.json").write_text("{}")
    code, line = run_main(["sweep", "--goals", "1", "--out", tmp_path / "s"], capsys)
    assert code == 2 and "holds a previous sweep (sweep.json); pass --overwrite to replace it, or choose another folder" in line


@pytest.mark.parametrize("with_run", [False, True], ids=["empty", "holding-a-run"])
def test_a_folder_locked_by_a_live_process_is_refused(tmp_path, capsys, with_run):
    out = tmp_path / "o"
    out.mkdir()
    if with_run:  # the other run has written its config already: still "in use", not "previous run"
        fake_run(out)
    holder = subprocess.Popen([sys.executable, "-c", "import sys; sys.stdin.read()"], stdin=subprocess.PIPE)
    try:
        (out / ".minattention.lock").write_text(json.dumps({"pid": holder.pid, "host": socket.gethostname(),
                                                            "started": "2024-01-01 00:00:00", "command": "solve"}))
        code, line = run_main(R1 + ["--out", out, "--particles", "4"], capsys)
    finally:
        holder.communicate(b"")
    assert code == 2
    assert f"output folder '{out}' is in use by process {holder.pid} on {socket.gethostname()}" in line
    assert (out / ".minattention.lock").exists()  # another's lock is never removed


def test_a_stale_lock_is_taken_over_and_released(tmp_path):
    from minattention.app.files import FolderLock

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()  # a PID that is no longer alive
    (tmp_path / ".minattention.lock").write_text(json.dumps({"pid": dead.pid, "host": socket.gethostname()}))
    with FolderLock(tmp_path, "test") as lock:
        held = json.loads((tmp_path / ".minattention.lock").read_text())
        assert held["pid"] == os.getpid() and lock.held
        with pytest.raises(ma.MinAttentionError, match="already being written by this process"):
            FolderLock(tmp_path).acquire()
    assert not (tmp_path / ".minattention.lock").exists()


def test_resume_with_a_truncated_checkpoint_names_the_file_before_any_work(tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    (out / "checkpoint.npz").write_bytes(b"PK\x03\x04\x14\x00 cut here")
    code, line = run_main(R1 + ["--out", out, "--resume"], capsys)
    assert code == 2 and f"checkpoint '{out / 'checkpoint.npz'}' is unreadable or truncated" in line
    assert "delete it and solve without resume" in line
    assert sorted(p.name for p in out.iterdir()) == ["checkpoint.npz"]


# -------------------------------------------------------------------------- corrupt results
def synthetic_run(folder: Path, *, cost_history: bool = True) -> Path:
    """A run folder with finite, well-shaped saved files (not a solve: the figures only read them)."""
    folder.mkdir(parents=True, exist_ok=True)
    T, n, m, N = 40, 4, 2, 3
    t = np.linspace(0.0, 0.5, T + 1)
    x = np.zeros((T + 1, n))
    x[:, 0], x[:, 1] = np.linspace(0, 1, T + 1), np.linspace(0, -1, T + 1)
    law = dict(t=t, K=np.full((T + 1, m, n), 0.1), v=np.ones((T + 1, m)), x=x, u=np.zeros((T, m)),
               K0=np.zeros((T + 1, m, n)), v0=np.zeros((T + 1, m)), x0=x, u0=np.zeros((T, m)), x_star=x,
               u_star=np.zeros((T, m)), joint_goal=x[-1], goal_state=x[-1], goal=np.array([-0.26, 0.4, 0, 0]), x_init=x[0],
               eta=np.array([3.0, 2.0]), particles=np.repeat(x[None], N, 0), particles0=np.repeat(x[None], N, 0))
    np.savez(folder / "law.npz", **law)
    cfg = config_to_dict(experiment_config(1))
    result = {"experiment": "experiment1", "config": cfg, "particles": N}
    if cost_history:
        result.update(cost_history=[3.0, 2.0], cost_terms_history={"terminal": [1.0, 0.5]})
    (folder / "result.json").write_text(json.dumps(result))
    (folder / "config.json").write_text(json.dumps(cfg))
    return folder


@pytest.mark.parametrize(
    "damage, message",
    [
        (("result.json", "[1, 2, 3]"), r"result.json' holds a JSON list, expected an object \(a result.json\)"),
        (("result.json", '{"experiment": "experi'), r"result.json' is not valid JSON .*damaged or truncated"),
        (("result.json", b"\xff\xfe\x00binary"), r"result.json' is not a text file"),
        (("config.json", '"just a string"'), r"config.json' holds a JSON str, expected an object"),
        (("law.npz", b"PK\x03\x04\x14\x00\x00 truncated"), r"law.npz' is unreadable or truncated \(BadZipFile"),
        (("law.npz", "not a zip at all"), r"law.npz' is unreadable or truncated"),
        (("law.npz", "nan"), r"law.npz' holds NaN/inf values in 'K' \(328\)"),
        (("law.npz", "missing"), r"law.npz' lacks the array\(s\) particles0"),
    ],
    ids=["result-list", "result-truncated", "result-binary", "config-string", "law-truncated", "law-not-zip",
         "law-nan", "law-missing-key"],
)
def test_plot_on_damaged_files_exits_2_naming_the_file_and_draws_nothing(tmp_path, capsys, damage, message):
    run = synthetic_run(tmp_path / "run")
    name, content = damage
    if content == "nan":
        with np.load(run / "law.npz") as data:
            arrays = {k: data[k] for k in data.files}
        arrays["K"] = np.full_like(arrays["K"], np.nan)
        np.savez(run / "law.npz", **arrays)
    elif content == "missing":
        with np.load(run / "law.npz") as data:
            arrays = {k: data[k] for k in data.files if k != "particles0"}
        np.savez(run / "law.npz", **arrays)
    else:
        (run / name).write_bytes(content if isinstance(content, bytes) else content.encode())
    code, line = run_main(["plot", run, "--no-gif"], capsys)
    assert code == 2 and re.search(message, line), line
    assert str(run / name) in line
    assert not list(run.glob("fig*")) and not list(run.glob(".redraw-*"))


def test_a_plot_that_fails_midway_leaves_no_partial_figures(tmp_path, capsys):
    run = synthetic_run(tmp_path / "run", cost_history=False)  # fig1, fig2 draw; fig3 needs cost_history
    code, line = run_main(["plot", run, "--no-gif"], capsys)
    assert code == 2 and "its saved files lack the entry 'cost_history'" in line
    assert sorted(p.name for p in run.iterdir()) == ["config.json", "law.npz", "result.json"]


def test_plot_on_intact_files_draws_every_figure(tmp_path, capsys):
    run = synthetic_run(tmp_path / "run")
    assert main(["plot", str(run), "--no-gif"]) == 0
    names = {p.name for p in run.iterdir()}
    assert {f"{s}.{e}" for s in ("fig1", "fig2", "fig3", "fig5_feedforward_feedback") for e in ("png", "pdf")} <= names
    assert not [n for n in names if n.startswith(".redraw-")]
    assert "fig1.png" in capsys.readouterr().out


# ---------------------------------------------------------------------------- interrupts
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")  # the swallowing is the point
def test_an_interrupt_swallowed_by_a_gc_callback_is_not_lost(tmp_path, capsys):
    """A Ctrl-C whose KeyboardInterrupt is raised inside a garbage-collector callback (jax has
    one) is printed by Python as 'Exception ignored' and dropped; the CLI must still stop with 130."""
    fired = []

    def callback(phase, info):
        if phase == "start" and not fired:
            fired.append(True)
            signal.raise_signal(signal.SIGINT)  # the handler runs here, inside the callback

    gc.callbacks.append(callback)
    try:
        code = main(["solve", str(toml_with(tmp_path, particles=4)), "--out", str(tmp_path / "o"), "--no-figures"])
    finally:
        gc.callbacks.remove(callback)
    err = capsys.readouterr().err
    assert fired and code == 130
    lines = [ln for ln in err.splitlines() if ln.startswith("minattention: error:")]
    assert lines == ["minattention: error: interrupted by SIGINT"], err
    assert not (tmp_path / "o" / "result.json").exists()
    assert not (tmp_path / "o" / ".minattention.lock").exists()


# ----------------------------------------------------------- processes (slow: their own process)
def start(args, env_extra: dict | None = None, cache_dir: Path | None = None) -> subprocess.Popen:
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=str(SRC) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    if cache_dir is not None:
        env["MINATTENTION_CACHE_DIR"] = str(cache_dir)
    env.update(env_extra or {})
    return subprocess.Popen([sys.executable, "-m", "minattention_cli", *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)


def wait_for(path: Path, proc: subprocess.Popen, timeout: float = 600) -> None:
    deadline = time.monotonic() + timeout
    while not path.exists():
        if proc.poll() is not None:
            raise AssertionError(f"exited (rc {proc.returncode}) before {path.name}: {proc.stderr.read()[-2000:]}")
        assert time.monotonic() < deadline, f"no {path} within {timeout} s"
        time.sleep(0.02)


@pytest.mark.slow
@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)], ids=["SIGINT", "SIGTERM"])
def test_a_signal_during_start_up_is_one_line(tmp_path, sig, code):
    proc = start(["reproduce", "--experiment", "1", "--out", tmp_path / "o"],
                 {"MINATTENTION_TEST_PAUSE_AT_STARTUP": str(tmp_path)})
    wait_for(tmp_path / ".paused", proc)  # paused before `import minattention` (jax)
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == code
    assert one_line(err) == f"minattention: error: interrupted by {sig.name} during start-up; nothing was written"
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_sigterm_mid_iteration_ends_the_process_without_waiting_for_the_iteration(tmp_path, tmp_path_factory):
    """The victim pauses inside iteration 2 and never gets DIR/.continue: the iteration cannot
    end. SIGTERM must still end the process (the watchdog, ~1 s), with the last consistent
    checkpoint (iteration 1) and one line."""
    cache = tmp_path_factory.getbasetemp() / "jax-cache"
    cache.mkdir(exist_ok=True)
    cfg = tmp_path / "small.toml"
    cfg.write_text(config_to_toml(with_overrides(experiment_config(1), particles=8, max_iterations=6, tolerance=1e-12)))
    out = tmp_path / "victim"
    proc = start(["solve", cfg, "--out", out, "--checkpoint-every", 1, "--no-figures", "--quiet", "--pause-after", 2],
                 cache_dir=cache)
    wait_for(out / ".paused", proc)
    sent = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    elapsed = time.monotonic() - sent
    assert proc.returncode == 143, err[-2000:]
    line = one_line(err)
    assert line.startswith("minattention: error: interrupted by SIGTERM; checkpoint ")
    assert "(iteration 1; the iteration in progress was abandoned), continue with --resume" in line
    assert not (out / ".continue").exists()  # the iteration was never let finish
    with np.load(out / "checkpoint.npz") as data:
        assert json.loads(bytes(data["meta"]).decode())["iteration"] == 1
    assert not (out / ".minattention.lock").exists()  # released on the way out
    assert elapsed < 60, elapsed  # ~1 s by design; the bound only guards against waiting forever
    resumed = start(["solve", cfg, "--out", out, "--checkpoint-every", 1, "--no-figures", "--quiet", "--resume"],
                    cache_dir=cache)
    _, err = resumed.communicate(timeout=600)
    assert resumed.returncode == 1, err[-2000:]  # 6 iterations at tolerance 1e-12: finished, not converged
    result = json.loads((out / "result.json").read_text())
    assert result["resumed"] is True and result["iterations"] == 6


# ------------------------------------------------------------- signals inside a solve (API)
@pytest.mark.parametrize(
    "signals, checkpoint_iteration, message",
    [
        ([signal.SIGINT], 2, r"interrupted by SIGINT; checkpoint .*checkpoint.npz written"),
        ([signal.SIGTERM], 2, r"interrupted by SIGTERM; checkpoint .*checkpoint.npz written"),
        ([signal.SIGINT, signal.SIGINT], 1, r"interrupted by SIGINT \(second signal\); no checkpoint written"),
    ],
    ids=["SIGINT", "SIGTERM", "second-SIGINT"],
)
def test_a_signal_inside_an_iteration_stops_the_solve_at_the_next_trial_point(tmp_path, arm_problem, arm_initial,
                                                                            signals, checkpoint_iteration, message):
    """The signal arrives inside iteration 2 (from its progress callback): the solve stops before
    any further evaluation, the checkpoint holds the accepted iteration 2; a second signal stops
    at once and says that it wrote no checkpoint (the file on disk is iteration 1's)."""
    ckpt = tmp_path / "checkpoint.npz"
    evaluations = []

    def progress(record):
        if isinstance(record, ma.StartRecord):  # the start line, before the first iteration
            return
        evaluations.append(record.evaluations)
        if record.iteration == 2:
            for sig in signals:
                signal.raise_signal(sig)

    with pytest.raises(ma.SolveInterrupted, match=message) as info:
        ma.solve(arm_problem(4, 0), arm_initial[1].law, progress=progress, checkpoint=ckpt, checkpoint_every=1,
                 max_iterations=5, tolerance=1e-12)
    exc = info.value
    assert exc.exit_code == (143 if signals[0] == signal.SIGTERM else 130)
    assert (exc.checkpoint is None) == (len(signals) == 2)
    assert len(evaluations) == 2  # no record after the signal's iteration
    with np.load(ckpt) as data:
        meta = json.loads(bytes(data["meta"]).decode())
    assert meta["iteration"] == checkpoint_iteration

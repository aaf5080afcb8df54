"""Interruption: SIGTERM and SIGKILL during a solve leave a loadable checkpoint; --resume finishes
with a law.npz bitwise equal to an uninterrupted run's.

Three processes start together (16 particles, 8 iterations, a checkpoint after every iteration,
and a hidden 0.4 s pause per iteration so a signal can land mid-solve): an uninterrupted
reference, one stopped with SIGTERM and one with SIGKILL once their checkpoint holds at least
two iterations. Both stopped runs are then resumed.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from minattention.experiments import experiment_path

EXE = Path(sys.executable).with_name("minattention")
MAX_ITERATIONS = 8


def start(args, cache_dir: Path) -> subprocess.Popen:
    cmd = [str(EXE)] if EXE.exists() else [sys.executable, "-m", "minattention.cli"]
    env = dict(os.environ, JAX_COMPILATION_CACHE_DIR=str(cache_dir),
               JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0", JAX_PLATFORMS="cpu")
    return subprocess.Popen(cmd + [str(a) for a in args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env)


def checkpoint_iteration(path: Path) -> int | None:
    try:
        with np.load(path) as data:
            return int(json.loads(bytes(data["meta"]).decode())["iteration"])
    except (OSError, ValueError, KeyError, EOFError):
        return None


def wait_for_checkpoint(proc: subprocess.Popen, path: Path, iteration: int, timeout: float = 400) -> int:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        it = checkpoint_iteration(path) if path.exists() else None
        if it is not None and it >= iteration:
            return it
        if proc.poll() is not None:
            raise AssertionError(f"the run ended (rc {proc.returncode}) before checkpoint iteration {iteration}: "
                                 f"{proc.stderr.read()[-2000:]}")
        time.sleep(0.05)
    raise AssertionError(f"no checkpoint with iteration >= {iteration} within {timeout} s")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("interrupt")
    cache = tmp_path_factory.getbasetemp() / "jax-cache"
    cache.mkdir(exist_ok=True)
    text = experiment_path(1).read_text()
    text = text.replace("particles = 256", "particles = 16")
    text = text.replace("max_iterations = 500", f"max_iterations = {MAX_ITERATIONS}")
    text = text.replace("epsilon_tol = 5e-5", "epsilon_tol = 1e-12")
    cfg = tmp / "small.toml"
    cfg.write_text(text)
    common = ["--checkpoint-every", 1, "--no-figures", "--quiet"]
    ref = start(["solve", cfg, "--out", tmp / "reference", *common], cache)
    victims = {sig: start(["solve", cfg, "--out", tmp / sig.name, *common, "--iteration-delay", 0.4], cache)
               for sig in (signal.SIGTERM, signal.SIGKILL)}
    stopped = {}
    for sig, proc in victims.items():
        ckpt = tmp / sig.name / "checkpoint.npz"
        seen = wait_for_checkpoint(proc, ckpt, 2)
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=120)
        snapshot = tmp / f"{sig.name}-checkpoint-after-signal.npz"
        shutil.copyfile(ckpt, snapshot)  # the resume below overwrites the checkpoint
        stopped[sig] = dict(rc=proc.returncode, err=err, seen=seen, snapshot=snapshot,
                            finished=(tmp / sig.name / "result.json").exists())
    ref_out = ref.communicate(timeout=600)
    resumed = {sig: start(["solve", cfg, "--out", tmp / sig.name, *common, "--resume"], cache) for sig in victims}
    resumed_out = {sig: p.communicate(timeout=600) + (p.returncode,) for sig, p in resumed.items()}
    return dict(tmp=tmp, cfg=cfg, ref_rc=ref.returncode, ref_out=ref_out, stopped=stopped, resumed=resumed_out)


def test_sigterm_writes_the_checkpoint_and_exits_143_with_one_line(runs):
    s = runs["stopped"][signal.SIGTERM]
    assert s["rc"] == 143, s["err"][-2000:]
    lines = [ln for ln in s["err"].strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in s["err"]
    assert "interrupted by SIGTERM" in lines[0] and "--resume" in lines[0]
    it = checkpoint_iteration(s["snapshot"])
    assert it is not None and s["seen"] <= it < MAX_ITERATIONS


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["SIGTERM", "SIGKILL"])
def test_checkpoint_is_intact_after_the_signal(runs, sig):
    s = runs["stopped"][sig]
    if sig == signal.SIGKILL:
        assert s["rc"] == -signal.SIGKILL
    with np.load(s["snapshot"]) as data:
        meta = json.loads(bytes(data["meta"]).decode())
        z = data["z"]
    assert 2 <= meta["iteration"] < MAX_ITERATIONS
    assert meta["particles"] == 16 and len(meta["terms_hist"]) == meta["iteration"] + 1
    with np.load(runs["tmp"] / "reference" / "checkpoint.npz") as ref:
        assert z.shape == ref["z"].shape  # the same variables as the uninterrupted run's checkpoint
    assert z.ndim == 1 and z.size > 0 and np.all(np.isfinite(z))
    assert not s["finished"]  # the run was stopped before writing its results


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["SIGTERM", "SIGKILL"])
def test_resume_finishes_with_the_uninterrupted_law(runs, sig):
    assert runs["ref_rc"] == 1, runs["ref_out"][1][-2000:]  # 8 iterations, tolerance 1e-12: not converged
    out, err, rc = runs["resumed"][sig]
    assert rc == 1, err[-2000:]
    tmp = runs["tmp"]
    r = json.loads((tmp / sig.name / "result.json").read_text())
    ref = json.loads((tmp / "reference" / "result.json").read_text())
    assert r["resumed"] is True and r["iterations"] == ref["iterations"] == MAX_ITERATIONS
    assert r["cost_history"] == ref["cost_history"]
    with np.load(tmp / sig.name / "law.npz") as a, np.load(tmp / "reference" / "law.npz") as b:
        assert a.files == b.files
        for key in a.files:
            assert a[key].tobytes() == b[key].tobytes(), key


def test_resume_refuses_another_configuration(runs, capsys):
    from minattention.cli import main

    assert main(["solve", str(runs["cfg"]), "--out", str(runs["tmp"] / "SIGTERM"), "--resume", "--particles", "17"]) == 2
    err = capsys.readouterr().err
    assert "was written for another configuration ([density] particles: 16 then, 17 now)" in err

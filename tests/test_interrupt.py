"""Interruption: SIGTERM and SIGKILL during a solve leave a loadable checkpoint; --resume finishes
with a law.npz bitwise equal to an uninterrupted run's.

Three processes start together (16 particles, 8 iterations, a checkpoint after every
iteration): an uninterrupted reference, and two victims run with the hidden ``--pause-after 3``
hook. A victim pauses inside iteration 3 (its checkpoint then holds iteration 2) and announces it
with ``DIR/.paused``; the test signals it only then, and lets it go on (``DIR/.continue``) only
after the signal was sent. No clock is raced: the victim cannot finish before it is signalled,
however busy the machine.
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

from minattention.experiments import config_to_toml, experiment_config, with_overrides

pytestmark = pytest.mark.slow

EXE = Path(sys.executable).with_name("minattention")
MAX_ITERATIONS = 8
PAUSE_AFTER = 3


def start(args, cache_dir: Path) -> subprocess.Popen:
    cmd = [str(EXE)] if EXE.exists() else [sys.executable, "-m", "minattention.app.cli"]
    # a long grace: these victims stop cooperatively (at the trial point after their pause), never
    # by the watchdog (tests/test_hostile.py covers that), so the checkpoint's iteration is exact
    env = dict(os.environ, MINATTENTION_CACHE_DIR=str(cache_dir), JAX_PLATFORMS="cpu", MINATTENTION_SIGTERM_GRACE_S="600")
    return subprocess.Popen(cmd + [str(a) for a in args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env)


def checkpoint_iteration(path: Path) -> int | None:
    try:
        with np.load(path) as data:
            return int(json.loads(bytes(data["meta"]).decode())["iteration"])
    except (OSError, ValueError, KeyError, EOFError):
        return None


def wait_until_paused(proc: subprocess.Popen, out: Path, timeout: float = 600) -> None:
    """Block until the victim announces its pause (it writes the file, then waits for us)."""
    deadline = time.monotonic() + timeout
    while not (out / ".paused").exists():
        if proc.poll() is not None:
            raise AssertionError(f"the run ended (rc {proc.returncode}) before pausing: {proc.stderr.read()[-2000:]}")
        if time.monotonic() > deadline:
            raise AssertionError(f"the run did not pause within {timeout} s")
        time.sleep(0.02)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("interrupt")
    cache = tmp_path_factory.getbasetemp() / "jax-cache"
    cache.mkdir(exist_ok=True)
    small = with_overrides(experiment_config(1), particles=16, max_iterations=MAX_ITERATIONS, tolerance=1e-12)
    cfg = tmp / "small.toml"
    cfg.write_text(config_to_toml(small))
    common = ["--checkpoint-every", 1, "--no-figures", "--quiet"]
    ref = start(["solve", cfg, "--out", tmp / "reference", *common], cache)
    victims = {sig: start(["solve", cfg, "--out", tmp / sig.name, *common, "--pause-after", PAUSE_AFTER], cache)
               for sig in (signal.SIGTERM, signal.SIGKILL)}
    stopped = {}
    for sig, proc in victims.items():
        out_dir = tmp / sig.name
        ckpt = out_dir / "checkpoint.npz"
        wait_until_paused(proc, out_dir)
        seen = checkpoint_iteration(ckpt)
        proc.send_signal(sig)
        (out_dir / ".continue").write_text("")  # SIGTERM stops at the next trial point: let it get there
        out, err = proc.communicate(timeout=300)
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
    assert s["seen"] == PAUSE_AFTER - 1  # the checkpoint of the iteration before the pause
    assert checkpoint_iteration(s["snapshot"]) == PAUSE_AFTER  # written at the signal, after the iteration


def meta_iteration_of(stopped) -> int | None:
    return checkpoint_iteration(stopped["snapshot"])


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["SIGTERM", "SIGKILL"])
def test_checkpoint_is_intact_after_the_signal(runs, sig):
    s = runs["stopped"][sig]
    if sig == signal.SIGKILL:
        assert s["rc"] == -signal.SIGKILL
        assert meta_iteration_of(s) == PAUSE_AFTER - 1  # killed while paused: the last checkpoint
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
    from minattention.app.cli import main

    assert main(["solve", str(runs["cfg"]), "--out", str(runs["tmp"] / "SIGTERM"), "--resume", "--particles", "17"]) == 2
    err = capsys.readouterr().err
    assert "was written for another configuration ([density] particles: 16 then, 17 now)" in err

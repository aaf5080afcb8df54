"""Determinism: the same configuration and seed give bitwise-identical outputs in two processes.

Two ``minattention solve`` processes run at the same time, each compiling for itself (no shared
compilation cache), from a user TOML file with 16 particles and a 4-iteration cap. The cap
makes the solve stop unconverged, which also pins exit status 1 for a failed solve.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import minattention as ma
from minattention.experiments import config_to_toml, experiment_config, with_overrides

pytestmark = pytest.mark.slow

EXE = Path(sys.executable).with_name("minattention")


def start(args) -> subprocess.Popen:
    cmd = [str(EXE)] if EXE.exists() else [sys.executable, "-m", "minattention.app.cli"]
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_COMPILATION_CACHE")}
    env["JAX_PLATFORMS"] = "cpu"
    env["MINATTENTION_CACHE_DIR"] = "off"  # each process compiles for itself
    return subprocess.Popen(cmd + [str(a) for a in args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env)


def small_config(tmp: Path) -> Path:
    cfg = with_overrides(experiment_config(1), particles=16, max_iterations=4, tolerance=1e-12)
    path = tmp / "small.toml"
    path.write_text(config_to_toml(cfg))
    return path


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("determinism")
    cfg = small_config(tmp)
    procs = [start(["solve", cfg, "--out", tmp / f"run{i}", "--checkpoint-every", 0, "--no-figures", "--quiet"])
             for i in (0, 1)]
    outs = [p.communicate(timeout=600) for p in procs]
    return tmp, procs, outs


def test_an_unconverged_solve_exits_1_with_every_file_written(two_runs):
    tmp, procs, outs = two_runs
    for i, (proc, (out, err)) in enumerate(zip(procs, outs)):
        assert proc.returncode == 1, err[-2000:]
        lines = [ln for ln in err.strip().splitlines() if ln.strip()]
        assert lines == [lines[-1]]
        assert f"did not converge: {ma.Status.MAX_ITERATIONS.message} (reached max_iterations = 4)" in lines[-1]
        r = json.loads((tmp / f"run{i}" / "result.json").read_text())
        assert r["converged"] is False and r["iterations"] == 4 and r["result"] == "max_iterations"
        assert r["status"] == f"{ma.Status.MAX_ITERATIONS.message} (reached max_iterations = 4)"
        assert (tmp / f"run{i}" / "law.npz").exists()
        assert not (tmp / f"run{i}" / "checkpoint.npz").exists()  # --checkpoint-every 0: none
        assert "experiment1: max_iterations; 4 iterations" in out


def test_law_npz_is_bitwise_identical_across_processes(two_runs):
    tmp, _, _ = two_runs
    with np.load(tmp / "run0" / "law.npz") as a, np.load(tmp / "run1" / "law.npz") as b:
        assert a.files == b.files
        for key in a.files:
            assert a[key].dtype == b[key].dtype and a[key].tobytes() == b[key].tobytes(), key
        assert not np.array_equal(a["K"], a["K0"]), "the solve changed the law (the comparison is not trivial)"


def test_cost_history_is_identical_across_processes(two_runs):
    tmp, _, _ = two_runs
    r0, r1 = (json.loads((tmp / f"run{i}" / "result.json").read_text()) for i in (0, 1))
    assert r0["cost_history"] == r1["cost_history"] and len(r0["cost_history"]) == 5
    assert r0["cost_terms_history"] == r1["cost_terms_history"]
    assert r0["claims"] == r1["claims"]

"""Run every benchmark of ``benchmarks/`` and collect the results (``make bench``).

Each benchmark runs as its own subprocess (fresh process: its compile times are cold), with
``--quick`` where it takes that flag. Their JSON outputs (``benchmarks/results/<name>.json``) are
collected into ``benchmarks/results/summary.json``, and the headline figures into a markdown
table ``benchmarks/results/summary.md`` (machine, times, ratios) for the README. Benchmarks that
write no JSON have their printed output kept in the summary instead (``stdout_tail``).

Run: ``.venv/bin/python benchmarks/run_all.py [--quick] [--only end_to_end,scaling] [--skip ...]``
(``--quick`` keeps the whole run to a few minutes on an idle 2-core machine; the full run takes
much longer). ``--collect`` rebuilds the summary from the JSON files already there, running
nothing.

This module also holds the small helpers the other benchmarks share (machine description,
load average, timing of a jitted call), imported as ``from run_all import ...``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
ROOT = HERE.parent


# ---------------------------------------------------------------------------------------------
# shared helpers


def loadavg() -> list[float] | None:
    """The 1, 5 and 15 minute load averages (``/proc/loadavg``)."""
    try:
        return [float(x) for x in Path("/proc/loadavg").read_text().split()[:3]]
    except OSError:
        return None


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def git_commit() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True, timeout=10)
        return out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def machine_info() -> dict:
    """nproc, CPU model, memory, Python/NumPy/JAX versions and backend, load average now."""
    import jax
    import numpy as np

    mem_gb = None
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal"):
                mem_gb = round(int(line.split()[1]) / 1024**2, 1)
    except OSError:
        pass
    return {
        "nproc": os.cpu_count(),
        "affinity": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "cpu_model": cpu_model(),
        "memory_gb": mem_gb,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "jax": jax.__version__,
        "jaxlib": getattr(__import__("jaxlib"), "__version__", "?"),
        "backend": jax.default_backend(),
        "x64": bool(jax.config.read("jax_enable_x64")),
        "devices": [str(d) for d in jax.devices()],
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "git_commit": git_commit(),
        "loadavg": loadavg(),
        "time": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
    }


def timed_call(fn, reps: int = 5, min_time: float = 0.0) -> dict:
    """Time ``fn()`` (which must block until its result is ready): the first call (compile +
    run), then ``reps`` warm calls (at least until ``min_time`` s have passed). Reports the
    median and minimum warm wall time, the median CPU time (all threads) and compile ≈ first −
    median."""
    import numpy as np

    c0, t0 = time.process_time(), time.perf_counter()
    fn()
    first, first_cpu = time.perf_counter() - t0, time.process_time() - c0
    walls, cpus = [], []
    start = time.perf_counter()
    while len(walls) < reps or (time.perf_counter() - start < min_time and len(walls) < 1000):
        c0, t0 = time.process_time(), time.perf_counter()
        fn()
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    med = float(np.median(walls))
    return {
        "first_s": first,
        "first_cpu_s": first_cpu,
        "compile_s": max(first - med, 0.0),
        "median_s": med,
        "min_s": float(np.min(walls)),
        "cpu_s": float(np.median(cpus)),
        "reps": len(walls),
    }


def write_json(path: Path, record: dict) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record, indent=2, default=_json_default) + "\n")


def _json_default(obj):
    import numpy as np

    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.bool_):
        return bool(obj)
    return str(obj)


def fit_exponent(xs, ys) -> float | None:
    """Least-squares slope of log y against log x (growth exponent; 1 = linear)."""
    import numpy as np

    xs, ys = np.asarray(xs, float), np.asarray(ys, float)
    ok = np.isfinite(xs) & np.isfinite(ys) & (xs > 0) & (ys > 0)
    if ok.sum() < 2:
        return None
    return float(np.polyfit(np.log(xs[ok]), np.log(ys[ok]), 1)[0])

"""Helpers shared by the benchmark scripts (``from _common import ...``).

Every script of ``benchmarks/`` runs from the repository root as ``.venv/bin/python
benchmarks/NAME.py``; Python puts the script's folder first on ``sys.path``, so this module
imports as ``_common`` without any path manipulation. It uses the public API of minattention
only.

* the machine and its load: :func:`machine_info`, :func:`loadavg`, :func:`cpu_flags`;
* timing and output: :func:`timed_call` (a repeated call: the first call apart, then the
  median of warm calls), :func:`timed_once` (one call: a long run, one phase of a run, a
  subprocess), :func:`write_json`, :func:`fit_exponent`, :data:`RESULTS`. The scripts time
  with these two only;
* Experiment 1 (:data:`X_INIT`, :data:`GOAL`: copies of :mod:`minattention.paper`'s
  ``EXPERIMENT1_X_INIT`` and ``EXPERIMENT1_GOAL``, read on first use, so that importing this
  module does not import minattention);
* the reference the library is measured against: the two-link arm in plain NumPy, one state
  at a time (:func:`numpy_dynamics`, :func:`numpy_rollout`, :class:`NumpyArm`), and
  :func:`check_same_dynamics` (e.g. the jnp-trig arm ``minattention.systems.LibmTrigArm``
  against :class:`minattention.TwoLinkArm`);
* :func:`describe_solution`: the outcome of a solve as JSON;
* η in the solvers' variables and a law's projection on a spline basis are the library's own
  (:class:`minattention.Objective`, :func:`minattention.project_law`): nothing is re-implemented.

Importing this module turns minattention's persistent compilation cache off
(``MINATTENTION_CACHE_DIR=off``, unless the variable is already set): the benchmarks report
compilation apart from run time and cold runs of fresh processes, which a warm on-disk cache
would turn into cache loads. Import it before ``minattention``; ``machine_info()["compilation_cache"]``
records the folder in use (None: off). ``MINATTENTION_CACHE_DIR=/path`` measures with a cache.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import time
import warnings
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

# before minattention is imported (subprocesses inherit it): see the module docstring
os.environ.setdefault("MINATTENTION_CACHE_DIR", "off")
if "minattention" in sys.modules and os.environ["MINATTENTION_CACHE_DIR"].lower() == "off":
    warnings.warn("benchmarks/_common imported after minattention: the persistent compilation cache may be on",
                  RuntimeWarning, stacklevel=2)

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
ROOT = HERE.parent

#: Experiment 1 of the paper (:mod:`minattention.paper`): from rest at q = 0 (``X_INIT``) to the
#: hand state (X, Y, Ẋ, Ẏ) (``GOAL``, m, m/s). Read on first use (module ``__getattr__``), so
#: that ``import _common`` stays light: a script that times ``import minattention`` (end_to_end's
#: worker) reads them after that.
_PAPER_CONSTANTS = {"X_INIT": "EXPERIMENT1_X_INIT", "GOAL": "EXPERIMENT1_GOAL"}


def __getattr__(name: str):
    if name in _PAPER_CONSTANTS:
        from minattention import paper

        value = np.array(getattr(paper, _PAPER_CONSTANTS[name]), dtype=float)  # a copy
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


# ---------------------------------------------------------------------------------------------
# the machine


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


def cpu_flags() -> str:
    """The SIMD flags that matter for the cost of float64 kernels (avx2, avx512f, fma)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
        f = next(line for line in text.splitlines() if line.startswith("flags"))
        return " ".join(x for x in ("avx2", "avx512f", "fma") if f" {x}" in f)
    except (OSError, StopIteration):
        return ""


def git_commit() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True, timeout=10)
        return out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def machine_info() -> dict:
    """nproc, CPU model and flags, memory, Python/NumPy/JAX versions and backend, load average now."""
    import jax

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
        "cpu_flags": cpu_flags(),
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
        "compilation_cache": getattr(jax.config, "jax_compilation_cache_dir", None) or None,
        "git_commit": git_commit(),
        "loadavg": loadavg(),
        "time": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
    }


# ---------------------------------------------------------------------------------------------
# timing and output


class Timed(NamedTuple):
    """What :func:`timed_once` measured: the call's result, its wall time and its CPU time (s)."""

    value: Any
    wall_s: float
    cpu_s: float


def timed_once(fn, keep: bool = True) -> Timed:
    """Time one call ``fn()`` (which must block until its result is ready): ``(value, wall_s,
    cpu_s)``, CPU time of all threads of this process (``time.process_time``; a subprocess's
    CPU is not in it: read ``resource.getrusage(RUSAGE_CHILDREN)`` around the call).

    For what is measured once: a single long run (a whole solve, a subprocess), one phase of
    a run (several calls summed by the caller), a first call taken apart from the warm ones
    by hand, or a call whose result is needed. A repeated call is :func:`timed_call`'s.

    ``keep=False``: the result is dropped inside the timed interval (its deallocation is
    timed, as for a call whose result nobody keeps; large arrays make that measurable) and
    ``value`` is None; ``keep=True`` frees it only when the caller lets it go."""
    c0, t0 = time.process_time(), time.perf_counter()
    if keep:
        value = fn()
    else:
        fn()
        value = None
    return Timed(value, time.perf_counter() - t0, time.process_time() - c0)


def timed_call(fn, reps: int = 5, min_time: float = 0.0, *, warmup: bool = True, samples: bool = False) -> dict:
    """Time ``fn()`` (which must block until its result is ready): the first call (compile +
    run), then ``reps`` warm calls (at least until ``min_time`` s have passed). Reports the
    median and minimum warm wall time, the median CPU time (all threads) and compile ≈ first −
    median.

    ``warmup=False``: no first call apart (``fn`` is warm already, or has nothing to compile):
    every call is one of the ``reps`` and ``first_s``, ``first_cpu_s``, ``compile_s`` are left
    out. ``samples=True`` adds every timed call's wall and CPU time (``walls_s``, ``cpus_s``)."""
    out = {}
    if warmup:
        first = timed_once(fn, keep=False)
        out = {"first_s": first.wall_s, "first_cpu_s": first.cpu_s}
    walls, cpus = [], []
    start = time.perf_counter()
    while len(walls) < reps or (time.perf_counter() - start < min_time and len(walls) < 1000):
        _, wall, cpu = timed_once(fn, keep=False)
        walls.append(wall)
        cpus.append(cpu)
    med = float(np.median(walls))
    if warmup:
        out["compile_s"] = max(out["first_s"] - med, 0.0)
    out.update({
        "median_s": med,
        "min_s": float(np.min(walls)),
        "cpu_s": float(np.median(cpus)),
        "reps": len(walls),
    })
    if samples:
        out.update({"walls_s": walls, "cpus_s": cpus})
    return out


def _json_default(obj):
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.bool_):
        return bool(obj)
    if hasattr(obj, "shape") and hasattr(obj, "dtype"):  # a JAX array
        return np.asarray(obj).tolist()
    return str(obj)


def write_json(path: Path, record: dict) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record, indent=2, default=_json_default) + "\n")


def fit_exponent(xs, ys) -> float | None:
    """Least-squares slope of log y against log x (growth exponent; 1 = linear)."""
    xs, ys = np.asarray(xs, float), np.asarray(ys, float)
    ok = np.isfinite(xs) & np.isfinite(ys) & (xs > 0) & (ys > 0)
    if ok.sum() < 2:
        return None
    return float(np.polyfit(np.log(xs[ok]), np.log(ys[ok]), 1)[0])


def describe_solution(sol) -> dict:
    """The JSON-ready outcome of a :class:`minattention.Solution`: the solver's options, the
    result (``converged``, ``result``: the :class:`minattention.Status` name, ``status``: its
    message with the numbers of ``detail``), iterations, evaluations, η."""
    return {
        "solver": sol.solver.options(),
        "converged": bool(sol.converged),
        "result": sol.result.name.lower(),
        "status": f"{sol.result.message} ({sol.detail})",
        "iterations": int(sol.iterations),
        "evaluations": int(sol.evaluations),
    }


# ---------------------------------------------------------------------------------------------
# the NumPy reference arm (one state at a time; TwoLinkArm.dynamics' arithmetic)


def numpy_dynamics(p, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """ẋ [4] of the arm with parameters ``p`` (an :class:`minattention.ArmParams`) in NumPy."""
    q, dq = x[:2], x[2:]
    c2 = np.cos(q[1])
    m11 = p.I1 + p.I2 + 2.0 * p.M2 * p.L1 * p.S2 * c2 + p.M2 * p.L1**2
    m12 = p.I2 + p.M2 * p.L1 * p.S2 * c2
    M = np.array([[m11, m12], [m12, p.I2 + 0.0 * c2]])
    h = p.M2 * p.L1 * p.S2
    s2, s12 = np.sin(q[1]), np.sin(q[0] + q[1])
    (b11, b12), (b21, b22) = p.viscosity
    b1 = (
        -h * (2.0 * dq[0] + dq[1]) * dq[1] * s2
        + b11 * dq[0]
        + b12 * dq[1]
        + p.gravity * ((p.M1 * p.S1 + p.M2 * p.L1) * np.sin(q[0]) + p.M2 * p.S2 * s12)
    )
    b2 = h * dq[0] ** 2 * s2 + b22 * dq[1] + b21 * dq[0] + p.gravity * p.M2 * p.S2 * s12
    rhs = u - np.array([b1, b2])
    det = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
    ddq = np.array([M[1, 1] * rhs[0] - M[0, 1] * rhs[1], -M[1, 0] * rhs[0] + M[0, 0] * rhs[1]]) / det
    return np.concatenate([dq, ddq])


def numpy_rollout(p, ts: np.ndarray, K: np.ndarray, v: np.ndarray, x0s: np.ndarray) -> np.ndarray:
    """States [N, T+1, 4] of the sampled-data law (K, v): per particle and per step, one RK4
    step with u = K_k x_k + v_k held (the straightforward loops)."""
    out = np.empty((x0s.shape[0], ts.size, 4))
    for i, x in enumerate(x0s):  # per particle
        out[i, 0] = x
        for k in range(ts.size - 1):  # per step
            dt = ts[k + 1] - ts[k]
            u = K[k] @ x + v[k]
            k1 = numpy_dynamics(p, x, u)
            k2 = numpy_dynamics(p, x + 0.5 * dt * k1, u)
            k3 = numpy_dynamics(p, x + 0.5 * dt * k2, u)
            k4 = numpy_dynamics(p, x + dt * k3, u)
            x = x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            out[i, k + 1] = x
    return out


class NumpyArm:
    """The two-link arm, one state at a time, in NumPy (same arithmetic as TwoLinkArm)."""

    def __init__(self, p) -> None:
        self.p = p

    def dynamics(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return numpy_dynamics(self.p, x, u)

    def end_effector(self, x: np.ndarray) -> np.ndarray:
        p = self.p
        q1, q2, dq1, dq2 = x
        c1, s1, c12, s12 = np.cos(q1), np.sin(q1), np.cos(q1 + q2), np.sin(q1 + q2)
        return np.array([
            p.L1 * c1 + p.L2 * c12,
            p.L1 * s1 + p.L2 * s12,
            -p.L1 * dq1 * s1 - p.L2 * (dq1 + dq2) * s12,
            p.L1 * dq1 * c1 + p.L2 * (dq1 + dq2) * c12,
        ])


# ---------------------------------------------------------------------------------------------
# checks


def check_same_dynamics(system, arm, num: int = 1000, seed: int = 0, atol: float = 1e-12) -> float:
    """Max |ẋ_system − ẋ_arm| / max(1, |ẋ_arm|) over ``num`` random arm states and controls
    (e.g. the jnp-trig ``minattention.systems.LibmTrigArm`` against
    :class:`minattention.TwoLinkArm`); raises AssertionError above ``atol``."""
    import jax
    import jax.numpy as jnp

    rng = np.random.default_rng(seed)
    xs = jnp.asarray(np.concatenate([rng.uniform(-3.0, 3.0, (num, 2)), rng.uniform(-20.0, 20.0, (num, 2))], axis=1))
    us = jnp.asarray(rng.uniform(-5.0, 5.0, (num, 2)))
    ref = np.asarray(jax.vmap(arm.dynamics)(xs, us))
    mine = np.asarray(jax.vmap(system.dynamics)(xs, us))
    err = float(np.max(np.abs(mine - ref) / np.maximum(1.0, np.abs(ref))))
    assert err <= atol, f"{type(system).__name__} differs from {type(arm).__name__}.dynamics by {err:.3e} (> {atol:g})"
    return err



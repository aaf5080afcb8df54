"""The 20-goal sweep on each backend, every run a fresh process (``minattention sweep``), in one
run of this script, plus the rollout throughput, on whatever device jax finds.

Rounds alternate the backends (the machine is shared: load hits each alike); all runs share one
fresh persistent compilation cache, so round 1 compiles (the first run of each backend fills the
cache for its programs) and round 2 shows a second process. ``--before-src DIR`` adds the
sequential sweep of another checkout's ``src`` (e.g. ``git archive <commit> src | tar -x -C DIR``)
as the baseline before this change. Every backend's cases are checked against the sequential
run's: same status and iterations, η to 1e-8 relative.

    python benchmarks/sweep_backends.py [--goals 20] [--rounds 2] [--backends sequential,batch]
                                        [--before-src DIR] [--out benchmarks/results/sweep_backends.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import RESULTS, ROOT, timed_call, timed_once  # first: it turns minattention's persistent compilation cache off

SRC = ROOT / "src"


def run_sweep(src: Path, backend: str | None, goals: int, particles: int, out: Path, cache: Path) -> dict:
    env = {**os.environ, "PYTHONPATH": str(src), "MINATTENTION_CACHE_DIR": str(cache)}
    cmd = [sys.executable, "-m", "minattention.app.cli", "sweep", "--goals", str(goals), "--particles", str(particles),
           "--out", str(out)] + ([] if backend is None else ["--backend", backend])
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    proc, wall, _ = timed_once(lambda: subprocess.run(cmd, capture_output=True, text=True, env=env))
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}): {proc.stderr[-2000:]}")
    data = json.loads((out / "sweep.json").read_text())
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"wall_s": wall, "cpu_s": cpu, "loadavg_after": os.getloadavg(), "summary": data["summary"],
            "cases": [{k: c.get(k) for k in ("case", "result", "iterations", "eta_final", "position_error_mm",
                                              "initial_law_s", "solve_s", "error")} for c in data["cases"]]}


def compare(ref: list[dict], other: list[dict]) -> dict:
    same_status = all(a["result"] == b["result"] and a["iterations"] == b["iterations"] for a, b in zip(ref, other))
    rel = max(abs(a["eta_final"] - b["eta_final"]) / abs(a["eta_final"]) for a, b in zip(ref, other))
    return {"same_status_and_iterations": same_status, "max_rel_eta_difference": rel, "eta_within_1e-8": rel <= 1e-8}


def rollout_throughput() -> dict:
    import jax
    import numpy as np

    import minattention as ma

    arm, ts = ma.TwoLinkArm(), ma.paper.time_grid()
    law = ma.AffineLaw(ts, np.zeros((ts.shape[0], 2, 4)), np.zeros((ts.shape[0], 2)))
    out = {}
    for N in (10_000, 100_000):
        x0s = np.random.default_rng(0).normal(scale=0.1, size=(N, 4))
        best = timed_call(lambda: jax.block_until_ready(ma.rollout(arm, law, x0s).states), reps=5)["min_s"]  # first call: warm-up
        out[str(N)] = {"run_s": best, "particle_steps_per_s": N * (ts.shape[0] - 1) / best}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--goals", type=int, default=20)
    ap.add_argument("--particles", type=int, default=64)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--backends", default="sequential,batch")
    ap.add_argument("--before-src", default=None, help="src folder of the checkout before this change")
    ap.add_argument("--out", default=str(RESULTS / "sweep_backends.json"))
    ap.add_argument("--quick", action="store_true", help="6 goals, 1 round, into sweep_backends_quick.json")
    args = ap.parse_args()
    if args.quick:
        args.goals, args.rounds = 6, 1
        if args.out == str(RESULTS / "sweep_backends.json"):
            args.out = str(RESULTS / "sweep_backends_quick.json")
    import jax

    runs: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="sweep-bench-") as tmp:
        cache = Path(tmp) / "cache"
        plan = [("before:sequential", Path(args.before_src), None)] if args.before_src else []
        plan += [(b, SRC, b) for b in args.backends.split(",")]
        for rnd in range(1, args.rounds + 1):
            for label, src, backend in plan:
                out = Path(tmp) / f"{label.replace(':', '_')}-{rnd}"
                out.mkdir()
                res = run_sweep(src, backend, args.goals, args.particles, out, cache)
                res.update(label=label, round=rnd)
                runs.append(res)
                print(f"round {rnd} {label:18s} wall {res['wall_s']:6.1f} s  cpu {res['cpu_s']:6.1f} s  "
                      f"converged {res['summary']['converged']}/{res['summary']['cases']}  load {res['loadavg_after'][0]:.1f}",
                      flush=True)
    ref = next(r for r in runs if r["label"] == "sequential")["cases"]
    for r in runs:
        r["agreement_with_sequential"] = compare(ref, r["cases"])
    by = {}
    for r in runs:
        by.setdefault(r["label"], []).append(r)
    summary = {label: {"wall_s": [round(r["wall_s"], 1) for r in rs], "cpu_s": [round(r["cpu_s"], 1) for r in rs],
                       "agreement_with_sequential": rs[-1]["agreement_with_sequential"]} for label, rs in by.items()}
    if "sequential" in by and "batch" in by:
        summary["batch_speedup_vs_sequential_wall"] = [round(s["wall_s"] / b["wall_s"], 2)
                                                       for s, b in zip(by["sequential"], by["batch"])]
    if "before:sequential" in by and "sequential" in by:
        summary["sequential_speedup_vs_before_wall"] = [round(b["wall_s"] / s["wall_s"], 2)
                                                        for b, s in zip(by["before:sequential"], by["sequential"])]
    result = {
        "what": __doc__.splitlines()[0],
        "machine": {"nproc": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version(),
                    "jax": jax.__version__, "backend": jax.default_backend(),
                    "devices": [str(d) for d in jax.devices()],
                    "time": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())},
        "settings": {"goals": args.goals, "particles": args.particles, "rounds": args.rounds},
        "summary": summary,
        "rollout_throughput": rollout_throughput(),
        "runs": runs,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps({"summary": summary, "rollout": result["rollout_throughput"]}, indent=1))


if __name__ == "__main__":
    main()

"""Warm timings of this checkout against another commit, measured in the same run.

Each side runs in its own processes (the other commit from a temporary ``git worktree``), and
the two sides alternate round by round, so load changes hit both alike. Per round and side one
fresh process times, after one untimed warm-up call each (compilation excluded):

* ``solve_exp1``: Experiment 1's whole solve (N = 256, Gauss–Newton, 36 iterations);
* ``resolve_1cm``: a warm re-solve after the goal moves 1 cm (``warm_start=`` the last solve;
  its model prepared before the goal moves);
* ``rollout_1e4``: a rollout of 10⁴ particles over the 40-interval grid.

The snippet uses only calls whose signature both sides share (``build_experiment`` gives the
solve's keyword arguments in either API), and times with this checkout's ``_common.timed_call``
on both sides (``benchmarks/`` is on the child's ``PYTHONPATH`` after the side's ``src``). Converged runs only: a side whose solve does not give
Experiment 1's 36 iterations is an error. Usage::

    python benchmarks/before_after.py --before 134fa7b [--rounds 5] [--out benchmarks/results/before_after.json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent

SNIPPET = r"""
import json
from _common import timed_call  # this checkout's benchmarks/_common.py, for both sides (first: cache off)
import numpy as np
import minattention as ma
from minattention.experiments import build_experiment, experiment_config

b = build_experiment(experiment_config(1))
init = ma.initial_law(**b.initial_law_kwargs)
goal = np.asarray(b.problem.goal)
moved = b.problem.replace(goal=goal + np.array([0.01, 0.0, 0.0, 0.0]))
x0s = np.asarray(ma.paper_arm_initial_density().sample(__import__("jax").random.PRNGKey(1), 10_000))

def timed(fn, repeats):
    out = fn()  # warm-up: compiles (deterministic: the timed calls return the same)
    return timed_call(fn, reps=repeats, warmup=False)["min_s"], out

t_solve, sol = timed(lambda: ma.solve(b.problem, init.law, **b.solve_kwargs), 2)
assert sol.iterations == 36 and abs(sol.eta - 593.2339) < 1e-3, (sol.iterations, sol.eta)
sol.model.prepare()
t_resolve, re = timed(lambda: ma.solve(moved, sol.law, warm_start=sol, **b.solve_kwargs), 3)
t_rollout, _ = timed(lambda: ma.rollout(b.system, sol.law, x0s).states.block_until_ready(), 5)
print(json.dumps({"solve_exp1": t_solve, "resolve_1cm": t_resolve, "rollout_1e4": t_rollout,
                  "resolve_iterations": re.iterations}))
"""


def run_side(src: Path, env: dict) -> dict:
    proc = subprocess.run([sys.executable, "-c", SNIPPET], capture_output=True, text=True, timeout=900,
                          env={**env, "PYTHONPATH": os.pathsep.join([str(src), str(HERE)])})
    if proc.returncode != 0:
        raise RuntimeError(f"{src}: {proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--before", required=True, help="git revision to compare against (e.g. 134fa7b)")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--out", type=Path, default=None, help="JSON file for the results")
    args = parser.parse_args()
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["MINATTENTION_CACHE_DIR"] = "off"  # the older side has no cache; keep the sides alike
    with tempfile.TemporaryDirectory() as tmp:
        worktree = Path(tmp) / "before"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(worktree), args.before],
                       check=True, capture_output=True)
        try:
            sides = {"before": worktree / "src", "after": ROOT / "src"}
            rounds = {name: [] for name in sides}
            for r in range(args.rounds):
                for name in (("before", "after") if r % 2 == 0 else ("after", "before")):
                    rounds[name].append(run_side(sides[name], env))
                    print(f"round {r} {name}: {rounds[name][-1]}", file=sys.stderr, flush=True)
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(worktree)], capture_output=True)
    keys = ("solve_exp1", "resolve_1cm", "rollout_1e4")
    summary = {name: {k: statistics.median(x[k] for x in rounds[name]) for k in keys} for name in rounds}
    summary["after_over_before"] = {k: summary["after"][k] / summary["before"][k] for k in keys}
    summary["before_revision"] = args.before
    summary["rounds"] = rounds
    summary["loadavg"] = os.getloadavg()
    text = json.dumps(summary, indent=2)
    print(text)
    if args.out:
        args.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

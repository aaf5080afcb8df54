"""Re-plan a minimum attention law while the goal moves (warm re-solves).

    .venv/bin/python examples/replan.py [--particles 64] [--steps 10] [--step-cm 1.0]

Solves Experiment 1 once, then moves the goal ``--steps`` times by ``--step-cm`` along X and
re-solves each time from the previous law and its Gauss–Newton model
(``solve(..., warm_start=previous)``), printing the time of each re-plan, its iterations and the
hand error of the new law. The model of each solution is prepared right after it is found, as a
controller would do while the arm moves, and timed apart; the first preparation also compiles
the reverse-mode gradient that warm starts use (~2 s, once per configuration), so no re-plan
compiles anything.

Measured (2-core CPU, N = 64): every re-plan 42–53 ms (3 iterations) but one of 79 ms (5
iterations), hand error 1.35–1.40 mm; model preparation 19–21 ms (the first 2.3 s: compilation).
"""

from __future__ import annotations

import argparse
import time

import jax.numpy as jnp
import numpy as np

import minattention as ma
from minattention.experiments import experiment_config, with_overrides
from minattention.app.run import run_experiment


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--particles", type=int, default=64, help="64: the re-planning count the README recommends")
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--step-cm", type=float, default=1.0)
    args = parser.parse_args()

    # Experiment 1 once: problem, initial law, Gauss–Newton solve (the experiment's solver)
    cfg = with_overrides(experiment_config(1), particles=args.particles)
    start = time.perf_counter()
    run = run_experiment(cfg, figures=False, gif=False)
    problem, solution, solve_kwargs = run.built.problem, run.solution, run.built.solve_kwargs
    arm, x_init = run.built.system, np.asarray(cfg.task.x_init)
    print(f"first solve: {solution.iterations} iterations, eta {solution.eta:.1f}, "
          f"{run.runtime_s['solve']:.1f} s ({time.perf_counter() - start:.1f} s with the initial law, "
          "compilation included)")

    def hand_error_mm(law, goal):
        end = ma.rollout(arm, law, jnp.asarray(x_init)).states[0, -1]
        return 1e3 * float(np.linalg.norm(np.asarray(arm.end_effector(end))[:2] - goal[:2]))

    goal = np.asarray(problem.goal).copy()
    for step in range(1, args.steps + 1):
        t0 = time.perf_counter()
        solution.model.prepare()  # JᵀJ at the current law: ahead of time, before the goal moves
        prepare_ms = 1e3 * (time.perf_counter() - t0)
        goal = goal + np.array([args.step_cm / 100.0, 0.0, 0.0, 0.0])
        moved = problem.replace(goal=goal)
        t0 = time.perf_counter()
        solution = ma.solve(moved, solution.law, warm_start=solution, **solve_kwargs)
        replan_ms = 1e3 * (time.perf_counter() - t0)
        print(f"goal X = {goal[0]:+.3f} m: re-plan {replan_ms:6.1f} ms (model prepared in {prepare_ms:5.1f} ms), "
              f"{solution.iterations} iterations, converged {solution.converged}, eta {solution.eta:8.1f}, "
              f"hand error {hand_error_mm(solution.law, goal):.2f} mm")


if __name__ == "__main__":
    main()

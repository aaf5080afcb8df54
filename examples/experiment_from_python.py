"""Run an experiment from Python instead of the command line, and read its numbers.

    .venv/bin/python examples/experiment_from_python.py [CONFIG.toml] [--particles 64]

Without CONFIG.toml it runs the paper's Experiment 1 (the shipped experiment1.toml). The
command-line equivalent, which also writes result.json, law.npz and the figures, is
``minattention reproduce --experiment 1 --out out/experiment1``.
"""

from __future__ import annotations

import argparse

import numpy as np

import minattention as ma
from minattention.experiments import build_experiment, experiment_config, load_config, with_overrides


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("config", nargs="?", help="experiment TOML (default: the paper's Experiment 1)")
    parser.add_argument("--particles", type=int, default=64)
    args = parser.parse_args()

    cfg = load_config(args.config) if args.config else experiment_config(1)
    cfg = with_overrides(cfg, particles=args.particles)
    built = build_experiment(cfg)  # system, rho0, AttentionProblem, initial-law and solve arguments

    init = ma.initial_law(**built.initial_law_kwargs)
    solution = ma.solve(built.problem, init.law, progress=True, **built.solve_kwargs)

    x_init = np.asarray(cfg.task.x_init)
    final = ma.rollout(built.system, solution.law, x_init[None]).states[0, -1]
    hand = np.asarray(built.system.end_effector(final))
    print(f"{cfg.name}: {solution.status}")
    print(f"eta {solution.eta_history[0]:.5e} -> {solution.eta:.5e} in {solution.iterations} iterations")
    print(f"hand at T: {hand.round(5).tolist()}  goal: {list(cfg.task.goal)}  "
          f"error {1e3 * np.linalg.norm(hand[:2] - np.asarray(cfg.task.goal[:2])):.3f} mm")


if __name__ == "__main__":
    main()

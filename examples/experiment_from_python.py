"""Run an experiment from Python instead of the command line, and read its numbers.

    .venv/bin/python examples/experiment_from_python.py [CONFIG.toml] [--particles 64] [--out FOLDER]

Without CONFIG.toml it runs the paper's Experiment 1 (the shipped experiment1.toml). The
command-line equivalent, which also writes result.json, law.npz and the figures, is
``minattention reproduce --experiment 1 --out out/experiment1``; ``--out FOLDER`` (an existing
folder) writes the same files from here.
"""

from __future__ import annotations

import argparse

import numpy as np

from minattention.experiments import experiment_config, load_config, with_overrides
from minattention.app.run import run_experiment


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("config", nargs="?", help="experiment TOML (default: the paper's Experiment 1)")
    parser.add_argument("--particles", type=int, default=64)
    parser.add_argument("--out", default=None, help="existing folder for result.json, law.npz and the figures")
    args = parser.parse_args()

    cfg = load_config(args.config) if args.config else experiment_config(1)
    cfg = with_overrides(cfg, particles=args.particles)

    # problem, initial law (iLQR + TV-LQR), solve, and the rollouts of both laws
    run = run_experiment(cfg, args.out, progress=True, log=print, figures=args.out is not None)
    solution = run.solution

    hand = np.asarray(run.built.system.end_effector(run.final.nominal_states[-1]))
    err, err0 = run.terminal_errors("final"), run.terminal_errors("start")
    print(f"{cfg.name}: {solution.result.message} ({solution.detail})")
    print(f"solver {type(solution.solver).__name__}: eta {solution.eta_history[0]:.5e} -> {solution.eta:.5e} "
          f"in {solution.iterations} iterations ({run.runtime_s['solve']:.1f} s)")
    print(f"hand at T: {hand.round(5).tolist()}  goal: {list(cfg.task.goal)}  "
          f"error {1e3 * err['position']:.3f} mm (initial law {1e3 * err0['position']:.3f} mm; "
          f"particle mean {1e3 * err['cloud_position'].mean():.3f} mm)")
    if run.files:
        print(f"wrote {', '.join(run.files)} into {args.out}")


if __name__ == "__main__":
    main()

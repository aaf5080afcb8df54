"""The README's systems table: iterations, η, terminal error, wall time cold and warm.

cold: a fresh process, ``python -m minattention.app.cli solve CONFIG --out DIR --quiet --no-gif``
(compilation, solve, files and figures), timed from outside. warm: ``run_experiment(cfg)`` a
second time in one process (no files), timed inside. Run from the repository root:

    PYTHONPATH=src python benchmarks/systems_table.py [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from _common import ROOT, timed_once  # first: it turns minattention's persistent compilation cache off
CONFIGS = ["double_integrator", "pendulum", "cartpole", "unicycle", "planar_quadrotor"]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=None)
    ap.add_argument("--only", nargs="*", default=None)
    args = ap.parse_args()
    from minattention.experiments import load_config
    from minattention.app.run import run_experiment

    paths = [ROOT / "examples/systems" / f"{c}.toml" for c in CONFIGS] + [ROOT / "examples/my_system.toml"]
    rows = []
    for path in paths:
        if args.only and path.stem not in args.only:
            continue
        with tempfile.TemporaryDirectory() as tmp:
            proc, cold, _ = timed_once(lambda: subprocess.run([sys.executable, "-m", "minattention.app.cli", "solve", str(path),
                                                               "--out", tmp, "--quiet", "--no-gif"],
                                                              capture_output=True, text=True))
            if proc.returncode != 0:
                raise SystemExit(f"{path}: exit {proc.returncode}: {proc.stderr[-500:]}")
        cfg = load_config(path)
        run_experiment(cfg)  # compiles: the warm run below is timed
        run, warm, _ = timed_once(lambda: run_experiment(cfg))
        r = run.to_json()
        row = {"system": path.stem, "iterations": r["iterations"], "converged": r["converged"],
               "eta_initial": r["cost_history"][0], "eta_final": r["cost_history"][-1],
               "terminal_error_nominal": r["terminal_error_output"]["nominal"],
               "terminal_error_particle_mean": r["terminal_error_output"]["particle_mean"],
               "particles": r["particles"], "cold_s": cold, "warm_s": warm}
        rows.append(row)
        print(json.dumps(row), flush=True)
    if args.out:
        Path(args.out).write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()

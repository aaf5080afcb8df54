"""The zoo table (docs/systems.md#zoo): every zoo configuration solved with its defaults, as
``minattention solve`` does (``run_experiment``, no files): status, start η against the TV-LQR
law's, iterations, final η, nominal terminal error, iLQR and P_f choices, solve time. Run from
the repository root:

    python benchmarks/zoo.py [--json benchmarks/results/zoo.json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from _common import ROOT, timed_once  # first: it turns minattention's persistent compilation cache off
ZOO = ["examples/systems/double_integrator.toml", "examples/systems/pendulum.toml", "examples/systems/cartpole.toml",
       "examples/systems/unicycle.toml", "examples/systems/planar_quadrotor.toml", "tests/zoo/arm.toml",
       "tests/zoo/double_pendulum.toml", "tests/zoo/spring_chain.toml", "tests/zoo/van_der_pol.toml",
       "tests/zoo/pendulum_bounded.toml", "tests/zoo/spring_chain_bounded.toml"]


def row(relative: str) -> dict:
    from minattention.experiments import load_config
    from minattention.app.run import run_experiment

    cfg = load_config(ROOT / relative)
    run, wall, _ = timed_once(lambda: run_experiment(cfg, None, figures=False))
    res, problem = run.to_json(), run.built.problem
    x_T = np.asarray(run.final.nominal_states)[-1]
    error = float(np.linalg.norm(np.asarray(problem.output(x_T)) - np.asarray(problem.goal)))
    return {"config": relative, "name": cfg.name, "result": res["result"], "iterations": res["iterations"],
            "eta_initial_law": res["cost_terms"]["initial_law"]["total"], "eta_start": res["cost_terms"]["start"]["total"],
            "start_ratio": res["start"]["eta_ratio_to_initial_law"], "spline_basis": res["start"]["spline_basis"],
            "eta_final": float(res["cost_history"][-1]), "terminal_error": error,
            "ilqr_iterations": res["initial_law"]["ilqr_iterations"], "P_f_scale": res["initial_law"].get("P_f_scale", 1.0),
            "seconds": wall}


def markdown(rows: list[dict]) -> str:
    lines = ["| config | status | TV-LQR η → start η (ratio, splines) | iterations | final η | terminal error | iLQR it. · P_f scale | time |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| `{r['config']}` | {r['result']} | {r['eta_initial_law']:.4g} → {r['eta_start']:.4g} "
                     f"({r['start_ratio']:.3g}, {r['spline_basis']}) | {r['iterations']} | {r['eta_final']:.4g} | "
                     f"{r['terminal_error']:.2e} | {r['ilqr_iterations']} · {r['P_f_scale']:g} | {r['seconds']:.0f} s |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--json", default=None, help="write the rows here")
    ap.add_argument("--only", nargs="*", default=None, help="config names to run")
    args = ap.parse_args()
    rows = []
    for relative in ZOO:
        if args.only and Path(relative).stem not in args.only:
            continue
        rows.append(row(relative))
        print(json.dumps(rows[-1]), flush=True)
    print(markdown(rows))
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main()

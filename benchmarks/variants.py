"""Measure the open choices (docs/paper-errata-and-choices.md#open-choices) on Experiment 1 and write benchmarks/results/variants.json.

1. Algorithm 1 as printed vs the corrected sign (and Monte Carlo vs characteristic ρ): does η fall?
   The cosine between the printed step and the negative exact gradient.
2. Attention domain (box as printed vs density-weighted) and time derivative (partial vs total):
   the solved law's terminal hand error and terms.
3. Particle count: spread over seeds of η and of its gradient at the initial law, vs N.

Run: ``.venv/bin/python benchmarks/variants.py [--quick] [--out PATH]``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from _common import GOAL, RESULTS, X_INIT, describe_solution, loadavg, machine_info, timed_once, write_json  # first: cache off
import minattention as ma


def hand_errors(arm, law, problem):
    nominal = ma.rollout(arm, law, jnp.asarray(X_INIT)).states[0, -1]
    err = np.asarray(arm.end_effector(nominal)) - GOAL
    cloud = np.asarray(arm.end_effector(ma.rollout(arm, law, problem.particles).states[:, -1])) - GOAL
    return {
        "nominal_position_mm": 1e3 * float(np.linalg.norm(err[:2])),
        "nominal_velocity_mmps": 1e3 * float(np.linalg.norm(err[2:])),
        "cloud_rms_position_mm": 1e3 * float(np.sqrt(np.mean(np.sum(cloud[:, :2] ** 2, 1)))),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true", help="fewer seeds and iterations")
    parser.add_argument("--out", type=Path, default=RESULTS / "variants.json")
    args = parser.parse_args()
    arm = ma.TwoLinkArm()
    init = ma.initial_law(arm, X_INIT, GOAL)
    rho0 = ma.paper_arm_initial_density(X_INIT)
    base = ma.AttentionProblem(arm, init.law.ts, rho0, GOAL, num_particles=256, seed=0)
    out: dict = {"machine": machine_info(), "loadavg_start": loadavg(), "quick": args.quick}

    # 1. Algorithm 1 as printed
    _, gK, gv = ma.exact_gradient(base, init.law)
    g = np.concatenate([np.ravel(gK), np.ravel(gv)])
    paper = {}
    for solver in ("characteristic", "monte_carlo"):
        dK, dv, q = ma.paper_direction(base, init.law, ma.PaperAlgorithm1(density=solver))
        d = np.concatenate([np.ravel(dK), np.ravel(dv)])
        paper[f"cos_printed_step_vs_neg_gradient_{solver}"] = float(np.dot(-d, -g) / (np.linalg.norm(d) * np.linalg.norm(g)))
        paper[f"rho_nominal_end_{solver}"] = float(q["rho"][-1])
        for update in ("printed", "corrected"):
            for exit_rule in ("accepted", "printed"):
                algorithm = ma.PaperAlgorithm1(update=update, density=solver, line_search_exit=exit_rule,
                                               max_halvings=60)
                sol = ma.solve(base, init.law, algorithm, max_iterations=20 if args.quick else 40)
                paper[f"{update}/{solver}/exit={exit_rule}"] = {
                    **describe_solution(sol), "eta_initial": sol.initial_terms["total"],
                    "eta_final": sol.final_terms["total"],
                    "accepted_increases": int(np.sum(np.diff(sol.eta_history) > 0)),
                }
    out["paper_algorithm"] = paper

    # 2a. parametrisation and optimiser on the default η (density-weighted, total derivative)
    optimisers = {}
    for label, solver in (
        ("spline16/gauss_newton (default)", ma.GaussNewton(spline_basis=16)),  # Experiment 1's basis
        ("grid/gauss_newton", ma.GaussNewton(spline_basis=None)),
        ("grid/lbfgs", ma.LBFGS(spline_basis=None)),
        ("spline16/lbfgs", ma.LBFGS(spline_basis=16)),
    ):
        sol, wall, _ = timed_once(lambda: ma.solve(base, init.law, solver, max_iterations=150 if args.quick else 400))
        optimisers[label] = {
            **describe_solution(sol), "wall_s": wall,
            "eta_start": sol.initial_terms["total"], "final_terms": sol.final_terms,
            **hand_errors(arm, sol.law, base),
        }
    out["parametrisation_and_optimiser"] = optimisers
    out["eta_tvlqr_law"] = float(ma.attention_terms(base, init.law).total)

    # 2b. attention variants, solved with the exact gradient (default parametrisation)
    variants = {}
    for domain, deriv in (("density", "total"), ("density", "partial"), ("box", "partial")):
        problem = base.replace(attention_domain=domain, time_derivative=deriv)
        sol, wall, _ = timed_once(lambda: ma.solve(problem, init.law, ma.GaussNewton(spline_basis=16),
                                                   max_iterations=100 if args.quick else 300))
        variants[f"{domain}/{deriv}"] = {
            "iterations": sol.iterations, "converged": sol.converged, "wall_s": wall,
            "initial_terms": sol.initial_terms, "final_terms": sol.final_terms,
            **hand_errors(arm, sol.law, problem),
        }
    out["attention_variants"] = variants

    # 3. particle count
    seeds = range(3 if args.quick else 5)
    counts = {}
    for n in (32, 64, 128, 256, 512, 1024, 4096):
        etas, grads = [], []
        for seed in seeds:
            problem = base.replace(num_particles=n, seed=seed)
            terms, gK, gv = ma.exact_gradient(problem, init.law)
            etas.append(float(terms.total))
            grads.append(np.concatenate([np.ravel(gK), np.ravel(gv)]))
        grads = np.array(grads)
        mean_g = grads.mean(0)
        counts[str(n)] = {
            "eta_rel_std": float(np.std(etas) / np.mean(etas)),
            "grad_rel_spread": float(np.mean(np.linalg.norm(grads - mean_g, axis=1)) / np.linalg.norm(mean_g)),
        }
    out["particle_count"] = counts
    out["loadavg_end"] = loadavg()
    write_json(args.out, out)
    print(json.dumps(out, indent=2, default=str))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

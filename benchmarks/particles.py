"""How many particles? The Monte Carlo error of η's gradient and of the solved law against N.

The solver estimates η and its gradient from N particles drawn from ρ0. Too few and the law is
fitted to its particles (and the gradient is noise); too many and every iteration is slower.
For Experiment 1 and each N (seeds 0 … S−1, each seed a different particle draw) this measures:

* **gradient spread** across seeds at the start law (the TV-LQR law projected on the default
  spline basis): the relative RMS deviation sqrt(mean_s ‖g_s − ḡ‖²) / ‖ḡ‖ of ∇η (ḡ: the mean
  over seeds), and its growth exponent in N (−1/2 for independent samples of finite variance).
  (At a solved law ḡ ≈ 0 and the relative spread says nothing, so it is not reported there.)
* **the solved law**: ``solve`` (defaults) per seed; its η on its own particles (in-sample), its η
  on an independent set of 4096 particles (out-of-sample: what the law costs on ρ0 itself), the
  nominal hand error, iterations and warm solve time.

The recommended N is the smallest whose mean out-of-sample η is within 2 % of that at the
largest N measured and varies by at most 1 % (standard deviation / mean) across seeds.

Run: ``.venv/bin/python benchmarks/particles.py [--quick]``. Writes
``benchmarks/results/particles.json``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from _common import (  # first: it turns minattention's compilation cache off
    GOAL,
    RESULTS,
    X_INIT,
    fit_exponent,
    loadavg,
    machine_info,
    timed_once,
    write_json,
)
import minattention as ma

SIXTEEN = ma.GaussNewton(spline_basis=16)  # the basis of the spline start measured here (Experiment 1's)
EVAL_PARTICLES, EVAL_SEED = 4096, 10_000


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="N = 32 … 256, 3 seeds")
    parser.add_argument("--out", type=Path, default=RESULTS / "particles.json")
    args = parser.parse_args()
    sizes = [32, 64, 128, 256] if args.quick else [32, 64, 128, 256, 512, 1024]
    seeds = list(range(3 if args.quick else 5))

    record = {"machine": machine_info(), "loadavg_start": loadavg(), "quick": args.quick,
              "eval_particles": EVAL_PARTICLES, "eval_seed": EVAL_SEED, "seeds": seeds}
    arm = ma.TwoLinkArm()
    init = ma.initial_law(arm, X_INIT, GOAL)
    density = ma.paper_arm_initial_density(X_INIT)
    evaluation = ma.AttentionProblem(arm, init.law.ts, density, GOAL, num_particles=EVAL_PARTICLES, seed=EVAL_SEED)
    basis = ma.spline_basis_matrix(init.law.ts, 16)  # the solver's default parametrisation (16 B-splines)
    start_law = ma.project_law(init.law, basis)  # the start of the spline solve

    rows = []
    for N in sizes:
        grads, solves = [], []
        for seed in seeds:
            problem = ma.AttentionProblem(arm, init.law.ts, density, GOAL, num_particles=N, seed=seed)
            # ∇η with respect to the spline coefficients: Φᵀ (∇η with respect to the grid values)
            _, gK, gv = ma.exact_gradient(problem, start_law)
            grads.append(np.concatenate([np.einsum("kb,kmn->bmn", basis, np.asarray(gK)).ravel(),
                                         (basis.T @ np.asarray(gv)).ravel()]))
            if seed == seeds[0]:
                ma.solve(problem, init.law, SIXTEEN, max_iterations=1)  # compile for this N outside the timing
            sol, wall, _ = timed_once(lambda: ma.solve(problem, init.law, SIXTEEN))
            end = ma.rollout(arm, sol.law, jnp.asarray(X_INIT)).states[0, -1]
            solves.append({
                "seed": seed, "converged": bool(sol.converged), "iterations": int(sol.iterations),
                "solve_s": wall, "eta_in_sample": float(sol.eta),
                "eta_out_of_sample": float(ma.attention_terms(evaluation, sol.law).total),
                "nominal_hand_error_mm": 1e3 * float(jnp.linalg.norm(arm.end_effector(end)[:2] - GOAL[:2])),
            })
        g = np.stack(grads)
        mean = g.mean(axis=0)
        spread = float(np.sqrt(np.mean(np.sum((g - mean) ** 2, axis=1))) / np.linalg.norm(mean))
        ok = [s for s in solves if s["converged"]]
        row = {
            "N": N, "gradient_relative_spread_start": spread, "solves": solves,
            "converged": len(ok), "of": len(solves),
            "eta_in_sample_mean": float(np.mean([s["eta_in_sample"] for s in ok])) if ok else None,
            "eta_out_of_sample_mean": float(np.mean([s["eta_out_of_sample"] for s in ok])) if ok else None,
            "eta_out_of_sample_std": float(np.std([s["eta_out_of_sample"] for s in ok])) if ok else None,
            "hand_error_mm_mean": float(np.mean([s["nominal_hand_error_mm"] for s in ok])) if ok else None,
            "solve_s_median": float(np.median([s["solve_s"] for s in ok])) if ok else None,
            "iterations_median": float(np.median([s["iterations"] for s in ok])) if ok else None,
        }
        rows.append(row)
        print(f"N {N:5d}: gradient spread at start {row['gradient_relative_spread_start']:6.3f}, eta in-sample {row['eta_in_sample_mean']:9.1f}, "
              f"out-of-sample {row['eta_out_of_sample_mean']:9.1f} ± {row['eta_out_of_sample_std']:7.1f}, "
              f"hand {row['hand_error_mm_mean']:5.2f} mm, solve {row['solve_s_median']:5.2f} s "
              f"({row['iterations_median']:.0f} it), converged {row['converged']}/{row['of']}", flush=True)

    record["rows"] = rows
    Ns = [r["N"] for r in rows]
    record["gradient_spread_exponent_start"] = fit_exponent(Ns, [r["gradient_relative_spread_start"] for r in rows])
    reference = rows[-1]["eta_out_of_sample_mean"]
    recommended = next(
        (r["N"] for r in rows if r["eta_out_of_sample_mean"] is not None
         and abs(r["eta_out_of_sample_mean"] / reference - 1) <= 0.02
         and r["eta_out_of_sample_std"] <= 0.01 * r["eta_out_of_sample_mean"]),
        rows[-1]["N"],
    )
    record["recommended_N"] = recommended
    record["rule"] = ("smallest N whose mean out-of-sample eta is within 2 % of the largest N's and whose "
                      "out-of-sample eta varies by <= 1 % (std/mean) across seeds")
    record["loadavg_end"] = loadavg()
    write_json(args.out, record)
    print(f"gradient spread ∝ N^{record['gradient_spread_exponent_start']:.2f} (start law); recommended N = {recommended} "
          f"({record['rule']})")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
